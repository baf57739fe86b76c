"""A secured session's access control, derived from the nodes' declared ports: for namespace
"leg" it allows exactly what the hand-written file it replaced allowed (tests/data), plus the
replayer under replay/leg/ and the viewer's reading; another namespace gets the same rules under its own keys; every topic
is put by exactly the identities that declare it; Zenoh takes the rules, and they replace a
config file's own."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import zenoh

from fesloop.msgs.topics import TOPICS
from fesloop.msgs.types import EStop
from fesloop.nodes.access_control import access_control, sets_access_control
from fesloop.nodes.credentials import IDENTITIES, make_keys
from fesloop.nodes.node import PORTS

OLD = Path(__file__).parent / "data" / "access_control_leg.json5"


def allowed(section: dict) -> set[tuple[str, str, str, str]]:
    """Every (certificate common name, flow, message, key expression) the section allows."""
    assert section["enabled"] and section["default_permission"] == "deny"
    names = {subject["id"]: subject["cert_common_names"] for subject in section["subjects"]}
    rules = {rule["id"]: rule for rule in section["rules"]}
    entries = set()
    for policy in section["policies"]:
        for rule in map(rules.__getitem__, policy["rules"]):
            assert rule["permission"] == "allow"
            entries |= {(name, flow, message, key) for subject in policy["subjects"] for name in names[subject]
                        for flow in rule["flows"] for message in rule["messages"] for key in rule["key_exprs"]}
    return entries


def _replay_part(entries):
    return {entry for entry in entries if entry[0] == "replayer" or entry[3].startswith("replay/")}


def test_leg_allows_exactly_what_the_hand_written_file_did_and_the_replayer_under_replay():
    old = allowed(json.loads(zenoh.Config.from_file(str(OLD)).get_json("access_control")))  # Zenoh parses JSON5
    everything = allowed(access_control("leg"))
    viewer = {entry for entry in everything if entry[0] == "viewer"}
    # the viewer (fesloop run --live) reads: it subscribes, looks for nodes, declares its token, puts nothing
    assert not {entry for entry in viewer if entry[1] == "ingress" and entry[2] in ("put", "query", "reply")}
    assert {("viewer", "ingress", "liveliness_token", "leg/@node/viewer"),
            ("viewer", "ingress", "declare_subscriber", "leg/**")} <= viewer
    new = everything - viewer
    replay = _replay_part(new)
    assert new - replay == old
    # what the replayer adds, all of it: it may put the recorded topics under replay/leg/ only (never a
    # live key) and declare its token there; everyone may send, subscribe and look for nodes there
    messages = {message for _, flow, message, _ in old if flow == "egress"}
    looks = ("liveliness_query", "declare_liveliness_subscriber")
    everyone = {who for who, *_ in old} | {"replayer"}
    expected = {("replayer", "ingress", "put", f"replay/leg/{key}") for key in TOPICS.values()}
    expected |= {("replayer", "ingress", "liveliness_token", "replay/leg/@node/replayer")}
    expected |= {("replayer", "egress", m, k) for m in messages for k in ("leg/**", "leg/@node/*")}
    expected |= {("replayer", "ingress", "declare_subscriber", "leg/**")}
    expected |= {("replayer", "ingress", m, "leg/@node/*") for m in looks}
    expected |= {(who, "egress", m, k) for who in everyone for m in messages
                 for k in ("replay/leg/**", "replay/leg/@node/*")}
    expected |= {(who, "ingress", "declare_subscriber", "replay/leg/**") for who in everyone}
    expected |= {(who, "ingress", m, "replay/leg/@node/*") for who in everyone for m in looks}
    assert replay == expected


def _rekeyed(entries, namespace):
    def rekey(key):
        return f"replay/{namespace}/{key[len('replay/leg/'):]}" if key.startswith("replay/leg/") \
            else f"{namespace}/{key[len('leg/'):]}"
    return {(who, flow, message, rekey(key)) for who, flow, message, key in entries}


def test_another_namespace_gets_the_same_rules_under_its_own_keys():
    leg = allowed(access_control("leg"))
    assert allowed(access_control("lab2/leg")) == _rekeyed(leg, "lab2/leg")
    assert not [entry for entry in allowed(access_control("lab2/leg")) if entry[3].startswith("leg/")]


@pytest.mark.parametrize("namespace", ["leg", "lab2/leg"])
def test_every_topic_is_put_by_exactly_the_identities_that_declare_it(namespace):
    entries = allowed(access_control(namespace))
    assert {entry[0] for entry in entries} == set(IDENTITIES)  # `fesloop keys` makes credentials for each

    def writers(key):
        return {who for who, flow, message, k in entries if (flow, message, k) == ("ingress", "put", key)}

    put_keys = {k for who, flow, message, k in entries if (flow, message) == ("ingress", "put")}
    expected_keys = set()
    for cls, key in TOPICS.items():
        declared = {name for name, port in PORTS.items() if cls in port.outputs} | ({"operator"} if cls is EStop else set())
        assert declared and writers(f"{namespace}/{key}") == declared, key
        assert writers(f"replay/{namespace}/{key}") == {"replayer"}, key
        expected_keys |= {f"{namespace}/{key}", f"replay/{namespace}/{key}"}
    assert put_keys == expected_keys  # no wildcard, nothing outside the topics
    # the swap: the controller answers, only the operator asks
    swap = f"{namespace}/controller/swap"
    assert {who for who, flow, message, k in entries if message == "query" and flow == "ingress" and k == swap} \
        == {"operator"}
    assert {who for who, flow, message, k in entries if message == "reply" and flow == "ingress"} == {"controller"}


def test_a_topic_nobody_declares_is_refused_not_left_out():
    without_plant = {name: port for name, port in PORTS.items() if name != "plant"}
    with pytest.raises(ValueError, match="no identity may put joint_state"):
        access_control("leg", ports=without_plant)


def test_zenoh_takes_the_rules_and_they_replace_a_config_files_own(tmp_path):
    from fesloop.nodes.bus import ZenohSettings, zenoh_config
    from fesloop.nodes.config import load_session
    from fesloop.nodes.launcher import _hub_settings
    from session_configs import SUBJECT

    make_keys(tmp_path / "keys", names=("operator",))
    assert sets_access_control(str(OLD)) and not sets_access_control(str(tmp_path / "missing.json5"))
    settings = ZenohSettings(listen=(), config_file=str(OLD), keys=str(tmp_path / "keys"), identity="operator")
    config = zenoh_config(settings, "lab2/leg")
    assert allowed(json.loads(config.get_json("access_control"))) == allowed(access_control("lab2/leg"))
    zenoh.open(config).close()  # Zenoh builds its access control from them: no unknown rule or subject

    session = tmp_path / "session.toml"
    session.write_text(f'model = "{SUBJECT}"\nnamespace = "lab2/leg"\n[zenoh]\nsecure = true\nkeys = "keys"\n'
                       f'config_file = "{OLD}"\n')
    said = []
    _hub_settings(load_session(session, check_parts=False), "tls/127.0.0.1:1", said.append)
    assert len(said) == 1 and str(OLD) in said[0] and "access_control is not used" in said[0]


# --- fesloop replay on a secured bus ---------------------------------------------------------------

def _recording(path: Path, count: int = 20, span_s: float = 0.2) -> Path:
    """A small MCAP session (mcap's own writer): `count` joint states and activations over `span_s`."""
    from mcap.writer import Writer

    with path.open("wb") as stream:
        writer = Writer(stream)
        writer.start()
        writer.add_metadata("session", {"namespace": "leg"})
        channels = {topic: writer.register_channel(topic, "json", 0) for topic in ("leg/joint_state", "leg/activation")}
        for index in range(count):
            for topic, channel in channels.items():
                writer.add_message(channel, log_time=1_000_000_000 + int(index * span_s / count * 1e9),
                                   data=json.dumps({"topic": topic, "index": index}).encode(), publish_time=0)
        writer.finish()
    return path


def test_a_secured_replay_refuses_keys_its_identity_may_not_put(tmp_path, capsys):
    from fesloop.cli import main

    recording = _recording(tmp_path / "session.mcap")
    keys = tmp_path / "keys"  # not even read: the refusal comes before any session
    assert main(["replay", str(recording), "--keys", str(keys), "--prefix", ""]) == 2
    assert main(["replay", str(recording), "--keys", str(keys), "--prefix", "", "--as", "plant"]) == 2
    errors = capsys.readouterr().err.strip().splitlines()
    assert len(errors) == 2
    assert errors[0].startswith("fesloop replay: --as replayer:") or "--as replayer:" in errors[0]
    assert "leg/activation" in errors[0].split(", not ")[1] and "replay/leg/activation" in errors[0].split(", not ")[0]
    assert "--as plant" in errors[1] and errors[1].split(", not ")[1].startswith("leg/activation")


@pytest.mark.bus
def test_a_secured_replay_is_seen_under_replay_by_an_identity_of_the_session(tmp_path):
    import signal
    import subprocess
    import sys
    import time

    from fesloop.nodes.bus import ZenohSettings, free_port, zenoh_config

    recording = _recording(tmp_path / "session.mcap")
    make_keys(tmp_path / "keys", names=("operator", "replayer"))
    endpoint = f"tls/127.0.0.1:{free_port()}"
    watcher = ZenohSettings(listen=(endpoint,), gossip=False, keys=str(tmp_path / "keys"), identity="operator")
    seen = []
    with zenoh.open(zenoh_config(watcher, "leg")) as session:
        session.declare_subscriber("replay/leg/**", lambda sample: seen.append(str(sample.key_expr)))
        live = []
        session.declare_subscriber("leg/**", lambda sample: live.append(str(sample.key_expr)))
        replay = subprocess.Popen([sys.executable, "-m", "fesloop.cli", "replay", str(recording), "--loop",
                                   "--connect", endpoint, "--keys", str(tmp_path / "keys")],
                                  stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        try:
            deadline = time.monotonic() + 30
            while len(seen) < 100 and time.monotonic() < deadline and replay.poll() is None:
                time.sleep(0.05)
        finally:
            replay.send_signal(signal.SIGINT)
            out, err = replay.communicate(timeout=30)
    assert replay.returncode == 0, err
    assert len(seen) >= 100, (out, err)  # two passes and more: the replayer's puts are let through
    assert set(seen) == {"replay/leg/joint_state", "replay/leg/activation"} and not live
    assert "tls/127.0.0.1:" in out and "(interrupted)" in out
