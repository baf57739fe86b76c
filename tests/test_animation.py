"""`fesloop animate`: the stick figure is where the data says, in the coordinates and in the
pixels of the written GIF; frame counts; the subject attached to a recording; bad input."""

from __future__ import annotations

import math
import shutil
from pathlib import Path

import numpy as np
import pytest
from matplotlib.colors import to_rgb
from PIL import Image

from conftest import cli
from fesloop.analysis.animation import (FOOT_FRACTION, GHOST_COLOUR, LEG_COLOUR, Animator, frame_times,
                                        pose_points)
from fesloop.analysis.report import load_source
from fesloop.leg import load_subject
from fesloop.leg.subject_file import default_subject_path
from fesloop.msgs.codec import encode
from fesloop.msgs.types import Joint, JointReference, JointState, Reference
from fesloop.nodes.config import RecorderSettings
from fesloop.nodes.recording import SessionWriter


@pytest.fixture(scope="module")
def subject():
    return load_subject("default")


@pytest.mark.parametrize("hip_deg, knee_deg", [(0, 0), (0, 90), (30, 90), (-20, 10), (90, 120)])
def test_pose_points_match_hand_computed_coordinates(subject, hip_deg, knee_deg):
    thigh, shank = subject.thigh.length, subject.shank.length
    foot = FOOT_FRACTION * shank
    hip, knee = math.radians(hip_deg), math.radians(knee_deg)
    phi = hip - knee
    expected_knee = (thigh * math.sin(hip), -thigh * math.cos(hip))
    expected_ankle = (expected_knee[0] + shank * math.sin(phi), expected_knee[1] - shank * math.cos(phi))
    expected_toe = (expected_ankle[0] + foot * math.cos(phi), expected_ankle[1] + foot * math.sin(phi))
    points = pose_points(subject, hip, knee)
    for got, want in zip(points, ((0.0, 0.0), expected_knee, expected_ankle, expected_toe)):
        assert np.allclose(got, want, atol=1e-12)


def test_pose_points_special_poses(subject):
    thigh, shank = subject.thigh.length, subject.shank.length
    foot = FOOT_FRACTION * shank
    # standing straight: everything below the hip, the foot forward
    hip, knee, ankle, toe = pose_points(subject, 0.0, 0.0)
    assert np.allclose(knee, (0, -thigh)) and np.allclose(ankle, (0, -thigh - shank))
    assert np.allclose(toe, (foot, -thigh - shank))
    # knee at 90 deg with the thigh hanging: the shank horizontal, backward; the foot points down
    hip, knee, ankle, toe = pose_points(subject, 0.0, math.pi / 2)
    assert np.allclose(ankle, (-shank, -thigh)) and np.allclose(toe, (-shank, -thigh - foot))
    # hip flexed 90 deg, knee 90 deg (sitting): thigh forward, shank straight down
    hip, knee, ankle, toe = pose_points(subject, math.pi / 2, math.pi / 2)
    assert np.allclose(knee, (thigh, 0)) and np.allclose(ankle, (thigh, -shank))
    # arrays of angles give arrays of points
    hips, knees = np.array([0.0, 0.5]), np.array([0.0, 1.0])
    points = pose_points(subject, hips, knees)
    assert points[2].shape == (2, 2)
    assert np.allclose(points[2][:, 1], pose_points(subject, 0.5, 1.0)[2])


def _write_trial(path: Path, knee_deg_from: float, knee_deg_to: float, duration: float = 1.0, rate: float = 100.0):
    time = np.arange(int(round(duration * rate)) + 1) / rate
    knee = np.radians(np.linspace(knee_deg_from, knee_deg_to, time.size))
    with path.open("w") as handle:
        handle.write("time,hip_angle,knee_angle\n")
        for t, k in zip(time, knee):
            handle.write(f"{float(t)!r},0.0,{float(k)!r}\n")
    return path


