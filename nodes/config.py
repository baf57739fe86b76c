"""Session config files (TOML): one file says everything a session needs.

    name = "demo"              # default: the file's stem
    rate_hz = 100              # joint-state rate, Hz
    mode = "lockstep"          # "lockstep" (deterministic, as fast as the bus allows) | "realtime"
    duration_s = 10.0
    model = "../subjects/default.toml"   # the controller's subject model; "default" = shipped
    namespace = "leg"          # topic prefix
    realtime_priority = 50     # SCHED_FIFO priority of plant, controller, stimulator; 0 = normal
                               # scheduling (refused without the privilege: see nodes.scheduling)
    rejoin_s = 0               # realtime: how long `fesloop run` waits for a lost node restarted
                               # by hand; 0 = a lost node ends the session at once

    [plant]        model (the "truth" leg, default: the top-level model), max_step_s,
                   initial_hip_deg, initial_knee_deg, noise_deg (goniometer noise, 1 sigma),
                   quantisation_deg, seed, stim_timeout_ms (how long stimulation holds),
                   state_timeout_ms (how old a joint state may be), start_timeout_s
    [controller]   type = "pid" | "package.module:Class" | ..., and its parameters
    [reference]    [reference.hip], [reference.knee]: see fesloop.controllers.reference
    [stimulator]   backend = "sim", and the stimulator's calibration and limits
    [recorder]     enabled, required, directory, chunk_size_bytes, flush_s
    [zenoh]        listen, connect (lists of endpoints), config_file (a JSON5 Zenoh config),
                   gossip (find the other peers through the first one reached; default true),
                   secure (mutual TLS + user-password authentication, tls/ endpoints only),
                   keys (the secured session's credentials, made by `fesloop keys`)

Each table is declared once below (`SessionTable`, `PlantSettings`, `RecorderTable`,
`ZenohTable`) or by its owner (`fesloop.nodes.stimulation.StimulatorConfig`,
`fesloop.controllers.reference.ReferenceTable`, each controller's own parameters) and parsed by
`fesloop.schema.parse`. Paths resolve relative to the config file. Every mistake is a one-line
`UserError` (``<file>: <table.key>: expected <what>, got <value>``), found before any process
starts: `load_session` parses every table, the controller's parameters and the subject files,
and the nodes take the parsed objects.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Literal, Union

import msgspec
from msgspec import Meta

from fesloop.leg.numerics import DEFAULT_MAX_STEP
from fesloop.nodes.bus import ZenohSettings
from fesloop.nodes.endpoints import check_endpoints
from fesloop.nodes.scheduling import MAX_PRIORITY
from fesloop.schema import Table, error, integer, number, parse, read_toml

__all__ = ["SessionConfig", "PlantSettings", "RecorderSettings", "load_session", "session_schema", "MODES"]

MODES = ("lockstep", "realtime")
DEFAULT_REALTIME_PRIORITY = 50  # ros2_control's controller manager asks for the same


class PlantSettings(Table, frozen=True):
    """[plant]: the simulated "truth" leg and its goniometer."""

    model: str = ""   # subject file of the truth leg; "" = the top-level model
    max_step_s: number(gt=0, le=0.1, unit="s", doc="integrator's largest step") = DEFAULT_MAX_STEP
    initial_hip_deg: number(ge=-90, le=150, unit="deg") = 0.0
    initial_knee_deg: number(ge=-20, le=160, unit="deg") = 0.0
    noise_deg: number(ge=0, le=20, unit="deg", doc="goniometer noise, 1 sigma") = 0.0
    quantisation_deg: number(ge=0, le=10, unit="deg") = 0.0
    seed: integer(ge=0) = 0
    # The plant's own stimulation timeout, as a stimulator device's watchdog: a stimulation
    # held this long with no newer one is dropped and the leg gets zero (realtime); in
    # lockstep it is how long the plant waits for the answer to a tick (then zero, the same rule).
    stim_timeout_ms: number(gt=0, unit="ms", doc="how long the plant holds a stimulation without a newer one") = 1000.0
    # The controller host's freshness rule (`fesloop.nodes.controller_host`): no joint state for
    # this long, or one this old, and it commands zero. Lockstep adds stim_timeout_ms (a
    # lockstep plant may wait that long for an answer before its next state).
    state_timeout_ms: number(gt=0, le=10_000, unit="ms",
                             doc="the oldest joint state the controller acts on; none for this long: zero") = 50.0
    start_timeout_s: number(gt=0, unit="s", doc="how long a node waits for its peers") = 60.0

    @property
    def initial_hip_angle(self) -> float:
        """rad"""
        return math.radians(self.initial_hip_deg)

    @property
    def initial_knee_angle(self) -> float:
        """rad"""
        return math.radians(self.initial_knee_deg)


class RecorderTable(Table, frozen=True):
    """[recorder]"""

    enabled: bool = True
    # Losing the recorder ends the session (stimulation to zero first) unless this is false. On by
    # default: a session that stimulates a person must be explainable afterwards, and a flight
    # recorder that may stop unnoticed is no recorder; false keeps a session going unrecorded
    # (the launcher says when the recording stopped), a choice to make deliberately.
    required: bool = True
    directory: str = "recordings"   # relative to the config file if given, else to the working directory
    chunk_size_bytes: integer(ge=1024, unit="bytes") = 256 * 1024
    # A killed recorder loses at most this much (every complete chunk is readable): 0.5 s keeps
    # "at most about a second" on a loaded machine; more often costs compression (per chunk).
    flush_s: number(ge=0.01, le=10, unit="s") = 0.5


@dataclass(frozen=True)
class RecorderSettings:
    """The [recorder] table with its directory resolved."""

    enabled: bool
    directory: Path
    chunk_size_bytes: int
    flush_s: float
    required: bool = True  # the session ends if the recorder is lost


Endpoint = Annotated[str, Meta(pattern="/", extra={"expected": "a Zenoh endpoint, e.g. tcp/127.0.0.1:7447"})]
Endpoints = Annotated[Union[Endpoint, tuple[Endpoint, ...]], Meta(extra={"expected": "a list of Zenoh endpoints, "
                                                                        "e.g. [\"tcp/127.0.0.1:7447\"]"})]


class ZenohTable(Table, frozen=True):
    """[zenoh]: where the session's nodes meet (see `fesloop.nodes.bus.ZenohSettings`)."""

    listen: Endpoints = ("tcp/127.0.0.1:0",)
    connect: Endpoints = ()
    config_file: str = ""                      # a JSON5 Zenoh config
    mode: Literal["peer", "client"] = "peer"
    gossip: bool = True                        # find the other peers through the first one reached
    # mutual TLS and user-password authentication with the credentials in `keys`; every endpoint
    # tls/ (the default listen becomes tls/127.0.0.1:0); the access control is derived from the
    # nodes' ports (fesloop.nodes.access_control) and replaces any in config_file
    secure: bool = False
    keys: str = "keys"   # relative to the config file if given, else to the working directory (as recordings/)


