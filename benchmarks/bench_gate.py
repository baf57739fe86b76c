"""What the stimulator's command gate costs per activation, against a plain decode measured in
the same run.

    python benchmarks/bench_gate.py [--rounds 7] [--number 20000]

Per activation, in this process's CPU time (us): `decode(Activation, payload)` (the baseline:
what the stimulator did before the gate), the gate with a session key (HMAC-SHA256 check +
decode + seq/tick checks: the launched session's case), the gate without a key, the gate
refusing an unsigned payload and one with a forged tag (what each of an intruder's messages
costs), and signing one
activation (the controller's side). Candidates interleaved round after round; the median.
"""

from __future__ import annotations

import argparse
import os
import statistics
import time

from fesloop.msgs.codec import decode, encode
from fesloop.msgs.types import Activation
from fesloop.nodes.command_gate import CommandGate
from fesloop.nodes.provenance import tag


def payloads(count: int) -> list[bytes]:
    return [encode(Activation(seq=i, stamp_ns=1_700_000_000_000_000_000 + i, tick=i, controller="pid",
                              hip_flexor=0.1, hip_extensor=0.0, knee_flexor=0.05, knee_extensor=0.4,
                              internals={"p": 0.1, "i": 0.02, "d": -0.01})) for i in range(count)]


def per_call_us(run, count: int) -> float:
    start = time.process_time()
    run()
    return (time.process_time() - start) / count * 1e6


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=7)
    parser.add_argument("--number", type=int, default=20_000)
    args = parser.parse_args()
    key = os.urandom(32)
    data = payloads(args.number)
    tags = [tag(key, p) for p in data]

    def gate_with_key():
        gate = CommandGate(key)
        for payload, attachment in zip(data, tags):
            gate.admit(payload, attachment, "zid:6", True)

    def gate_without_key():
        gate = CommandGate(None)
        for payload in data:
            gate.admit(payload, None, "zid:6", True)

    def gate_refusing():
        gate = CommandGate(key)
        for payload in data:
            gate.admit(payload, None, "", True)

    def gate_refusing_forged():
        gate = CommandGate(key)
        for payload in data:
            gate.admit(payload, b"0123456789abcdef", "", True)

    candidates = {
        "decode (baseline)": lambda: [decode(Activation, p) for p in data],
        "gate, session key": gate_with_key,
        "gate, no key": gate_without_key,
        "gate refusing unsigned": gate_refusing,
        "gate refusing a forged tag": gate_refusing_forged,
        "sign (controller)": lambda: [tag(key, p) for p in data],
    }
    times = {name: [] for name in candidates}
    for _ in range(args.rounds):
        for name, run in candidates.items():
            times[name].append(per_call_us(run, args.number))
    baseline = statistics.median(times["decode (baseline)"])
    for name, values in times.items():
        median = statistics.median(values)
        print(f"{name:28s} {median:6.2f} us  ({median / baseline:.2f}x decode)")


if __name__ == "__main__":
    main()
