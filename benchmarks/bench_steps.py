"""CPU time of a tick's work in one process: the three steps, the codec, the runtime's publishing.

    python benchmarks/bench_steps.py [--repeats 15] [--ticks 400] [--only TEXT] [--json PATH]

What a lockstep tick costs besides the bus, part by part, each against a trivial baseline
measured in the same run (one bare msgspec encode + decode of a JointState, no checks):

- the steps (`fesloop.nodes.steps`): `PlantStep.update` (the leg's integration over one
  period and the goniometer), `ControllerStep.update` for pid (bench_loop.py's session),
  feedforward (configs/feedforward.toml) and pid+feedforward (configs/pid_feedforward.toml),
  `StimulatorStep.update` (the safety core and the stimulation message);
- `fesloop.msgs` encode and decode of the messages a tick moves (JointState, Activation,
  Reference, Stimulation);
- the runtime (`fesloop.nodes.node.Outlet.publish` with a put that does nothing: seq, stamp,
  encode), per message and the runtime's own share beyond `encode`;
- a whole tick as the three nodes do it, minus the bus: decode the joint state, the controller,
  publish activation and reference, decode the activation, the stimulator, publish the
  stimulation, decode it, the plant, publish the next joint state.

Each step is fed the inputs of the closed loop recorded beforehand (`run_offline`'s order), so
it computes exactly what it computes in a session. The cases run interleaved, block after
block of --ticks calls, so a busy machine slows them all alike; a figure is the median over
--repeats blocks of this process's CPU time (time.process_time_ns) per call, in us.

Measured here (2 shared cores at load 5-6, interleaved with main's code in the same minutes;
us per call, before -> after the float hot paths of this commit's series): a whole tick minus
the bus 126.5 -> 95.2 (82x -> 74x the baseline of 1.5 / 1.3 us); ControllerStep pid 29.1 ->
17.7, feedforward 48.1 -> 45.3, pid+feedforward 74.4 -> 61.2; StimulatorStep 16.1 -> 11.4;
PlantStep 17.2 -> 16.0 (of which the compiled integration about 3); the codec unchanged
(encode + decode of a tick's four messages about 19, Outlet's own work beyond encode about
0.5 a message). bench_loop.py's nodes spend 650-900 us of CPU a lockstep tick: the steps and
the codec are about an eighth of it; the rest is the runtime and Zenoh around each hop.
"""

from __future__ import annotations

import argparse
import gc
import json
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

import msgspec

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_loop import write_config  # noqa: E402 - the benchmarks folder is no package
from fesloop.msgs.codec import decode, encode  # noqa: E402
from fesloop.msgs.types import Activation, JointState, Reference, Stimulation  # noqa: E402
from fesloop.nodes.config import SessionConfig, load_session  # noqa: E402
from fesloop.nodes.node import Outlet, stamped  # noqa: E402
from fesloop.nodes.steps import ControllerStep, PlantStep, StimulatorStep  # noqa: E402

CONTROLLERS = {"pid": None, "feedforward": REPO / "configs" / "feedforward.toml",
               "pid+feedforward": REPO / "configs" / "pid_feedforward.toml"}
"""The controller cases: their session configs (None: bench_loop.py's pid session)."""


def closed_loop(config: SessionConfig, ticks: int) -> tuple[list, list, list, list]:
    """The joint states, activations, references and stimulations of `ticks` ticks of the
    closed loop, in `run_offline`'s order: what each step is handed in a session."""
    plant, controller, stimulator = PlantStep(config), ControllerStep(config), StimulatorStep(config)
    stimulator.activate()
    states, activations, references, stimulations = [plant.start()], [], [], []
    for tick in range(ticks):
        activation, reference = controller.update(states[-1])
        stimulation, _ = stimulator.update(activation, tick * config.period_s)
        activations.append(activation)
        references.append(reference)
        stimulations.append(stimulation)
        states.append(plant.update(stimulation))
    return states[:ticks], activations, references, stimulations