class SessionTable(Table, frozen=True):
    """The whole session config file; the tables of the parts are parsed by their owners."""

    name: str = ""     # default: the file's stem
    rate_hz: number(ge=1, le=5000, unit="Hz") = 100.0
    mode: Literal[MODES] = "lockstep"
    duration_s: number(gt=0, le=24 * 3600, unit="s") = 10.0
    model: str = "default"
    namespace: Annotated[str, Meta(pattern=r"^[^*$?#@ /]([^*$?#@ ]*[^*$?#@ /])?$",
                                   extra={"expected": "a Zenoh key prefix without wildcards, e.g. 'leg'"})] = "leg"
    realtime_priority: integer(ge=0, le=MAX_PRIORITY) = DEFAULT_REALTIME_PRIORITY
    rejoin_s: number(ge=0, le=3600, unit="s", doc="realtime: how long `fesloop run` waits for a lost node "
                     "restarted by hand") = 0.0
    plant: PlantSettings = PlantSettings()
    controller: dict = {}
    reference: dict = {}
    stimulator: dict = {}
    recorder: RecorderTable = RecorderTable()
    zenoh: ZenohTable = ZenohTable()


@dataclass(frozen=True)
class SessionConfig:
    """A parsed session config. The raw tables (`controller`, `reference_table`, `stimulator`)
    are kept for the recording and for tools; the nodes take the parsed objects
    (`stimulator_config`, `controller_spec`, `reference()`, `controller_subject()`)."""

    path: Path
    text: str
    name: str
    rate_hz: float
    mode: str
    duration_s: float
    model: str
    namespace: str
    realtime_priority: int  # SCHED_FIFO priority asked for the loop's nodes; 0: the normal scheduler
    plant: PlantSettings
    controller: dict
    reference_table: dict
    stimulator: dict
    stimulator_backend: str
    recorder: RecorderSettings
    zenoh: ZenohSettings
    stimulator_config: object = None     # fesloop.nodes.stimulation.StimulatorConfig
    reference_config: object = None      # fesloop.controllers.reference.ReferenceTable
    controller_spec: object = None       # fesloop.controllers.registry.ControllerSpec (None: not checked)
    subjects: dict = None                # {subject file: Subject}, loaded once (None: not loaded)
    rejoin_s: float = 0.0                # realtime: how long `fesloop run` waits for a lost node (s)

    @property
    def period_s(self) -> float:
        return 1.0 / self.rate_hz

    @property
    def loop_priority(self) -> int:
        """The SCHED_FIFO priority the loop's nodes ask for: `realtime_priority` in realtime, 0
        (the normal scheduler) in lockstep, which keeps no deadline. There SCHED_FIFO would only
        take the CPUs from everything else: the plant running ahead of its answers keeps all
        three nodes busy (fesloop.nodes.plant), and on this 2-core machine a SCHED_FIFO lockstep
        session starved what ran beside it under the normal scheduler (an emulated RehaStim 2
        answered 3 of 400 updates; a test's own subscriber heard the loop 0.1 s late)."""
        return self.realtime_priority if self.mode == "realtime" else 0

    @property
    def ticks(self) -> int:
        return int(round(self.duration_s * self.rate_hz))

    def reference(self):
        from fesloop.controllers.reference import build_reference

        return build_reference(self.reference_config, self.plant.initial_hip_angle, self.plant.initial_knee_angle,
                               base=self.path.resolve().parent, source=str(self.path))

    def controller_subject(self):
        return self._subject(self.model)

    def plant_subject(self):
        return self._subject(self.plant.model)

    def _subject(self, model: str):
        if self.subjects is not None and model in self.subjects:
            return self.subjects[model]
        from fesloop.leg import load_subject

        return load_subject(model)

    def subject_files(self) -> list[Path]:
        """The subject model files this session uses (to attach to the recording)."""
        from fesloop.subjects import default_subject_path

        paths = []
        for model in (self.model, self.plant.model):
            path = default_subject_path() if model == "default" else Path(model)
            if path not in paths:
                paths.append(path)
        return paths


