"""Parse and build a controller from a session config's [controller] table.

``type`` picks it, in this order:

1. a registered name: ``"pid"``, ``"feedforward"``, ``"pid+feedforward"`` (or one added with
   `register_controller`);
2. ``"package.module:Class"``: the module is imported and the class (or any callable) taken;
3. a name published by an installed package in the entry-point group ``fesloop.controllers``
   (``[project.entry-points."fesloop.controllers"] mine = "mypkg.ctrl:MyController"``).

The table's other entries are the controller's parameters, checked by `parse_controller` (when
the session config is loaded, before any process starts) against the controller's own schema
(`fesloop.schema`), so that every mistake reads ``<file>: controller.<key>: expected ..., got
...``:

- a registered name's schema is the ``config`` it was registered with (a `fesloop.schema.Table`);
- a class for 2 and 3 may declare one as its ``Config`` attribute (as `PIDController` does); it
  is then built with ``Class.from_config(params, subject=..., source=...)`` if it has that
  classmethod, else ``Class(**params)``;
- any other class or factory has its signature read instead: a keyword parameter is a key
  (required when it has no default; a plain annotation float, int, bool or str is checked),
  ``subject=`` (the `Subject`) is passed if it takes one and is not a key, and ``**kwargs``
  takes any other key.

The object must have ``update`` and ``reset``; one from 2 or 3 is wrapped in a `ContractGuard`
that supplies ``name``, ``terms`` and ``seed_from`` when missing and keeps its output within the
contract (shape (4,), finite, in [0, 1]).
"""

from __future__ import annotations

import importlib
import inspect
import math
import typing
from dataclasses import dataclass
from importlib.metadata import entry_points
from typing import Any, Callable

import msgspec
import numpy as np

from fesloop.controllers.base import Controller, JointSample, ReferenceSample, is_finite_sample, is_valid_period
from fesloop.controllers.feedforward import FeedforwardConfig, FeedforwardController
from fesloop.controllers.pid import PIDConfig, PIDController
from fesloop.controllers.pid_feedforward import PIDFeedforwardConfig, PIDFeedforwardController
from fesloop.errors import UserError
from fesloop.schema import Table, check_finite, error, parse

__all__ = ["build_controller", "parse_controller", "register_controller", "known_controllers", "controller_tables",
           "ContractGuard",
           "ControllerSpec", "ENTRY_POINT_GROUP"]

ENTRY_POINT_GROUP = "fesloop.controllers"
TABLE = "controller"

Factory = Callable[..., Controller]
_REGISTRY: dict[str, tuple[Factory, type | None]] = {}


def register_controller(name: str, factory: Factory, *, config: type | None = None, replace: bool = False) -> None:
    """Register a built-in: ``factory(params, *, subject, source) -> Controller``.

    config: the `fesloop.schema.Table` of its parameters; `params` is then that parsed table
    (checked when the session is loaded), else the table as a dict (checked by the factory).
    """
    if not isinstance(name, str) or not name or ":" in name:
        raise ValueError(f"register_controller: a name without ':' is needed, got {name!r}")
    if name in _REGISTRY and not replace:
        raise ValueError(f"register_controller: {name!r} is already registered")
    _REGISTRY[name] = (factory, config)


def controller_tables() -> dict[str, type | None]:
    """Each registered name's parameter `Table` (None: registered without one)."""
    return {name: config for name, (_, config) in _REGISTRY.items()}


def known_controllers() -> list[str]:
    """Registered names, then entry-point names, each once."""
    names = list(_REGISTRY)
    names += [ep.name for ep in entry_points(group=ENTRY_POINT_GROUP) if ep.name not in names]
    return names


@dataclass(frozen=True)
class ControllerSpec:
    """A checked [controller] table: its ``type``, the parsed parameters and how to build it.

    params: the controller's parsed `Table` (or, for a factory registered without a schema, the
    table as a dict); build(params, subject) makes the controller.
    """

    kind: str
    params: Any
    source: str
    build: Callable[[Any, Any], Controller]


