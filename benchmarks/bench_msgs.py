"""Cost of fesloop.msgs encode and decode, against baselines measured in the same run.

    python benchmarks/bench_msgs.py [--rounds 15] [--number 5000] [--previous REV] [--json]

Headline: one JointState through `encode` then `decode` (every field checked both ways, a
frozen message object built), against
  - the previous codec (generated Python over orjson, before msgspec), loaded from git at
    --previous (default: the last commit that had it; skipped if git or orjson is missing),
  - stdlib json, no checks: the same dict through a compact json.JSONEncoder and json.loads
    (what parsing and printing alone cost in the standard library), and
  - stdlib json + jsonschema: the same, plus validating the decoded dict with a precompiled
    Draft202012Validator of the schema (skipped if jsonschema is not installed).
Then encode and decode of every message type, new and previous, with msgspec's bare encoder
and decoder (what our checks add: encode decodes what it wrote, decode compares the bytes with
the message's encoding to rule out a key given twice), and the ratio of decode to json.loads
of the same bytes.

The candidates run interleaved, round after round, so a busy machine slows them all alike.
Times are per call, in microseconds, on two clocks: this process's CPU time (the figure and
the ratios; other load on the machine barely moves it) and the wall clock (which it does).
"""

from __future__ import annotations

import argparse
import importlib
import json
import platform
import statistics
import subprocess
import sys
import tempfile
import time
import timeit
from pathlib import Path

import msgspec

from fesloop.msgs import (Activation, Channel, ControllerSwap, Diagnostics, EStop, Joint, JointReference, JointState,
                          PeriodStats, Reference, StimulatorStatus, Stimulation, decode, encode, json_schema)

_COMPACT = json.JSONEncoder(separators=(",", ":"))
PREVIOUS = "9f64ee95204cd078158717cc006f3db3513408d8"
"""The last commit with the hand-written codec (msgs/fields.py, codec.py over orjson)."""


def load_previous(rev: str):
    """The previous codec's (encode, decode, types module) from git at `rev`, or the reason they
    cannot be loaded. Its files go to a temporary package `previous_msgs`."""
    repo = Path(__file__).resolve().parent.parent
    package = Path(tempfile.mkdtemp(prefix="bench_msgs-")) / "previous_msgs"
    package.mkdir()
    (package / "__init__.py").write_text("")
    for name in ("fields", "types", "codec"):
        try:
            text = subprocess.run(["git", "show", f"{rev}:msgs/{name}.py"], cwd=repo, capture_output=True, text=True,
                                  check=True).stdout
        except (OSError, subprocess.CalledProcessError) as error:
            return f"git show {rev}:msgs/{name}.py failed ({error})"
        (package / f"{name}.py").write_text(text.replace("fesloop.msgs.", "previous_msgs."))
    sys.path.insert(0, str(package.parent))
    try:
        codec = importlib.import_module("previous_msgs.codec")
    except ImportError as error:  # orjson, which the previous codec parsed with
        return f"cannot import it: {error}"
    return codec.encode, codec.decode, importlib.import_module("previous_msgs.types")


def sample_messages() -> list:
    """One realistic message of every type."""
    t = 1_712_345_678_123_456_789
    ch = Channel(level=0.4321, pulse_width_us=250.0, current_ma=42.5, frequency_hz=40.0)
    return [
        JointState(seq=12345, stamp_ns=t, tick=12345, hip=Joint(angle=0.3141592653589793, velocity=-1.2345678),
                   knee=Joint(angle=0.7853981633974483, velocity=0.25)),
        Reference(seq=12345, stamp_ns=t, tick=12345,
                  hip=JointReference(angle=0.31, velocity=-1.2, acceleration=3.5),
                  knee=JointReference(angle=0.78, velocity=0.25, acceleration=-0.75)),
        Activation(seq=12345, stamp_ns=t, tick=12345, controller="pid", hip_flexor=0.123, hip_extensor=0.0,
                   knee_flexor=0.05, knee_extensor=0.987, internals={"p": 0.1, "i": 0.02, "d": -0.003}),
        Stimulation(seq=12345, stamp_ns=t, tick=12345, hip_flexor=ch, hip_extensor=ch, knee_flexor=ch,
                    knee_extensor=ch, limited=False),
        StimulatorStatus(seq=7, stamp_ns=t, state="stimulating", faults=(), counters={"clipped": 3, "watchdog": 0}),
        EStop(seq=1, stamp_ns=t, reason="operator button", source="console", reset=False),
        Diagnostics(seq=60, stamp_ns=t, node="controller",
                    period=PeriodStats(mean_us=1000.2, p50_us=999.8, p99_us=1350.0, max_us=4210.5),
                    late=2, missed=0, rejected=1, counters={"swaps": 1}),
        ControllerSwap(seq=2, stamp_ns=t, tick=5000, from_controller="pid", to_controller="pid+feedforward",
                       accepted=True, reason=""),
    ]


