"""Measured tracking quality of the shipped controllers, against PID measured in the same run.

    python benchmarks/bench_tracking.py [--quick] [--json PATH] [--plot PATH.png] [--jobs N]
                                        [--no-lockstep] [--keep DIR]

Each controller (pid, feedforward, pid+feedforward) runs in lockstep, offline
(`fesloop.nodes.offline.run_offline`, the lockstep session's exact twin), at 100 Hz on the
default subject (`subjects/default.toml`), on every task x condition:

tasks
    sine_0.25hz  knee sine 5 -> 60 deg at 0.25 Hz (starts at 5 deg, the minimum), hip held at 0; 20 s
    sine_0.5hz   the same at 0.5 Hz; 20 s
    step         knee held at 10 deg, step to 50 deg at t = 5 s, hip held at 0; 15 s
    gait_4s      hip and knee play `configs/gait_cycle.csv` (the 1 s cycle of
                 shared/data/normal_gait_right_leg.csv, in rad) slowed to a 4 s period, repeated;
                 the leg starts in the cycle's first pose; 20 s
conditions
    nominal      (a) the plant is the controller's model
    model_error  (b) the plant ("truth", [plant] model) is a perturbed copy written with
                 `save_subject`; the controllers keep the nominal model: thigh and shank
                 inertia (J about the centre of mass) x 1.1; passive elastic torque x 1.1 at
                 hip and knee by scaling the AMPLITUDES c1, c3, c5, c6 of Eq. 7 (c2, c4 are
                 exponent rates: scaling them would change the curve's shape, not its size;
                 c5 = c6 = 0 here, so in effect c1 and c3); viscosity unchanged; every
                 muscle's torque-angle a0, a1, a2 x 0.9 (10 % weaker than the model)
    noise        (c) nominal model, goniometer noise 0.5 deg (1 sigma) with seed NOISE_SEED

Controller settings are the shipped configs' [controller] tables, unchanged, on every task:
`configs/pid.toml`, `configs/feedforward.toml`, `configs/pid_feedforward.toml` (nothing is
retuned here; where a setting is poor for a task, the numbers show it).

Metrics (degrees; the error is measured - reference, as `fesloop run` computes it):
per joint RMS and max error over the steady part (t >= SKIP_S: the leg starts at rest with no
activation) and over the whole run; the mean delivered level per muscle (steady part); for
the step, the knee's rise time (10 -> 90 % of the 40 deg step), overshoot (% of the step) and
settling time (last exit from +-2 deg of 50 deg), measured from the step, and its final error
(mean over the last 2 s); the share of muscle-ticks at level 1 (sat%). With goniometer noise
the measured error contains the noise itself (about 0.5 deg RMS); the error of the leg's TRUE
angle is also reported: the plant's noise is a seeded `default_rng(seed)` drawn hip, knee per
tick, which this script regenerates (and checks against `Plant` before it trusts it).
Gait period search, condition (a): the gait cycle at each of GAIT_PERIODS_S; the shortest
period tracked within 3 deg is the shortest P such that max(RMS hip, RMS knee) <= 3 deg at P
and at every longer period searched.

Floors (from the issue): PID + feedforward on the knee sine at 0.25 Hz under 1.5 deg RMS
(knee, steady) with the nominal model, under 3 deg with (b); PID + feedforward beats PID alone
(lower steady RMS at hip and at knee) on every task and condition. Literature: 2-6 deg RMS for
FES knee tracking, PID worst.

Lockstep confirmation: one real lockstep session over Zenoh per controller (knee sine
0.25 Hz, nominal) with `python -m fesloop.cli run CONFIG --json S.json`, the same config file
the offline grid ran; the recorded RMS (the session summary) is printed next to the offline
RMS computed the same way, and the recorded joint states are compared with the offline ones.
The offline twin runs in a fresh process after the sessions, so both run the same source (a note
is printed if the grid's run of that config differs: the source changed during the benchmark).

--quick: the knee sine at 0.25 Hz and the step under (a) and (b), the gait search at 2, 4, 6 s,
and one lockstep session (pid+feedforward). The full run takes about 80 s on 2 cores (quick: 25 s).
Exit status 0 (the floors' verdicts are printed and in the JSON); 1 if a lockstep session failed
or differs from its offline twin.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import multiprocessing
import os
import subprocess
import sys
import tempfile
import time
import tomllib
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parent.parent
CONFIGS = REPO / "configs"
SUBJECT = REPO / "subjects" / "default.toml"
GAIT_CSV = CONFIGS / "gait_cycle.csv"

RATE_HZ = 100
SKIP_S = 2.0                      # the steady part starts here (s)
NOISE_DEG, NOISE_SEED = 0.5, 20
GAIT_LIMIT_DEG = 3.0
GAIT_PERIODS_S = (1.0, 1.5, 2.0, 2.5, 3.0, 4.0, 5.0, 6.0)
QUICK_GAIT_PERIODS_S = (2.0, 4.0, 6.0)
STEP_AT_S, STEP_FROM_DEG, STEP_TO_DEG = 5.0, 10.0, 50.0
SETTLE_BAND_DEG = 2.0
PERTURBATION = 0.10

# controller name -> the shipped config whose [controller] table it uses
CONTROLLERS = {"pid": "pid.toml", "feedforward": "feedforward.toml", "pid+feedforward": "pid_feedforward.toml"}
BASELINE = "pid"
TASKS = ("sine_0.25hz", "sine_0.5hz", "step", "gait_4s")
CONDITIONS = ("nominal", "model_error", "noise")
TASK_LABELS = {"sine_0.25hz": "knee sine 5-60 deg 0.25 Hz", "sine_0.5hz": "knee sine 5-60 deg 0.5 Hz",
               "step": "knee step 10->50 deg", "gait_4s": "gait cycle, 4 s period"}
CONDITION_LABELS = {"nominal": "(a) nominal", "model_error": "(b) model 10% off", "noise": "(c) noise 0.5 deg"}
SHORT = {"nominal": "a", "model_error": "b", "noise": "c"}
MUSCLE_SHORT = ("HF", "HE", "KF", "KE")


# --- the session configs -------------------------------------------------------------------------
def _toml_value(value) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (int, float)):
        if not math.isfinite(value):
            raise ValueError(f"not a finite number: {value!r}")
        return repr(value)
    if isinstance(value, str):
        return json.dumps(value)          # a TOML basic string for the characters configs use
    if isinstance(value, list):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    raise TypeError(f"cannot write {value!r} as TOML")


def _toml_table(name: str, table: dict) -> str:
    """`table` as [name] with its scalars, then its sub-tables as [name.key]."""
    lines = [f"[{name}]"]
    lines += [f"{key} = {_toml_value(value)}" for key, value in table.items() if not isinstance(value, dict)]
    for key, value in table.items():
        if isinstance(value, dict):
            lines += ["", _toml_table(f"{name}.{key}", value)]
    return "\n".join(lines)


def shipped_controller_tables() -> dict[str, dict]:
    tables = {}
    for name, file in CONTROLLERS.items():
        with open(CONFIGS / file, "rb") as stream:
            tables[name] = tomllib.load(stream)["controller"]
    return tables


def gait_first_pose_deg() -> tuple[float, float]:
    from fesloop.leg.csvfile import read_columns

    columns = read_columns(GAIT_CSV, ("hip_angle", "knee_angle"), other_columns=True)
    return math.degrees(columns["hip_angle"][0]), math.degrees(columns["knee_angle"][0])


def task_spec(task: str) -> dict:
    """duration_s, initial pose (deg) and the [reference] tables of a task ("gait_<P>s" too)."""
    hold_hip = {"type": "constant", "angle_deg": 0.0}
    if task.startswith("sine_"):
        frequency = float(task.removeprefix("sine_").removesuffix("hz"))
        knee = {"type": "sine", "min_deg": 5.0, "max_deg": 60.0, "frequency_hz": frequency, "start": "min"}
        return {"duration_s": 20.0, "initial_hip_deg": 0.0, "initial_knee_deg": 5.0, "hip": hold_hip, "knee": knee}
    if task == "step":
        knee = {"type": "step", "initial_deg": STEP_FROM_DEG, "final_deg": STEP_TO_DEG, "at_s": STEP_AT_S}
        return {"duration_s": 15.0, "initial_hip_deg": 0.0, "initial_knee_deg": STEP_FROM_DEG, "hip": hold_hip,
                "knee": knee}
    if task.startswith("gait_"):
        period = float(task.removeprefix("gait_").removesuffix("s"))
        hip_deg, knee_deg = gait_first_pose_deg()
        play = {"type": "file", "path": str(GAIT_CSV), "period_s": period, "repeat": True}
        return {"duration_s": 20.0, "initial_hip_deg": round(hip_deg, 4), "initial_knee_deg": round(knee_deg, 4),
                "hip": dict(play), "knee": dict(play), "period_s": period}
    raise ValueError(f"unknown task {task!r}")


def write_perturbed_subject(directory: Path) -> tuple[Path, dict]:
    """The (b) truth leg as a subject file, and what was changed (for the report)."""
    from fesloop.leg import load_subject
    from fesloop.leg.subject_file import save_subject

    up, down = 1.0 + PERTURBATION, 1.0 - PERTURBATION
    nominal = load_subject(SUBJECT)
    replace = dataclasses.replace

    def stiffer(joint):
        c1, c2, c3, c4, c5, c6 = joint.stiffness
        return replace(joint, stiffness=(c1 * up, c2, c3 * up, c4, c5 * up, c6 * up))

    muscles = {name: replace(getattr(nominal.muscles, name),
                             torque_angle=tuple(a * down for a in getattr(nominal.muscles, name).torque_angle))
               for name in ("hip_flexor", "hip_extensor", "knee_flexor", "knee_extensor")}
    perturbed = replace(nominal, name="default_10pct_off",
                        thigh=replace(nominal.thigh, inertia=nominal.thigh.inertia * up),
                        shank=replace(nominal.shank, inertia=nominal.shank.inertia * up),
                        passive=replace(nominal.passive, hip=stiffer(nominal.passive.hip),
                                        knee=stiffer(nominal.passive.knee)),
                        muscles=replace(nominal.muscles, **muscles))
    path = save_subject(perturbed, directory / "plant_10pct_off.toml")
    changes = {"thigh.inertia": [nominal.thigh.inertia, perturbed.thigh.inertia],
               "shank.inertia": [nominal.shank.inertia, perturbed.shank.inertia],
               "passive.hip.stiffness": [list(nominal.passive.hip.stiffness), list(perturbed.passive.hip.stiffness)],
               "passive.knee.stiffness": [list(nominal.passive.knee.stiffness),
                                          list(perturbed.passive.knee.stiffness)],
               **{f"muscles.{name}.torque_angle": [list(getattr(nominal.muscles, name).torque_angle),
                                                   list(muscles[name].torque_angle)] for name in muscles}}
    return path, changes


def write_session(directory: Path, controller: str, table: dict, task: str, condition: str,
                  perturbed_subject: Path) -> Path:
    spec = task_spec(task)
    name = f"{controller.replace('+', '_')}-{task}-{condition}"
    plant = [f"initial_hip_deg = {_toml_value(spec['initial_hip_deg'])}",
             f"initial_knee_deg = {_toml_value(spec['initial_knee_deg'])}"]
    if condition == "model_error":
        plant.append(f"model = {_toml_value(str(perturbed_subject))}")
    elif condition == "noise":
        plant += [f"noise_deg = {_toml_value(NOISE_DEG)}", f"seed = {NOISE_SEED}"]
    text = "\n".join([
        f"# bench_tracking: {controller}, {task}, {condition} "
        f"(controller table from configs/{CONTROLLERS[controller]})",
        f"name = {_toml_value(name)}", f"rate_hz = {RATE_HZ}", 'mode = "lockstep"',
        f"duration_s = {_toml_value(spec['duration_s'])}", f"model = {_toml_value(str(SUBJECT))}", "",
        "[plant]", *plant, "", _toml_table("controller", table), "",
        _toml_table("reference.hip", spec["hip"]), "", _toml_table("reference.knee", spec["knee"]), "",
        "[stimulator]", 'backend = "sim"', "",
        "[recorder]", "enabled = true", f"directory = {_toml_value(str(directory / 'recordings'))}", ""])
    path = directory / f"{name}.toml"
    path.write_text(text, encoding="utf-8")
    return path


# --- metrics -------------------------------------------------------------------------------------
def goniometer_noise(seed: int, noise_deg: float, ticks: int) -> np.ndarray:
    """(ticks, 2) rad: the noise `Plant.measure` adds to hip, knee at each tick (scalar draws,
    hip then knee, from default_rng(seed))."""
    rng = np.random.default_rng(seed)
    return math.radians(noise_deg) * np.array([[rng.standard_normal(), rng.standard_normal()] for _ in range(ticks)])


def check_noise_model() -> bool:
    """Does `goniometer_noise` reproduce what `Plant` adds? (Measured on a leg that is not advanced.)"""
    from fesloop.leg import load_subject
    from fesloop.nodes.plant_model import Plant

    subject = load_subject(SUBJECT)
    plant = Plant(subject, hip_angle=0.1, knee_angle=0.5, period_s=1.0 / RATE_HZ, max_step_s=0.005,
                  noise_deg=NOISE_DEG, seed=NOISE_SEED)
    state = plant.leg.state
    added = np.array([[s.hip_angle - state.hip_angle, s.knee_angle - state.knee_angle]
                      for s in (plant.measure() for _ in range(50))])
    return bool(np.max(np.abs(added - goniometer_noise(NOISE_SEED, NOISE_DEG, 50))) < 1e-12)


def tracking(time_s: np.ndarray, angles: np.ndarray, reference: np.ndarray) -> dict:
    """Per window (steady: t >= SKIP_S; whole) and joint: RMS and max |error|, deg."""
    out = {}
    for window, keep in (("steady", time_s >= SKIP_S - 1e-9), ("whole", np.ones(time_s.size, bool))):
        error = np.degrees(angles[keep] - reference[keep])
        out[window] = {"rms_deg": dict(zip(("hip", "knee"), map(float, np.sqrt(np.mean(error ** 2, axis=0))))),
                       "max_deg": dict(zip(("hip", "knee"), map(float, np.max(np.abs(error), axis=0))))}
    return out


def step_response(time_s: np.ndarray, knee: np.ndarray) -> dict:
    """Rise time 10-90 % (s), overshoot (% of the step; 0 if never above the target) and settling
    time into +-SETTLE_BAND_DEG (s), all from the step, None where not reached; the mean error
    over the last 2 s (deg, the steady-state error)."""
    after = time_s >= STEP_AT_S - 1e-9
    t, y = time_s[after] - STEP_AT_S, np.degrees(knee[after])
    size = STEP_TO_DEG - STEP_FROM_DEG

    def first(level):
        hits = np.nonzero(y >= STEP_FROM_DEG + level * size)[0]
        return float(t[hits[0]]) if hits.size else None

    t10, t90 = first(0.1), first(0.9)
    outside = np.nonzero(np.abs(y - STEP_TO_DEG) > SETTLE_BAND_DEG)[0]
    settle = 0.0 if not outside.size else (float(t[outside[-1] + 1]) if outside[-1] + 1 < t.size else None)
    final = time_s >= time_s[-1] - 2.0 - 1e-9
    return {"rise_time_s": None if t10 is None or t90 is None else t90 - t10,
            "overshoot_pct": max(0.0, float((np.max(y) - STEP_TO_DEG) / size * 100.0)),
            "settling_time_s": settle,
            "final_error_deg": float(np.mean(np.degrees(knee[final])) - STEP_TO_DEG)}


def run_job(job: dict) -> dict:
    """One offline run (a worker's job): the metrics of one config file."""
    from fesloop.nodes.config import load_session
    from fesloop.nodes.offline import run_offline

    started = time.perf_counter()
    config = load_session(job["config"])
    result = run_offline(config)
    angles = result.measured[:, :2]
    out = {key: job[key] for key in ("controller", "task", "condition", "config")}
    out["period_s"] = task_spec(job["task"]).get("period_s")
    out["ticks"] = int(result.time.size)
    out["measured"] = tracking(result.time, angles, result.reference)
    true = angles
    if config.plant.noise_deg and job.get("noise_model_ok"):
        true = angles - goniometer_noise(config.plant.seed, config.plant.noise_deg, result.time.size)
        out["true"] = tracking(result.time, true, result.reference)
    steady = result.time >= SKIP_S - 1e-9
    out["mean_level"] = dict(zip(MUSCLE_SHORT, map(float, np.mean(result.delivered[steady], axis=0))))
    out["mean_level_whole"] = dict(zip(MUSCLE_SHORT, map(float, np.mean(result.delivered, axis=0))))
    out["saturated_pct"] = float(np.mean(result.delivered[steady] >= 0.999) * 100.0)
    if job["task"] == "step":
        out["step"] = step_response(result.time, true[:, 1])
    out["seconds"] = time.perf_counter() - started
    return out


# --- lockstep over Zenoh -------------------------------------------------------------------------
def summary_rms(errors: np.ndarray) -> float:
    """RMS in deg exactly as `fesloop.analysis.summary.session_summary` computes it."""
    return float(math.degrees(math.sqrt(np.mean(errors ** 2))))


def offline_twin(config_path: str) -> dict:
    """run_offline of a config in a fresh process (the source the session's nodes just ran)."""
    from fesloop.nodes.config import load_session
    from fesloop.nodes.offline import run_offline

    result = run_offline(load_session(config_path))
    return {"config": config_path, "time": result.time, "angles": result.measured[:, :2].copy(),
            "reference": result.reference}


def lockstep_session(config_path: Path, directory: Path) -> dict:
    """`fesloop run CONFIG --json S.json` (lockstep over Zenoh) and the recorded states."""
    from fesloop.analysis.recording import read_session

    summary_path = directory / f"{config_path.stem}.summary.json"
    started = time.perf_counter()
    completed = subprocess.run([sys.executable, "-m", "fesloop.cli", "run", str(config_path), "--json",
                                str(summary_path)], capture_output=True, text=True, timeout=600, cwd=directory)
    seconds = time.perf_counter() - started
    if completed.returncode != 0 or not summary_path.exists():
        return {"config": str(config_path), "ok": False, "seconds": seconds,
                "error": (completed.stderr or completed.stdout).strip().splitlines()[-5:]}
    summary = json.loads(summary_path.read_text(encoding="utf-8"))
    session = read_session(summary["recording"])
    states = session.topic("joint_state")
    references = {e.data["tick"]: e.data for e in session.topic("reference")}
    ticks = [e.data["tick"] for e in states]
    return {"config": str(config_path), "ok": True, "seconds": seconds, "summary": summary, "ticks": ticks,
            "angles": np.array([[e.data["hip"]["angle"], e.data["knee"]["angle"]] for e in states]),
            "reference": np.array([[references[t]["hip"]["angle"], references[t]["knee"]["angle"]]
                                   if t in references else [math.nan, math.nan] for t in ticks])}


def compare_lockstep(session: dict, twin: dict, grid_run: dict) -> dict:
    """The recorded session against its offline twin (and the grid's run of the same config)."""
    if not session["ok"]:
        return {key: session[key] for key in ("config", "ok", "seconds", "error")}
    summary, recorded = session["summary"], session["angles"]
    same_ticks = session["ticks"] == list(range(twin["time"].size))
    out = {"config": session["config"], "ok": True, "seconds": session["seconds"], "ticks": len(session["ticks"]),
           "missed": summary["missed"], "late": summary["late"], "same_ticks": same_ticks,
           "max_state_difference_rad": float(np.max(np.abs(recorded - twin["angles"]))) if same_ticks else math.inf,
           "bit_identical": bool(same_ticks and np.array_equal(recorded, twin["angles"])),
           "recorded_rms_deg": summary["rms_deg"],
           "offline_rms_deg": {joint: summary_rms(twin["angles"][:, index].copy() - twin["reference"][:, index])
                               for index, joint in enumerate(("hip", "knee"))},
           "recorded_steady": None, "offline_steady": twin_steady(twin),
           "grid_steady": grid_run["measured"]["steady"]["rms_deg"]}
    if same_ticks:
        out["recorded_steady"] = tracking(twin["time"], recorded, session["reference"])["steady"]["rms_deg"]
    out["equal"] = bool(out["bit_identical"] and out["recorded_rms_deg"] == out["offline_rms_deg"]
                        and out["recorded_steady"] == out["offline_steady"])
    out["grid_equal"] = out["grid_steady"] == out["offline_steady"]
    return out


def twin_steady(twin: dict) -> dict:
    return tracking(twin["time"], twin["angles"], twin["reference"])["steady"]["rms_deg"]


# --- analysis ------------------------------------------------------------------------------------
def steady_rms(run: dict, joint: str, source: str = "measured") -> float:
    return run[source]["steady"]["rms_deg"][joint]


def floors(results: dict) -> list[dict]:
    out = []
    pf = "pid+feedforward"
    for condition, limit in (("nominal", 1.5), ("model_error", 3.0)):
        run = results.get((pf, "sine_0.25hz", condition))
        if run is not None:
            value = steady_rms(run, "knee")
            out.append({"floor": f"PID+FF knee sine 0.25 Hz {CONDITION_LABELS[condition]}: knee RMS < {limit:g} deg",
                        "value_deg": value, "limit_deg": limit, "pass": value < limit})
    cells = sorted({(task, condition) for _, task, condition in results if not task.startswith("gait_")
                    or task == "gait_4s"}, key=lambda c: (TASKS.index(c[0]), CONDITIONS.index(c[1])))
    losses = []
    for task, condition in cells:
        pid, both = results.get((BASELINE, task, condition)), results.get((pf, task, condition))
        if pid is None or both is None:
            continue
        for joint in ("hip", "knee"):
            if not steady_rms(both, joint) < steady_rms(pid, joint):
                losses.append(f"{task}/{condition}/{joint}: {steady_rms(both, joint):.3f} >= "
                              f"{steady_rms(pid, joint):.3f}")
    out.append({"floor": "PID+FF beats PID (steady RMS, hip and knee) on every task x condition",
                "cells": len(cells), "losses": losses, "pass": not losses})
    return out


def gait_search(results: dict, periods) -> dict:
    out = {}
    for controller in CONTROLLERS:
        rows = []
        for period in periods:
            run = results.get((controller, f"gait_{period:g}s", "nominal"))
            if run is None:
                continue
            worst = max(steady_rms(run, "hip"), steady_rms(run, "knee"))
            rows.append({"period_s": period, "rms_hip_deg": steady_rms(run, "hip"),
                         "rms_knee_deg": steady_rms(run, "knee"), "worst_deg": worst,
                         "saturated_pct": run["saturated_pct"],
                         "pass": worst <= GAIT_LIMIT_DEG})
        shortest = None
        for row in reversed(rows):            # from the longest period down, while every one passes
            if not row["pass"]:
                break
            shortest = row["period_s"]
        isolated = [r["period_s"] for r in rows if r["pass"] and (shortest is None or r["period_s"] < shortest)]
        out[controller] = {"periods": rows, "shortest_period_s": shortest, "shorter_isolated_passes": isolated}
    return out


# --- printing ------------------------------------------------------------------------------------
def _f(value, digits=2, width=6) -> str:
    return f"{'-':>{width}}" if value is None else f"{value:{width}.{digits}f}"


def _s(seconds) -> str:
    return "not reached" if seconds is None else f"{seconds:5.2f} s{'':4}"


def print_table(results: dict, tasks, conditions) -> None:
    print("\nTracking error (deg; measured - reference; steady = t >= %g s) and mean delivered level" % SKIP_S)
    head = (f"{'task / condition':<26} {'controller':<16}| {'hip RMS':>7} {'max':>6} {'knee RMS':>8} {'max':>6} "
            f"| {'whole: hip':>10} {'knee':>6} | {'/PID: hip':>9} {'knee':>6} | "
            + " ".join(f"{m:>4}" for m in MUSCLE_SHORT) + " sat%")
    print(head)
    print("-" * len(head))
    for task in tasks:
        print(TASK_LABELS[task])
        for condition in conditions:
            pid = results.get((BASELINE, task, condition))
            for index, controller in enumerate(CONTROLLERS):
                run = results.get((controller, task, condition))
                if run is None:
                    continue
                s, w = run["measured"]["steady"], run["measured"]["whole"]
                ratios = [steady_rms(run, j) / steady_rms(pid, j) if pid else None for j in ("hip", "knee")]
                label = f"  {CONDITION_LABELS[condition]}" if index == 0 else ""
                print(f"{label:<26} {controller:<16}| {s['rms_deg']['hip']:7.3f} {s['max_deg']['hip']:6.2f} "
                      f"{s['rms_deg']['knee']:8.3f} {s['max_deg']['knee']:6.2f} | {w['rms_deg']['hip']:10.3f} "
                      f"{w['rms_deg']['knee']:6.3f} | {_f(ratios[0], 3, 9)} {_f(ratios[1], 3, 6)} | "
                      + " ".join(f"{run['mean_level'][m]:4.2f}" for m in MUSCLE_SHORT)
                      + f" {run['saturated_pct']:4.1f}")
    print("  ratio /PID: this controller's steady RMS over PID's, same task and condition (PID measured in "
          "this run); sat%: share of muscle-ticks at level 1")
    noisy = [(key, run) for key, run in results.items() if "true" in run and key[1] in tasks]
    if noisy:
        print("\n(c) goniometer noise: error of the leg's TRUE angle (the measured error above includes the "
              f"{NOISE_DEG:g} deg noise)")
        for task in tasks:
            for controller in CONTROLLERS:
                run = results.get((controller, task, "noise"))
                if run and "true" in run:
                    s = run["true"]["steady"]
                    print(f"  {TASK_LABELS[task]:<28} {controller:<16} hip RMS {s['rms_deg']['hip']:6.3f} max "
                          f"{s['max_deg']['hip']:5.2f}   knee RMS {s['rms_deg']['knee']:6.3f} max "
                          f"{s['max_deg']['knee']:5.2f}")
    steps = [(key, run) for key, run in results.items() if key[1] == "step"]
    if steps:
        print(f"\nKnee step {STEP_FROM_DEG:g} -> {STEP_TO_DEG:g} deg at t = {STEP_AT_S:g} s (true knee angle): "
              f"rise time 10-90 %, overshoot, settling into +-{SETTLE_BAND_DEG:g} deg")
        for condition in conditions:
            for controller in CONTROLLERS:
                run = results.get((controller, "step", condition))
                if run:
                    st = run["step"]
                    print(f"  {CONDITION_LABELS[condition]:<20} {controller:<16} rise {_s(st['rise_time_s'])}   "
                          f"overshoot {st['overshoot_pct']:5.1f} %   settling {_s(st['settling_time_s'])}   "
                          f"final error {st['final_error_deg']:+6.2f} deg")


def print_gait(search: dict) -> None:
    print(f"\nGait period search, (a) nominal: max(RMS hip, RMS knee) over t >= {SKIP_S:g} s, limit "
          f"{GAIT_LIMIT_DEG:g} deg")
    periods = sorted({row["period_s"] for entry in search.values() for row in entry["periods"]})
    print(f"  {'controller':<16}" + "".join(f"{p:>7g} s" for p in periods) + "   shortest within 3 deg")
    for controller, entry in search.items():
        worst = {row["period_s"]: row for row in entry["periods"]}
        cells = "".join(f"{worst[p]['worst_deg']:8.2f}{'' if worst[p]['pass'] else '*'}" if p in worst else " " * 9
                        for p in periods)
        shortest = "none" if entry["shortest_period_s"] is None else f"{entry['shortest_period_s']:g} s"
        extra = (f" (also within at {', '.join(f'{p:g}' for p in entry['shorter_isolated_passes'])} s)"
                 if entry["shorter_isolated_passes"] else "")
        print(f"  {controller:<16}" + cells + f"   {shortest}{extra}")
        print(f"  {'  sat%':<16}" + "".join(f"{worst[p]['saturated_pct']:8.1f} " if p in worst else " " * 9
                                          for p in periods))
    print("  (* over the limit; sat%: share of muscle-ticks at level 1)")


def print_lockstep(checks: list[dict]) -> None:
    print("\nLockstep over Zenoh vs offline (knee sine 0.25 Hz, nominal; whole-run RMS as `fesloop run` computes it)")
    for check in checks:
        name = check["controller"]
        if not check["ok"]:
            print(f"  {name:<16} session FAILED: {' | '.join(check['error'])}")
            continue
        rec, off = check["recorded_rms_deg"], check["offline_rms_deg"]
        print(f"  {name:<16} recorded knee RMS {rec['knee']:.12f} hip {rec['hip']:.12f} | offline knee "
              f"{off['knee']:.12f} hip {off['hip']:.12f} | states: {check['ticks']} ticks, max |diff| "
              f"{check['max_state_difference_rad']:.3g} rad, bit-identical {'yes' if check['bit_identical'] else 'NO'}"
              f", missed {check['missed']} ({check['seconds']:.1f} s)")
        if check["recorded_steady"]:
            print(f"  {'':<16} steady knee RMS: recorded {check['recorded_steady']['knee']:.12f}, offline "
                  f"{check['offline_steady']['knee']:.12f}   -> {'EQUAL' if check['equal'] else 'DIFFERENT'}")
        if not check["grid_equal"]:
            print(f"  {'':<16} NOTE: the grid's run of this config gave steady knee RMS "
                  f"{check['grid_steady']['knee']:.12f}: the source changed while the benchmark ran")


# --- figure --------------------------------------------------------------------------------------
def plot(results: dict, search: dict, tasks, conditions, path: Path) -> None:
    from fesloop.analysis.figures import save_figure
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figure, axes = plt.subplots(3, 1, figsize=(12, 11), gridspec_kw={"height_ratios": [3, 3, 2]})
    cells = [(t, c) for t in tasks for c in conditions if any((k, t, c) in results for k in CONTROLLERS)]
    x = np.arange(len(cells))
    width = 0.8 / len(CONTROLLERS)
    colours = {"pid": "tab:red", "feedforward": "tab:blue", "pid+feedforward": "tab:green"}
    short = {"sine_0.25hz": "sine 0.25 Hz", "sine_0.5hz": "sine 0.5 Hz", "step": "step", "gait_4s": "gait 4 s"}
    for axis, joint in ((axes[0], "knee"), (axes[1], "hip")):
        if joint == "knee":
            axis.axhspan(2.0, 6.0, color="0.88", zorder=0, label="literature: 2-6 deg (FES knee)")
        for index, controller in enumerate(CONTROLLERS):
            values = [steady_rms(results[(controller, t, c)], joint) if (controller, t, c) in results else np.nan
                      for t, c in cells]
            axis.bar(x + (index - 1) * width, values, width, label=controller, color=colours[controller], zorder=2)
        if joint == "knee":
            for (task, condition), position in zip(cells, x):
                limit = {"nominal": 1.5, "model_error": 3.0}.get(condition) if task == "sine_0.25hz" else None
                if limit:
                    axis.hlines(limit, position - 0.45, position + 0.45, color="k", lw=2, zorder=3,
                                label="floor (PID+FF)" if condition == "nominal" else None)
        axis.set_yscale("log")
        axis.set_ylabel(f"{joint} RMS error (deg), t >= {SKIP_S:g} s")
        axis.set_xticks(x, [f"{short[t]}\n({SHORT[c]})" for t, c in cells], fontsize=8)
        axis.grid(axis="y", alpha=0.3, which="both", zorder=0)
        axis.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.0, 1.0))
    axes[0].set_title("Steady tracking error per task and condition (log scale); (a) nominal, (b) plant 10 % off "
                      "the model, (c) goniometer noise 0.5 deg (measured error)", fontsize=10)
    for controller, entry in search.items():
        rows = entry["periods"]
        axes[2].plot([r["period_s"] for r in rows], [r["worst_deg"] for r in rows], "o-", label=controller,
                     color=colours[controller])
    axes[2].axhline(GAIT_LIMIT_DEG, color="k", ls="--", lw=1, label=f"{GAIT_LIMIT_DEG:g} deg")
    axes[2].set_yscale("log")
    axes[2].set_xlabel("gait cycle period (s)")
    axes[2].set_ylabel("max(RMS hip, knee) (deg)")
    axes[2].set_title("Gait cycle, (a) nominal: error against the cycle's period", fontsize=10)
    axes[2].grid(alpha=0.3, which="both")
    axes[2].legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.0, 1.0))
    save_figure(figure, path)


