"""The leg model of Radulovic, Popovic and Jaukovic (2003): two links, four muscles.

Conventions for every module here (``docs/MODEL.md``): planar sagittal model, hip fixed, gravity
along -Y; angles in rad, flexion positive (hip: thigh from the downward vertical; knee: shank
relative to the thigh, 0 = full extension); velocities rad/s; torques N m, M_T in the hip's
flexion direction, M_S in the knee's EXTENSION direction; time s; stimulation levels and
activations in [0, 1]; muscles always in the order hip_flexor, hip_extensor, knee_flexor,
knee_extensor.

Parameters (`Subject`, immutable, from a subject file) are separate from state (`LegState`).

The names below are loaded from their modules when first used (`fesloop.lazy_exports`), not
when the package is: ``from fesloop.leg.layout import MUSCLES`` (the stimulator, `fesloop report`, a
CSV read) must not import the compiled model and numba with it.
"""

from fesloop.lazy_exports import lazy_exports

__getattr__, __dir__, __all__ = lazy_exports(__name__, {
    "fesloop.leg.parameters": ("JOINTS", "MUSCLES", "EffectConfig", "Muscle", "Muscles", "Passive", "PassiveJoint",
                               "Segment", "Subject", "parameter_vector"),
    "fesloop.leg.simulation": ("DEFAULT_MAX_STEP", "LegSimulator", "SimulationResult", "initial_state", "simulate",
                               "simulate_batch", "state_names"),
    "fesloop.leg.state": ("LegState",),
    "fesloop.leg.subject_file": ("dump_subject", "load_subject", "parse_subject", "save_subject"),
    "fesloop.leg.trial": ("Trial", "read_trial", "write_trial"),
})
