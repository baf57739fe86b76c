"""Many simulations at once: trials of different lengths and parameter sets, on every core.

The compiled integrator releases the GIL, so a thread pool runs one (parameter set, trial)
pair per core with no copying and no process start-up; `simulate_batch` would need one shared
time grid, which a set of measured trials does not have. A simulation asked for again with the
same inputs is taken from a shared store of results (`CACHE_BYTES`) instead of being run again.
"""

from __future__ import annotations

import hashlib
import os
import threading
import weakref
from collections import OrderedDict
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np

from fesloop.leg.integrator import integrate
from fesloop.leg.state import LegState, joint_angles
from fesloop.leg.trial import Trial

__all__ = ["PreparedTrial", "prepare", "Engine", "FIT_MAX_STEP", "CACHE_BYTES", "forget_results"]

FIT_MAX_STEP = 5e-3
"""RK4 step used while fitting, s: 2 steps per 10 ms sample, within 6e-5 rad of the accurate
default (bench_leg), 150x below 0.5 deg of goniometer noise, and half the cost of 2.5 ms."""


CACHE_BYTES = 256 * 2 ** 20
"""Simulation results kept for reuse, bytes, least recently used dropped first. A discover run
asks for the same simulation again in different phases (the verdict's start correction and the
result's own states, the term's regression at zero coefficients and the states it was read
from, a noise test repeated at the same fit): the integrator is deterministic, so a result is
reused when every input it was given is the same, compared by content (a digest of the bytes),
not by which object asked. 256 MiB holds some 600 passes of the hidden-leg fit set's angles."""


class _Results:
    """The shared store of simulation results, by a digest of every input of `integrate`."""

    def __init__(self, budget: int):
        self.budget = budget
        self._entries: OrderedDict[bytes, np.ndarray] = OrderedDict()
        self._bytes = 0
        self._lock = threading.Lock()
        self._digests: dict[int, tuple[weakref.ref, bytes]] = {}  # id(array) -> (the array, its digest)

    def digest(self, array: np.ndarray) -> bytes:
        """A digest of `array`'s bytes (and shape); remembered per array object (the trials'
        inputs are hashed once, not once per simulation), forgotten when the array is. The
        arrays of a PreparedTrial and a ModelSpace are never written after they are made."""
        key = id(array)
        with self._lock:
            known = self._digests.get(key)
            if known is not None and known[0]() is array:
                return known[1]
        array_c = np.ascontiguousarray(array)
        value = hashlib.blake2b(array_c.view(np.uint8).ravel(), digest_size=16,
                                person=str(array_c.shape).encode()[:16]).digest() + str(array_c.dtype).encode()
        try:
            ref = weakref.ref(array, lambda _, key=key: self._digests.pop(key, None))
        except TypeError:
            return value
        with self._lock:
            self._digests[key] = (ref, value)
        return value

    def get(self, key: bytes, full: bool) -> np.ndarray | None:
        """A copy (callers may write into what they get) of the states (full) or angles."""
        with self._lock:
            for k in ((key + b"F",) if full else (key + b"A", key + b"F")):
                found = self._entries.get(k)
                if found is not None:
                    self._entries.move_to_end(k)
                    return found.copy() if full or k.endswith(b"A") else np.ascontiguousarray(joint_angles(found))
        return None

    def clear(self) -> None:
        with self._lock:
            self._entries.clear()
            self._bytes = 0

    def put(self, key: bytes, full: bool, result: np.ndarray) -> None:
        stored = np.array(result, copy=True)  # angles: not a view that would keep the full states alive
        with self._lock:
            k = key + (b"F" if full else b"A")
            if k in self._entries:
                return
            self._entries[k] = stored
            self._bytes += stored.nbytes
            while self._bytes > self.budget and self._entries:
                _, dropped = self._entries.popitem(last=False)
                self._bytes -= dropped.nbytes


_RESULTS = _Results(CACHE_BYTES)


def forget_results() -> None:
    """Empty the store: a benchmark's case then costs what it costs alone (trials of the same
    protocol, start and model in an earlier case would otherwise be reused, correctly but
    not as a single run would)."""
    _RESULTS.clear()


@dataclass(frozen=True)
class PreparedTrial:
    """A trial as the integrator wants it. measured (n, 2) hip, knee angles, rad."""

    trial: Trial
    time: np.ndarray
    levels: np.ndarray
    torques: np.ndarray
    measured: np.ndarray
    start: np.ndarray  # hip angle, knee angle, hip velocity, knee velocity

    @property
    def name(self) -> str:
        return self.trial.name

    @property
    def samples(self) -> int:
        return self.time.size