def cases(configs: dict[str, SessionConfig], ticks: int) -> dict:
    """name -> a function that runs call number i, for i from 0 to `ticks` - 1."""
    states, activations, references, stimulations = closed_loop(configs["pid"], ticks)
    period_s = configs["pid"].period_s
    bare_encode, bare_decoder = msgspec.json.encode, msgspec.json.Decoder(JointState)
    out = {"baseline: bare msgspec encode + decode of a JointState":
           lambda i: bare_decoder.decode(bare_encode(states[i]))}

    plant = PlantStep(configs["pid"])
    out["PlantStep.update"] = lambda i: plant.update(stimulations[i])
    for name, config in configs.items():
        controller = ControllerStep(config)
        inputs = states if name == "pid" else closed_loop(config, ticks)[0]
        out[f"ControllerStep.update, {name}"] = lambda i, c=controller, s=inputs: c.update(s[i])
    stimulator = StimulatorStep(configs["pid"])
    stimulator.activate()
    out["StimulatorStep.update"] = lambda i: stimulator.update(activations[i], i * period_s)

    for cls, messages in ((JointState, states), (Activation, activations), (Reference, references),
                          (Stimulation, stimulations)):
        payloads = [encode(message) for message in messages]
        out[f"encode {cls.__name__}"] = lambda i, m=messages: encode(m[i])
        out[f"decode {cls.__name__}"] = lambda i, c=cls, p=payloads: decode(c, p[i])
    outlet = Outlet(lambda topic, payload: None)
    out["Outlet.publish JointState"] = lambda i: outlet.publish(states[i])
    out["Outlet.publish Activation"] = lambda i: outlet.publish(activations[i])
    out["stamped (seq, stamp_ns) JointState"] = lambda i: stamped(states[i], i, time.time_ns())
    out["stamped (seq, stamp_ns) Activation"] = lambda i: stamped(activations[i], i, time.time_ns())
    out["a whole tick, minus the bus"] = whole_tick(configs["pid"])
    return out


def whole_tick(config: SessionConfig):
    """One tick as the three nodes do it (each with its own Outlet), the bus left out."""
    plant, controller, stimulator = PlantStep(config), ControllerStep(config), StimulatorStep(config)
    stimulator.activate()
    sent = {}
    outlets = [Outlet(lambda topic, payload: sent.__setitem__(topic, payload)) for _ in range(3)]
    outlets[0].publish(plant.start())

    def tick(i: int) -> None:
        activation, reference = controller.update(decode(JointState, sent["joint_state"]))
        outlets[1].publish(activation)
        outlets[1].publish(reference)
        stimulation, _ = stimulator.update(decode(Activation, sent["activation"]), i * config.period_s)
        outlets[2].publish(stimulation)
        plant.hold(decode(Stimulation, sent["stim"]))
        outlets[0].publish(plant.update(None))
    return tick


def measure(runs: dict, repeats: int, ticks: int) -> dict[str, float]:
    """Median over `repeats` interleaved blocks of `ticks` calls: CPU us per call."""
    samples: dict[str, list[float]] = {name: [] for name in runs}
    for block in range(repeats + 1):  # block 0 warms up
        for name, run in runs.items():
            first = block * ticks
            started = time.process_time_ns()
            for i in range(first, first + ticks):
                run(i)
            elapsed = time.process_time_ns() - started
            if block:
                samples[name].append(elapsed / ticks / 1e3)
    return {name: statistics.median(values) for name, values in samples.items()}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=15, help="blocks per case (the median is taken)")
    parser.add_argument("--ticks", type=int, default=400, help="calls per block")
    parser.add_argument("--only", help="only the cases whose name contains this (and the baseline)")
    parser.add_argument("--json", type=Path, help="also write the figures (us per call) here")
    args = parser.parse_args()
    total = (args.repeats + 1) * args.ticks
    with tempfile.TemporaryDirectory(prefix="bench-steps-") as tmp:
        pid = write_config(Path(tmp), "pid", "lockstep", 100, total / 100, 0, recorder=False)
        configs = {name: load_session(path if path else pid) for name, path in CONTROLLERS.items()}
    runs = cases(configs, total)
    baseline_name = next(iter(runs))
    runs = {name: run for name, run in runs.items() if name == baseline_name or not args.only or args.only in name}
    gc.collect()
    gc.freeze()  # as the nodes do (fesloop.nodes.lifecycle.freeze_startup_heap)
    figures = measure(runs, args.repeats, args.ticks)
    baseline = next(iter(figures.values()))
    one, five, _ = os.getloadavg()
    print(f"CPU per call, median of {args.repeats} interleaved blocks of {args.ticks}; load {one:.2f} (5 min {five:.2f})")
    width = max(len(name) for name in figures)
    for name, us in figures.items():
        print(f"  {name:<{width}}  {us:7.2f} us  {us / baseline:6.1f}x baseline")
    for kind in ("JointState", "Activation"):
        if f"Outlet.publish {kind}" in figures and f"encode {kind}" in figures:
            print(f"  the Outlet's own work beyond encode, {kind}: "
                  f"{figures[f'Outlet.publish {kind}'] - figures[f'encode {kind}']:.2f} us")
    if args.json:
        args.json.write_text(json.dumps(figures, indent=1), encoding="utf-8")
    return 0


if __name__ == "__main__":
    sys.exit(main())
