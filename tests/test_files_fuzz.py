"""Mutated input files through the commands that read them, in-process (`fesloop.cli.main`):
subject (TOML) and trial (CSV) through ``simulate``, session config (TOML) and its reference
(CSV) through ``report --controller``, a recording (MCAP) through ``report``. Seeded random
mutations of the shipped files (a value replaced by a hostile one, a line dropped, doubled or
cut, bytes flipped, the file truncated). The only outcomes: success, with every output file
complete (read back by a standard reader), or exit 2 with one line on stderr naming the
problem; never a traceback (an exception `main` lets through fails the test), never a
half-written or leftover temporary output file."""

from __future__ import annotations

import json
import random
import re
import shutil
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from conftest import REPO, cli
from fesloop.msgs.codec import encode
from fesloop.msgs.types import Activation, Channel, Joint, JointState, Stimulation
from fesloop.nodes.config import RecorderSettings
from fesloop.nodes.recording import SessionWriter

pytestmark = pytest.mark.slow

HOSTILE_VALUES = ["nan", "inf", "-inf", "-1", "0", "1e308", "-1e308", '"x"', "[]", "{}", "true", '""', "[1, 2]",
                  "1e999", "0x10", "'", "99999999999999999999999"]
HOSTILE_CELLS = ["nan", "inf", "", "x", "1e999", "-1e308", '"', "1,2", "\x00", "0x1", "١"]


def mutate_toml(text: str, rng: random.Random) -> str:
    lines = text.splitlines()
    assigned = [i for i, line in enumerate(lines) if re.match(r"\s*[\w.\"]+\s*=", line)]
    kind = rng.choice(["value", "value", "value", "drop", "double", "rename", "cut", "bytes"])
    if kind == "value":
        i = rng.choice(assigned)
        key = lines[i].split("=", 1)[0]
        lines[i] = f"{key}= {rng.choice(HOSTILE_VALUES)}"
    elif kind == "drop":
        del lines[rng.choice(assigned)]
    elif kind == "double":
        i = rng.choice(assigned)
        lines.insert(i, lines[i])
    elif kind == "rename":
        i = rng.choice(assigned)
        lines[i] = "x" + lines[i].lstrip()
    elif kind == "cut":
        return text[:rng.randrange(len(text))]
    else:
        at = rng.randrange(len(text))
        return text[:at] + "".join(chr(rng.choice([0, 0xFF, 0x5B, 0x22, 0x3D, 0x0A])) for _ in range(3)) + text[at:]
    return "\n".join(lines) + "\n"


def mutate_csv(text: str, rng: random.Random) -> str:
    lines = text.splitlines()
    data = [i for i, line in enumerate(lines) if line and not line.startswith("#")]
    kind = rng.choice(["cell", "cell", "cell", "row", "header", "order", "cut", "column"])
    if kind == "cell":
        for _ in range(rng.randint(1, 3)):
            i = rng.choice(data[1:])
            cells = lines[i].split(",")
            cells[rng.randrange(len(cells))] = rng.choice(HOSTILE_CELLS)
            lines[i] = ",".join(cells)
    elif kind == "row":
        i = rng.choice(data[1:])
        lines[i] = ",".join(lines[i].split(",")[:-1])
    elif kind == "header":
        i = data[0]
        cells = lines[i].split(",")
        cells[rng.randrange(len(cells))] = rng.choice(["", "time", "hip_angle", "knee", "u_elbow"])
        lines[i] = ",".join(cells)
    elif kind == "order":  # time running backwards, or a repeated sample
        i, j = sorted(rng.sample(data[1:], 2))
        lines[i], lines[j] = lines[j], lines[i]
    elif kind == "column":
        lines = [",".join(line.split(",")[:-1]) if line and not line.startswith("#") else line for line in lines]
    else:
        return text[:rng.randrange(len(text))]
    return "\n".join(lines) + "\n"


def mutate_bytes(data: bytes, rng: random.Random) -> bytes:
    kind = rng.choice(["flip", "flip", "cut", "zero", "append"])
    data = bytearray(data)
    if kind == "flip":
        for _ in range(rng.randint(1, 8)):
            data[rng.randrange(len(data))] ^= 1 << rng.randrange(8)
    elif kind == "cut":
        del data[rng.randrange(len(data)):]
    elif kind == "zero":
        at = rng.randrange(len(data))
        data[at:at + rng.randint(1, 64)] = bytes(min(64, len(data) - at))
    else:
        data += rng.randbytes(rng.randint(1, 100))
    return bytes(data)


def check_outcome(completed, command: str, outputs: list[Path]) -> str:
    """Success with every output whole, or exit 2 with one line; returns "ok" or "refused"."""
    assert completed.returncode in (0, 2), (completed.returncode, completed.stderr)
    assert "Traceback" not in completed.stderr
    for path in outputs:
        leftovers = list(path.parent.glob(".*.partial*")) if path.parent.exists() else []
        assert not leftovers, leftovers
    if completed.returncode == 2:
        lines = completed.stderr.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith(f"fesloop {command}: error: "), completed.stderr
    for path in outputs:  # whatever was written is whole
        if completed.returncode == 0:
            assert path.exists(), path
        if not path.exists():
            continue
        if path.suffix == ".json":
            json.loads(path.read_text())
        elif path.suffix == ".csv":
            table = np.genfromtxt(path, delimiter=",", names=True)
            assert table.size > 0 and np.isfinite(table["hip_angle"]).all()
        elif path.suffix == ".png":
            with Image.open(path) as image:
                image.load()
    return "ok" if completed.returncode == 0 else "refused"