# --- main ----------------------------------------------------------------------------------------
def main(args: argparse.Namespace) -> int:
    started = time.perf_counter()
    tasks = ("sine_0.25hz", "step") if args.quick else TASKS
    conditions = ("nominal", "model_error") if args.quick else CONDITIONS
    periods = QUICK_GAIT_PERIODS_S if args.quick else GAIT_PERIODS_S
    lockstep_controllers = () if args.no_lockstep else (("pid+feedforward",) if args.quick else tuple(CONTROLLERS))
    tables = shipped_controller_tables()
    if args.keep:
        directory = Path(args.keep).resolve()
        directory.mkdir(parents=True, exist_ok=True)
        holder = None
    else:
        holder = tempfile.TemporaryDirectory(prefix="bench_tracking-")
        directory = Path(holder.name)
    try:
        noise_ok = check_noise_model()
        perturbed, changes = write_perturbed_subject(directory)
        jobs, seen = [], set()
        grid = [(c, t, k) for t in tasks for k in conditions for c in CONTROLLERS]
        grid += [(c, f"gait_{p:g}s", "nominal") for p in periods for c in CONTROLLERS]
        for controller, task, condition in grid:
            if (controller, task, condition) in seen:
                continue
            seen.add((controller, task, condition))
            path = write_session(directory, controller, tables[controller], task, condition, perturbed)
            jobs.append({"controller": controller, "task": task, "condition": condition, "config": str(path),
                         "noise_model_ok": noise_ok})
        workers = max(1, min(args.jobs or os.cpu_count() or 1, len(jobs)))
        print(f"bench_tracking: {len(jobs)} offline runs ({len(CONTROLLERS)} controllers x {len(tasks)} tasks x "
              f"{len(conditions)} conditions + the gait period search) on {workers} processes, then "
              f"{len(lockstep_controllers)} lockstep session(s) over Zenoh; configs in {directory}")
        shipped = ", ".join(f"configs/{file}" for file in CONTROLLERS.values())
        print(f"  controllers: shipped [controller] tables of {shipped}")
        print(f"  (b) truth leg {perturbed.name}: inertia x1.1 (thigh, shank J), passive c1, c3, c5, c6 x1.1 "
              f"(c5 = c6 = 0; c2, c4 kept), torque_angle a0..a2 x0.9 (all four muscles)")
        print(f"  (c) noise {NOISE_DEG:g} deg, seed {NOISE_SEED}; true-angle error "
              f"{'reconstructed (noise model checked against Plant)' if noise_ok else 'NOT available (check failed)'}")
        results = {}
        print("  starting the workers (each loads the compiled integrator; a changed source recompiles it) ...",
              flush=True)
        context = multiprocessing.get_context("spawn")
        with context.Pool(workers) as pool:
            for done, run in enumerate(pool.imap_unordered(run_job, jobs), 1):
                results[(run["controller"], run["task"], run["condition"])] = run
                s = run["measured"]["steady"]["rms_deg"]
                print(f"  [{done:3d}/{len(jobs)}] {time.perf_counter() - started:6.1f} s  {run['controller']:<16} "
                      f"{run['task']:<12} {run['condition']:<12} RMS hip {s['hip']:7.3f} knee {s['knee']:7.3f} deg "
                      f"({run['seconds']:.1f} s)", flush=True)
        sessions = []
        for controller in lockstep_controllers:
            config = Path(results[(controller, "sine_0.25hz", "nominal")]["config"])
            print(f"  lockstep session over Zenoh: {controller} ({config.name}) ...", flush=True)
            sessions.append((controller, lockstep_session(config, directory)))
        checks = []
        if sessions:
            print("  offline twins of the sessions (fresh processes) ...", flush=True)
            with context.Pool(workers) as pool:
                twins = pool.map(offline_twin, [session["config"] for _, session in sessions])
            for (controller, session), twin in zip(sessions, twins):
                check = compare_lockstep(session, twin, results[(controller, "sine_0.25hz", "nominal")])
                check["controller"] = controller
                checks.append(check)

        print_table(results, tasks, conditions)
        search = gait_search(results, periods)
        print_gait(search)
        verdicts = floors(results)
        print("\nFloors")
        for verdict in verdicts:
            detail = (f"{verdict['value_deg']:.3f} deg" if "value_deg" in verdict else
                      f"{verdict['cells']} task x condition cells" + (f"; loses: {'; '.join(verdict['losses'])}"
                                                                       if verdict["losses"] else ""))
            print(f"  {'PASS' if verdict['pass'] else 'FAIL'}  {verdict['floor']}: {detail}")
        print("  literature: 2-6 deg RMS for FES knee tracking, PID worst (see the table's PID rows)")
        if checks:
            print_lockstep(checks)
        elapsed = time.perf_counter() - started
        print(f"\ntotal {elapsed:.1f} s")

        if args.json:
            document = {"benchmark": "bench_tracking", "quick": args.quick, "rate_hz": RATE_HZ, "skip_s": SKIP_S,
                        "noise": {"deg": NOISE_DEG, "seed": NOISE_SEED, "true_error_reconstructed": noise_ok},
                        "model_error": {"scale": PERTURBATION, "changes": changes},
                        "controllers": {name: {"config": f"configs/{file}", "table": tables[name]}
                                        for name, file in CONTROLLERS.items()},
                        "tasks": {t: task_spec(t) for t in sorted({r["task"] for r in results.values()})},
                        "runs": [dict(run, config=Path(run["config"]).name) for run in results.values()],
                        "gait_search": search, "floors": verdicts,
                        "lockstep": [dict(c, config=Path(c["config"]).name) for c in checks],
                        "seconds": elapsed}
            Path(args.json).write_text(json.dumps(document, indent=2) + "\n", encoding="utf-8")
            print(f"wrote {args.json}")
        if args.plot:
            plot(results, search, tasks, conditions, Path(args.plot))
            print(f"wrote {args.plot}")
        return 0 if all(c.get("equal") for c in checks) else 1
    finally:
        if holder is not None:
            holder.cleanup()


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="a fast subset (see the module docstring)")
    parser.add_argument("--json", help="write the results as JSON to this path")
    parser.add_argument("--plot", help="write a figure (PNG) to this path")
    parser.add_argument("--jobs", type=int, default=0, help="worker processes (default: the CPU count)")
    parser.add_argument("--no-lockstep", action="store_true", help="skip the lockstep sessions over Zenoh")
    parser.add_argument("--keep", metavar="DIR", help="write the configs and recordings into DIR and keep them")
    sys.exit(main(parser.parse_args()))
