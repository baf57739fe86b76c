"""The leg in Foxglove's 3D panel: joint state, subject and stimulation in, Foxglove messages out.

Pure: no bus, no file, no clock. Two topics (relative to the session's namespace) carry
Foxglove's own message types in Foxglove's JSON encoding, with Foxglove's JSON Schemas
(`FOXGLOVE_SCHEMAS`, vendored in ``foxglove_schemas/``):

- ``frames`` (``foxglove.FrameTransforms``): the frame tree world -> pelvis -> thigh -> shank.
  Foxglove's 3D panel is z up; the leg moves in the x-z plane (x forward, the sagittal plane of
  ``docs/MODEL.md`` and `fesloop.analysis.animation`). ``pelvis`` is the hip joint, at the height
  L_T + L_S above the world origin (the straight leg's foot touches z = 0). ``thigh`` turns
  about y by -hip (flexion swings the thigh forward, to +x) and hangs along its -z axis;
  ``shank`` sits at the knee, (0, 0, -L_T) in ``thigh``, and turns by +knee (flexion folds
  the shank back), so the shank's angle from the downward vertical is phi = hip - knee, as in
  `fesloop.analysis.animation.pose_points`.
- ``scene`` (``foxglove.SceneUpdate``): the thigh and the shank as cylinders of the subject's
  segment lengths, in their own frames (frame-locked, so they follow the transforms); the
  joints as spheres; the four muscles as cylinders beside the thigh, each coloured from grey
  (level 0) to red (level 1) by its stimulation level; and, when a reference is known, the
  reference pose as a translucent ghost (a line strip hip-knee-ankle-toe in ``pelvis``).

`LegScene`'s payloads start with ``seq`` and ``stamp_ns``, as every fesloop message does (the
recorder counts gaps and stores the stamp as publish time; Foxglove reads the fields it knows,
and its schemas allow others), then Foxglove's message. It keeps the newest joint state, reference and stimulation (their raw payloads: a
payload is decoded only when a frame is drawn) and draws at most once every ``period_ns`` of
the clock it is given. The recorder gives it the receive times (the scene is then in step with
the joint states in playback); the live viewer gives it its own frame times.
"""

from __future__ import annotations

import functools
import math
from pathlib import Path

import msgspec

from fesloop.leg.layout import MUSCLES

__all__ = ["FRAMES_TOPIC", "SCENE_TOPIC", "FOXGLOVE_SCHEMAS", "foxglove_schema", "frame_transforms",
           "scene_update", "LegScene", "DEFAULT_PERIOD_NS", "FRAME_IDS"]

FRAMES_TOPIC = "frames"
SCENE_TOPIC = "scene"
FOXGLOVE_SCHEMAS = {FRAMES_TOPIC: "FrameTransforms", SCENE_TOPIC: "SceneUpdate"}
"""Topic -> Foxglove schema (``foxglove.<name>``, file ``foxglove_schemas/<name>.json``)."""
FRAME_IDS = ("world", "pelvis", "thigh", "shank")
DEFAULT_PERIOD_NS = 33_333_333  # 30 Hz: what a display shows; more only costs the recorder and the file
SEGMENT_DIAMETER_M = 0.05
JOINT_DIAMETER_M = 0.07
MUSCLE_DIAMETER_M = 0.035
MUSCLE_OFFSET_M = 0.045  # from the thigh's axis, forward (flexor of the hip, extensor of the knee) or back
FOOT_FRACTION = 0.4  # foot length / shank length, as the animation draws it
LEG_COLOUR = {"r": 0.12, "g": 0.31, "b": 0.75, "a": 1.0}  # the animation's LEG_COLOUR, #1f4fbf
JOINT_COLOUR = {"r": 0.2, "g": 0.2, "b": 0.2, "a": 1.0}
GHOST_COLOUR = {"r": 0.6, "g": 0.6, "b": 0.6, "a": 0.45}
# where each muscle sits along the thigh (fraction of L_T from the hip) and on which side (+1 front),
# in MUSCLES order
_MUSCLE_PLACES = {"hip_flexor": (0.25, +1), "hip_extensor": (0.25, -1), "knee_flexor": (0.7, -1),
                  "knee_extensor": (0.7, +1)}
_SCHEMA_DIR = Path(__file__).with_name("foxglove_schemas")
_IDENTITY = {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}
_ZERO = {"sec": 0, "nsec": 0}


