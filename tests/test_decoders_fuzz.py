"""Property-based tests (hypothesis) of the decoders hostile input reaches, beside the message
decoder's own (tests/test_msgs.py, every message type): the ScienceMode 2 answer parser, the
CSV reader, config parsing, and the stimulator's command gate. Each either gives a valid
result or its one kind of error (FramingError, a one-line UserError naming the file and key),
never anything else; what it accepts is within its definition."""

from __future__ import annotations

import hmac
import json
import math
import os
import time

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from fesloop.errors import UserError
from fesloop.leg.csvfile import read_columns
from fesloop.msgs.types import Activation
from fesloop.nodes import sciencemode2 as sm2
from fesloop.nodes.command_gate import MALFORMED, REASONS, CommandGate
from fesloop.nodes.config import SessionTable
from fesloop.nodes.provenance import TAG_BYTES, authentic, tag
from fesloop.nodes.stimulation import StimulatorCore, channel_maxima, charge_uc, parse_stimulator_config
from fesloop.schema import parse
from bus_helpers import activation_payload

FUZZ = settings(max_examples=100, deadline=None, suppress_health_check=[HealthCheck.too_slow,
                                                                       HealthCheck.function_scoped_fixture])


# --- ScienceMode 2 answers --------------------------------------------------------------------
packets = st.builds(lambda n, c, d: sm2.encode(n, c, d), st.integers(0, 255).filter(lambda n: n not in sm2.STUFFED),
                    st.sampled_from([int(c) for c in sm2.Command]).filter(lambda c: c not in sm2.STUFFED),
                    st.binary(max_size=20))
noise = st.binary(max_size=30).map(lambda b: bytes(x for x in b if x != 0xF0))  # no start byte: ignored


@FUZZ
@given(st.lists(st.one_of(packets, st.binary(max_size=40)), max_size=8), st.data())
def test_any_byte_stream_gives_packets_or_framing_errors(parts, data):
    stream = b"".join(parts)
    decoder, packets_out = sm2.Decoder(), []
    at = 0
    while at < len(stream):  # fed in random chunks, as a serial port delivers them
        size = data.draw(st.integers(1, 16))
        try:
            packets_out += decoder.feed(stream[at:at + size])
        except sm2.FramingError as error:
            assert str(error)
        at += size
    for _ in range(len(stream) + 1):  # what an error left behind comes out on later feeds
        try:
            packets_out += decoder.feed(b"")
            break
        except sm2.FramingError:
            pass
    for packet in packets_out:
        assert isinstance(packet, sm2.Packet) and 0 <= packet.number <= 255 and isinstance(packet.data, bytes)


@FUZZ
@given(noise, packets, noise, st.integers(1, 8))
def test_a_packet_in_line_noise_is_found_whole(before, packet, after, chunk):
    decoder, found = sm2.Decoder(), []
    stream = before + packet + after
    for at in range(0, len(stream), chunk):
        found += decoder.feed(stream[at:at + chunk])
    assert len(found) == 1
    assert sm2.encode(found[0].number, int(found[0].command), found[0].data) == packet


# --- the CSV reader ---------------------------------------------------------------------------
cells = st.one_of(st.floats(allow_nan=True, allow_infinity=True).map(repr), st.text(max_size=6),
                  st.sampled_from(["", " ", "nan", "inf", "-1e999", "1e308", "0x10", "1_0", '"1"', "#"]))
csv_texts = st.builds(lambda header, rows: "\n".join([",".join(header)] + [",".join(r) for r in rows]),
                      st.lists(st.sampled_from(["time_s", "angle", "time_s ", "Time_s", "x", ""]), max_size=4),
                      st.lists(st.lists(cells, max_size=4), max_size=5))


@FUZZ
@given(st.one_of(csv_texts, st.binary(max_size=200)))
def test_any_csv_gives_finite_columns_or_one_line_naming_the_file(tmp_path, content):
    path = tmp_path / "input.csv"
    path.write_bytes(content if isinstance(content, bytes) else content.encode("utf-8", "surrogatepass"))
    try:
        columns = read_columns(path, ("time_s",), ("angle",))
    except UserError as error:
        text = str(error)
        assert text.startswith(str(path)) and "\n" not in text
        return
    assert set(columns) <= {"time_s", "angle"} and "time_s" in columns
    lengths = {len(columns[name]) for name in columns}
    assert len(lengths) == 1 and lengths.pop() > 0
    assert all(math.isfinite(v) for name in columns for v in columns[name])


