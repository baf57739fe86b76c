"""The session page: one self-contained HTML file a person opens, beside ``report.json``.

`write_page(report, out_dir)` writes ``session.html``: the report's summary, latency,
stimulation per channel, the device's pulse trains, the controller's swaps and the stimulator's
faults as tables, and every figure of the report inline (PNG as a ``data:`` URI), so the page
loads from a USB stick or an e-mail with no network, no other file and no script.
"""

from __future__ import annotations

import base64
import re
from html import escape
from pathlib import Path

__all__ = ["PAGE_NAME", "write_page", "page_html"]

PAGE_NAME = "session.html"
_NUMBER = re.compile(r"-?\d")  # a cell that starts with a number is right-aligned

_STYLE = """
body { font: 15px/1.45 system-ui, sans-serif; margin: 2em auto; max-width: 70em; padding: 0 1em; color: #222; }
h1 { font-size: 1.5em; margin-bottom: 0.2em; } h2 { font-size: 1.15em; margin-top: 1.6em; }
.meta { color: #555; margin-top: 0; }
table { border-collapse: collapse; margin: 0.5em 0; }
th, td { border: 1px solid #ccc; padding: 0.25em 0.7em; text-align: left; }
td.num { text-align: right; font-variant-numeric: tabular-nums; }
thead th { background: #f0f0f0; }
figure { margin: 1em 0; } figure img { max-width: 100%; border: 1px solid #ddd; }
figcaption { color: #555; font-size: 0.9em; }
.none { color: #777; }
"""


def _number(value, digits: int = 0, unit: str = "") -> str:
    if value is None:
        return "n/a"
    text = f"{value:.{digits}f}" if isinstance(value, float) else str(value)
    return f"{text} {unit}".strip()


def _cell(text: str) -> str:
    return f'<td class="num">{escape(text)}</td>' if _NUMBER.match(text) else f"<td>{escape(text)}</td>"


def _table(header: list[str] | None, rows: list[list[str]]) -> str:
    """Numbers right-aligned, words left; no header row for a two-column key/value table."""
    if not rows:
        return '<p class="none">none</p>'
    head = "" if header is None else "<thead><tr>" + "".join(f"<th>{escape(h)}</th>" for h in header) + "</tr></thead>"
    body = "".join("<tr>" + "".join(_cell(cell) for cell in row) + "</tr>" for row in rows)
    return f"<table>{head}<tbody>{body}</tbody></table>"


def _summary_rows(report: dict) -> list[list[str]]:
    rows = [["mode", f"{report['kind']}, {report.get('mode') or 'n/a'}"],
            ["rate", _number(report["rate_hz"], 0, "Hz")],
            ["samples", str(report["samples"])],
            ["duration", _number(report["duration_s"], 2, "s")]]
    for joint in ("hip", "knee"):
        if "tracking" in report:
            t = report["tracking"][joint]
            rows.append([f"{joint} tracking RMS (max)",
                         f"{_number(t['rms_deg'], 2, 'deg')} ({_number(t['max_deg'], 2, 'deg')})"])
    counts = report["counts"]
    if counts["late"] is not None:
        rows.append(["late / missed / rejected", f"{counts['late']} / {counts['missed']} / {counts['rejected']}"])
    period = report["tick_period_us"]
    if period.get("mean") is not None:
        rows.append(["tick period mean (nominal)",
                     f"{_number(period['mean'], 0, 'us')} ({_number(period['nominal'], 0, 'us')})"])
        rows.append(["tick period |deviation| p99 (max)",
                     f"{_number(period['deviation']['p99'], 0, 'us')} ({_number(period['deviation']['max'], 0, 'us')})"])
    return rows


def _latency_rows(report: dict) -> list[list[str]]:
    rows = []
    for where, stats in report["latency_us"].items():
        if stats is not None:
            rows.append([f"state to stimulation ({where})", _number(stats.get("p50"), 0), _number(stats.get("p99"), 0),
                         _number(stats.get("max"), 0), _number(stats.get("count"), 0)])
    return rows


def _stimulation_rows(report: dict) -> list[list[str]]:
    return [[muscle, _number(s["time_above_threshold_s"], 2), _number(s["mean_level"], 3), _number(s["max_level"], 3),
             _number(s["charge_uC"], 1)] for muscle, s in report["stimulation"].items()]


def _device_rows(report: dict) -> list[list[str]]:
    channels = report["device"]["channels"] if "device" in report else {}
    return [[str(channel), str(s["pulse_trains"]), str(s["updates"]), str(s["stops"]),
             _number(s["current_ma"]["max"], 0), _number(s["pulse_width_us"]["max"], 0),
             _number(s["charge_per_pulse_uC_max"], 2)] for channel, s in channels.items()]


def _event_rows(report: dict) -> list[list[str]]:
    rows = []
    for event in report["events"]:
        if event["kind"] == "controller_swap":
            what = (f"controller {event['from']} -> {event['to']}: "
                    f"{'accepted' if event['accepted'] else 'refused'}")
            if event.get("reason"):
                what += f" ({event['reason']})"
        else:
            what = f"stimulator {event['state']}: {', '.join(event['faults']) or 'fault'}"
            if event["after_session"]:
                what += " (after the session)"
        rows.append([_number(event["t_s"], 2, "s"), event["kind"].replace("_", " "), what])
    return rows


def _figure(name: str, path: Path) -> str:
    data = base64.b64encode(Path(path).read_bytes()).decode("ascii")
    return (f'<figure><img alt="{escape(name)}" src="data:image/png;base64,{data}">'
            f"<figcaption>{escape(name)}</figcaption></figure>")


def page_html(report: dict) -> str:
    """The page for `report` (as `fesloop.analysis.report.session_report` makes it, with its
    ``figures``: name -> PNG path, read now and inlined)."""
    sections = [
        ("Summary", _table(None, _summary_rows(report))),
        ("Latency (us)", _table(["", "p50", "p99", "max", "count"], _latency_rows(report))),
        ("Stimulation per channel", _table(["channel", "above 0 (s)", "mean level", "max level", "charge (uC)"],
                                           _stimulation_rows(report))),
    ]
    if "device" in report:
        sections.append(("Device channels (pulse log)",
                         _table(["channel", "pulse trains", "updates", "stops", "max mA", "max us", "max uC a pulse"],
                                _device_rows(report))))
    sections.append(("Controller swaps and stimulator faults", _table(["time", "event", "what"], _event_rows(report))))
    if "reevaluation" in report:
        r = report["reevaluation"]
        sections.append((f"Re-evaluated controller: {r['controller']}",
                         _table(["channel", "RMS difference"],
                                [[m, _number(v, 3)] for m, v in r["rms_difference"].items()])))
    sections.append(("Figures", "".join(_figure(name, path) for name, path in report.get("figures", {}).items())))
    body = "".join(f"<h2>{escape(title)}</h2>{content}" for title, content in sections)
    title = f"fesloop session {report['name']}"
    return (f'<!DOCTYPE html><html lang="en"><head><meta charset="utf-8"><title>{escape(title)}</title>'
            f'<meta name="viewport" content="width=device-width, initial-scale=1"><style>{_STYLE}</style></head>'
            f'<body><h1>{escape(title)}</h1><p class="meta">{escape(report["source"])}</p>{body}</body></html>\n')


def write_page(report: dict, out_dir: str | Path) -> Path:
    """``session.html`` in `out_dir`, written whole (a temporary file renamed over it)."""
    path = Path(out_dir) / PAGE_NAME
    partial = path.with_name(path.name + ".partial")
    partial.write_text(page_html(report), encoding="utf-8")
    partial.replace(path)
    return path
