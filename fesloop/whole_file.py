"""Every output file is written whole or not at all: into a temporary file beside it, renamed
over the target only once it is complete (`os.replace`, atomic within a directory on POSIX and
Windows). A command stopped by an error, an exception, Ctrl-C or a kill leaves the previous file
(or none), never a half-written one.

    with whole(path) as partial:      # partial: a Path with the same suffix (savefig reads it)
        figure.savefig(partial)
    write_text(path, text)            # the common case
"""

from __future__ import annotations

import os
from contextlib import contextmanager
from pathlib import Path

__all__ = ["whole", "write_text"]


@contextmanager
def whole(path: str | os.PathLike):
    """A temporary path beside `path` to write to; renamed to `path` when the block ends
    without an exception, removed otherwise."""
    path = Path(path)
    partial = path.with_name(f".{path.stem}.{os.getpid()}.partial{path.suffix}")
    try:
        yield partial
        os.replace(partial, path)
    finally:
        partial.unlink(missing_ok=True)


def write_text(path: str | os.PathLike, text: str) -> None:
    """`Path(path).write_text(text, encoding="utf-8")`, whole or not at all."""
    with whole(path) as partial:
        partial.write_text(text, encoding="utf-8")