def prepare(trial: Trial) -> PreparedTrial:
    return PreparedTrial(trial=trial, time=np.ascontiguousarray(trial.time, dtype=float),
                         levels=np.ascontiguousarray(trial.levels, dtype=float),
                         torques=np.ascontiguousarray(trial.torques, dtype=float),
                         measured=np.column_stack([trial.hip_angle, trial.knee_angle]).astype(float),
                         start=np.array([trial.hip_angle[0], trial.knee_angle[0], trial.hip_velocity0,
                                         trial.knee_velocity0], dtype=float))


class Engine:
    """Runs simulations of a `ModelSpace` on `PreparedTrial`s over a pool of threads.

    Use as a context manager, or call `close`. workers: threads (default: the machine's cores).
    reuse: take a result from the shared store when one of the same inputs is there (False: a
    timing, which must simulate every time).
    """

    def __init__(self, workers: int | None = None, max_step: float = FIT_MAX_STEP, *, reuse: bool = True):
        self.workers = workers or os.cpu_count() or 1
        self.max_step = float(max_step)
        self.reuse = reuse
        self._pool = ThreadPoolExecutor(max_workers=self.workers) if self.workers > 1 else None
        self.simulations = 0  # run by the integrator (a result reused from the store is not counted)
        self.simulated_seconds = 0.0
        self.reused = 0  # asked for and found in the store (`CACHE_BYTES`)

    def __enter__(self) -> "Engine":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=True)
            self._pool = None

    def _inputs(self, space, values, trial: PreparedTrial, max_step: float):
        """The arguments of `integrate` for one simulation, and their digest."""
        p, epar = space.vectors(values)
        x0 = LegState(0.0, *trial.start, effect_states=space.rested_state).to_vector()
        torques = space.torques(values, trial)
        args = (p, space.codes, space.par_offsets, space.state_offsets, epar, x0, float(trial.time[0]),
                trial.time, trial.time, trial.levels, torques, max_step)
        d = _RESULTS.digest  # the arrays a space or a trial holds, hashed once each; the small ones as they are
        key = b"".join([np.asarray(p, dtype=float).tobytes(), np.asarray(epar, dtype=float).tobytes(),
                        np.asarray(x0, dtype=float).tobytes(), d(space.codes), d(space.par_offsets),
                        d(space.state_offsets), d(trial.time), d(trial.levels), d(torques),
                        np.float64(max_step).tobytes()])
        return args, hashlib.blake2b(key, digest_size=16).digest()

    @staticmethod
    def _integrate(args, full: bool) -> np.ndarray:
        states = integrate(*args)
        return states if full else joint_angles(states)

    def run(self, jobs, *, full: bool = False, max_step: float | None = None) -> list[np.ndarray]:
        """Simulate each (space, values, trial) in `jobs`; the angles (n, 2) rad of each, or
        with full=True every state (n, nx), in the order of `jobs`. max_step: s, default the
        engine's. A simulation whose inputs are all those of one already run (`_Results`) is
        not run again, nor one asked for twice in `jobs`."""
        jobs = list(jobs)
        max_step = self.max_step if max_step is None else float(max_step)
        out: list[np.ndarray | None] = [None] * len(jobs)
        pending: dict[bytes, list[int]] = {}
        todo = []  # (key, args, samples)
        for i, (space, values, trial) in enumerate(jobs):
            args, key = self._inputs(space, values, trial, max_step)
            if key in pending and self.reuse:
                pending[key].append(i)
                continue
            found = _RESULTS.get(key, full) if self.reuse else None
            if found is not None:
                out[i] = found
                self.reused += 1
                continue
            pending.setdefault(key, []).append(i)
            todo.append((key, args, trial))
        self.reused += len(jobs) - len(todo) - sum(r is not None for r in out)
        self.simulations += len(todo)
        self.simulated_seconds += sum(float(t.time[-1] - t.time[0]) for _, _, t in todo)
        if self._pool is None or len(todo) == 1:
            results = [self._integrate(args, full) for _, args, _ in todo]
        else:
            # longest first, so that no thread is left with a long trial at the end
            order = sorted(range(len(todo)), key=lambda i: -todo[i][2].samples)
            futures = {i: self._pool.submit(self._integrate, todo[i][1], full) for i in order}
            results = [futures[i].result() for i in range(len(todo))]
        if not self.reuse:
            return results
        for (key, _, _), result in zip(todo, results):
            _RESULTS.put(key, full, result)
            first, *rest = pending[key]
            out[first] = result
            for i in rest:
                out[i] = result.copy()
        return out