def short_trial(tmp_path: Path) -> str:
    """The shipped trial's first second (the mutations matter, not the simulation's length)."""
    lines = (REPO / "trials" / "example_alternation.csv").read_text().splitlines()
    return "\n".join(lines[:101]) + "\n"


def test_mutated_subjects_and_trials_through_simulate(tmp_path):
    rng = random.Random(2026)
    subject_text = (REPO / "subjects" / "default.toml").read_text()
    trial_text = short_trial(tmp_path)
    outcomes = []
    for case in range(20):
        subject, trial = tmp_path / f"s{case}.toml", tmp_path / f"t{case}.csv"
        mutate_subject = case % 2 == 0
        subject.write_text(mutate_toml(subject_text, rng) if mutate_subject else subject_text, encoding="utf-8",
                           errors="surrogateescape")
        trial.write_text(trial_text if mutate_subject else mutate_csv(trial_text, rng), encoding="utf-8")
        out, summary = tmp_path / f"out{case}" / "sim.csv", tmp_path / f"out{case}" / "sim.json"
        out.parent.mkdir()
        completed = cli("simulate", "--model", subject, "--trial", trial, "--out", out, "--json", summary)
        outcomes.append(check_outcome(completed, "simulate", [out, summary]))
    assert "ok" in outcomes and "refused" in outcomes, outcomes  # both outcomes exercised


def small_recording(directory: Path) -> Path:
    settings = RecorderSettings(enabled=True, directory=directory, chunk_size_bytes=2048, flush_s=1.0)
    base, period = 1_700_000_000_000_000_000, 10_000_000
    channel = Channel(level=0.2, pulse_width_us=160.0, current_ma=60.0, frequency_hz=30.0)
    with SessionWriter(settings, "fuzz", session={"mode": "lockstep", "rate_hz": "100"}) as writer:
        for tick in range(40):
            stamp = base + tick * period
            writer.add("leg/joint_state", encode(JointState(
                seq=tick, stamp_ns=stamp, tick=tick, hip=Joint(angle=0.0, velocity=0.0),
                knee=Joint(angle=1.0 - 0.01 * tick, velocity=-1.0))), stamp + 1000)
            writer.add("leg/activation", encode(Activation(
                seq=tick, stamp_ns=stamp, tick=tick, controller="pid", hip_flexor=0.1, hip_extensor=0.0,
                knee_flexor=0.0, knee_extensor=0.2)), stamp + 2000)
            writer.add("leg/stim", encode(Stimulation(
                seq=tick, stamp_ns=stamp, tick=tick, hip_flexor=channel, hip_extensor=channel, knee_flexor=channel,
                knee_extensor=channel, limited=False, command_seq=tick, command_source="pid",
                cause="activation")), stamp + 3000)
        return writer.path


def report_outputs(out: Path) -> list[Path]:
    return [out / "report.json"] + sorted(out.glob("*.png"))


def test_mutated_recordings_through_report(tmp_path):
    rng = random.Random(7)
    recording = small_recording(tmp_path)
    original = recording.read_bytes()
    outcomes = []
    for case in range(6):
        path = tmp_path / f"r{case}.mcap"
        # 0: as written; 1: its magic broken (no MCAP); then random damage, which a reader that
        # keeps what it can read mostly survives
        path.write_bytes(original if case == 0 else b"\x00" + original[1:] if case == 1 else mutate_bytes(original, rng))
        out = tmp_path / f"report{case}"
        completed = cli("report", path, "--out", out)
        outcomes.append(check_outcome(completed, "report", report_outputs(out)))
    assert outcomes[0] == "ok" and "refused" in outcomes, outcomes


def test_mutated_session_configs_and_references_through_report(tmp_path):
    """The session config a recording is re-evaluated with (``report --controller``) reads
    the config, its subject and its reference CSV."""
    rng = random.Random(11)
    recording = small_recording(tmp_path)
    (tmp_path / "subjects").mkdir()
    shutil.copy(REPO / "subjects" / "default.toml", tmp_path / "subjects" / "default.toml")
    config_text = (REPO / "configs" / "knee_extension.toml").read_text()
    reference_text = (REPO / "configs" / "knee_extension.csv").read_text()
    outcomes = []
    for case in range(8):
        directory = tmp_path / f"configs{case}"
        directory.mkdir()
        mutate_config = case % 2 == 1
        (directory / "knee_extension.toml").write_text(mutate_toml(config_text, rng) if mutate_config else config_text,
                                                       encoding="utf-8", errors="surrogateescape")
        (directory / "knee_extension.csv").write_text(
            reference_text if mutate_config or case == 0 else mutate_csv(reference_text, rng), encoding="utf-8")
        out = tmp_path / f"report{case}"
        completed = cli("report", recording, "--out", out, "--controller", directory / "knee_extension.toml")
        outcomes.append(check_outcome(completed, "report", report_outputs(out)))
    assert outcomes[0] == "ok" and "refused" in outcomes, outcomes
