"""`fesloop report`'s session page, opened in headless Chromium (Debian's package) as a person
would open it: it loads from the file alone with every network request refused, logs no console
error, shows every figure, tables the report's numbers, and its screenshot is not blank."""

from __future__ import annotations

import html
import json
import math
import os
import shutil
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from fesloop.leg.layout import MUSCLES
from fesloop.msgs.codec import encode
from fesloop.msgs.types import (Channel, ControllerSwap, Joint, JointReference, JointState, Reference, Stimulation,
                                StimulatorStatus)
from fesloop.nodes.config import RecorderSettings
from fesloop.nodes.recording import SessionWriter
from conftest import cli

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
# CI installs Debian's chromium (.ci/run); elsewhere the page is still written and checked by
# test_the_page_holds_the_report_s_numbers, and the browser test says how to get a browser.
needs_browser = pytest.mark.skipif(CHROMIUM is None and not os.environ.get("CI"),
                                   reason="no chromium on PATH (apt-get install chromium)")


def _recording(directory: Path) -> Path:
    """A 3 s realtime-like session at 100 Hz with a swap at 1 s and a watchdog fault at 2 s."""
    settings = RecorderSettings(enabled=True, directory=directory, chunk_size_bytes=64 * 1024, flush_s=1.0)
    base, period = 1_700_000_000_000_000_000, 10_000_000
    with SessionWriter(settings, "paged", session={"mode": "realtime", "rate_hz": "100"}) as writer:
        for tick in range(300):
            stamp = base + tick * period
            knee = 0.4 + 0.3 * math.sin(tick / 40)
            writer.add("leg/joint_state", encode(JointState(
                seq=tick, stamp_ns=stamp, tick=tick, hip=Joint(angle=0.0, velocity=0.0),
                knee=Joint(angle=knee + 0.02, velocity=0.0))), stamp + 1000)
            writer.add("leg/reference", encode(Reference(
                seq=tick, stamp_ns=stamp, tick=tick, hip=JointReference(angle=0.0, velocity=0.0, acceleration=0.0),
                knee=JointReference(angle=knee, velocity=0.0, acceleration=0.0))), stamp + 2000)
            on = tick < 200  # the knee flexor at level 0.2 for 2 s; level 0 is no pulses at all
            channels = {muscle: Channel(level=0.2, pulse_width_us=160.0, current_ma=60.0, frequency_hz=40.0)
                        if on and muscle == "knee_flexor" else
                        Channel(level=0.0, pulse_width_us=0.0, current_ma=0.0, frequency_hz=0.0) for muscle in MUSCLES}
            writer.add("leg/stim", encode(Stimulation(seq=tick, stamp_ns=stamp, tick=tick, limited=False,
                                                      **channels)), stamp + 3000)
            if tick == 100:
                writer.add("leg/controller/event", encode(ControllerSwap(
                    seq=0, stamp_ns=stamp, tick=100, from_controller="pid", to_controller="pid+feedforward",
                    accepted=True, reason="")), stamp + 4000)
            if tick in (150, 200):
                faults = ("watchdog: no activation for 120 ms",) if tick == 200 else ()
                writer.add("leg/stimulator/status", encode(StimulatorStatus(
                    seq=tick, stamp_ns=stamp, state="fault" if faults else "stimulating", faults=faults,
                    counters={})), stamp + 5000)
        return writer.path


@pytest.fixture(scope="module")
def page(tmp_path_factory):
    directory = tmp_path_factory.mktemp("page")
    completed = cli("report", _recording(directory), "--out", directory / "out")
    assert completed.returncode == 0, completed.stderr
    report = json.loads((directory / "out" / "report.json").read_text())
    return Path(report["page"]), report


def test_the_page_holds_the_report_s_numbers(page):
    path, report = page
    assert path.name == "session.html" and path.parent.name == "out"
    text = html.unescape(path.read_text(encoding="utf-8"))
    assert f"{report['tracking']['knee']['rms_deg']:.2f} deg" in text  # 0.02 rad off: 1.15 deg
    assert report["tracking"]["knee"]["rms_deg"] == pytest.approx(math.degrees(0.02), rel=1e-6)
    assert "controller pid -> pid+feedforward: accepted" in text
    assert "stimulator fault: watchdog: no activation for 120 ms" in text
    knee_flexor = report["stimulation"]["knee_flexor"]
    assert knee_flexor["charge_uC"] == pytest.approx(60.0 * 160.0 * 40.0 * 2.0 / 1e3)  # mA us Hz s -> uC
    assert (f"<td class=\"num\">{knee_flexor['time_above_threshold_s']:.2f}</td>"
            f"<td class=\"num\">{knee_flexor['mean_level']:.3f}</td>") in path.read_text()
    assert text.count('src="data:image/png;base64,') == len(report["figures"]) >= 3
    assert "http://" not in text and "https://" not in text and "<script" not in text


@needs_browser
def test_the_page_loads_offline_in_chromium_with_every_figure_shown(page, tmp_path):
    from playwright.sync_api import sync_playwright

    path, report = page
    refused, console, errors = [], [], []
    with sync_playwright() as playwright:
        browser = playwright.chromium.launch(executable_path=CHROMIUM, args=[
            "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run", "--disable-background-networking",
            "--disable-component-update", "--disable-sync"])
        try:
            context = browser.new_context(viewport={"width": 1200, "height": 900})
            context.route("**/*", lambda route: route.continue_() if route.request.url.startswith(("file:", "data:"))
                          else (refused.append(route.request.url), route.abort()))
            view = context.new_page()
            view.on("console", lambda message: console.append(message) if message.type == "error" else None)
            view.on("pageerror", errors.append)
            view.goto(path.as_uri(), wait_until="load")
            shown = view.evaluate("[...document.images].map(i => [i.alt, i.complete && i.naturalWidth > 0,"
                                  " i.getBoundingClientRect().width])")
            title = view.title()
            screenshot = tmp_path / "page.png"
            view.screenshot(path=str(screenshot), full_page=True)
        finally:
            browser.close()
    assert refused == [] and console == [] and errors == [], (refused, [m.text for m in console], errors)
    assert title == "fesloop session paged"
    assert sorted(alt for alt, _, _ in shown) == sorted(report["figures"])
    assert all(loaded and width > 100 for _, loaded, width in shown), shown
    pixels = np.asarray(Image.open(screenshot).convert("L"), dtype=float)
    assert pixels.shape[0] > 900  # the full page: tables and figures below the fold
    assert (pixels < 200).mean() > 0.02 and pixels.std() > 20  # text, lines and figures, not a blank page
