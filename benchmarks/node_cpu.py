"""CPU time per tick of each node process of a session, read from Linux's /proc.

Wall-clock ticks/s on a shared 2-core machine moves with the neighbours' load; the CPU a tick
costs each node moves much less, so it is the figure to compare before/after a change. A
sampler thread reads utime + stime (all threads: Python's and Zenoh's) of every
``fesloop.cli node NAME`` process below a root process every `SAMPLE_S`, and the CPU spent
inside a time window (the session's loop, from its own clock) is interpolated from the samples
on either side: start-up (imports, numba, Zenoh) and shutdown are left out.

    with NodeCpu(root_pid) as cpu:
        ... run the session ...
    cpu.per_tick_us(start_unix_s, end_unix_s, ticks)  -> {"plant": 290.1, ...}
    cpu.rss_bytes(unix_s)  -> {"plant": 61_000_000, ...}   (resident memory, sampled every RSS_S)
"""

from __future__ import annotations

import os
import threading
import time

__all__ = ["NodeCpu", "process_cpu_s", "process_rss_bytes", "SAMPLE_S", "RSS_S"]

SAMPLE_S = 0.02
RSS_S = 1.0
_PAGE = os.sysconf("SC_PAGE_SIZE")
_TICKS_PER_S = os.sysconf("SC_CLK_TCK")


def process_cpu_s(pid: int) -> float:
    """utime + stime of process `pid`, all its threads, in s (OSError once it is gone)."""
    with open(f"/proc/{pid}/stat", "rb") as stat:
        fields = stat.read().rsplit(b")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / _TICKS_PER_S


def process_rss_bytes(pid: int) -> int:
    """Resident memory of process `pid`, bytes (OSError once it is gone)."""
    with open(f"/proc/{pid}/statm", "rb") as statm:
        return int(statm.read().split()[1]) * _PAGE


def _parent(pid: int) -> int:
    with open(f"/proc/{pid}/stat", "rb") as stat:
        return int(stat.read().rsplit(b")", 1)[1].split()[1])


def _node_name(pid: int) -> str | None:
    """NAME of a ``... -m fesloop.cli node NAME ...`` process, else None."""
    with open(f"/proc/{pid}/cmdline", "rb") as cmdline:
        argv = cmdline.read().split(b"\0")
    if b"fesloop.cli" in argv and b"node" in argv[:-1]:
        return argv[argv.index(b"node") + 1].decode()
    return None


class NodeCpu:
    """Samples the CPU time of the node processes below `root_pid` until the context ends."""

    def __init__(self, root_pid: int):
        self.root_pid = root_pid
        self.samples: list[tuple[float, dict[str, float]]] = []  # (unix time, {node: CPU s})
        self.memory: list[tuple[float, dict[str, int]]] = []  # (unix time, {node: RSS bytes}), every RSS_S
        self._pids: dict[int, str] = {}
        self._done = threading.Event()
        self._thread = threading.Thread(target=self._run, name="node-cpu", daemon=True)

    def __enter__(self) -> NodeCpu:
        self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self._done.set()
        self._thread.join()

    def _below_root(self, pid: int) -> bool:
        try:
            while pid > 1:
                pid = _parent(pid)
                if pid == self.root_pid:
                    return True
        except OSError:
            pass
        return False

    def _discover(self) -> None:
        for entry in os.listdir("/proc"):
            if not entry.isdigit() or int(entry) in self._pids:
                continue
            pid = int(entry)
            try:
                name = _node_name(pid)
            except OSError:
                continue
            if name is not None and self._below_root(pid):
                self._pids[pid] = name

    def _run(self) -> None:
        next_discovery = next_rss = 0.0
        while not self._done.is_set():
            now = time.monotonic()
            if now >= next_discovery and len(self._pids) < 5:  # the nodes start one after another (5 with a viewer)
                self._discover()
                next_discovery = now + 0.25
            row = {}
            for pid, name in self._pids.items():
                try:
                    row[name] = process_cpu_s(pid)
                except OSError:  # exited (its last sample stays the last word)
                    pass
            self.samples.append((time.time(), row))
            if now >= next_rss:
                next_rss = now + RSS_S
                memory = {}
                for pid, name in self._pids.items():
                    try:
                        memory[name] = process_rss_bytes(pid)
                    except OSError:
                        pass
                self.memory.append((time.time(), memory))
            self._done.wait(SAMPLE_S)

    def rss_bytes(self, unix_s: float, after: bool = True) -> dict[str, int]:
        """Each node's resident memory in the first sample at or after `unix_s` (after=False:
        the last at or before it)."""
        rows = self.memory if after else reversed(self.memory)
        found: dict[str, int] = {}
        for stamp, row in rows:
            if (stamp >= unix_s) if after else (stamp <= unix_s):
                for name, value in row.items():
                    found.setdefault(name, value)
        return found

    def cpu_at(self, name: str, unix_s: float) -> float:
        """CPU s that node `name` had used at `unix_s`, interpolated between two samples."""
        before = None
        for stamp, row in self.samples:
            if name not in row:
                continue
            if stamp >= unix_s:
                if before is None:
                    return row[name]
                (t0, c0), (t1, c1) = before, (stamp, row[name])
                return c0 + (c1 - c0) * (unix_s - t0) / (t1 - t0) if t1 > t0 else c1
            before = (stamp, row[name])
        if before is None:
            raise ValueError(f"no CPU samples of node {name!r}")
        return before[1]

    def per_tick_us(self, start_unix_s: float, end_unix_s: float, ticks: int) -> dict[str, float]:
        """CPU us per tick of every node seen, over [start, end] (the loop's own time)."""
        names = sorted({name for _, row in self.samples for name in row}, key=lambda name: _ORDER.get(name, 9))
        return {name: (self.cpu_at(name, end_unix_s) - self.cpu_at(name, start_unix_s)) / ticks * 1e6
                for name in names}


_ORDER = {"plant": 0, "controller": 1, "stimulator": 2, "recorder": 3, "viewer": 4}
