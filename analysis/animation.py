"""A stick-figure animation of the leg: a recorded session (MCAP) or a trial (CSV) as GIF or MP4.

    fesloop animate FILE --out leg.gif [--fps 25] [--start S] [--end S] [--model M.toml]

Geometry (``docs/MODEL.md``): the sagittal plane, x forward, y up (gravity along -y), the hip fixed
at the origin. The hip angle is the thigh's angle from the downward vertical (flexion forward,
toward +x); the knee angle the shank's relative to the thigh (0 = straight); the shank's
absolute angle is phi = hip - knee. `pose_points` gives the hip, knee, ankle and toe (m):

    knee  = L_T (sin hip, -cos hip)
    ankle = knee + L_S (sin phi, -cos phi)
    toe   = ankle + L_F (cos phi, sin phi)    (the foot at right angles to the shank, forward)

with L_T, L_S the subject's thigh and shank lengths and L_F = `FOOT_FRACTION` * L_S (the model
lumps the foot into the shank; the foot drawn is only a direction marker). The subject: the
``--model`` file if given; else the subject file attached to the recording (``subject/<file>``,
the plant's model preferred); else the shipped default subject.

Frames: at t_i = t_first + start + i / fps for i = 0 .. floor((end - start) * fps) (times in s
from the first sample; end defaults to the last sample); the angles are interpolated linearly
between samples. Each frame shows the leg (`LEG_COLOUR`), the reference pose as a light ghost
(`GHOST_COLOUR`, when references were recorded), the time and the angles, and below a small
plot of the hip and knee angles (deg) with a cursor at t_i. The figure has a fixed size and dpi
(`FIGURE_SIZE_IN`, `DPI`), so `Animator.data_to_pixel` maps a point (m) to its pixel in every
frame. GIF: matplotlib's `PillowWriter` (each frame kept paletted, 1 byte a pixel; at most
`MAX_GIF_FRAMES`); MP4: matplotlib's ``FFMpegWriter``, only if ffmpeg is installed.
"""

from __future__ import annotations

import math
import os
import tomllib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from fesloop.errors import UserError
from fesloop.whole_file import whole

__all__ = ["pose_points", "frame_times", "subject_for", "Animator", "AnimationResult", "animate", "FOOT_FRACTION",
           "LEG_COLOUR", "GHOST_COLOUR", "BACKGROUND", "FIGURE_SIZE_IN", "DPI", "MAX_GIF_FRAMES"]

FOOT_FRACTION = 0.4  # foot (ankle to toe) length / shank length
LEG_COLOUR = "#1f4fbf"
GHOST_COLOUR = "#c8c8c8"
BACKGROUND = "#ffffff"
FIGURE_SIZE_IN = (5.0, 6.0)
DPI = 80  # 400 x 480 pixels
MAX_GIF_FRAMES = 2000  # PillowWriter keeps every frame until the end: 192 kB each, ~400 MB at most


def pose_points(subject, hip_angle, knee_angle):
    """(hip, knee, ankle, toe): each an array [x, y] in m (or [x_array, y_array] for arrays
    of angles in rad). See the module docstring for the geometry."""
    hip_angle = np.asarray(hip_angle, dtype=float)
    knee_angle = np.asarray(knee_angle, dtype=float)
    thigh, shank = subject.thigh.length, subject.shank.length
    foot = FOOT_FRACTION * shank
    phi = hip_angle - knee_angle
    zero = np.zeros_like(hip_angle)
    hip = np.array([zero, zero])
    knee = np.array([thigh * np.sin(hip_angle), -thigh * np.cos(hip_angle)])
    ankle = knee + np.array([shank * np.sin(phi), -shank * np.cos(phi)])
    toe = ankle + np.array([foot * np.cos(phi), foot * np.sin(phi)])
    return hip, knee, ankle, toe


def frame_times(t_first: float, t_last: float, fps: float, start: float = 0.0, end: float | None = None):
    """Frame times (s): t_first + start + i / fps, i = 0 .. floor((end - start) * fps)."""
    if not (math.isfinite(fps) and 0 < fps <= 240):
        raise UserError(f"--fps {fps!r}: expected frames per second in (0, 240]")
    span = t_last - t_first
    end = span if end is None else end
    if not (math.isfinite(start) and 0 <= start <= span):
        raise UserError(f"--start {start!r}: expected a time in [0, {span:g}] s from the first sample")
    if not (math.isfinite(end) and start < end):
        raise UserError(f"--end {end!r}: expected a time after --start ({start:g} s)")
    end = min(end, span)
    count = int(math.floor((end - start) * fps + 1e-9)) + 1
    return t_first + start + np.arange(count) / fps


