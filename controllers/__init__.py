"""Stimulation controllers: the Controller protocol, PID, feedforward, PID + feedforward, references, and the
registry.

The names below are loaded from their modules when first used (`fesloop.lazy_exports`): the
feedforward compiles the leg model's equations (numba), which the stimulator (it takes
`JointSample` from `base`) must not import.
"""

from fesloop.lazy_exports import lazy_exports

__getattr__, __dir__, __all__ = lazy_exports(__name__, {
    "fesloop.controllers.base": ("MUSCLES", "NOTHING_TO_TRACK", "Controller", "JointSample", "ReferenceSample",
                                 "allocate", "is_finite_sample", "is_valid_period", "net_activation", "zero_levels"),
    "fesloop.controllers.feedforward": ("FeedforwardController",),
    "fesloop.controllers.pid": ("CO_CONTRACTION_HIP_GAINS", "CO_CONTRACTION_KNEE_GAINS", "DEFAULT_HIP_GAINS",
                                "DEFAULT_KNEE_GAINS", "JointGains", "JointPID", "PIDController"),
    "fesloop.controllers.pid_feedforward": ("PIDFeedforwardController",),
    "fesloop.controllers.reference": ("FileProfile", "JointProfile", "Reference", "attach_trajectory",
                                      "build_reference", "load_file_profile"),
    "fesloop.controllers.registry": ("ENTRY_POINT_GROUP", "ContractGuard", "ControllerSpec", "build_controller",
                                     "known_controllers", "parse_controller", "register_controller"),
})
