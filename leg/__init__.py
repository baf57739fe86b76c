"""The leg model of Radulovic, Popovic and Jaukovic (2003): two links, four muscles.

Conventions for every module here (``docs/MODEL.md``): planar sagittal model, hip fixed, gravity
along -Y; angles in rad, flexion positive (hip: thigh from the downward vertical; knee: shank
relative to the thigh, 0 = full extension); velocities rad/s; torques N m, M_T in the hip's
flexion direction, M_S in the knee's EXTENSION direction; time s; stimulation levels and
activations in [0, 1]; muscles always in the order hip_flexor, hip_extensor, knee_flexor,
knee_extensor.

Parameters (`Subject`, immutable, from a subject file) are separate from state (`LegState`).
"""

from fesloop.leg import compile_cache

compile_cache.configure()  # before any kernel is decorated: a cache keyed by the kernels' sources

from fesloop.leg.parameters import (JOINTS, MUSCLES, EffectConfig, Muscle, Muscles, Passive,
                                    PassiveJoint, Segment, Subject, parameter_vector)
from fesloop.leg.simulation import (DEFAULT_MAX_STEP, LegSimulator, SimulationResult, initial_state,
                                    simulate, simulate_batch, state_names)
from fesloop.leg.state import LegState
from fesloop.leg.subject_file import dump_subject, load_subject, parse_subject, save_subject
from fesloop.leg.trial import Trial, read_trial, write_trial

__all__ = [
    "JOINTS", "MUSCLES", "EffectConfig", "Muscle", "Muscles", "Passive", "PassiveJoint", "Segment",
    "Subject", "parameter_vector", "DEFAULT_MAX_STEP", "LegSimulator", "SimulationResult",
    "initial_state", "simulate", "simulate_batch", "state_names", "LegState", "dump_subject",
    "load_subject", "parse_subject", "save_subject", "Trial", "read_trial", "write_trial",
]