def subject_for(source, model: str | None = None):
    """The subject to draw (see the module docstring) and where it came from."""
    from fesloop.leg.subject_file import load_subject, parse_subject

    if model is not None:
        return load_subject(model), str(model)
    session = getattr(source, "session", None)
    if session is not None:
        attached = {name: data for name, data in session.attachments.items() if name.startswith("subject/")}
        if attached:
            plant = Path(session.info.get("plant_model", "")).name
            name = f"subject/{plant}" if f"subject/{plant}" in attached else next(iter(attached))
            where = f"{session.path}: attachment {name}"
            try:
                data = tomllib.loads(attached[name].decode("utf-8-sig"))
            except (UnicodeDecodeError, tomllib.TOMLDecodeError) as error:
                raise UserError(f"{where}: not a valid TOML subject file ({error})") from None
            return parse_subject(data, source=where), where
    return load_subject("default"), "default"


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


class Animator:
    """The figure and its artists; `draw(t)` poses everything at session time t (s).

    source: `fesloop.analysis.report.SourceData`; subject: `Subject`; times: the frame times.
    """

    def __init__(self, source, subject, times: np.ndarray):
        plt = _pyplot()
        self.source, self.subject, self.times = source, subject, np.asarray(times, dtype=float)
        reach = (subject.thigh.length + subject.shank.length * (1 + FOOT_FRACTION)) * 1.05
        self.figure = plt.figure(figsize=FIGURE_SIZE_IN, dpi=DPI, facecolor=BACKGROUND)
        grid = self.figure.add_gridspec(2, 1, height_ratios=(3.2, 1.0), left=0.1, right=0.97, bottom=0.08,
                                        top=0.97, hspace=0.18)
        self.leg_axes = self.figure.add_subplot(grid[0])
        self.leg_axes.set_xlim(-reach, reach)
        self.leg_axes.set_ylim(-reach, 0.55 * reach)
        self.leg_axes.set_aspect("equal", adjustable="box")
        self.leg_axes.set_facecolor(BACKGROUND)
        self.leg_axes.tick_params(labelsize=7)
        self.leg_axes.axhline(0.0, color="0.85", lw=0.8, zorder=0)
        self.leg_axes.axvline(0.0, color="0.85", lw=0.8, zorder=0)
        self.ghost = None
        if source.reference is not None:
            (self.ghost,) = self.leg_axes.plot([], [], color=GHOST_COLOUR, lw=5, solid_capstyle="round", zorder=1,
                                               label="reference")
        (self.leg,) = self.leg_axes.plot([], [], color=LEG_COLOUR, lw=6, marker="o", markersize=8,
                                         solid_capstyle="round", zorder=2, label="measured")
        (self.hip_marker,) = self.leg_axes.plot([0.0], [0.0], marker="s", color="k", markersize=9, zorder=3)
        self.label = self.leg_axes.text(0.02, 0.97, "", transform=self.leg_axes.transAxes, va="top", fontsize=8,
                                        family="monospace")
        self.leg_axes.set_title(f"{source.name}", fontsize=9)
        self.angle_axes = self.figure.add_subplot(grid[1])
        window = (source.time >= self.times[0] - 1e-9) & (source.time <= self.times[-1] + 1e-9)
        for joint, colour in (("hip", "tab:orange"), ("knee", "tab:blue")):
            self.angle_axes.plot(source.time[window], np.degrees(getattr(source, joint)[window]), color=colour, lw=1,
                                 label=joint)
            if source.reference is not None:
                self.angle_axes.plot(source.reference["time"], np.degrees(source.reference[joint]), color=colour,
                                     lw=0.8, ls="--")
        self.angle_axes.set_xlim(self.times[0], max(self.times[-1], self.times[0] + 1e-3))
        self.angle_axes.set_ylabel("deg", fontsize=7)
        self.angle_axes.tick_params(labelsize=7)
        self.angle_axes.grid(alpha=0.3)
        self.angle_axes.legend(loc="upper right", fontsize=6)
        self.cursor = self.angle_axes.axvline(self.times[0], color="k", lw=1)
        # Blitting: everything but the moving artists is drawn once; each frame restores that
        # background and draws only them (a full redraw of axes and tick labels costs ~10x more).
        self._moving = [a for a in (self.ghost, self.leg, self.hip_marker, self.label, self.cursor) if a is not None]
        for artist in self._moving:
            artist.set_animated(True)
        self.figure.canvas.draw()  # also fixes the transforms `data_to_pixel` uses
        self._background = self.figure.canvas.copy_from_bbox(self.figure.bbox)

    def angles_at(self, t: float) -> tuple[float, float]:
        """Measured (hip, knee) at t, rad, interpolated linearly."""
        return float(np.interp(t, self.source.time, self.source.hip)), float(np.interp(t, self.source.time,
                                                                                      self.source.knee))

    def draw(self, t: float) -> None:
        hip, knee = self.angles_at(t)
        points = np.array(pose_points(self.subject, hip, knee))
        self.leg.set_data(points[:, 0], points[:, 1])
        if self.ghost is not None:
            ref = self.source.reference
            if ref["time"][0] <= t <= ref["time"][-1]:
                ghost = np.array(pose_points(self.subject, np.interp(t, ref["time"], ref["hip"]),
                                             np.interp(t, ref["time"], ref["knee"])))
                self.ghost.set_data(ghost[:, 0], ghost[:, 1])
            else:
                self.ghost.set_data([], [])
        self.label.set_text(f"t = {t - self.source.time[0]:8.3f} s\nhip {math.degrees(hip):6.1f} deg\n"
                            f"knee {math.degrees(knee):5.1f} deg")
        self.cursor.set_xdata([t, t])

    def render(self, t: float) -> np.ndarray:
        """The frame at t: an RGBA array (rows, columns, 4) of uint8, row 0 at the top."""
        self.draw(t)
        canvas = self.figure.canvas
        canvas.restore_region(self._background)
        for artist in self._moving:
            artist.axes.draw_artist(artist)
        return np.asarray(canvas.buffer_rgba()).copy()

    def data_to_pixel(self, x: float, y: float) -> tuple[int, int]:
        """(column, row) of leg-plot point (x, y) m in a frame (row 0 at the top)."""
        px, py = self.leg_axes.transData.transform((x, y))
        height = self.figure.canvas.get_width_height()[1]
        return int(round(px)), int(round(height - py))

    def close(self) -> None:
        _pyplot().close(self.figure)


