"""The model-discrepancy workflow: where a model and measured trials disagree, which effect
the model is missing, and the gap before and after adding it (`fesloop discover`).

Modules, in the order the workflow uses them: `trials` (CSV and MCAP trials), `prior` (what
the subject file allows the base parameters), `space` (the parameters a fit may move), `engine`
(simulations on every core), `fit` (least squares on simulation error under the prior,
leave-one-trial-out error), `statistics` (noise, effective samples, tests, bootstrap),
`signatures` (where: misfit segments, residual signatures), `selection` (name and add:
candidates scored and tested, greedy forward selection), `verdict` (is the residual the noise:
named, none or unexplained), `sparse` and `term` (a term from the data when nothing named
explains it), `workflow` (`discover`), `report` (R.json), `figures` (PNGs).
"""

from fesloop.analysis.discover.report import report_dict
from fesloop.analysis.discover.space import CANDIDATES
from fesloop.analysis.discover.trials import load_trials
from fesloop.analysis.discover.workflow import Discovery, discover

__all__ = ["discover", "Discovery", "load_trials", "report_dict", "CANDIDATES"]