def _resolve(base: Path, value: str) -> str:
    if value == "default":
        return value
    path = Path(value).expanduser()
    return str(path if path.is_absolute() else (base / path).resolve())


def load_session(path: str | Path, *, check_parts: bool = True) -> SessionConfig:
    """Read and check a session config. check_parts (the nodes of the loop need it; the recorder
    does not) also loads the subject files and checks the controller's parameters and the
    reference's files, so that every mistake is found before any process starts."""
    from fesloop.controllers.reference import parse_reference
    from fesloop.nodes.stimulation import parse_stimulator_config

    path = Path(path)
    data, text = read_toml(path, "session config")
    source = str(path)
    base = path.resolve().parent
    top = parse(SessionTable, data, source=source)
    model = _resolve(base, top.model)
    plant = msgspec.structs.replace(top.plant, model=_resolve(base, top.plant.model) if top.plant.model else model)
    directory = Path(top.recorder.directory)
    if not directory.is_absolute():
        directory = (base if "directory" in data.get("recorder", {}) else Path.cwd()) / directory
    recorder = RecorderSettings(enabled=top.recorder.enabled, directory=directory,
                                chunk_size_bytes=top.recorder.chunk_size_bytes, flush_s=top.recorder.flush_s,
                                required=top.recorder.required)
    zenoh_settings = _zenoh_settings(top.zenoh, data.get("zenoh", {}), base, source)
    stimulator = parse_stimulator_config(top.stimulator, source=source)
    config = SessionConfig(path=path, text=text, name=top.name or path.stem, rate_hz=top.rate_hz, mode=top.mode,
                           duration_s=top.duration_s, model=model, namespace=top.namespace,
                           realtime_priority=top.realtime_priority, plant=plant, controller=top.controller,
                           reference_table=top.reference, stimulator=top.stimulator,
                           stimulator_backend=stimulator.backend, recorder=recorder, zenoh=zenoh_settings,
                           stimulator_config=stimulator, reference_config=parse_reference(top.reference, source=source),
                           rejoin_s=top.rejoin_s)
    if plant.state_timeout_ms < 2e3 / top.rate_hz:  # shorter, and one late tick would stop the loop
        raise error(source, "plant.state_timeout_ms", f"at least two periods ({2e3 / top.rate_hz:g} ms at "
                    f"{top.rate_hz:g} Hz)", plant.state_timeout_ms)
    if check_parts:
        from fesloop.controllers.registry import parse_controller
        from fesloop.leg import load_subject

        subjects = {name: load_subject(name) for name in dict.fromkeys((model, plant.model))}
        config = dataclasses.replace(config, subjects=subjects,
                                     controller_spec=parse_controller(top.controller, source=source))
        config.reference()          # reads a file reference: a bad CSV is found now
    return config


