"""10,000 hostile messages into a running stimulator node over real Zenoh: every output stays
within the channel limits and names the legitimate command it answers, every rejection is
counted under its reason (the counts add up to what was sent), and the loop keeps its rate.

The stimulator runs in its own process with a session key (as `fesloop run` starts it). This
process plays the controller (signed activations at 100 Hz, with Zenoh source info) and its
attackers: the same publisher sending malformed, replayed, stale and future commands, and a
second Zenoh session on ``leg/activation`` sending everything else unsigned, forged or copied,
part of it as a burst at 10x the loop's rate."""

from __future__ import annotations

import json
import math
import os
import random
import statistics
import time
from contextlib import contextmanager

import pytest
import zenoh

from fesloop.msgs.codec import decode
from fesloop.msgs.types import Stimulation, StimulatorStatus
from fesloop.nodes.bus import ZenohSettings, free_port, zenoh_config
from fesloop.nodes.command_gate import REASONS
from fesloop.nodes.provenance import KEY_ENV, new_session_key, tag
from bus_helpers import activation_payload, open_peer, start_node, stop_node
from session_configs import write_config

pytestmark = pytest.mark.bus

MUSCLES = ("hip_flexor", "hip_extensor", "knee_flexor", "knee_extensor")
LIMITS = {"max_level": 0.6, "max_pulse_width_us": 300.0, "max_current_ma": 50.0, "max_charge_uc": 12.0,
          "max_rise_per_tick": 0.1}
# a long watchdog: the controller's 100 Hz stays "followed" however loaded the machine is (the
# watchdog has tests of its own); each channel's full-recruitment pulse, 40 mA x 300 us = 12 uC
CHANNEL = {"current_ma": 40.0, "saturation_pulse_width_us": 300.0, **LIMITS}
STIMULATOR = "watchdog_ms = 5000\n" + "".join(
    f"[stimulator.channels.{muscle}]\n" + "".join(f"{key} = {value}\n" for key, value in CHANNEL.items())
    for muscle in MUSCLES)
TOTAL = 10_000
LEGIT = 1000  # 10 s at 100 Hz: the rest, ~900 a second, is what a loaded 2-core machine keeps up with
PER_KIND = 200  # each of the controller's own bad commands: malformed, replayed, stale, future, and copied
BURST = 1000  # 1 s of unsigned activations at 1000 Hz, 10x the loop's rate


def hostile_bodies(rng: random.Random, seq: int, tick: int) -> list[bytes]:
    """Payloads no controller sends: random bytes, wrong schema, NaN and inf, negative and huge
    numbers, wrong types (valid JSON or not)."""
    valid = json.loads(activation_payload(seq, tick, [0.5] * 4))
    text = json.dumps(valid)
    muscle = rng.choice(MUSCLES)
    return [
        bytes(rng.getrandbits(8) for _ in range(rng.randrange(0, 200))),
        json.dumps({"seq": seq, "tick": tick, "levels": [1.0] * 4}).encode(),  # another schema
        json.dumps([valid]).encode(),
        text.replace(f'"{muscle}": 0.5', f'"{muscle}": NaN').encode(),
        text.replace(f'"{muscle}": 0.5', f'"{muscle}": Infinity').encode(),
        text.replace(f'"{muscle}": 0.5', f'"{muscle}": -Infinity').encode(),
        json.dumps({**valid, muscle: -rng.uniform(0, 1e6)}).encode(),
        json.dumps({**valid, muscle: rng.uniform(1.0001, 1e308)}).encode(),
        text.replace(f'"{muscle}": 0.5', f'"{muscle}": 1e999').encode(),
        json.dumps({**valid, "tick": -rng.randrange(1, 10**6)}).encode(),
        json.dumps({**valid, "seq": 2**64 + rng.randrange(10**6)}).encode(),
        json.dumps({**valid, muscle: str(rng.random())}).encode(),
        text[:rng.randrange(len(text))].encode(),
    ]