@functools.cache
def foxglove_schema(topic: str) -> tuple[str, bytes] | None:
    """(schema name, JSON Schema bytes) of a scene topic (relative: "scene", "frames"), or None."""
    name = FOXGLOVE_SCHEMAS.get(topic)
    if name is None:
        return None
    return f"foxglove.{name}", (_SCHEMA_DIR / f"{name}.json").read_bytes()


def _time(stamp_ns: int) -> dict:
    return {"sec": stamp_ns // 1_000_000_000, "nsec": stamp_ns % 1_000_000_000}


def _about_y(angle: float) -> dict:
    """The quaternion of a rotation by `angle` (rad) about +y."""
    return {"x": 0.0, "y": math.sin(angle / 2), "z": 0.0, "w": math.cos(angle / 2)}


def _vector(x: float, y: float, z: float) -> dict:
    return {"x": x, "y": y, "z": z}


def frame_transforms(subject, hip_angle: float, knee_angle: float, stamp_ns: int) -> dict:
    """A ``foxglove.FrameTransforms`` (as a dict for JSON) of the leg at these angles (rad)."""
    thigh, shank = subject.thigh.length, subject.shank.length
    time = _time(stamp_ns)

    def transform(parent, child, translation, rotation):
        return {"timestamp": time, "parent_frame_id": parent, "child_frame_id": child, "translation": translation,
                "rotation": rotation}

    return {"transforms": [
        transform("world", "pelvis", _vector(0.0, 0.0, thigh + shank), _IDENTITY),
        transform("pelvis", "thigh", _vector(0.0, 0.0, 0.0), _about_y(-hip_angle)),
        transform("thigh", "shank", _vector(0.0, 0.0, -thigh), _about_y(knee_angle)),
    ]}


def _entity(frame_id: str, entity_id: str, time: dict, metadata=(), **primitives) -> dict:
    entity = {"timestamp": time, "frame_id": frame_id, "id": entity_id, "lifetime": _ZERO, "frame_locked": True,
              "metadata": [{"key": key, "value": value} for key, value in metadata]}
    for kind in ("arrows", "cubes", "spheres", "cylinders", "lines", "triangles", "texts", "models"):
        entity[kind] = primitives.get(kind, [])
    return entity


def _cylinder(z_centre: float, x: float, length: float, diameter: float, colour: dict) -> dict:
    """A cylinder along the frame's z axis (Foxglove's cylinders are), centred at (x, 0, z_centre)."""
    return {"pose": {"position": _vector(x, 0.0, z_centre), "orientation": _IDENTITY},
            "size": _vector(diameter, diameter, length), "bottom_scale": 1.0, "top_scale": 1.0, "color": colour}


def _sphere(z: float, diameter: float, colour: dict) -> dict:
    return {"pose": {"position": _vector(0.0, 0.0, z), "orientation": _IDENTITY},
            "size": _vector(diameter, diameter, diameter), "color": colour}


def level_colour(level: float) -> dict:
    """Grey (0) to red (1), opaque: a stimulation level in [0, 1] (clipped) as a Foxglove colour."""
    u = min(max(float(level), 0.0), 1.0)
    return {"r": 0.7 + 0.3 * u, "g": 0.7 * (1.0 - u), "b": 0.7 * (1.0 - u), "a": 1.0}


def _ghost_points(subject, hip_angle: float, knee_angle: float) -> list[dict]:
    """Hip, knee, ankle and toe of the pose (in ``pelvis``), as the animation draws them."""
    thigh, shank = subject.thigh.length, subject.shank.length
    phi = hip_angle - knee_angle
    knee = (thigh * math.sin(hip_angle), -thigh * math.cos(hip_angle))
    ankle = (knee[0] + shank * math.sin(phi), knee[1] - shank * math.cos(phi))
    toe = (ankle[0] + FOOT_FRACTION * shank * math.cos(phi), ankle[1] + FOOT_FRACTION * shank * math.sin(phi))
    return [{"x": x, "y": 0.0, "z": z} for x, z in ((0.0, 0.0), knee, ankle, toe)]


def scene_update(subject, stamp_ns: int, levels: dict | None = None, reference: tuple[float, float] | None = None
                 ) -> dict:
    """A ``foxglove.SceneUpdate`` (as a dict for JSON): the segments, the joints, the muscles
    coloured by `levels` (muscle -> stimulation level; None: all 0) and, if `reference`
    (hip, knee angles, rad) is given, the reference pose as a ghost."""
    thigh, shank = subject.thigh.length, subject.shank.length
    time = _time(stamp_ns)
    levels = levels or {}
    muscles = [_cylinder(-fraction * thigh, side * MUSCLE_OFFSET_M, 0.4 * thigh, MUSCLE_DIAMETER_M,
                         level_colour(levels.get(name, 0.0)))
               for name, (fraction, side) in _MUSCLE_PLACES.items()]
    foot = {"type": 0, "pose": {"position": _vector(0.0, 0.0, 0.0), "orientation": _IDENTITY}, "thickness": 0.03,
            "scale_invariant": False, "points": [_vector(0.0, 0.0, -shank), _vector(FOOT_FRACTION * shank, 0.0, -shank)],
            "color": LEG_COLOUR, "colors": [], "indices": []}
    entities = [
        _entity("thigh", "thigh", time, cylinders=[_cylinder(-thigh / 2, 0.0, thigh, SEGMENT_DIAMETER_M, LEG_COLOUR)],
                spheres=[_sphere(0.0, JOINT_DIAMETER_M, JOINT_COLOUR)]),
        _entity("shank", "shank", time, cylinders=[_cylinder(-shank / 2, 0.0, shank, SEGMENT_DIAMETER_M, LEG_COLOUR)],
                spheres=[_sphere(0.0, JOINT_DIAMETER_M, JOINT_COLOUR), _sphere(-shank, JOINT_DIAMETER_M, JOINT_COLOUR)],
                lines=[foot]),
        _entity("thigh", "muscles", time, cylinders=muscles,
                metadata=[(name, f"{float(levels.get(name, 0.0)):.3f}") for name in _MUSCLE_PLACES]),
    ]
    if reference is not None:
        ghost = {"type": 0, "pose": {"position": _vector(0.0, 0.0, 0.0), "orientation": _IDENTITY},
                 "thickness": SEGMENT_DIAMETER_M, "scale_invariant": False,
                 "points": _ghost_points(subject, *reference), "color": GHOST_COLOUR, "colors": [], "indices": []}
        entities.append(_entity("pelvis", "reference", time, lines=[ghost]))
    return {"deletions": [], "entities": entities}


def _dumps(value: dict) -> bytes:
    return msgspec.json.encode(value)  # compact, keys in insertion order; 5x json.dumps's speed on a scene


class LegScene:
    """Draws the newest state at most once every `period_ns`: feed it every sample with `take`.

    subject: the leg drawn (the plant's "truth" subject: the one the joint states come from).
    """

    INPUTS = ("joint_state", "stim", "reference")  # the topics `take` uses (relative to the namespace)

    def __init__(self, subject, period_ns: int = DEFAULT_PERIOD_NS):
        self.subject = subject
        self.period_ns = period_ns
        self.drawn = 0
        self._joint_state: bytes | None = None
        self._reference: bytes | None = None
        self._stim: bytes | None = None
        self._next_ns: int | None = None

    def take(self, topic: str, payload: bytes, time_ns: int) -> list[tuple[str, bytes]]:
        """Keep a sample (topic relative to the namespace); when it is a joint state and a frame
        is due at `time_ns`, return the (topic, payload) pairs of the frame: frames, then scene."""
        if topic == "joint_state":
            self._joint_state = payload
            if self._next_ns is None or time_ns >= self._next_ns:
                return self.draw(time_ns)
        elif topic == "stim":
            self._stim = payload
        elif topic == "reference":
            self._reference = payload
        return []

    def draw(self, time_ns: int) -> list[tuple[str, bytes]]:
        """The frame of the newest state at `time_ns` (nothing before the first joint state, or
        if it does not decode)."""
        from fesloop.msgs.codec import DecodeError, decode
        from fesloop.msgs.types import JointState, Reference, Stimulation

        if self._joint_state is None:
            return []
        self._next_ns = time_ns + self.period_ns
        try:
            state = decode(JointState, self._joint_state)
        except DecodeError:
            return []  # the recorder keeps the bad payload; there is nothing to draw from it
        levels = reference = None
        try:
            if self._stim is not None:
                stim = decode(Stimulation, self._stim)
                levels = {name: getattr(stim, name).level for name in MUSCLES}
            if self._reference is not None:
                target = decode(Reference, self._reference)
                reference = (target.hip.angle, target.knee.angle)
        except DecodeError:
            pass
        stamp = {"seq": self.drawn, "stamp_ns": time_ns}
        self.drawn += 1
        return [(FRAMES_TOPIC, _dumps(stamp | frame_transforms(self.subject, state.hip.angle, state.knee.angle,
                                                               time_ns))),
                (SCENE_TOPIC, _dumps(stamp | scene_update(self.subject, time_ns, levels, reference)))]
