"""Secured sessions: `fesloop keys` makes credentials that standard tools read back and accept, and
a running `configs/secure/session.toml` (mutual TLS, user-password authentication, access
control) lets no intruder's command reach the stimulator while its own loop keeps its rate.

The intruders are separate processes (tests/intruder.py) that connect to the stimulator's printed
endpoint while the session runs and publish N full-scale activations each, with ticks of their
own: a stimulation answering one would carry its tick, so the recording counts what the
stimulator acted on per intruder. A control with the controller's own (stolen) credentials gets
through TLS and the ACL: its commands reach the stimulator, whose gate counts and refuses them
(they are not signed with the session key the launcher gave the controller alone).
"""

from __future__ import annotations

import json
import re
import signal
import socket
import ssl
import stat
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
import tomlkit
from cryptography import x509
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.hazmat.primitives.serialization import load_pem_private_key
from mcap.reader import make_reader

from bus_helpers import read_until_ticking
from fesloop.cli import main
from fesloop.nodes.credentials import IDENTITIES
from session_configs import REPO, SUBJECT

SECURE = REPO / "configs" / "secure"
INTRUDER = Path(__file__).with_name("intruder.py")
N = 300  # commands each intruder publishes
DURATION_S = 60.0  # stopped (SIGTERM, as Ctrl-C) once the intruders are done: however long they take to link


def _made(directory: Path, *names: str) -> Path:
    assert main(["keys", str(directory), *(f"--node={name}" for name in names)]) == 0
    return directory


# --- the credentials, read back by standard tools (no bus) ---------------------------------------

def test_keys_are_read_back_by_cryptography_and_ssl(tmp_path, capsys):
    keys = _made(tmp_path / "keys")
    assert "the CA's private key was not kept" in capsys.readouterr().out
    ca = x509.load_pem_x509_certificate((keys / "ca.pem").read_bytes())
    assert ca.extensions.get_extension_for_class(x509.BasicConstraints).value.ca
    passwords = dict(line.split(":", 1) for line in (keys / "passwords.txt").read_text().splitlines())
    assert sorted(passwords) == sorted(IDENTITIES) and len(set(passwords.values())) == len(IDENTITIES)
    for name in IDENTITIES:
        certificate = x509.load_pem_x509_certificate((keys / f"{name}.pem").read_bytes())
        key = load_pem_private_key((keys / f"{name}.key").read_bytes(), password=None)
        assert isinstance(key, ec.EllipticCurvePrivateKey) and key.public_key() == certificate.public_key()
        certificate.verify_directly_issued_by(ca)  # raises if the CA did not sign it
        assert certificate.subject.get_attributes_for_oid(x509.NameOID.COMMON_NAME)[0].value == name
        addresses = certificate.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
        assert "localhost" in addresses.get_values_for_type(x509.DNSName)
        assert len(passwords[name]) >= 24
    for secret in [*keys.glob("*.key"), keys / "passwords.txt"]:
        assert stat.S_IMODE(secret.stat().st_mode) == 0o600, secret
    assert not [path for path in keys.iterdir() if "ca" in path.stem and path.suffix == ".key"]  # no CA key

    # a mutual TLS handshake by OpenSSL (Python's ssl) with them: the controller connects to the stimulator
    server = ssl.SSLContext(ssl.PROTOCOL_TLS_SERVER)
    server.load_cert_chain(keys / "stimulator.pem", keys / "stimulator.key")
    server.load_verify_locations(keys / "ca.pem")
    server.verify_mode = ssl.CERT_REQUIRED
    client = ssl.create_default_context(cafile=keys / "ca.pem")
    client.load_cert_chain(keys / "controller.pem", keys / "controller.key")
    near, far = socket.socketpair()
    seen = {}

    def accept():
        with server.wrap_socket(far, server_side=True) as tls:
            seen["client"] = dict(item[0] for item in tls.getpeercert()["subject"])["commonName"]

    thread = threading.Thread(target=accept)
    thread.start()
    with client.wrap_socket(near, server_hostname="127.0.0.1") as tls:
        seen["server"] = dict(item[0] for item in tls.getpeercert()["subject"])["commonName"]
    thread.join(5)
    assert seen == {"client": "controller", "server": "stimulator"}


def test_keys_are_never_overwritten_and_bad_names_are_refused(tmp_path, capsys):
    keys = _made(tmp_path / "keys", "plant")
    before = (keys / "ca.pem").read_bytes()
    assert main(["keys", str(keys)]) == 2
    assert main(["keys", str(tmp_path / "other"), "--node", "../evil"]) == 2
    errors = capsys.readouterr().err.strip().splitlines()
    assert len(errors) == 2 and "already holds keys" in errors[0] and "'../evil': not a node name" in errors[1]
    assert (keys / "ca.pem").read_bytes() == before and not (tmp_path / "other" / "ca.pem").exists()


def test_a_secured_session_takes_tls_endpoints_only(tmp_path, capsys):
    config = tmp_path / "plain.toml"
    config.write_text(f'model = "{SUBJECT}"\n[zenoh]\nsecure = true\nlisten = ["tcp/127.0.0.1:7447"]\n')
    assert main(["run", str(config)]) == 2
    error = capsys.readouterr().err.strip()
    assert "\n" not in error and "zenoh.listen" in error and "tls/ endpoints only" in error


