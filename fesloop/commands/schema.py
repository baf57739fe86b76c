"""``fesloop schema session|subject [--out FILE]``: the JSON Schema of a config file.

Written from the same declarations that parse the files (`fesloop.schema` Tables, by msgspec),
so an editor that validates TOML against a JSON Schema (e.g. Taplo / Even Better TOML with
``#:schema ./session.schema.json`` on a file's first line) flags an unknown key, a wrong type or
an out-of-range number as you type. The checks across fields (a centre of mass beyond the
segment, ...) are `fesloop run`'s: the schema cannot say them.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

FILES = ("session", "subject")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("file", choices=FILES, help="session: a session config (fesloop run); subject: a subject model")
    parser.add_argument("--out", metavar="FILE", help="write it here (default: print it)")


def run(args: argparse.Namespace) -> int:
    from fesloop.errors import UserError

    if args.file == "session":
        from fesloop.nodes.config import session_schema as schema
    else:
        from fesloop.leg.subject_file import subject_schema as schema
    text = json.dumps(schema(), indent=2) + "\n"
    if args.out is None:
        print(text, end="")
        return 0
    try:
        Path(args.out).write_text(text, encoding="utf-8")
    except OSError as error:
        raise UserError(f"{args.out}: cannot write the schema ({error.strerror})") from None
    print(f"schema: {args.file} file -> {args.out}")
    return 0
