"""What a killed recorder loses: the time between its last readable message and the SIGKILL,
at the default ``flush_s`` against a baseline measured in the same run.

    python benchmarks/bench_recorder_loss.py [--kills 6] [--flush 0.5] [--baseline 1.0] [--json]

Each kill: a recorder process (``python -m fesloop.nodes.recorder``) connects to this
process's Zenoh session, which publishes joint states at 500 Hz (as a plant would); at a
random moment 0.7-1.7 s after the first message, SIGKILL. The file is read back
(`read_session`, the linear scan of a file without a summary) and the loss is the kill time
less the receive time of the last joint state in it. Then `recover_recording` rewrites the
file and the count kept is compared with the scan's. The two flush periods alternate, kill
after kill, so a busy machine slows both alike. Prints p50 and max loss of each and their
ratio (default / baseline), and the load average. Exit 0 (figures only).
"""

from __future__ import annotations

import argparse
import json
import os
import random
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

RATE_HZ = 500


def one_kill(directory: Path, flush_s: float, delay_s: float) -> dict:
    import zenoh

    from fesloop.analysis.recording import read_session
    from fesloop.analysis.recovery import recover_recording
    from fesloop.msgs import Joint, JointState, encode
    from fesloop.nodes.bus import ZenohSettings, free_port, zenoh_config

    port = free_port()
    config = directory / f"loss-{flush_s:g}-{time.time_ns()}.toml"
    config.write_text(f'name = "loss"\nrate_hz = {RATE_HZ}\nmode = "realtime"\nduration_s = 10.0\n'
                      f'[recorder]\ndirectory = "{directory}"\nflush_s = {flush_s}\n'
                      f'[zenoh]\nconnect = ["tcp/127.0.0.1:{port}"]\n')
    with zenoh.open(zenoh_config(ZenohSettings(listen=(f"tcp/127.0.0.1:{port}",), gossip=False))) as hub:
        child = subprocess.Popen([sys.executable, "-m", "fesloop.nodes.recorder", "--config", str(config)],
                                 stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
        try:
            path = Path(child.stdout.readline().removeprefix("recording to: ").strip())
            while not any(r.ok for r in hub.liveliness().get("leg/@node/recorder", timeout=0.5)):
                if child.poll() is not None:
                    raise RuntimeError("the recorder exited")
            publisher = hub.declare_publisher("leg/joint_state")
            start = time.monotonic()
            kill_at = start + delay_s
            seq = 0
            while time.monotonic() < kill_at:
                state = JointState(seq=seq, stamp_ns=time.time_ns(), tick=seq, hip=Joint(angle=0.1, velocity=0.0),
                                   knee=Joint(angle=0.2, velocity=0.0))
                publisher.put(encode(state))
                seq += 1
                time.sleep(max(0.0, start + seq / RATE_HZ - time.monotonic()))
            kill_ns = time.time_ns()
            child.send_signal(signal.SIGKILL)
            child.wait(timeout=10)
            publisher.undeclare()
        finally:
            if child.poll() is None:
                child.kill()
                child.wait()
    states = read_session(path).topic("joint_state")
    loss_s = (kill_ns - states[-1].log_time_ns) / 1e9 if states else delay_s
    recovery = recover_recording(path)
    return {"flush_s": flush_s, "sent": seq, "readable": len(states), "loss_s": loss_s,
            "recovered": recovery.per_topic.get("leg/joint_state", 0)}


def percentile(values, q):
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, int(q * len(ordered)))]


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--kills", type=int, default=6, help="kills per flush period")
    parser.add_argument("--flush", type=float, default=0.5, help="flush_s measured (the default)")
    parser.add_argument("--baseline", type=float, default=1.0, help="flush_s of the baseline (the old default)")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)
    rng = random.Random(12)
    runs = []
    with tempfile.TemporaryDirectory() as directory:
        for _ in range(args.kills):
            for flush_s in (args.flush, args.baseline):
                runs.append(one_kill(Path(directory), flush_s, rng.uniform(0.7, 1.7)))
    figures = {}
    for flush_s in (args.flush, args.baseline):
        losses = [r["loss_s"] for r in runs if r["flush_s"] == flush_s]
        figures[flush_s] = {"p50_s": percentile(losses, 0.5), "max_s": max(losses)}
    mismatched = [r for r in runs if r["recovered"] != r["readable"]]
    result = {"load_average": os.getloadavg(), "runs": runs,
              "figures": {str(k): v for k, v in figures.items()},
              "ratio_p50": figures[args.flush]["p50_s"] / figures[args.baseline]["p50_s"],
              "ratio_max": figures[args.flush]["max_s"] / figures[args.baseline]["max_s"],
              "recover_mismatches": len(mismatched)}
    if args.json:
        print(json.dumps(result, indent=2))
        return 0
    print(f"load average {result['load_average'][0]:.1f}; {args.kills} kills each, joint states at {RATE_HZ} Hz")
    for flush_s, figure in figures.items():
        print(f"  flush_s {flush_s:g}: lost p50 {figure['p50_s'] * 1e3:.0f} ms, max {figure['max_s'] * 1e3:.0f} ms")
    print(f"  ratio {args.flush:g} s / {args.baseline:g} s: p50 {result['ratio_p50']:.2f}, "
          f"max {result['ratio_max']:.2f}")
    print(f"  fesloop recover kept exactly what the scan read in {len(runs) - len(mismatched)} of {len(runs)} files")
    return 0


if __name__ == "__main__":
    sys.exit(main())
