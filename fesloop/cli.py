"""The ``fesloop`` console script: parses the sub-command and hands over to its module.

Exit status: 0 on success, 2 on a user error (one line on stderr, no traceback), 130 when
interrupted, 141 when the reader of its output went away (`fesloop discover ... | head`): as a
shell tool killed by SIGPIPE, quietly.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys

from fesloop import __version__
from fesloop.errors import EXIT_USER_ERROR, UserError

# name -> (module under fesloop.commands, one-line help). Order is the order of `--help`.
COMMANDS: dict[str, tuple[str, str]] = {
    "demo": ("demo", "run the shipped 10 s demo session, record it and draw a figure"),
    "run": ("run", "run a session: start the nodes on loopback Zenoh, record, summarise"),
    "node": ("node", "run one node alone (plant, controller, stimulator, recorder, viewer)"),
    "keys": ("keys", "make a secured session's credentials: a throw-away CA, a certificate, key and password per node"),
    "schema": ("schema", "write the JSON Schema of the session config or the subject file, for editors to check them"),
    "swap": ("swap", "swap the controller of a running session, without a bump"),
    "simulate": ("simulate", "drive a subject model with a trial's inputs, offline"),
    "fit": ("fit", "fit a subject's passive and muscle parameters from pull, drop or isokinetic tests"),
    "emulate": ("emulate", "emulate a stimulator (RehaStim 2) on a pseudo-terminal, logging its pulse trains"),
    "replay": ("replay", "publish a recorded session back on Zenoh at its recorded timing"),
    "report": ("report", "metrics (JSON) and figures (PNG) of a recorded session or a CSV trial"),
    "recover": ("recover", "rewrite a truncated recording (its recorder was killed) as a complete, indexed MCAP file"),
    "animate": ("animate", "a stick-figure animation (GIF/MP4) of a recorded session or a CSV trial"),
    "tune": ("tune", "linearise the plant and propose PID gains (python-control)"),
    "discover": ("discover", "find the effect a subject model is missing from measured trials, add it, show the gap"),
}


class _Parser(argparse.ArgumentParser):
    """argparse that exits with our user-error status and a one-line message."""

    def error(self, message: str) -> None:  # noqa: D102 - argparse's hook
        self.print_usage(sys.stderr)
        print(f"{self.prog}: error: {message}", file=sys.stderr)
        sys.exit(EXIT_USER_ERROR)


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="fesloop", description="Closed-loop functional electrical stimulation of the leg: "
                     "simulate a subject's leg, run controller sessions over Zenoh, record them to MCAP, "
                     "analyse and fit.")
    parser.add_argument("--version", action="version", version=f"fesloop {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    sub.required = True
    for name, (module_name, help_text) in COMMANDS.items():
        command_parser = sub.add_parser(name, help=help_text, description=help_text)
        command_parser.set_defaults(_module=module_name)
        _load(module_name).add_arguments(command_parser)
    return parser


def _load(module_name: str):
    return importlib.import_module(f"fesloop.commands.{module_name}")


EXIT_BROKEN_PIPE = 128 + 13  # as a process killed by SIGPIPE reports itself to the shell


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        status = int(_load(args._module).run(args) or 0)
        sys.stdout.flush()  # here, not at exit: a closed pipe must be caught below, not reported by Python
        return status
    except BrokenPipeError:
        # Python's own advice: point stdout at devnull so that the exit's flush does not fail again
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return EXIT_BROKEN_PIPE
    except UserError as error:
        print(f"fesloop {args.command}: error: {error}", file=sys.stderr)
        return EXIT_USER_ERROR
    except KeyboardInterrupt:
        print(f"fesloop {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
