"""Identification: customise the leg model to a person from the experiments of Section III.

One module per experiment (``docs/MODEL.md``, "One joint alone: the identification
experiments"): `pull` (Eq. 7's passive stiffness from a slow pull), `drop` (the pendulum test:
a second-order fit and a full nonlinear fit of viscosity and passive parameters), `isokinetic`
(Eq. 3 and 4 from dynamometer contractions). Each takes numpy arrays (rad, rad/s, N m, s) and a `Subject`
to start from and returns a result with an `Estimate` (values, 95 % intervals, correlations)
and the fitted `Subject`. `fesloop fit` is the command-line front end.
"""

from fesloop.analysis.identify.drop import DropFit, fit_drop, fit_drop_model, fit_second_order, read_drop
from fesloop.analysis.identify.estimate import Estimate, fit_least_squares
from fesloop.analysis.identify.isokinetic import IsokineticFit, fit_isokinetic, read_isokinetic
from fesloop.analysis.identify.pull import PullFit, fit_pull, read_pull

__all__ = ["Estimate", "fit_least_squares", "PullFit", "fit_pull", "read_pull", "DropFit", "fit_drop",
           "fit_drop_model", "fit_second_order", "read_drop", "IsokineticFit", "fit_isokinetic",
           "read_isokinetic"]
