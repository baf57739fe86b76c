"""Shared fixtures: the shipped subject, paths, and helpers to run the CLI."""

from __future__ import annotations

import contextlib
import io
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(Path(__file__).resolve().parent))


@pytest.fixture(scope="session")
def repo() -> Path:
    return REPO


@pytest.fixture(scope="session")
def default_subject():
    from fesloop.leg import load_subject

    return load_subject(REPO / "subjects" / "default.toml")


def run_cli(*args, cwd=None, timeout=300) -> subprocess.CompletedProcess:
    """Run the installed `fesloop` console script as a user would, in a process of its own
    (about 1-2 s of interpreter and import start on this machine: for what needs a process)."""
    return subprocess.run([sys.executable, "-m", "fesloop.cli", *map(str, args)], cwd=cwd, capture_output=True,
                          text=True, timeout=timeout)


def cli(*args) -> subprocess.CompletedProcess:
    """`fesloop ARGS` in this process through `fesloop.cli.main`: its exit status (argparse's
    `sys.exit(2)` included), stdout and stderr, as run_cli returns them, without a process
    start. An exception that main lets through (a traceback a user would see) fails the test."""
    from fesloop.cli import main

    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            status = main([str(a) for a in args])
        except SystemExit as exit_:
            status = exit_.code if isinstance(exit_.code, int) else (0 if exit_.code is None else 1)
    return subprocess.CompletedProcess(["fesloop", *map(str, args)], status, out.getvalue(), err.getvalue())


def pytest_collection_modifyitems(config, items):
    """The `slow` tests (`discover` runs: minutes of both cores) first, the rest in their order.
    With the README's `-n 2` one worker starts on them while the other runs the sessions and
    CLI tests, which mostly wait on the wall clock; last, they would be the run's long tail.
    The sort is stable: the slow tests keep their order among themselves, the others theirs
    (a module with both runs its slow ones first, on the one worker its scope is sent to)."""
    items.sort(key=lambda item: item.get_closest_marker("slow") is None)


@pytest.fixture(scope="session", autouse=True)
def compiled_leg_model():
    """The leg model's kernels (the integrator, the feedforward's inverse model) compiled into
    numba's cache before a test starts a node. On a fresh machine the first process to need them
    compiles them for half a minute or more; a session's plant doing that while the other worker
    compiled too missed its start-up timeout. So each worker runs a two-tick offline loop of the
    demo session first, under a lock in the cache directory: one compiles, the other waits and
    then loads the cache."""
    import fcntl

    from fesloop.leg import compile_cache
    from fesloop.nodes.config import load_session
    from fesloop.nodes.offline import run_offline

    directory = compile_cache.configure()
    directory.mkdir(parents=True, exist_ok=True)
    with open(directory / "compiling.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        run_offline(load_session(REPO / "configs" / "demo.toml"), ticks=2)