# --- config parsing ---------------------------------------------------------------------------
scalars = st.one_of(st.none(), st.booleans(), st.integers(-10**20, 10**20), st.floats(), st.text(max_size=8))
values = st.recursive(scalars, lambda inner: st.one_of(st.lists(inner, max_size=3),
                                                        st.dictionaries(st.text(max_size=8), inner, max_size=3)),
                      max_leaves=8)
hostile_values = st.one_of(st.floats(-10, 1200), st.integers(-5, 1200), st.floats(), values)


@st.composite
def channel_tables(draw):
    """A consistent channel table, some of its keys left out (their defaults then apply) and
    now and then one key given a hostile value."""
    max_pw = draw(st.floats(100, 1000))
    threshold = draw(st.floats(0, max_pw * 0.9))
    saturation = draw(st.floats(threshold + 1, max_pw))
    max_current = draw(st.floats(1, 150))
    current = draw(st.floats(0.1, max_current))
    table = {"max_pulse_width_us": max_pw, "threshold_pulse_width_us": threshold,
             "saturation_pulse_width_us": saturation, "max_current_ma": max_current, "current_ma": current,
             "max_charge_uc": draw(st.floats(min(charge_uc(current, saturation), 150), 150)),
             "frequency_hz": draw(st.floats(1, 100)), "max_level": draw(st.floats(0.01, 1)),
             "max_rise_per_tick": draw(st.floats(0.01, 1)), "recruitment": draw(st.sampled_from(["linear", "sigmoid"])),
             "sigmoid_slope": draw(st.floats(0.1, 40)), "device_channel": draw(st.integers(1, 8))}
    table = {k: v for k, v in table.items() if draw(st.integers(0, 3))}  # a quarter of the keys left out
    if draw(st.integers(0, 3)) == 0:
        table[draw(st.sampled_from(sorted(table) or ["current_ma"]))] = draw(hostile_values)
    return table


session_tables = st.fixed_dictionaries({}, optional={
    "name": values, "mode": st.one_of(st.sampled_from(["lockstep", "realtime"]), values),
    "rate_hz": st.one_of(st.floats(), values), "duration_s": st.one_of(st.floats(), values),
    "stimulator": st.fixed_dictionaries({}, optional={
        "watchdog_ms": st.one_of(st.floats(), values), "backend": st.sampled_from(["sim", "rehastim2", "x"]),
        "channels": st.dictionaries(st.sampled_from(["hip_flexor", "knee_extensor", "elbow"]), channel_tables(),
                                    max_size=2)}),
    "zenoh": values, "recorder": values, "plant": values, "bogus": values})


def _one_line(error: UserError, source: str) -> None:
    text = str(error)
    assert text.startswith(source) and "\n" not in text and "Traceback" not in text


@FUZZ
@given(session_tables)
def test_any_session_table_parses_or_is_one_line_naming_the_key(table):
    try:
        parse(SessionTable, table, source="session.toml")
    except UserError as error:
        _one_line(error, "session.toml")


@FUZZ
@given(st.dictionaries(st.sampled_from(["hip_flexor", "hip_extensor", "knee_flexor", "knee_extensor"]),
                       channel_tables(), max_size=4), st.one_of(st.floats(0.5, 5000), values))
def test_an_accepted_stimulator_config_keeps_every_channel_within_its_limits(channels, watchdog_ms):
    try:
        config = parse_stimulator_config({"channels": channels, "watchdog_ms": watchdog_ms}, source="s.toml")
    except UserError as error:
        _one_line(error, "s.toml")
        return
    core = StimulatorCore(config)
    core.arm()
    steps = math.ceil(1.0 / min(c.max_rise_per_tick for c in config.channels)) + 1
    for _ in range(steps):  # up the rise limit to the top
        out = core.apply([1.0] * 4, 0.0)
    for channel, delivered, most in zip(config.channels, out.channels, channel_maxima(config)):
        assert charge_uc(channel.current_ma, channel.saturation_pulse_width_us) <= channel.max_charge_uc * (1 + 1e-9)
        assert delivered.current_ma <= channel.max_current_ma
        assert delivered.pulse_width_us <= channel.max_pulse_width_us
        assert charge_uc(delivered.current_ma, delivered.pulse_width_us) <= channel.max_charge_uc * (1 + 1e-9)
        assert delivered.pulse_width_us == pytest.approx(most.pulse_width_us)  # the stated maximum is reached
        assert most.charge_uc <= channel.max_charge_uc * (1 + 1e-9)


