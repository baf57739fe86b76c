"""The leg in Foxglove: the scene module, the live viewer (a real session, a real WebSocket
client speaking Foxglove's protocol) and recordings/foxglove-layout.json.

One realtime session serves the bus tests (`live_session`): `fesloop run --live` in this
process (the launcher must own the main thread's signals) while a client thread connects to
the printed URL, subscribes to every advertised channel and keeps what arrives until the
server closes. Foxglove's JSON Schemas of the scene topics are the ones vendored in
fesloop/nodes/foxglove_schemas (see SOURCE.md there); the layout's schema is
tests/foxglove_layout.schema.json (its $comment says what it was written from).
"""

from __future__ import annotations

import dataclasses
import functools
import json
import math
import queue
import re
import socket
import struct
import threading
import time
import types
import typing

import jsonschema
import pytest

from fesloop.leg.layout import MUSCLES
from fesloop.msgs.topics import TOPICS
from fesloop.nodes import scene as S
from foxglove_client import SUBPROTOCOLS  # tests/ is on the path (conftest)

SCENE_TOPICS = {"leg/scene": "foxglove.SceneUpdate", "leg/frames": "foxglove.FrameTransforms"}
STAMP = 1_797_000_000_123_456_789


def _schema(topic: str) -> dict:
    return json.loads(S.foxglove_schema(topic)[1])


@functools.cache
def _validator(topic: str):
    """Foxglove's JSON Schema of a scene topic, checked once (jsonschema.validate checks the
    schema again at every call: 0.5 s for SceneUpdate's)."""
    schema = _schema(topic)
    jsonschema.Draft202012Validator.check_schema(schema)
    return jsonschema.Draft202012Validator(schema)


# --- the scene, pure --------------------------------------------------------------------------

def _rotate_y(quaternion: dict, point):
    """`point` (x, y, z) rotated by a quaternion about y (all the leg's rotations are)."""
    assert quaternion["x"] == 0.0 and quaternion["z"] == 0.0
    angle = 2 * math.atan2(quaternion["y"], quaternion["w"])
    x, y, z = point
    return (x * math.cos(angle) + z * math.sin(angle), y, -x * math.sin(angle) + z * math.cos(angle))


def _in_world(transforms: list[dict], frame: str, point):
    """`point` of `frame` in world coordinates, through the frame tree."""
    by_child = {t["child_frame_id"]: t for t in transforms}
    while frame != "world":
        t = by_child[frame]
        x, y, z = _rotate_y(t["rotation"], point)
        point = (x + t["translation"]["x"], y + t["translation"]["y"], z + t["translation"]["z"])
        frame = t["parent_frame_id"]
    return point


@pytest.mark.parametrize("hip, knee", [(0.0, 0.0), (0.6, 1.1), (-0.3, 0.2), (1.2, 0.0)])
def test_the_frames_put_knee_ankle_and_ghost_where_the_animation_draws_the_leg(default_subject, hip, knee):
    from fesloop.analysis.animation import pose_points

    frames = S.frame_transforms(default_subject, hip, knee, STAMP)
    _validator("frames").validate(frames)
    thigh, shank = default_subject.thigh.length, default_subject.shank.length
    height = thigh + shank
    _, knee_xy, ankle_xy, toe_xy = (p.tolist() for p in pose_points(default_subject, hip, knee))
    transforms = frames["transforms"]
    assert {t["child_frame_id"] for t in transforms} | {"world"} == set(S.FRAME_IDS)
    for frame, point, expected in (("thigh", (0, 0, -thigh), knee_xy), ("shank", (0, 0, -shank), ankle_xy),
                                   ("shank", (S.FOOT_FRACTION * shank, 0, -shank), toe_xy)):
        x, y, z = _in_world(transforms, frame, point)
        assert (x, y, z - height) == pytest.approx((expected[0], 0.0, expected[1]), abs=1e-12)
    # the ghost of the same pose is drawn in the pelvis frame on the very same points
    update = S.scene_update(default_subject, STAMP, reference=(hip, knee))
    ghost = next(e for e in update["entities"] if e["id"] == "reference")
    assert ghost["frame_id"] == "pelvis"
    points = [c for p in ghost["lines"][0]["points"] for c in (p["x"], p["z"])]
    assert points == pytest.approx([0.0, 0.0, *knee_xy, *ankle_xy, *toe_xy], abs=1e-12)