def parse_controller(table: dict, *, source: str = "<config>") -> ControllerSpec:
    """Check a [controller] table against its controller's schema, without building it."""
    if not isinstance(table, dict):
        raise error(source, TABLE, "a table", table)
    wanted = f"one of {', '.join(known_controllers())} or \"package.module:Class\""
    if "type" not in table:
        raise error(source, f"{TABLE}.type", wanted)
    kind = table["type"]
    if not isinstance(kind, str) or not kind.strip():
        raise error(source, f"{TABLE}.type", wanted, kind)
    params = {key: value for key, value in table.items() if key != "type"}
    if kind in _REGISTRY:
        factory, config = _REGISTRY[kind]
        if config is not None:
            params = parse(config, params, source=source, table=TABLE)
        return ControllerSpec(kind, params, source, lambda p, subject: factory(p, subject=subject, source=source))
    if ":" in kind:
        target = _import(kind, source)
    else:
        found = [ep for ep in entry_points(group=ENTRY_POINT_GROUP) if ep.name == kind]
        if not found:
            raise error(source, f"{TABLE}.type", wanted, kind)
        try:
            target = found[0].load()
        except Exception as err:  # noqa: BLE001 - any import failure is the user's to fix
            raise error(source, f"{TABLE}.type", f"an entry point that loads ({found[0].value}: "
                        f"{type(err).__name__}: {err})", kind) from None
    return _plugin(target, params, source, kind)


def build_controller(table: dict | ControllerSpec, *, subject=None, source: str = "<config>") -> Controller:
    """The controller a [controller] table (or its parsed `ControllerSpec`) describes."""
    spec = table if isinstance(table, ControllerSpec) else parse_controller(table, source=source)
    return spec.build(spec.params, subject)


def _import(path: str, source: str):
    key = f"{TABLE}.type"
    module_name, _, attribute = path.partition(":")
    if not module_name or not attribute:
        raise error(source, key, "\"package.module:Class\"", path)
    try:
        target = importlib.import_module(module_name)
    except Exception as err:  # noqa: BLE001 - a missing or broken user module
        reason = str(err) if isinstance(err, ModuleNotFoundError) else f"{type(err).__name__}: {err}"
        raise error(source, key, f"a module that imports (module {module_name!r}: {reason})", path) from None
    for part in attribute.split("."):
        if not hasattr(target, part):
            raise error(source, key, f"a class or factory in module {module_name!r} (it has no attribute "
                        f"{attribute!r})", path)
        target = getattr(target, part)
    return target


def _missing_protocol(obj) -> list[str]:
    return [name for name in ("update", "reset") if not callable(getattr(obj, name, None))]


def _plugin(target, params: dict, source: str, kind: str) -> ControllerSpec:
    key = f"{TABLE}.type"
    if not callable(target):
        raise error(source, key, f"a class or factory (got a {type(target).__name__})", kind)
    if isinstance(target, type) and _missing_protocol(target):
        raise error(source, key, f"a Controller (missing {', '.join(_missing_protocol(target))})", kind)
    schema = getattr(target, "Config", None)
    if isinstance(schema, type) and issubclass(schema, msgspec.Struct):
        parsed = parse(schema, params, source=source, table=TABLE)
        if callable(getattr(target, "from_config", None)):
            make = lambda p, subject: target.from_config(p, subject=subject, source=source)  # noqa: E731
        else:
            make = lambda p, subject: target(**msgspec.structs.asdict(p))  # noqa: E731
    elif callable(getattr(target, "from_config", None)):
        check_finite(params, source=source, table=TABLE)        # the rest is checked when it is built
        parsed = params
        make = lambda p, subject: target.from_config(dict(p), subject=subject, source=source)  # noqa: E731
    else:
        parsed, make = _from_signature(target, params, source, kind)
    return ControllerSpec(kind, parsed, source, lambda p, subject: ContractGuard(_checked(make(p, subject), kind,
                                                                                          source), kind))


def _checked(controller, kind: str, source: str):
    if _missing_protocol(controller):
        raise error(source, f"{TABLE}.type", f"a factory of a Controller (it built a {type(controller).__name__}, "
                    f"missing {', '.join(_missing_protocol(controller))})", kind)
    return controller


_PLAIN = (float, int, bool, str)