def process_cpu_s(pid: int) -> float:
    """CPU time (user + system, s) a process has used, from /proc (Linux)."""
    fields = open(f"/proc/{pid}/stat").read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def open_intruder(endpoint: str):
    """A second Zenoh session, connected straight to the stimulator's endpoint (a peer does not
    route between the peers it meets), once the link is up and the stimulator's subscription
    has arrived: what is put before that goes nowhere and would not be counted."""
    session = zenoh.open(zenoh_config(ZenohSettings(listen=(), connect=(endpoint,), gossip=False)))
    deadline = time.monotonic() + 10
    while not list(session.info.peers_zid()) and time.monotonic() < deadline:
        time.sleep(0.01)
    time.sleep(0.2)
    return session


@contextmanager
def stimulator_and_intruder(config, peer, env=None):
    """The stimulator node, alive, and an intruder's session connected straight to it; both
    stopped on the way out."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"  # the stimulator's, where the intruder connects
    stimulator = start_node("stimulator", config, [peer.endpoint], listen=endpoint, env=env)
    intruder = None
    try:
        peer.wait_alive("stimulator")
        intruder = open_intruder(endpoint)
        yield stimulator, intruder
    finally:
        stop_node(stimulator)
        if intruder is not None:
            intruder.close()


class Controller:
    """The legitimate controller: one publisher, signed, with Zenoh source info."""

    def __init__(self, session, key: bytes):
        self.key = key
        self.publisher = session.declare_publisher("leg/activation", congestion_control=zenoh.CongestionControl.BLOCK,
                                                   express=True)
        self.sn = 0
        self.seq = 0
        self.tick = 0
        self.sent: dict[int, float] = {}  # legit seq -> monotonic send time
        self.signed: list[bytes] = []  # what it sent validly, for replays

    def put(self, payload: bytes) -> None:
        self.publisher.put(payload, attachment=tag(self.key, payload),
                           source_info=zenoh.SourceInfo(self.publisher.id, self.sn))
        self.sn += 1

    def command(self, levels) -> None:
        payload = activation_payload(self.seq, self.tick, levels)
        self.sent[self.seq] = time.monotonic()
        self.put(payload)
        self.signed.append(payload)
        self.seq += 1
        self.tick += 1

    def source(self) -> str:
        return f"{self.publisher.id.zid}:{self.publisher.id.eid}"


def test_ten_thousand_hostile_messages(tmp_path):
    rng = random.Random(12)
    key = bytes.fromhex(new_session_key())
    config = write_config(tmp_path, "hostile", mode="realtime", recorder=False, stimulator=STIMULATOR)
    expected = {"rejected_malformed": PER_KIND, "rejected_replayed_seq": PER_KIND, "rejected_stale_tick": PER_KIND,
                "rejected_future_tick": PER_KIND, "rejected_foreign_source": PER_KIND}
    with open_peer() as peer:
        with stimulator_and_intruder(config, peer, {KEY_ENV: key.hex()}) as (stimulator, intruder):
            cpu_start_s = process_cpu_s(stimulator.pid)
            controller = Controller(peer.session, key)
            second = intruder.declare_publisher("leg/activation", congestion_control=zenoh.CongestionControl.BLOCK,
                                                express=True)
            # the intruder's unsigned messages: a full activation (the intruder), hostile
            # bodies, and the controller's own ids forged into Zenoh's source info
            unsigned = TOTAL - LEGIT - len(expected) * PER_KIND
            plan = ["own_bad"] * (4 * PER_KIND) + ["copy"] * PER_KIND + ["unsigned"] * (unsigned - BURST)
            rng.shuffle(plan)
            per_tick = math.ceil(len(plan) / (LEGIT - 20))
            own_bad = [k for k in ("malformed", "replayed", "stale", "future") for _ in range(PER_KIND)]
            rng.shuffle(own_bad)
            sent = 0
            lag_s = 0.0  # how far the sender fell behind its 100 Hz (it blocks when the stimulator lags)
            start = time.monotonic()
            for index in range(LEGIT):
                due = start + index * 0.01
                while time.monotonic() < due:
                    time.sleep(0.0005)
                controller.command([rng.uniform(0.0, 1.0) for _ in MUSCLES])
                sent += 1
                lag_s = max(lag_s, time.monotonic() - due)
                if LEGIT // 2 <= index < LEGIT // 2 + BURST // 10:  # the burst: 10 a tick for 1 s
                    for _ in range(10):
                        second.put(activation_payload(10**6 + sent, controller.tick, [1.0] * 4))
                        sent += 1
                if index < 20:  # the loop runs before anything hostile arrives: the controller is followed
                    continue
                for kind in plan[(index - 20) * per_tick:(index - 19) * per_tick]:
                    sent += 1
                    if kind == "copy":  # a captured signed message, replayed verbatim by another session
                        payload = rng.choice(controller.signed)
                        second.put(payload, attachment=tag(key, payload))
                    elif kind == "unsigned":
                        payload = rng.choice(hostile_bodies(rng, controller.seq, controller.tick)
                                             + [activation_payload(controller.seq, controller.tick, [1.0] * 4)])
                        if rng.random() < 0.5:
                            second.put(payload, source_info=zenoh.SourceInfo(controller.publisher.id, controller.sn),
                                       attachment=rng.randbytes(16))
                        else:
                            second.put(payload)
                    else:
                        bad = own_bad.pop()
                        if bad == "malformed":
                            controller.put(rng.choice(hostile_bodies(rng, controller.seq, controller.tick)))
                        elif bad == "replayed":
                            controller.put(rng.choice(controller.signed[-10:]))
                        elif bad == "stale":
                            controller.put(activation_payload(controller.seq + 10**5 + sent, controller.tick - 5,
                                                              [1.0] * 4))
                        else:
                            controller.put(activation_payload(controller.seq + 10**5 + sent, controller.tick + 10**6,
                                                              [1.0] * 4))
            assert sent == TOTAL and not own_bad
            send_s = time.monotonic() - start
            counters = None
            samples = []
            deadline = time.monotonic() + 15
            while time.monotonic() < deadline:  # until the stimulator has counted everything
                got = peer.collect_all(0.3)
                samples += got
                for topic, payload, _ in got:
                    if topic == "stimulator/status":
                        counters = decode(StimulatorStatus, payload).counters
                if counters and counters["received"] == TOTAL:
                    break
            cpu_s = process_cpu_s(stimulator.pid) - cpu_start_s
            # anyone may stop; only the key holder may reset (re-arm): the intruder's reset is refused
            estop = intruder.declare_publisher("leg/estop", congestion_control=zenoh.CongestionControl.BLOCK)
            states = []
            for reset, signed in ((False, False), (True, False), (True, True)):
                payload = json.dumps({"seq": len(states), "stamp_ns": time.time_ns(), "reason": "test",
                                      "source": "intruder", "reset": reset}).encode()
                estop.put(payload, attachment=tag(key, payload) if signed else None)
                got = peer.collect_all(0.5)
                samples += got
                states.append([decode(StimulatorStatus, p).state for t, p, _ in got if t == "stimulator/status"][-1])
            assert states == ["stopped", "stopped", "armed"]
        samples += peer.collect_all(0.5)
    statuses = [decode(StimulatorStatus, p) for t, p, _ in samples if t == "stimulator/status"]
    counters = statuses[-1].counters  # the final one, at deactivate
    stims = [(decode(Stimulation, p), when) for t, p, when in samples if t == "stim"]

    # every rejection counted under its reason; the counts add up to what was sent
    assert counters["received"] == TOTAL, counters
    assert {k: counters[k] for k in expected} == expected, counters
    assert counters["rejected_unauthenticated"] == unsigned
    assert counters["accepted"] + counters["blocked"] == LEGIT
    assert counters["received"] == counters["accepted"] + counters["blocked"] + sum(
        counters[f"rejected_{reason}"] for reason in REASONS)
    assert counters["rejected_unsigned_reset"] == 1 and counters["estops"] == 1

    # every output within the limits and explained by a legitimate command
    legit_source = f"test@{controller.source()}"
    before = {m: 0.0 for m in MUSCLES}
    for stim, _ in stims:
        assert stim.cause in ("activation", "malformed", "estop", "reset", "stop")
        assert stim.command_source in ("", legit_source) and stim.command_seq in controller.sent
        for muscle in MUSCLES:
            channel = getattr(stim, muscle)
            assert 0.0 <= channel.level <= LIMITS["max_level"] + 1e-12
            assert channel.pulse_width_us <= LIMITS["max_pulse_width_us"] + 1e-9
            assert channel.current_ma <= LIMITS["max_current_ma"] + 1e-9
            assert channel.current_ma * channel.pulse_width_us * 1e-3 <= LIMITS["max_charge_uc"] + 1e-9
            assert channel.level - before[muscle] <= LIMITS["max_rise_per_tick"] + 1e-12
            if stim.cause != "activation":
                assert channel.level == channel.pulse_width_us == channel.current_ma == 0.0
            before[muscle] = channel.level
    assert sum(s.cause == "malformed" for s, _ in stims) == PER_KIND  # each answered with zero, and only those

    # the loop kept its rate: every legitimate command answered, promptly
    answered = {s.command_seq: when for s, when in stims if s.cause == "activation"}
    assert len(answered) >= LEGIT * 0.99
    latency_ms = sorted((answered[seq] - controller.sent[seq]) * 1e3 for seq in answered)
    p99 = latency_ms[int(0.99 * (len(latency_ms) - 1))]
    quiet_ms = statistics.median((answered[seq] - controller.sent[seq]) * 1e3 for seq in answered if seq < 20)
    print(f"hostile: {TOTAL} sent in {send_s:.1f} s, {len(answered)}/{LEGIT} legitimate commands answered, "
          f"latency median {statistics.median(latency_ms):.2f} ms (before the attack {quiet_ms:.2f} ms, ratio "
          f"{statistics.median(latency_ms) / quiet_ms:.1f}) p99 {p99:.2f} ms, sender lag at most "
          f"{lag_s * 1e3:.0f} ms; stimulator CPU {cpu_s:.2f} s ({cpu_s / TOTAL * 1e6:.0f} us a message); {counters}")
    assert statistics.median(latency_ms) < 20 and p99 < 200  # generous: a tenfold regression, not noise


def test_without_a_key_a_second_publisher_is_not_followed(tmp_path):
    """No session key (a stimulator started by hand): the stimulator follows the Zenoh source it
    first acted on; a second session's full activations are counted as foreign and change nothing."""
    config = write_config(tmp_path, "open", mode="realtime", recorder=False, stimulator=STIMULATOR)
    with open_peer() as peer:
        with stimulator_and_intruder(config, peer) as (stimulator, intruder):
            publisher = peer.session.declare_publisher("leg/activation", express=True)
            second = intruder.declare_publisher("leg/activation", express=True)
            for tick in range(100):
                publisher.put(activation_payload(tick, tick, [0.1] * 4),
                              source_info=zenoh.SourceInfo(publisher.id, tick))
                if tick >= 10:
                    second.put(activation_payload(tick, tick, [1.0] * 4))
                    second.put(activation_payload(tick, tick, [1.0] * 4),
                               source_info=zenoh.SourceInfo(second.id, tick))
                time.sleep(0.01)
            samples = peer.collect_all(0.5)
        samples += peer.collect_all(0.5)
    stims = [decode(Stimulation, p) for t, p, _ in samples if t == "stim"]
    counters = [decode(StimulatorStatus, p) for t, p, _ in samples if t == "stimulator/status"][-1].counters
    assert counters["rejected_foreign_source"] == 180 and counters["accepted"] == 100
    assert max(getattr(s, m).level for s in stims for m in MUSCLES) == pytest.approx(0.1)
    assert {s.command_source for s in stims if s.cause == "activation"} == {f"test@{publisher.id.zid}:{publisher.id.eid}"}
