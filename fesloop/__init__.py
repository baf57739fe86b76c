"""fesloop: closed-loop control of functional electrical stimulation (FES) of the leg.

The folders at the top of the repository install as sub-packages of this one:
``fesloop.leg`` (the model), ``fesloop.controllers``, ``fesloop.msgs``, ``fesloop.nodes``,
``fesloop.analysis``. Conventions (axes, signs, SI units) are those of ``docs/MODEL.md``: angles in
rad with flexion positive, torques in N m, time in s.
"""

from importlib.metadata import PackageNotFoundError, version as _version

try:
    __version__ = _version("fesloop")
except PackageNotFoundError:  # running from a checkout without an install
    __version__ = "0.0.0+unknown"

__all__ = ["__version__"]
