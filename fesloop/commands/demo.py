"""``fesloop demo``: the shipped 10 s session, recorded, with a figure.

Runs ``configs/demo.toml`` (the default subject, PID + feedforward control, the knee flexed from
rest to 50 deg and back, twice) on loopback Zenoh, records it under ``recordings/``, draws
reference against measured angles and the stimulation into a PNG beside the recording, and says
in words what the numbers and the figure show.
"""

from __future__ import annotations

import argparse
from pathlib import Path


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--config", default=None, help="session config to run instead of the shipped demo")
    parser.add_argument("--json", help="also write the summary as JSON to this path")


def demo_config_path() -> Path:
    from importlib.resources import files

    return Path(str(files("fesloop.configs").joinpath("demo.toml")))


def run(args: argparse.Namespace) -> int:
    from fesloop.analysis.figures import plot_session
    from fesloop.analysis.recording import read_session
    from fesloop.commands.run import exit_status, run_session

    from fesloop.nodes.config import load_session

    config = args.config or demo_config_path()
    summary = run_session(config, json_path=args.json)
    recording = Path(summary["recording"])
    figure = plot_session(read_session(recording), recording.with_suffix(".png"))
    print(f"  figure: {figure}")
    print(what_you_see(load_session(config), summary, figure))
    return exit_status(summary)


def what_you_see(config, summary: dict, figure: Path) -> str:
    """The demo's summary in words: what ran, what the numbers mean, what the figure draws."""
    knee = config.reference_table.get("knee", {})
    movement = (f"its reference goes from {knee['min_deg']:g} to {knee['max_deg']:g} deg of flexion and back "
                f"every {1 / knee['frequency_hz']:g} s" if knee.get("type") == "sine"
                else "it follows the configured reference")
    rms = summary["rms_deg"]
    return "\n".join([
        "what you are looking at:",
        f"  a simulated leg (subject {Path(config.model).name}): the thigh hangs from a fixed hip, and four",
        "  stimulated muscles (hip and knee flexor and extensor) are all that move it. The knee starts at rest;",
        f"  for {config.duration_s:g} s {movement}.",
        f"  {config.rate_hz:g} times a second the controller ({config.controller.get('type', 'pid')}) turned the "
        "reference and the measured",
        "  angles into stimulation levels, the stimulator limited them, and the plant integrated the leg's answer.",
        f"  Tracking RMS is how far the measured angles stayed from their references: hip {rms['hip']:.2f} deg, "
        f"knee {rms['knee']:.2f} deg.",
        f"  The figure {figure.name} draws reference (dashed) against measured angles, and below them each",
        "  muscle's stimulation level.",
    ])
