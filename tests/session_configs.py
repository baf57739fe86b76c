"""Session configs for the bus tests, written into a test's tmp_path."""

from __future__ import annotations

from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
SUBJECT = REPO / "subjects" / "default.toml"


def write_config(directory: Path, name: str = "session", *, mode: str = "lockstep", rate_hz: float = 100,
                 duration_s: float = 5.0, extra: str = "", stimulator: str = "", plant: str = "",
                 recorder: bool = True, top: str = "", backend: str = "sim") -> Path:
    """A knee-sine PID session on the default subject; `top` goes in among the top-level keys,
    `extra` is appended verbatim."""
    text = f'''
name = "{name}"
rate_hz = {rate_hz}
mode = "{mode}"
duration_s = {duration_s}
model = "{SUBJECT}"
{top}

[plant]
initial_knee_deg = 5.0
{plant}

[controller]
type = "pid"

[reference.knee]
type = "sine"
min_deg = 5.0
max_deg = 40.0
frequency_hz = 0.25

[stimulator]
backend = "{backend}"
{stimulator}

[recorder]
enabled = {"true" if recorder else "false"}
directory = "{directory / 'recordings'}"
{extra}
'''
    path = directory / f"{name}.toml"
    path.write_text(text, encoding="utf-8")
    return path