def _near(frame: np.ndarray, column: int, row: int, colour: str, radius: int = 2, tolerance: float = 40.0) -> bool:
    """True if a pixel within `radius` of (column, row) is within `tolerance` (RGB 0..255) of `colour`."""
    target = np.array(to_rgb(colour)) * 255
    patch = frame[row - radius:row + radius + 1, column - radius:column + radius + 1, :3].astype(float)
    return bool(np.min(np.linalg.norm(patch - target, axis=2)) < tolerance)


def _frame(path: Path, index: int) -> np.ndarray:
    with Image.open(path) as image:
        image.seek(index)
        return np.asarray(image.convert("RGB"))


def test_the_gif_shows_the_leg_where_the_data_says(tmp_path, subject):
    trial = _write_trial(tmp_path / "bend.csv", 0.0, 90.0)  # knee 0 -> 90 deg in 1 s, thigh hanging
    out = tmp_path / "bend.gif"
    completed = cli("animate", trial, "--out", out, "--fps", 10)
    assert completed.returncode == 0, completed.stderr
    with Image.open(out) as image:
        assert image.n_frames == 11  # 0.0, 0.1, ..., 1.0 s
        assert image.format == "GIF"
    thigh, shank = subject.thigh.length, subject.shank.length
    # the same figure layout the command drew: map hand-computed points (m) to pixels
    source = load_source(trial)
    animator = Animator(source, subject, frame_times(0.0, 1.0, 10))
    try:
        def pixel(x, y):
            return animator.data_to_pixel(x, y)

        first, last = _frame(out, 0), _frame(out, 10)
        below_knee = pixel(0.0, -thigh - shank / 2)  # where a straight shank is
        behind_knee = pixel(-shank / 2, -thigh)  # where a shank at 90 deg is (backward, horizontal)
        thigh_middle = pixel(0.0, -thigh / 2)
        # frame 0: knee straight, the shank hangs below the knee; nothing behind it
        assert _near(first, *below_knee, LEG_COLOUR) and _near(first, *thigh_middle, LEG_COLOUR)
        assert not _near(first, *behind_knee, LEG_COLOUR, radius=3)
        # frame 10: knee at 90 deg, the shank is horizontal behind the knee; below the knee is empty
        assert _near(last, *behind_knee, LEG_COLOUR) and _near(last, *thigh_middle, LEG_COLOUR)
        assert not _near(last, *below_knee, LEG_COLOUR, radius=3)
        # and the foot, at right angles to the shank, points down from the ankle
        assert _near(last, *pixel(-shank, -thigh - FOOT_FRACTION * shank / 2), LEG_COLOUR)
        # the rendered frame equals the written one (up to the GIF palette)
        rendered = animator.render(1.0)[:, :, :3].astype(float)
        assert rendered.shape == last.shape
        assert np.mean(np.abs(rendered - last)) < 3.0
    finally:
        animator.close()


TALL = """name = "tall"
gravity = 9.81
[thigh]
mass = 7.5
length = 0.30
com = 0.13
inertia = 0.144
[shank]
mass = 4.575
length = 0.62
com = 0.30
inertia = 0.146
"""


def _tall_subject_text() -> str:
    """The default subject file with other segment lengths (thigh 0.30 m, shank 0.62 m)."""
    text = default_subject_path().read_text()
    head, rest = text.split("[passive.hip]", 1)
    return TALL + "[passive.hip]" + rest