@dataclass(frozen=True)
class AnimationResult:
    path: Path
    frames: int
    fps: float
    subject: str
    start_s: float
    end_s: float


def _writer(out: Path, fps: float):
    """A matplotlib movie writer for `out` that also takes ready frames (`add_frame(rgba)`)."""
    from matplotlib import animation

    suffix = out.suffix.lower()
    if suffix == ".gif":
        class FramePillowWriter(animation.PillowWriter):
            """PillowWriter fed rendered frames, each kept paletted (1 byte a pixel, not 3)."""

            def add_frame(self, rgba: np.ndarray) -> None:
                from PIL import Image

                self._frames.append(Image.fromarray(rgba[:, :, :3]).quantize(colors=256))

        return FramePillowWriter(fps=fps)
    if suffix == ".mp4":
        if not animation.writers.is_available("ffmpeg"):
            raise UserError(f"{out}: writing MP4 needs ffmpeg, which is not installed (not on PATH); "
                            "install ffmpeg or write a .gif")

        class FrameFFMpegWriter(animation.FFMpegWriter):
            """FFMpegWriter fed rendered frames: raw RGBA, what savefig(format="rgba") writes."""

            def add_frame(self, rgba: np.ndarray) -> None:
                self._proc.stdin.write(np.ascontiguousarray(rgba).tobytes())

        return FrameFFMpegWriter(fps=fps)
    raise UserError(f"--out {out}: expected a .gif or .mp4 file name")


def animate(path: str | os.PathLike, out: str | os.PathLike, *, fps: float = 25.0, start: float = 0.0,
            end: float | None = None, model: str | None = None, progress=None) -> AnimationResult:
    """Render the animation of `path` (MCAP or CSV) into `out` (.gif or .mp4)."""
    from fesloop.analysis.report import load_source

    out = Path(out)
    writer = _writer(out, fps)  # a bad --out or a missing ffmpeg fails before any work
    source = load_source(path)
    if source.time.size < 1:
        raise UserError(f"{path}: no joint angles to animate")
    times = frame_times(float(source.time[0]), float(source.time[-1]), fps, start, end)
    if out.suffix.lower() == ".gif" and times.size > MAX_GIF_FRAMES:
        raise UserError(f"--out {out}: {times.size} frames is too many for a GIF (at most {MAX_GIF_FRAMES}); "
                        "lower --fps, pick a window with --start/--end, or write an .mp4")
    subject, subject_source = subject_for(source, model)
    animator = Animator(source, subject, times)
    try:
        with whole(out) as partial, writer.saving(animator.figure, str(partial), dpi=DPI):
            for index, t in enumerate(times):
                writer.add_frame(animator.render(float(t)))
                if progress is not None and index and index % 100 == 0:
                    progress(f"animate: {index}/{times.size} frames")
    except OSError as error:
        raise UserError(f"{out}: cannot write the animation ({error.strerror or error})") from None
    finally:
        animator.close()
    return AnimationResult(path=out, frames=int(times.size), fps=fps, subject=subject_source,
                           start_s=float(times[0] - source.time[0]), end_s=float(times[-1] - source.time[0]))