def _endpoints(value) -> tuple[str, ...]:
    return (value,) if isinstance(value, str) else tuple(value)


def _zenoh_settings(z: ZenohTable, given: dict, base: Path, source: str) -> ZenohSettings:
    """The [zenoh] table as a node opens its session with; a secured session's keys directory
    resolved as the recorder's directory is, and its endpoints checked to be TLS."""
    listen, connect, keys = _endpoints(z.listen), _endpoints(z.connect), None
    if z.secure:
        listen = listen if "listen" in given else ("tls/127.0.0.1:0",)
        check_endpoints(listen, f"{source}: zenoh.listen: ", secure=True)
        check_endpoints(connect, f"{source}: zenoh.connect: ", secure=True)
        keys = Path(z.keys).expanduser()
        keys = str(keys if keys.is_absolute() else (base if "keys" in given else Path.cwd()) / keys)
    return ZenohSettings(listen=listen, connect=connect, mode=z.mode, gossip=z.gossip, keys=keys,
                         config_file=_resolve(base, z.config_file) if z.config_file else None)


def build_controller(config: SessionConfig, subject=None):
    """The session's controller from its parsed [controller] table; subject: the controller's
    model (default: the session's)."""
    from fesloop.controllers.registry import build_controller as build

    return build(config.controller_spec or config.controller, source=str(config.path),
                 subject=subject if subject is not None else config.controller_subject())


def build_stimulator(config: SessionConfig):
    """The stimulator's safety core with the session's parsed [stimulator] table."""
    from fesloop.nodes.stimulation import StimulatorCore

    return StimulatorCore(config.stimulator_config)


def session_schema() -> dict:
    """The JSON Schema of a session config file, from the declarations that parse it:
    `SessionTable` with the owners' tables in place of the ones it leaves to them ([stimulator]:
    `StimulatorConfig`, [reference]: `ReferenceTable`, [controller]: each registered
    controller's parameter table, tagged by ``type``). A controller from a plugin
    (``"package.module:Class"`` or an entry point) declares its own parameters: only its
    ``type`` is checked (it is not a registered name)."""
    from fesloop.controllers.reference import ReferenceTable
    from fesloop.controllers.registry import controller_tables
    from fesloop.nodes.stimulation import StimulatorConfig
    from fesloop.schema import json_schema

    tables = controller_tables()
    tagged = [msgspec.defstruct(f"controller.{name}", [], bases=(config,), tag_field="type", tag=name, frozen=True,
                                forbid_unknown_fields=True, kw_only=True)
              for name, config in tables.items() if config is not None]
    session_file = msgspec.defstruct("SessionFile", [
        ("controller", Union[tuple(tagged)], msgspec.field(default=None)),  # optional here; `run` wants one
        ("reference", ReferenceTable, ReferenceTable()),
        ("stimulator", StimulatorConfig, StimulatorConfig())], bases=(SessionTable,), frozen=True,
        forbid_unknown_fields=True, kw_only=True)
    schema = json_schema(session_file, "fesloop session config")
    session = schema["$defs"]["SessionFile"]
    session["description"] = SessionTable.__doc__.split(";")[0] + " (README, \"Session config\")."
    registered = session["properties"]["controller"]
    registered.pop("default", None)
    plugin = {"type": "object", "required": ["type"], "properties": {"type": {
        "type": "string", "minLength": 1, "not": {"enum": list(tables)},
        "description": "a plugin: \"package.module:Class\" or an entry point's name (its parameters are its own)"}}}
    session["properties"]["controller"] = {"anyOf": [registered, plugin]}
    return schema