def test_a_recording_is_drawn_with_its_attached_subject_and_reference_ghost(tmp_path):
    settings = RecorderSettings(enabled=True, directory=tmp_path, chunk_size_bytes=64 * 1024, flush_s=1.0)
    subject_text = _tall_subject_text().encode()
    base = 1_700_000_000_000_000_000
    with SessionWriter(settings, "tall", session={"mode": "lockstep", "rate_hz": "50", "plant_model": "/x/tall.toml"},
                       attachments=[("subject/tall.toml", subject_text, "application/toml")]) as writer:
        for tick in range(101):  # 2 s at 50 Hz: knee at 90 deg, the reference straight
            stamp = base + tick * 20_000_000
            writer.add("leg/joint_state", encode(JointState(seq=tick, stamp_ns=stamp, tick=tick,
                                                            hip=Joint(angle=0.0, velocity=0.0),
                                                            knee=Joint(angle=math.pi / 2, velocity=0.0))), stamp + 1)
            writer.add("leg/reference", encode(Reference(
                seq=tick, stamp_ns=stamp, tick=tick, hip=JointReference(angle=0.0, velocity=0.0, acceleration=0.0),
                knee=JointReference(angle=0.0, velocity=0.0, acceleration=0.0))), stamp + 2)
        path = writer.path
    out = tmp_path / "tall.gif"
    completed = cli("animate", path, "--out", out, "--fps", 20, "--start", 0.5, "--end", 1.25)
    assert completed.returncode == 0, completed.stderr
    assert "subject/tall.toml" in completed.stdout
    with Image.open(out) as image:
        assert image.n_frames == 16  # 0.5 .. 1.25 s at 20 fps
    from fesloop.leg.subject_file import parse_subject
    import tomllib

    tall = parse_subject(tomllib.loads(subject_text.decode()))
    assert (tall.thigh.length, tall.shank.length) == (0.30, 0.62)
    source = load_source(path)
    animator = Animator(source, tall, frame_times(0.0, 2.0, 20, 0.5, 1.25))
    try:
        frame = _frame(out, 5)
        # the shank (0.62 m) lies behind a knee 0.30 m below the hip: far behind, at that height
        assert _near(frame, *animator.data_to_pixel(-0.55, -0.30), LEG_COLOUR)
        # the default subject's knee height (0.429 m) has no leg behind it
        assert not _near(frame, *animator.data_to_pixel(-0.3, -0.429), LEG_COLOUR, radius=3)
        # the reference ghost: a straight leg hanging down, under the hip, below the knee
        assert _near(frame, *animator.data_to_pixel(0.0, -0.30 - 0.4), GHOST_COLOUR)
    finally:
        animator.close()


def test_mp4_needs_ffmpeg(tmp_path):
    trial = _write_trial(tmp_path / "t.csv", 0.0, 10.0, duration=0.2)
    out = tmp_path / "t.mp4"
    completed = cli("animate", trial, "--out", out)
    if shutil.which("ffmpeg"):
        assert completed.returncode == 0 and out.stat().st_size > 0, completed.stderr
    else:
        assert completed.returncode == 2
        lines = completed.stderr.strip().splitlines()
        assert len(lines) == 1 and "ffmpeg" in lines[0] and str(out) in lines[0], lines


@pytest.mark.parametrize("name, content, args, expected", [
    ("missing.mcap", None, [], "no such file"),
    ("garbage.mcap", b"not an mcap file at all", [], "not an MCAP file"),
    ("bad.csv", b"time,knee_angle\n0,0\n", [], "hip_angle"),
    ("ok.csv", None, ["--fps", "0"], "--fps"),
    ("ok.csv", None, ["--start", "5"], "--start"),
])
def test_bad_input_is_exit_2_naming_it(tmp_path, name, content, args, expected):
    path = tmp_path / name
    if name == "ok.csv":
        _write_trial(path, 0.0, 10.0)
    elif content is not None:
        path.write_bytes(content)
    completed = cli("animate", path, "--out", tmp_path / "x.gif", *args)
    assert completed.returncode == 2, completed.stderr
    lines = completed.stderr.strip().splitlines()
    assert len(lines) == 1 and expected in lines[0] and "Traceback" not in completed.stderr, lines
    if name != "ok.csv":
        assert str(path) in lines[0]
    assert not (tmp_path / "x.gif").exists()


def test_out_must_be_gif_or_mp4(tmp_path):
    trial = _write_trial(tmp_path / "t.csv", 0.0, 10.0, duration=0.2)
    completed = cli("animate", trial, "--out", tmp_path / "t.avi")
    assert completed.returncode == 2 and "t.avi" in completed.stderr and ".gif" in completed.stderr
