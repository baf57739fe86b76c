"""Stimulation controllers: the Controller protocol, PID, feedforward, PID + feedforward, references, and the
registry."""

from fesloop.controllers.base import (MUSCLES, NOTHING_TO_TRACK, Controller, JointSample, ReferenceSample,
                                      allocate, is_finite_sample, is_valid_period, net_activation, zero_levels)
from fesloop.controllers.feedforward import FeedforwardController
from fesloop.controllers.pid import (CO_CONTRACTION_HIP_GAINS, CO_CONTRACTION_KNEE_GAINS, DEFAULT_HIP_GAINS,
                                     DEFAULT_KNEE_GAINS, JointGains, JointPID, PIDController)
from fesloop.controllers.pid_feedforward import PIDFeedforwardController
from fesloop.controllers.reference import (FileProfile, JointProfile, Reference, attach_trajectory, build_reference,
                                           load_file_profile)
from fesloop.controllers.registry import (ENTRY_POINT_GROUP, ContractGuard, ControllerSpec, build_controller,
                                          known_controllers, parse_controller, register_controller)

__all__ = [
    "MUSCLES", "NOTHING_TO_TRACK", "Controller", "JointSample", "ReferenceSample", "allocate", "is_finite_sample",
    "is_valid_period", "net_activation", "zero_levels", "CO_CONTRACTION_HIP_GAINS", "CO_CONTRACTION_KNEE_GAINS",
    "DEFAULT_HIP_GAINS", "DEFAULT_KNEE_GAINS", "JointGains", "JointPID", "PIDController", "ENTRY_POINT_GROUP",
    "ContractGuard", "ControllerSpec", "build_controller", "parse_controller", "known_controllers",
    "register_controller", "FeedforwardController",
    "PIDFeedforwardController", "FileProfile", "JointProfile", "Reference", "attach_trajectory", "build_reference",
    "load_file_profile",
]
