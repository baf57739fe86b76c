"""Where numba keeps the compiled kernels: a directory named after the sources they are built from.

numba's cache checks only the modification time of the file that holds the function it
compiled. The integrator's kernel inlines the equations and every effect's hooks from other
files (and the feedforward controller and the identification fits inline the equations), so an
edit there, a ``git pull`` or an upgrade, would go on running the old machine code: the wrong
physics, silently (seen: a changed friction form gave 0.24 rad of difference until the cache
was cleared). `configure` points numba at ``<cache>/fesloop/numba-<digest>``, where the digest
is a hash of every source a kernel is built from, so that any edit is a fresh compile.

It must run before the first ``numba.njit(cache=True)`` is applied (numba picks a function's
cache directory when it is decorated), so every module with kernels imports numba from here,
configured: ``from fesloop.leg.compile_cache import numba``. Nothing else imports numba, so
a process that reads no subject file and runs no kernel (the stimulator node, `fesloop report`)
never pays its import (about half a second of CPU). ``NUMBA_CACHE_DIR``,
when set, is the base instead of ``$XDG_CACHE_HOME`` (default ``~/.cache``); an unwritable base
lets numba fall back to its own places, as before.
"""

from __future__ import annotations

import hashlib
import os
from pathlib import Path

__all__ = ["KERNEL_SOURCES", "sources_digest", "configure", "numba"]

_ROOT = Path(__file__).resolve().parent  # leg/ (installed as fesloop.leg)
_FESLOOP = _ROOT.parent
# every file whose code a cached kernel compiles or inlines
KERNEL_SOURCES = (sorted(_ROOT.glob("*.py")) + sorted((_ROOT / "effects").glob("*.py"))
                  + [_FESLOOP / "controllers" / "feedforward.py", _FESLOOP / "analysis" / "identify" / "joint.py"])


def sources_digest(paths=KERNEL_SOURCES) -> str:
    """A hash of the files' names and contents (16 hex digits); a missing file counts as empty."""
    digest = hashlib.sha256()
    for path in paths:
        digest.update(path.name.encode())
        try:
            digest.update(path.read_bytes())
        except OSError:
            pass
    return digest.hexdigest()[:16]


def configure() -> Path:
    """Set numba's cache directory for this process (returned)."""
    import numba

    base = os.environ.get("NUMBA_CACHE_DIR") or os.path.join(
        os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache"), "fesloop")
    directory = Path(base) / f"numba-{sources_digest()}"
    numba.config.CACHE_DIR = str(directory)
    return directory


configure()
import numba  # noqa: E402 - configured above; the kernels' modules take it from here