def measure(candidates: dict[str, str], env: dict, rounds: int, number: int) -> dict[str, dict[str, list[float]]]:
    """Per-call times (us) of each statement, one entry per round, the candidates interleaved.

    Two clocks: "cpu" (this process's CPU time, which other load on the machine barely
    touches) and "wall" (perf_counter, which it does)."""
    timers = {name: timeit.Timer(stmt, globals=env) for name, stmt in candidates.items()}
    times = {name: {"cpu": [], "wall": []} for name in candidates}
    for timer in timers.values():
        timer.timeit(max(1, number // 10))  # warm up
    for _ in range(rounds):
        for name, timer in timers.items():
            cpu = time.process_time()
            wall = timer.timeit(number)
            cpu = time.process_time() - cpu
            times[name]["cpu"].append(cpu / number * 1e6)
            times[name]["wall"].append(wall / number * 1e6)
    return times


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=15)
    parser.add_argument("--number", type=int, default=5000, help="calls per round")
    parser.add_argument("--previous", default=PREVIOUS, help="git revision of the previous codec")
    parser.add_argument("--json", action="store_true", help="print the figures as JSON")
    args = parser.parse_args(argv)

    previous = load_previous(args.previous)
    skipped = previous if isinstance(previous, str) else None
    messages = sample_messages()
    state = messages[0]
    data = encode(state)
    env = {"encode": encode, "decode": decode, "m": state, "d": json.loads(data), "b": data,
           "dumps": _COMPACT.encode, "loads": json.loads, "bare_encode": msgspec.json.Encoder().encode}
    headline = {"fesloop": "decode(JointState, encode(m))"}
    if not skipped:
        old_encode, old_decode, old_types = previous
        env |= {"old_encode": old_encode, "old_decode": old_decode, "old_JointState": old_types.JointState,
                "old_m": old_decode(old_types.JointState, data)}
        headline["previous codec"] = "old_decode(old_JointState, old_encode(old_m))"
    env["JointState"] = JointState
    headline["stdlib json"] = "loads(dumps(d).encode())"
    try:
        import jsonschema
    except ImportError:
        jsonschema = None
    if jsonschema is not None:
        env["check"] = jsonschema.Draft202012Validator(json_schema(JointState)).validate
        headline["json + jsonschema"] = "x = loads(dumps(d).encode()); check(x)"

    per_type = {}
    for i, msg in enumerate(messages):
        cls = type(msg)
        b = encode(msg)
        env |= {f"m{i}": msg, f"b{i}": b, f"T{i}": cls,
                f"bare_decode{i}": msgspec.json.Decoder(cls, strict=True).decode}
        per_type |= {f"{i}.encode": f"encode(m{i})", f"{i}.decode": f"decode(T{i}, b{i})",
                     f"{i}.bare_encode": f"bare_encode(m{i})", f"{i}.bare_decode": f"bare_decode{i}(b{i})",
                     f"{i}.loads": f"loads(b{i})"}
        if not skipped:
            old_cls = getattr(old_types, cls.__name__)
            env |= {f"old_m{i}": old_decode(old_cls, b), f"old_T{i}": old_cls}
            per_type |= {f"{i}.old_encode": f"old_encode(old_m{i})", f"{i}.old_decode": f"old_decode(old_T{i}, b{i})"}

    head = measure(headline, env, args.rounds, args.number)
    types = measure(per_type, env, max(5, args.rounds // 2), max(500, args.number // 2))
    med = {name: statistics.median(v["cpu"]) for name, v in head.items()}
    result = {
        "python": platform.python_version(),
        "msgspec": msgspec.__version__,
        "previous": None if skipped else args.previous,
        "previous_skipped": skipped,
        "rounds": args.rounds,
        "number": args.number,
        "jointstate_us": {name: {"cpu_median": med[name], "cpu_min": min(v["cpu"]),
                                 "wall_median": statistics.median(v["wall"]), "wall_min": min(v["wall"])}
                          for name, v in head.items()},
        "ratios": {f"fesloop / {name}": med["fesloop"] / med[name] for name in med if name != "fesloop"},
        "per_type_us": {},
    }
    for i, msg in enumerate(messages):
        row = {"bytes": len(env[f"b{i}"])}
        row |= {k.split(".", 1)[1]: statistics.median(v["cpu"]) for k, v in types.items() if k.startswith(f"{i}.")}
        row["decode / loads"] = row["decode"] / row["loads"]
        if not skipped:
            row["(enc+dec) / previous"] = (row["encode"] + row["decode"]) / (row["old_encode"] + row["old_decode"])
        result["per_type_us"][type(msg).__name__] = row

    if args.json:
        print(json.dumps(result, indent=2))
        return 0
    print(f"fesloop.msgs: encode + decode of a JointState ({len(data)} B), Python {result['python']}, msgspec "
          f"{result['msgspec']}, {args.rounds} interleaved rounds x {args.number} calls; us per call")
    if skipped:
        print(f"  (previous codec skipped: {skipped})")
    print(f"  {'':<20} {'CPU median':>11} {'CPU min':>9} {'wall median':>12} {'wall min':>9}")
    for name, r in result["jointstate_us"].items():
        ratio = "" if name == "fesloop" else f"   fesloop / this = {med['fesloop'] / med[name]:.2f}x"
        print(f"  {name:<20} {r['cpu_median']:11.2f} {r['cpu_min']:9.2f} {r['wall_median']:12.2f} {r['wall_min']:9.2f}"
              f"{ratio}")
    print(f"  -> {med['fesloop']:.2f} us CPU per encode + decode (median); ratios use CPU medians")
    print("per message type, CPU medians (us); bare = msgspec's encoder/decoder without our checks")
    columns = ["encode", "decode", "bare_encode", "bare_decode", "loads", "decode / loads"]
    if not skipped:
        columns[2:2] = ["old_encode", "old_decode"]
        columns.append("(enc+dec) / previous")
    print(f"  {'':<17} {'bytes':>5} " + " ".join(f"{c:>{max(8, len(c))}}" for c in columns))
    for name, r in result["per_type_us"].items():
        print(f"  {name:<17} {r['bytes']:5d} " + " ".join(f"{r[c]:{max(8, len(c))}.2f}" for c in columns))
    return 0


if __name__ == "__main__":
    sys.exit(main())
