"""A package's names, each imported from its module when first used (PEP 562), not when the
package is.

For the packages whose modules differ in weight: ``fesloop.leg`` and ``fesloop.controllers``
hold the compiled model (numba, about half a second of CPU to import), while most of their
users (the stimulator, `fesloop report`, a CSV read) want a light module beside it. In the
package's ``__init__``::

    __getattr__, __dir__, __all__ = lazy_exports(__name__, {"fesloop.leg.trial": ("Trial", "read_trial")})
"""

from __future__ import annotations

import importlib
import sys

__all__ = ["lazy_exports"]


def lazy_exports(package: str, homes: dict[str, tuple[str, ...]]):
    """The `__getattr__`, `__dir__` and `__all__` of `package`, whose names are those of
    `homes` (module -> the names it defines)."""
    home_of = {name: module for module, names in homes.items() for name in names}

    def __getattr__(name: str):
        module = home_of.get(name)
        if module is None:
            raise AttributeError(f"module {package!r} has no attribute {name!r}")
        value = getattr(importlib.import_module(module), name)
        setattr(sys.modules[package], name, value)  # once: later lookups do not come here
        return value

    def __dir__():
        return sorted({*vars(sys.modules[package]), *home_of})

    return __getattr__, __dir__, list(home_of)
