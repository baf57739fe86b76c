"""Activation -> RehaStim 2 acknowledgement, against a bare round trip over the same pty.

    python benchmarks/bench_rehastim2.py [--round-trips 2000] [--repeats 3]

Starts `fesloop emulate rehastim2` (its own process, a real pseudo-terminal) and, interleaved
in the same run:

- ``bare``: a prebuilt StartChannelListMode frame written with os.write, then select/read until
  the answer's stop byte: the pty and the emulator, nothing of ours on the host side.
- ``activation``: what the stimulator node does per activation: the safety core's `apply`, the
  backend's quantisation, encoding and send (`Rehastim2Backend.deliver`), then `keep_alive`
  (poll) until the link has the answer.

Prints p50/p99/max (us) of each and the difference of the medians; and the load average.
"""

from __future__ import annotations

import argparse
import os
import select
import statistics
import time

from fesloop.msgs.types import Channel, Stimulation
from fesloop.leg.layout import MUSCLES
from fesloop.nodes import sciencemode2 as sm2
from fesloop.nodes.rehastim2_backend import Rehastim2Backend
from fesloop.nodes.stimulation import StimulatorCore, parse_stimulator_config


def percentile(values, q):
    values = sorted(values)
    return values[min(len(values) - 1, int(q * len(values)))]


def bare_round_trip(fd: int, frame: bytes) -> float:
    start = time.perf_counter()
    os.write(fd, frame)
    got = b""
    while not got.endswith(b"\x0f") or len(got) < 8:
        select.select([fd], [], [], 1.0)
        got += os.read(fd, 4096)
    return time.perf_counter() - start


def activation_round_trip(core, backend, tick: int) -> float:
    levels = [0.3 + 0.2 * ((tick + i) % 3) / 2 for i in range(4)]
    start = time.perf_counter()
    delivered = core.apply(levels, tick * 0.01)
    stimulation = Stimulation(seq=tick, stamp_ns=0, tick=tick, limited=delivered.limited, **{
        m: Channel(level=c.level, pulse_width_us=c.pulse_width_us, current_ma=c.current_ma, frequency_hz=c.frequency_hz)
        for m, c in zip(MUSCLES, delivered.channels)})
    backend.deliver(stimulation)
    while backend.link.busy:
        select.select([backend.link._fd], [], [], 1.0)
        backend.keep_alive()
    return time.perf_counter() - start


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--round-trips", type=int, default=2000)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    config = parse_stimulator_config({"backend": "rehastim2", "port": "emulator"})
    core = StimulatorCore(config)
    core.arm()
    backend = Rehastim2Backend(config)
    backend.open()
    backend.configure()
    fd = backend.link._fd   # the same pty: the bare frames interleave with the backend's
    frame = sm2.start_channel_list(1, [sm2.ChannelPulse(200, 30)] * 4)
    results = {"bare": [], "activation": []}
    try:
        for _ in range(args.repeats):
            for tick in range(1, args.round_trips + 1):
                results["bare"].append(bare_round_trip(fd, frame))
                results["activation"].append(activation_round_trip(core, backend, tick))
    finally:
        backend.stop()
        backend.close()
    for name, values in results.items():
        us = [v * 1e6 for v in values]
        print(f"{name:>10}: p50 {percentile(us, 0.5):7.0f} us  p99 {percentile(us, 0.99):7.0f} us  "
              f"max {max(us):7.0f} us  (n = {len(us)})")
    print(f"activation - bare (medians): {(statistics.median(results['activation']) - statistics.median(results['bare'])) * 1e6:.0f} us")
    print(f"load average: {' '.join(f'{x:.2f}' for x in os.getloadavg())}")


if __name__ == "__main__":
    main()
