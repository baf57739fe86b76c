"""Session config files (TOML): one file says everything a session needs.

    name = "demo"              # default: the file's stem
    rate_hz = 100              # joint-state rate, Hz
    mode = "lockstep"          # "lockstep" (deterministic, as fast as the bus allows) | "realtime"
    duration_s = 10.0
    model = "../subjects/default.toml"   # the controller's subject model; "default" = shipped
    namespace = "leg"          # topic prefix
    realtime_priority = 50     # SCHED_FIFO priority of plant, controller, stimulator; 0 = normal
                               # scheduling (refused without the privilege: see nodes.scheduling)

    [plant]        model (the "truth" leg, default: the top-level model), max_step_s,
                   initial_hip_deg, initial_knee_deg, noise_deg (goniometer noise, 1 sigma),
                   quantisation_deg, seed, stim_timeout_ms (lockstep wait), start_timeout_s
    [controller]   type = "pid" | "package.module:Class" | ..., and its parameters
    [reference]    [reference.hip], [reference.knee]: see fesloop.controllers.reference
    [stimulator]   backend = "sim", and the stimulator's calibration and limits
    [recorder]     enabled, directory, chunk_size_bytes, flush_s
    [zenoh]        listen, connect (lists of endpoints), config_file (a JSON5 Zenoh config),
                   gossip (find the other peers through the first one reached; default true)

Paths resolve relative to the config file. Every mistake is a `UserError` naming the file and
the key, found before any process starts (`load_session` also builds the controller, the
reference and the stimulator once, to check their tables).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

from fesloop.errors import UserError
from fesloop.nodes.bus import ZenohSettings
from fesloop.nodes.scheduling import MAX_PRIORITY
from fesloop.tomlcheck import Table, load_toml

__all__ = ["SessionConfig", "PlantSettings", "RecorderSettings", "load_session", "MODES"]

MODES = ("lockstep", "realtime")
DEFAULT_REALTIME_PRIORITY = 50  # ros2_control's controller manager asks for the same


@dataclass(frozen=True)
class PlantSettings:
    model: str
    max_step_s: float
    initial_hip_angle: float  # rad
    initial_knee_angle: float  # rad
    noise_deg: float
    quantisation_deg: float
    seed: int
    stim_timeout_ms: float
    start_timeout_s: float


@dataclass(frozen=True)
class RecorderSettings:
    enabled: bool
    directory: Path
    chunk_size_bytes: int
    flush_s: float


@dataclass(frozen=True)
class SessionConfig:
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

    def peers_of(self, node: str) -> tuple[str, ...]:
        """The nodes `node` publishes to and must reach before it declares itself alive."""
        recorder = ("recorder",) if self.recorder.enabled else ()
        return {"recorder": (), "stimulator": recorder, "controller": recorder + ("stimulator",),
                "plant": recorder + ("stimulator", "controller")}.get(node, recorder)

    @property
    def period_s(self) -> float:
        return 1.0 / self.rate_hz

    @property
    def ticks(self) -> int:
        return int(round(self.duration_s * self.rate_hz))

    def reference(self):
        from fesloop.controllers.reference import build_reference

        return build_reference(Table(self.reference_table, str(self.path), "reference"),
                               self.plant.initial_hip_angle, self.plant.initial_knee_angle)

    def controller_subject(self):
        from fesloop.leg import load_subject

        return load_subject(self.model)

    def plant_subject(self):
        from fesloop.leg import load_subject

        return load_subject(self.plant.model)

    def subject_files(self) -> list[Path]:
        """The subject model files this session uses (to attach to the recording)."""
        from fesloop.leg.subject_file import default_subject_path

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
    """Read and check a session config; check_parts also builds controller, reference and
    stimulator once so that their tables are checked before any process starts."""
    path = Path(path)
    data = load_toml(path, "session config")
    text = path.read_text(encoding="utf-8")
    base = path.resolve().parent
    source = str(path)
    top = Table(data, source)
    name = top.string("name", path.stem)
    rate_hz = top.number("rate_hz", 100.0, low=1.0, high=5000.0, unit="Hz")
    mode = top.string("mode", "lockstep", choices=MODES)
    duration_s = top.number("duration_s", 10.0, low=0.0, low_open=True, high=24 * 3600.0, unit="s")
    model = _resolve(base, top.string("model", "default"))
    namespace = top.string("namespace", "leg")
    if not namespace or any(c in namespace for c in "*$?#@ ") or namespace.startswith("/") or namespace.endswith("/"):
        raise top.error("namespace", "a Zenoh key prefix without wildcards, e.g. 'leg'", namespace)
    realtime_priority = top.integer("realtime_priority", DEFAULT_REALTIME_PRIORITY, low=0, high=MAX_PRIORITY)

    from fesloop.leg.simulation import DEFAULT_MAX_STEP

    plant_table = top.table("plant")
    plant = PlantSettings(
        model=_resolve(base, plant_table.string("model", model)) if plant_table.has("model") else model,
        max_step_s=plant_table.number("max_step_s", DEFAULT_MAX_STEP, low=0.0, low_open=True, high=0.1, unit="s"),
        initial_hip_angle=math.radians(plant_table.number("initial_hip_deg", 0.0, low=-90.0, high=150.0, unit="deg")),
        initial_knee_angle=math.radians(plant_table.number("initial_knee_deg", 0.0, low=-20.0, high=160.0,
                                                           unit="deg")),
        noise_deg=plant_table.number("noise_deg", 0.0, low=0.0, high=20.0, unit="deg"),
        quantisation_deg=plant_table.number("quantisation_deg", 0.0, low=0.0, high=10.0, unit="deg"),
        seed=plant_table.integer("seed", 0, low=0),
        stim_timeout_ms=plant_table.number("stim_timeout_ms", 1000.0, low=0.0, low_open=True, unit="ms"),
        start_timeout_s=plant_table.number("start_timeout_s", 60.0, low=0.0, low_open=True, unit="s"),
    )
    plant_table.finish()

    controller = top.table("controller").data
    reference_table = top.table("reference").data
    stimulator_table = dict(top.table("stimulator").data)
    backend = stimulator_table.pop("backend", "sim")
    if backend not in ("sim",):
        raise UserError(f"{source}: stimulator.backend: expected 'sim', got {backend!r}")

    recorder_table = top.table("recorder")
    directory = recorder_table.string("directory", "recordings")
    recorder = RecorderSettings(
        enabled=recorder_table.boolean("enabled", True),
        directory=Path(directory) if Path(directory).is_absolute() else (base / directory
                                                                         if recorder_table.has("directory")
                                                                         else Path.cwd() / directory),
        chunk_size_bytes=recorder_table.integer("chunk_size_bytes", 256 * 1024, low=1024),
        flush_s=recorder_table.number("flush_s", 1.0, low=0.01, high=10.0, unit="s"),
    )
    recorder_table.finish()

    zenoh_table = top.table("zenoh")
    config_file = zenoh_table.string("config_file", "")
    zenoh_settings = ZenohSettings(
        listen=zenoh_table.strings("listen", ("tcp/127.0.0.1:0",)),
        connect=zenoh_table.strings("connect", ()),
        config_file=_resolve(base, config_file) if config_file else None,
        mode=zenoh_table.string("mode", "peer", choices=("peer", "client")),
        gossip=zenoh_table.boolean("gossip", True),
    )
    for endpoint in zenoh_settings.listen + zenoh_settings.connect:
        if "/" not in endpoint:
            raise UserError(f"{source}: zenoh: {endpoint!r} is not a Zenoh endpoint (expected e.g. tcp/127.0.0.1:7447)")
    zenoh_table.finish()
    top.finish()

    config = SessionConfig(path=path, text=text, name=name, rate_hz=rate_hz, mode=mode, duration_s=duration_s,
                           model=model, namespace=namespace, realtime_priority=realtime_priority,
                           plant=plant, controller=controller,
                           reference_table=reference_table, stimulator=stimulator_table,
                           stimulator_backend=backend, recorder=recorder, zenoh=zenoh_settings)
    if check_parts:
        subject = config.controller_subject()
        config.plant_subject()
        config.reference()
        build_controller(config, subject)
        build_stimulator(config)
    return config


def build_controller(config: SessionConfig, subject=None):
    from fesloop.controllers.registry import build_controller as build

    return build(config.controller, subject=subject if subject is not None else config.controller_subject(),
                 source=f"{config.path}: [controller]")


def build_stimulator(config: SessionConfig):
    from fesloop.nodes.stimulation import StimulatorCore, parse_stimulator_config

    return StimulatorCore(parse_stimulator_config(config.stimulator, source=f"{config.path}: [stimulator]"))