# --- the command gate -------------------------------------------------------------------------
KEY = os.urandom(32)
commands = st.builds(lambda seq, tick, levels: activation_payload(seq, tick, levels),
                     st.integers(0, 50), st.integers(0, 50), st.lists(st.floats(0, 1), min_size=4, max_size=4))


@FUZZ
@given(st.lists(st.tuples(st.one_of(commands, st.binary(max_size=60)), st.sampled_from(["sign", "forge", "none"]),
                          st.sampled_from(["", "a:1", "b:2"]), st.booleans()), max_size=40))
def test_the_gate_hands_on_only_signed_commands_in_order_and_counts_the_rest(arrivals):
    gate = CommandGate(KEY, max_tick_jump=5)
    handed, last = 0, None
    for payload, signing, source, following in arrivals:
        attachment = {"sign": tag(KEY, payload), "forge": tag(b"other", payload), "none": None}[signing]
        out = gate.admit(payload, attachment, source, following)
        if out is None:
            continue
        handed += 1
        assert signing == "sign"
        if out is MALFORMED:
            continue
        assert isinstance(out, Activation)
        if following and last is not None:
            assert source == last[0] and out.seq > last[1] and last[2] <= out.tick <= last[2] + 5
        elif last is not None:
            assert out.tick > last[2]
        last = (source, out.seq, out.tick)
    counts = gate.counters
    assert counts["received"] == len(arrivals)
    assert counts["received"] == handed + sum(counts[f"rejected_{r}"] for r in REASONS) - counts["rejected_malformed"]
    assert counts["rejected_unauthenticated"] == sum(s != "sign" for _, s, _, _ in arrivals)


def test_in_realtime_a_command_older_than_the_watchdog_is_no_command_for_now():
    """A stimulator that stalled (frozen less than Zenoh's lease, starved) finds its queue full of
    the controller's commands up to the stall's length old: the gate refuses those older than
    its max_age_s (the watchdog, in realtime) and takes the fresh one after them."""
    gate = CommandGate(KEY, max_age_s=0.1)
    now_ns = time.time_ns()
    backlog = []
    for seq, age_s in enumerate((0.8, 0.5, 0.15, 0.05)):  # oldest first, as they queued
        body = json.loads(activation_payload(seq, seq, [0.5] * 4))
        body["stamp_ns"] = now_ns - int(age_s * 1e9)
        backlog.append(json.dumps(body).encode())
    taken = [gate.admit(payload, tag(KEY, payload), "pid@a:1", following=True, now_ns=now_ns) for payload in backlog]
    assert [a is not None for a in taken] == [False, False, False, True]
    assert gate.counters["rejected_stale_age"] == 3 and taken[-1].seq == 3
    # without a clock to compare with (lockstep, offline), age is not judged
    assert CommandGate(KEY, max_age_s=0.1).admit(backlog[0], tag(KEY, backlog[0]), "pid@a:1", True) is not None


@settings(max_examples=300, deadline=None)
@given(key=st.binary(min_size=1, max_size=200), payload=st.binary(max_size=2000))
def test_the_tag_is_the_standard_hmac_sha256_for_any_key_and_payload(key, payload):
    """provenance computes HMAC-SHA256 from the key's pads hashed once: it must be the standard
    library's HMAC, keys longer than SHA-256's block (hashed first) included."""
    expected = hmac.digest(key, payload, "sha256")[:TAG_BYTES]
    assert tag(key, payload) == expected
    assert authentic(key, payload, expected)
    assert not authentic(key, payload + b"x", expected) and not authentic(key + b"x", payload, expected)