def test_segments_have_the_subjects_lengths_and_muscles_the_colour_of_their_level(default_subject):
    levels = {"hip_flexor": 0.0, "hip_extensor": 0.25, "knee_flexor": 0.5, "knee_extensor": 1.0}
    update = S.scene_update(default_subject, STAMP, levels)
    _validator("scene").validate(update)
    entities = {e["id"]: e for e in update["entities"]}
    assert "reference" not in entities  # no reference known: no ghost
    assert entities["thigh"]["cylinders"][0]["size"]["z"] == default_subject.thigh.length
    assert entities["shank"]["cylinders"][0]["size"]["z"] == default_subject.shank.length
    assert all(e["frame_locked"] and e["timestamp"] == {"sec": STAMP // 10**9, "nsec": STAMP % 10**9}
               for e in entities.values())
    muscles = entities["muscles"]
    assert [m["key"] for m in muscles["metadata"]] == list(MUSCLES)
    reds = [c["color"]["r"] for c in muscles["cylinders"]]
    greens = [c["color"]["g"] for c in muscles["cylinders"]]
    assert reds == sorted(reds) and greens == sorted(greens, reverse=True) and greens[-1] == 0.0  # grey -> red
    assert S.level_colour(0.0) == S.level_colour(-1.0) and S.level_colour(1.0) == S.level_colour(7.0)


def test_the_scene_draws_the_newest_state_at_most_once_a_period(default_subject):
    from fesloop.msgs.codec import encode
    from fesloop.msgs.types import Channel, Joint, JointState, Stimulation

    def joint_state(tick, knee):
        return encode(JointState(seq=tick, stamp_ns=tick, tick=tick, hip=Joint(angle=0.0, velocity=0.0),
                                 knee=Joint(angle=knee, velocity=0.0)))

    off = Channel(level=0.0, pulse_width_us=0.0, current_ma=0.0, frequency_hz=0.0)
    stim = encode(Stimulation(seq=0, stamp_ns=0, tick=0, hip_flexor=off, hip_extensor=off, knee_flexor=off,
                              knee_extensor=Channel(level=0.8, pulse_width_us=300.0, current_ma=40.0,
                                                    frequency_hz=40.0), limited=False))
    leg = S.LegScene(default_subject, period_ns=100)
    assert leg.take("stim", stim, 0) == []
    drawn = [leg.take("joint_state", joint_state(t, 0.01 * t), t * 10) for t in range(25)]  # a sample every 10 ns
    assert [t for t, out in enumerate(drawn) if out] == [0, 10, 20]
    frames, update = (json.loads(payload) for _, payload in drawn[10])
    assert [topic for topic, _ in drawn[10]] == ["frames", "scene"]
    assert all(payload.startswith(b'{"seq":1,"stamp_ns":100,') for _, payload in drawn[10])
    assert 2 * math.atan2(frames["transforms"][2]["rotation"]["y"], frames["transforms"][2]["rotation"]["w"]) == \
        pytest.approx(0.1)
    muscles = next(e for e in update["entities"] if e["id"] == "muscles")
    assert dict((m["key"], m["value"]) for m in muscles["metadata"])["knee_extensor"] == "0.800"
    assert leg.take("joint_state", b"not json", 1000) == []  # nothing to draw from a bad payload


def test_the_viewer_reads_and_sends_only_what_a_client_watches(tmp_path, default_subject):
    """LiveView with a real Foxglove server and client, no bus: with no client it wants no state
    topic (no subscription, so no send by the loop's publishers); a client of the scene alone
    gets the scene, drawn from the joint state and stimulation it did not subscribe to."""
    import foxglove
    from websockets.sync.client import connect

    from fesloop.msgs.codec import encode
    from fesloop.msgs.types import Joint, JointState
    from fesloop.nodes.config import load_session
    from fesloop.nodes.viewer import STATE_TOPICS, LiveView
    from session_configs import write_config

    context = foxglove.Context()
    view = LiveView(load_session(write_config(tmp_path), check_parts=False), context, default_subject)
    server = foxglove.start_server(port=0, context=context)
    state = encode(JointState(seq=0, stamp_ns=1, tick=0, hip=Joint(angle=0.2, velocity=0.0),
                              knee=Joint(angle=0.4, velocity=0.0)))
    try:
        assert view.wanted() == set() and view.forward([("joint_state", state)], STAMP) == 0
        with connect(f"ws://127.0.0.1:{server.port}", subprotocols=list(SUBPROTOCOLS)) as ws:
            channels = {}
            while "leg/scene" not in channels:
                message = json.loads(ws.recv(timeout=5))
                channels.update({c["topic"]: c["id"] for c in message.get("channels", [])})
            assert set(channels) == {f"leg/{topic}" for topic in (*TOPICS.values(), "frames", "scene")}
            ws.send(json.dumps({"op": "subscribe", "subscriptions": [{"id": 5, "channelId": channels["leg/scene"]}]}))
            deadline = time.monotonic() + 5
            while view.wanted() != {"joint_state", "stim", "reference"} and time.monotonic() < deadline:
                time.sleep(0.01)
            assert view.wanted() == {"joint_state", "stim", "reference"} and set(STATE_TOPICS) > view.wanted()
            assert view.forward([("joint_state", state)], STAMP) == 1  # the scene only
            frame = ws.recv(timeout=5)
            assert struct.unpack_from("<BIQ", frame) == (1, 5, STAMP)
            update = json.loads(frame[13:])
            _validator("scene").validate(update)
            assert update["seq"] == 0 and {e["id"] for e in update["entities"]} == {"thigh", "shank", "muscles"}
    finally:
        server.stop()


# --- the layout ---------------------------------------------------------------------------------

def _snake(name: str) -> str:
    return re.sub(r"(?<!^)(?=[A-Z])", "_", name).lower()


def _conforms(value, hint, module) -> bool:
    """Whether a JSON value is one of type `hint` of foxglove.layouts (recursively)."""
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if hint is typing.Any:
        return True
    if origin in (typing.Union, types.UnionType):
        return any(_conforms(value, arg, module) for arg in args)
    if hint is type(None):
        return value is None
    if origin is typing.Literal:
        return value in args
    if hint is bool:
        return isinstance(value, bool)
    if hint is float:
        return isinstance(value, (int, float)) and not isinstance(value, bool)
    if hint in (int, str):
        return isinstance(value, hint) and not isinstance(value, bool)
    if origin is list:
        return isinstance(value, list) and all(_conforms(v, args[0], module) for v in value)
    if origin is tuple:
        return (isinstance(value, list) and len(value) == len(args)
                and all(_conforms(v, arg, module) for v, arg in zip(value, args)))
    if origin is dict:
        return isinstance(value, dict) and all(_conforms(v, args[1], module) for v in value.values())
    if dataclasses.is_dataclass(hint):
        return _typed(value, hint, module) is not None
    raise AssertionError(f"a type the check does not know: {hint!r}")


def _typed(config, cls, module):
    """`config` (a panel's JSON config) as an instance of foxglove.layouts' `cls`, or None if a
    key is unknown to it, a value of the wrong type, or it does not serialise back to `config`."""
    if not isinstance(config, dict):
        return None
    hints = typing.get_type_hints(cls, vars(module))
    values = {}
    for key, value in config.items():
        name = _snake(key)
        if name not in hints or not _conforms(value, hints[name], module):
            return None
        values[name] = value
    try:
        typed = cls(**values)
    except TypeError:  # a required field is missing
        return None
    return typed if json.loads(typed.to_json()) == config else None


def _layout_problems(layout: dict) -> list[str]:
    """What keeps the app from importing `layout` as meant: the layout file's schema, and each
    panel's config against foxglove-sdk's typed panel configs (foxglove.layouts)."""
    import foxglove.layouts as fl

    from conftest import REPO

    schema = json.loads((REPO / "tests" / "foxglove_layout.schema.json").read_text())
    problems = [error.message for error in jsonschema.Draft202012Validator(schema).iter_errors(layout)]
    if problems:
        return problems
    configs = {"Plot": fl.PlotConfig, "3D": fl.ThreeDeeConfig, "StateTransitions": fl.StateTransitionsConfig,
               "RawMessages": fl.RawMessagesConfig}
    for panel_id, config in layout["configById"].items():
        cls = configs.get(panel_id.split("!")[0])
        own = {key: value for key, value in config.items() if key != "foxglovePanelTitle"}
        if cls is None or not isinstance(config.get("foxglovePanelTitle", ""), str) or _typed(own, cls, fl) is None:
            problems.append(f"{panel_id}: not a {cls.__name__ if cls else 'known panel'} config")

    def leaves(node):
        return [node] if isinstance(node, str) else leaves(node["first"]) + leaves(node["second"])

    if sorted(leaves(layout["layout"])) != sorted(layout["configById"]):
        problems.append("the panel tree does not show exactly the configured panels")
    return problems


def _layout(repo) -> dict:
    return json.loads((repo / "recordings" / "foxglove-layout.json").read_text())


def test_the_layout_loads_through_the_schemas_foxglove_imports_it_with(repo):
    layout = _layout(repo)
    assert _layout_problems(layout) == []
    three_d = layout["configById"]["3D!leg"]
    assert set(three_d["topics"]) == {"leg/scene"} and three_d["followTf"] == "world"
    # the check catches what the app would not take as meant
    broken = [("Plot!hip", "showLegnd", True), ("Plot!knee", "legendDisplay", "sideways"),
              ("3D!leg", "followMode", "follow"), ("3D!leg", "cameraState", {"distance": "far"})]
    for panel_id, key, value in broken:
        mutated = json.loads(json.dumps(layout))
        mutated["configById"][panel_id][key] = value
        assert _layout_problems(mutated) == [f"{panel_id}: not a {'ThreeDeeConfig' if panel_id[0] == '3' else 'PlotConfig'}"
                                             " config"], (panel_id, key)
    for mutation in ({"configById": None}, {"layout": {"direction": "diagonal", "first": "3D!leg", "second": "x!y"}},
                     {"userNodes": {"a": {"name": 1}}}):
        assert _layout_problems(layout | mutation), mutation
    missing = json.loads(json.dumps(layout))
    del missing["globalVariables"]
    assert _layout_problems(missing)


# --- a live session -----------------------------------------------------------------------------

@pytest.fixture(scope="module")
def live_session(tmp_path_factory):
    from fesloop.analysis.recording import read_session
    from fesloop.commands.run import run_session
    from foxglove_client import new_seen, watch
    from session_configs import write_config

    config = write_config(tmp_path_factory.mktemp("live"), "live", mode="realtime", duration_s=4.0)
    urls: queue.Queue = queue.Queue()
    seen = new_seen()
    client = threading.Thread(target=watch, args=(urls, seen), daemon=True)
    client.start()
    lines = []

    def progress(line):
        lines.append(line)
        if line.startswith("live: "):
            urls.put(line.removeprefix("live: "))

    summary = run_session(config, progress=progress, live=True)
    client.join(timeout=30)
    assert not client.is_alive() and "error" not in seen, seen.get("error")
    return summary, read_session(summary["recording"]), seen, lines


@pytest.mark.bus
def test_the_live_server_offers_the_recordings_topics_with_their_schemas(live_session):
    summary, recording, seen, lines = live_session
    assert summary["complete"] and summary["exit_codes"]["viewer"] == 0, summary["exit_codes"]
    assert sum(line.startswith("live: ws://127.0.0.1:") for line in lines) == 1
    assert seen["subprotocol"] in SUBPROTOCOLS and seen["ops"][0] == "serverInfo"
    advertised = seen["channels"]
    assert set(SCENE_TOPICS) <= set(recording.schemas) <= set(advertised)
    for topic, (name, schema) in recording.schemas.items():
        channel = advertised[topic]
        assert (channel["encoding"], channel["schemaName"], channel["schemaEncoding"]) == ("json", name, "jsonschema")
        assert json.loads(channel["schema"]) == schema, topic
    for topic, name in SCENE_TOPICS.items():
        assert advertised[topic]["schemaName"] == name
        assert json.loads(advertised[topic]["schema"]) == _schema(topic.removeprefix("leg/"))  # Foxglove's own


@pytest.mark.bus
def test_a_client_receives_joint_state_stimulation_and_the_leg_while_the_session_runs(live_session):
    from fesloop.msgs.codec import decode
    from fesloop.msgs.types import JointState, Stimulation

    summary, recording, seen, _ = live_session
    messages = seen["messages"]
    for topic in ("leg/joint_state", "leg/stim", "leg/scene", "leg/frames"):
        assert len(messages.get(topic, [])) >= 10, (topic, {t: len(m) for t, m in messages.items()})
    states = [decode(JointState, payload) for _, payload in messages["leg/joint_state"]]
    [decode(Stimulation, payload) for _, payload in messages["leg/stim"]]
    ticks = [state.tick for state in states]
    assert ticks == sorted(ticks) and len(set(ticks)) == len(ticks)  # the newest each frame, never an old one again
    # at the display's rate, not the loop's: 100 Hz joint states, at most 30 frames a second forwarded
    span_s = (messages["leg/joint_state"][-1][0] - messages["leg/joint_state"][0][0]) / 1e9
    assert len(states) <= 30 * span_s + 5 and len(states) < 0.6 * len(recording.topic("joint_state"))
    for topic in SCENE_TOPICS:
        validator = _validator(topic.removeprefix("leg/"))
        for _, payload in messages[topic]:
            validator.validate(json.loads(payload))


@pytest.mark.bus
def test_every_recorded_scene_message_is_foxglove_valid_and_shows_the_recorded_leg(live_session):
    summary, recording, _, _ = live_session
    states = {entry.log_time_ns: entry.data for entry in recording.topic("joint_state")}
    frames, updates = recording.topic("frames"), recording.topic("scene")
    assert len(frames) == len(updates) >= 0.2 * len(states)  # about 25 Hz of 100 Hz joint states
    for entries in (frames, updates):  # stamped as our messages are: no gap, publish time = the drawn state's
        assert [entry.data["seq"] for entry in entries] == list(range(len(entries)))
        assert all(entry.publish_time_ns == entry.log_time_ns == entry.data["stamp_ns"] for entry in entries)
    assert recording.metadata["session_end"]["unstamped"] == "0"
    for topic, entries in (("frames", frames), ("scene", updates)):
        validator = _validator(topic)
        for entry in entries:
            validator.validate(entry.data)
    for entry in frames:  # each drawn from the joint state received at its log time
        state = states[entry.log_time_ns]
        thigh, shank = (t["rotation"] for t in entry.data["transforms"][1:])
        assert -2 * math.atan2(thigh["y"], thigh["w"]) == pytest.approx(state["hip"]["angle"], abs=1e-12)
        assert 2 * math.atan2(shank["y"], shank["w"]) == pytest.approx(state["knee"]["angle"], abs=1e-12)
    assert any(e["id"] == "reference" for entry in updates for e in entry.data["entities"])


@pytest.mark.bus
def test_every_topic_path_and_frame_the_layout_names_is_in_a_real_recording(live_session, repo):
    _, recording, _, _ = live_session
    layout = _layout(repo)
    named_paths, named_topics = [], []
    for panel_id, config in layout["configById"].items():
        named_paths += [path["value"] for path in config.get("paths", [])]
        named_topics += list(config.get("topics", {}))
        if "topicPath" in config:
            named_paths.append(config["topicPath"])
    assert len(named_paths) >= 9 and named_topics == ["leg/scene"]
    for value in named_paths + named_topics:
        topic, _, fields = value.partition(".")
        entries = recording.messages.get(topic)
        assert entries, value
        data = entries[-1].data
        for name in filter(None, fields.split(".")):
            assert isinstance(data, dict) and name in data, value
            data = data[name]
        assert not fields or isinstance(data, (int, float, str, bool)), value
    recorded_frames = {t["child_frame_id"] for e in recording.topic("frames") for t in e.data["transforms"]}
    recorded_frames |= {t["parent_frame_id"] for e in recording.topic("frames") for t in e.data["transforms"]}
    three_d = layout["configById"]["3D!leg"]
    assert {three_d["followTf"], three_d["layers"]["grid"]["frameId"]} <= recorded_frames == set(S.FRAME_IDS)


# --- bad input ----------------------------------------------------------------------------------

def test_a_taken_port_or_a_port_for_another_node_is_one_line_and_exit_2(tmp_path):
    from conftest import cli
    from session_configs import write_config

    config = write_config(tmp_path)
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        completed = cli("node", "viewer", "--config", config, "--port", port)
    assert completed.returncode == 2 and "Traceback" not in completed.stderr
    assert completed.stderr.strip().count("\n") == 0 and f"127.0.0.1:{port}" in completed.stderr, completed.stderr
    for args in (("plant", "--port", "9000"), ("viewer", "--port", "70000")):
        completed = cli("node", args[0], "--config", config, *args[1:])
        assert completed.returncode == 2 and "--port" in completed.stderr and "Traceback" not in completed.stderr