def _from_signature(target, params: dict, source: str, kind: str):
    """A schema read from `target`'s signature: its keyword parameters are the keys."""
    try:
        signature = inspect.signature(target)
    except (TypeError, ValueError):
        signature = None
    if signature is None:
        check_finite(params, source=source, table=TABLE)
        return params, lambda p, subject: _call(target, dict(p), kind, source)
    try:
        hints = typing.get_type_hints(target.__init__ if isinstance(target, type) else target)
    except Exception:  # noqa: BLE001 - unresolvable annotations are simply not checked
        hints = {}
    accepted = [p for p in signature.parameters.values()
                if p.kind in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY) and p.name != "subject"]
    var_keyword = any(p.kind is p.VAR_KEYWORD for p in signature.parameters.values())
    takes_subject = "subject" in signature.parameters or var_keyword
    fields = []
    for p in sorted(accepted, key=lambda p: p.default is not p.empty):   # required ones first
        kind_of = hints.get(p.name) if hints.get(p.name) in _PLAIN else Any
        fields.append((p.name, kind_of) if p.default is p.empty else (p.name, kind_of, p.default))
    schema = msgspec.defstruct(f"{getattr(target, '__name__', 'Controller')}Params", fields, bases=(Table,),
                               frozen=True, forbid_unknown_fields=not var_keyword)
    known = {p.name for p in accepted}
    parsed = parse(schema, {k: v for k, v in params.items() if k in known or not var_keyword}, source=source,
                   table=TABLE)
    extra = {k: v for k, v in params.items() if k not in known} if var_keyword else {}
    check_finite(extra, source=source, table=TABLE)

    def make(p, subject):
        kwargs = {name: getattr(p, name) for name in known if name in params} | extra
        if takes_subject:
            kwargs["subject"] = subject
        return _call(target, kwargs, kind, source)
    return parsed, make


def _call(target, kwargs: dict, kind: str, source: str):
    try:
        return target(**kwargs)
    except UserError:
        raise
    except (TypeError, ValueError) as err:
        given = {k: v for k, v in kwargs.items() if k != "subject"}
        raise error(source, TABLE, f"parameters that {kind} accepts ({err})", given) from None


class ContractGuard:
    """Wraps a user's controller so that what it returns keeps the `Controller` contract.

    Inputs that are not finite give zeros without calling it; its output must have 4 entries
    (else ValueError naming the class); any non-finite entry gives zeros; the rest is clipped to
    [0, 1]. ``name``, ``terms`` (only finite floats kept) and ``seed_from`` are passed through
    when the class has them, else default to the type string, {} and a no-op.
    """

    def __init__(self, inner, kind: str):
        self.inner = inner
        self.name = str(getattr(inner, "name", None) or kind)

    def reset(self) -> None:
        self.inner.reset()

    def update(self, t: float, state: JointSample, reference: ReferenceSample, dt: float) -> np.ndarray:
        if not (is_finite_sample(state) and is_finite_sample(reference) and is_valid_period(dt)):
            return np.zeros(4)
        out = np.asarray(self.inner.update(t, state, reference, dt), dtype=float)
        if out.shape != (4,):
            raise ValueError(f"{type(self.inner).__name__}.update returned shape {out.shape}, expected (4,)")
        return np.clip(out, 0.0, 1.0) if np.all(np.isfinite(out)) else np.zeros(4)

    def terms(self) -> dict[str, float]:
        terms = getattr(self.inner, "terms", None)
        raw: dict[str, Any] = terms() if callable(terms) else {}
        out = {}
        for key, value in dict(raw).items():
            try:
                value = float(value)
            except (TypeError, ValueError):
                continue
            if math.isfinite(value):
                out[str(key)] = value
        return out

    def seed_from(self, levels: np.ndarray) -> None:
        seed = getattr(self.inner, "seed_from", None)
        if callable(seed):
            seed(np.asarray(levels, dtype=float))

    def __repr__(self) -> str:
        return f"ContractGuard({self.inner!r})"


register_controller("pid", PIDController.from_config, config=PIDConfig)
register_controller("feedforward", FeedforwardController.from_config, config=FeedforwardConfig)
register_controller("pid+feedforward", PIDFeedforwardController.from_config, config=PIDFeedforwardConfig)