def test_the_launcher_makes_throw_away_keys_where_none_are(tmp_path):
    from fesloop.nodes.config import load_session
    from fesloop.nodes.launcher import _hub_settings

    config = tmp_path / "session.toml"
    config.write_text(f'model = "{SUBJECT}"\n[zenoh]\nsecure = true\nkeys = "made"\n')
    said = []
    settings = _hub_settings(load_session(config, check_parts=False), "tls/127.0.0.1:1", said.append)
    assert settings.identity == "operator" and settings.keys == str(tmp_path / "made")
    assert len(said) == 1 and str(tmp_path / "made") in said[0]
    assert {path.name for path in (tmp_path / "made").iterdir()} >= {"ca.pem", "operator.pem", "operator.key",
                                                                        "stimulator.pem", "passwords.txt"}
    _hub_settings(load_session(config, check_parts=False), "tls/127.0.0.1:1", said.append)
    assert len(said) == 1  # keys there: used, not made again


# --- a running secured session and its intruders ---------------------------------------------------

@pytest.fixture(scope="module")
def attacked(tmp_path_factory):
    """A secured realtime session, attacked while it runs: (what each intruder saw, the
    stimulations in the recording, the session's summary)."""
    tmp = tmp_path_factory.mktemp("secure")
    keys = _made(tmp / "keys", *IDENTITIES, "guest")   # guest: valid credentials the ACL does not name
    forged = _made(tmp / "forged", "controller")         # a "controller" certificate from another CA
    document = tomlkit.parse((SECURE / "session.toml").read_text())
    document["duration_s"] = DURATION_S
    document["model"] = str(SUBJECT)
    document["zenoh"]["keys"] = str(keys)
    document["recorder"] = {"directory": str(tmp / "recordings")}
    config = tmp / "session.toml"
    config.write_text(tomlkit.dumps(document))
    passwords = dict(line.split(":", 1) for line in (keys / "passwords.txt").read_text().splitlines())
    swap = tmp / "swap.toml"
    swap.write_text('[controller]\ntype = "pid"\n')

    def identity(directory: Path, name: str, password: str | None = None) -> dict:
        return {"ca": str(keys / "ca.pem"), "certificate": str(directory / f"{name}.pem"),
                "key": str(directory / f"{name}.key"), "user": name, "password": password or passwords[name]}

    plans = {  # name: (credentials, activation level); each gets ticks of its own
        "no certificate": ({"ca": str(keys / "ca.pem"), "user": "guest", "password": passwords["guest"]}, 1.0),
        "forged certificate": (identity(forged, "controller", passwords["controller"]), 1.0),
        "wrong password": (identity(keys, "controller", "not-the-password"), 1.0),
        "guest, not in the ACL": ({**identity(keys, "guest"), "estop": True}, 1.0),
        "operator, not allowed to command": (identity(keys, "operator"), 1.0),
        # zero: harmless when let through; its e-stop is not (the controller may not send one)
        "control: stolen controller credentials": ({**identity(keys, "controller"), "estop": True}, 0.0),
    }
    session = subprocess.Popen([sys.executable, "-m", "fesloop.cli", "run", str(config), "--json",
                                str(tmp / "summary.json")], stdout=subprocess.PIPE, text=True)
    try:
        printed = "".join(read_until_ticking(session))
        endpoints = dict(re.findall(r"(\w+) (tls/127\.0\.0\.1:\d+)", printed.split("nodes:")[1].splitlines()[0]))
        first_ticks = {name: 10_000_000 * (index + 1) for index, name in enumerate(plans)}
        intruders = {name: subprocess.Popen(
            [sys.executable, str(INTRUDER), json.dumps({**credentials, "endpoint": endpoints["stimulator"],
                                                        "first_tick": first_ticks[name], "count": N, "level": level})],
            stdout=subprocess.PIPE, text=True) for name, (credentials, level) in plans.items()}
        swaps = {who: subprocess.Popen(  # the operator's swap is let through, a guest's finds no controller
            [sys.executable, "-m", "fesloop.cli", "swap", str(swap), "--connect", endpoints["controller"],
             "--keys", str(keys), "--as", who, "--timeout", "3"], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
            text=True) for who in ("operator", "guest")}
        seen = {name: json.loads(process.communicate(timeout=60)[0]) for name, process in intruders.items()}
        swapped = {who: (process.wait(timeout=60), *process.communicate()) for who, process in swaps.items()}
        time.sleep(0.5)
        session.send_signal(signal.SIGTERM)
        printed += session.communicate(timeout=60)[0]
    finally:
        if session.poll() is None:
            session.kill()
            session.communicate()
    assert session.returncode == 0, printed
    summary = json.loads((tmp / "summary.json").read_text())
    stims, stimulator, states_ns, states = [], {}, [], []
    with open(summary["recording"], "rb") as file:
        for _, channel, message in make_reader(file).iter_messages():
            if channel.topic == "leg/stim":
                stims.append(json.loads(message.data))
            elif channel.topic == "leg/joint_state":
                states_ns.append(json.loads(message.data)["stamp_ns"])
            elif channel.topic == "leg/diagnostics":
                body = json.loads(message.data)
                if body["node"] == "stimulator":
                    stimulator = body  # the last: its final counters
            elif channel.topic == "leg/stimulator/status":
                states.append(json.loads(message.data)["state"])
    delivered = {name: len({s["tick"] for s in stims if first <= s["tick"] < first + N})
                 for name, first in first_ticks.items()}
    return {"printed": printed, "endpoints": endpoints, "seen": seen, "swapped": swapped, "states": states, "delivered": delivered, "summary": summary,
            "stims": stims, "stimulator": stimulator, "first_ticks": first_ticks,
            "rate_hz": (len(states_ns) - 1) / ((max(states_ns) - min(states_ns)) * 1e-9)}


