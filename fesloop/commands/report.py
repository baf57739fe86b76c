"""``fesloop report FILE.mcap|TRIAL.csv [--out DIR] [--controller CONFIG] [--pulses LOG.csv]``.

Writes ``report.json``, PNG figures (angles, errors, stimulation, latency; with a RehaStim 2
emulator's pulse log, the pulse trains per device channel; with ``--controller``, re-evaluated
activations) and ``session.html`` (all of it on one self-contained page) into DIR (default:
``<stem>-report/`` beside the file) and prints a short summary.
The pulse log is ``--pulses LOG.csv``, or for a recording the one beside it
(`fesloop.analysis.pulse_log.find_pulse_log`). See `fesloop.analysis.report` for what is
measured and how.
``--controller CONFIG`` (a session config: its ``[controller]`` and ``[reference]``) re-runs
that controller offline over the recorded joint states (`fesloop.analysis.reevaluation`).
"""

from __future__ import annotations

import argparse

__all__ = ["add_arguments", "run", "format_report"]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("file", help="session recording (MCAP) or trial (CSV)")
    parser.add_argument("--out", default=None, metavar="DIR",
                        help="directory for report.json and the figures (default: <stem>-report/ beside the file)")
    parser.add_argument("--controller", default=None, metavar="CONFIG",
                        help="session config whose [controller] is re-evaluated, open loop, on the recorded states")
    parser.add_argument("--pulses", default=None, metavar="LOG.csv",
                        help="a RehaStim 2 emulator's pulse log (default: <stem>.rehastim2.csv, or the "
                             "*.rehastim2.csv beside a recording that overlaps it)")


def run(args: argparse.Namespace) -> int:
    from fesloop.analysis.report import write_report

    from fesloop.progress import shown

    with shown("report"):
        report = write_report(args.file, args.out, controller_config=args.controller, pulse_log=args.pulses)
    print(format_report(report))
    return 0


def _number(value, unit: str, digits: int = 0) -> str:
    return "n/a" if value is None else f"{value:.{digits}f} {unit}"


def format_report(report: dict) -> str:
    lines = [f"report {report['name']} ({report['kind']}, {report['rate_hz']:g} Hz, {report['samples']} samples, "
             f"{report['duration_s']:.2f} s)"]
    if "tracking" in report:
        t = report["tracking"]
        lines.append(f"  tracking RMS: hip {_number(t['hip']['rms_deg'], 'deg', 2)}, knee "
                     f"{_number(t['knee']['rms_deg'], 'deg', 2)} (max: hip {_number(t['hip']['max_deg'], 'deg', 2)}, "
                     f"knee {_number(t['knee']['max_deg'], 'deg', 2)})")
    recorded = report["latency_us"]["recording"]
    if recorded is not None:
        lines.append(f"  latency state->stimulation (recording): p50 {_number(recorded['p50'], 'us')}, "
                     f"p99 {_number(recorded['p99'], 'us')}, max {_number(recorded['max'], 'us')}")
    period = report["tick_period_us"]
    if period["mean"] is not None:
        deviation = period["deviation"]
        lines.append(f"  tick period: mean {period['mean']:.0f} us (nominal {period['nominal']:.0f} us), "
                     f"|deviation| p99 {deviation['p99']:.0f} us, max {deviation['max']:.0f} us")
    counts = report["counts"]
    if counts["late"] is not None:
        lines.append(f"  late {counts['late']}, missed {counts['missed']}, rejected {counts['rejected']}")
    for muscle, stats in report["stimulation"].items():
        charge = "" if stats["charge_uC"] is None else f", charge {stats['charge_uC']:.1f} uC"
        lines.append(f"  {muscle}: above 0 for {stats['time_above_threshold_s']:.2f} s, mean level "
                     f"{stats['mean_level']:.3f}{charge}")
    for channel, stats in (report["device"]["channels"] if "device" in report else {}).items():
        lines.append(f"  device channel {channel}: {stats['pulse_trains']} pulse trains in "
                     f"{stats['updates']} updates, {stats['stops']} stops, max "
                     f"{_number(stats['current_ma']['max'], 'mA')}, {_number(stats['pulse_width_us']['max'], 'us')}, "
                     f"{_number(stats['charge_per_pulse_uC_max'], 'uC', 2)} a pulse")
    for event in report["events"]:
        if event["kind"] == "controller_swap":
            lines.append(f"  event {event['t_s']:.2f} s: controller {event['from']} -> {event['to']} "
                         f"({'accepted' if event['accepted'] else 'refused'})")
        else:
            lines.append(f"  event {event['t_s']:.2f} s: stimulator {event['state']}: {', '.join(event['faults'])}"
                         f"{' (after the session)' if event['after_session'] else ''}")
    if "reevaluation" in report:
        r = report["reevaluation"]
        diffs = ", ".join(f"{m} {'n/a' if v is None else f'{v:.3f}'}" for m, v in r["rms_difference"].items())
        lines.append(f"  re-evaluated {r['controller']} ({r['reference_source']}): RMS difference {diffs}")
    lines.append(f"  report: {report['json']}")
    lines.append(f"  figures: {', '.join(report['figures'].values())}")
    lines.append(f"  page: {report['page']} (open it in a browser)")
    return "\n".join(lines)