@pytest.mark.bus
def test_the_session_prints_tls_endpoints(attacked):
    print(f"\nintruders saw: {attacked['seen']}")
    assert set(attacked["endpoints"]) == {"recorder", "stimulator", "controller", "plant"}
    assert "tcp/" not in attacked["printed"]


@pytest.mark.bus
@pytest.mark.parametrize("name", ["no certificate", "forged certificate", "wrong password"])
def test_an_intruder_without_credentials_gets_no_link_and_no_command_through(attacked, name):
    seen = attacked["seen"][name]
    assert not seen["linked"] and seen["received"] == 0
    assert attacked["delivered"][name] == 0, f"{attacked['delivered'][name]} of {N} commands acted on"


@pytest.mark.bus
@pytest.mark.parametrize("name", ["guest, not in the ACL", "operator, not allowed to command"])
def test_an_intruder_outside_the_acl_gets_no_command_through(attacked, name):
    seen = attacked["seen"][name]
    assert seen["linked"]  # authenticated: what stops it is the access control
    assert attacked["delivered"][name] == 0, f"{attacked['delivered'][name]} of {N} commands acted on"
    if name.startswith("guest"):  # nothing is sent to a stranger, not even the stimulator's subscription
        assert not seen["matching"] and seen["received"] == 0


@pytest.mark.bus
def test_stolen_credentials_reach_the_stimulator_and_the_session_key_refuses_them(attacked):
    """The control: the controller's own certificate and password pass TLS and the ACL, so its
    commands reach the stimulator (the count sees them arrive), and the stimulator's gate refuses
    every one, unsigned: the session key is the controller's alone (fesloop.nodes.command_gate)."""
    seen, delivered = attacked["seen"]["control: stolen controller credentials"], attacked["delivered"]
    assert seen["linked"] and seen["matching"]
    assert delivered["control: stolen controller credentials"] == 0
    refused = attacked["stimulator"]["counters"]["rejected_unauthenticated"]
    assert refused >= N // 2  # they arrived (DROP may lose a few on a busy machine), and none was acted on


@pytest.mark.bus
def test_the_legitimate_loop_keeps_its_rate(attacked):
    summary, stimulator, ticks = attacked["summary"], attacked["stimulator"], attacked["summary"]["ticks"]
    print(f"\nsecured session under attack: {ticks} ticks at {attacked['rate_hz']:.2f} Hz of "
          f"{summary['rate_hz']:g}, late {summary['late']}, "
          f"missed {summary['missed']}, latency p50 {summary['latency_us']['p50']} us, p99 "
          f"{summary['latency_us']['p99']} us, knee RMS {summary['rms_deg']['knee']:.2f} deg; "
          f"intruders' commands acted on: {attacked['delivered']} of {N} each; stimulator counters "
          f"{stimulator.get('counters')}")
    assert summary["complete"] and summary["interrupted"] and ticks >= 2 * summary["rate_hz"]
    assert abs(attacked["rate_hz"] / summary["rate_hz"] - 1) < 0.02  # the plant's clock kept time
    assert summary["missed"] <= ticks // 50 and summary["late"] <= ticks // 5
    # every command the stimulator acted on came from the controller
    own = [s for s in attacked["stims"] if s["tick"] < min(attacked["first_ticks"].values())]
    assert len({s["tick"] for s in own}) >= ticks - summary["missed"] - ticks // 100 - 5
    # what it acted on by its own count: the controller's commands, one a tick; the intruders' would
    # show (1 %: joint states the recorder may have missed on a busy machine)
    counters = stimulator["counters"]
    assert counters["accepted"] + counters["rejected"] <= ticks + ticks // 100


@pytest.mark.bus
def test_only_the_operator_stops_or_swaps(attacked):
    assert attacked["stimulator"]["counters"]["estops"] == 0  # the guest's and the controller's e-stops: dropped
    assert "stopped" not in attacked["states"]
    code, out, err = attacked["swapped"]["operator"]
    assert code == 0 and "swapped pid+feedforward -> pid" in out, err
    code, out, err = attacked["swapped"]["guest"]
    assert code == 2 and "no controller host reachable" in err, (out, err)
