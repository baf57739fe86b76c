"""``fesloop emulate rehastim2``: a RehaStim 2 on a pseudo-terminal, for the loop to drive.

Prints the device path (one line on stdout, then nothing), serves until SIGINT/SIGTERM. Point a
session's ``[stimulator] port`` at that path, or use ``port = "emulator"`` and let ``fesloop
run`` start one. The pulse-train log and the faults: `fesloop.nodes.rehastim2_emulator`.
"""

from __future__ import annotations

import argparse
import signal
import sys

from fesloop.errors import UserError

DEVICES = ("rehastim2",)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("device", choices=DEVICES, help="which device to emulate")
    parser.add_argument("--log", metavar="FILE", help="write every pulse train delivered to FILE (CSV)")
    parser.add_argument("--fault", action="append", default=[], metavar="KIND@N",
                        help="inject a fault: error@N (error answer to the Nth update), late@MS (every "
                             "answer MS ms late), garble@N (bad checksum on the Nth answer), close@N "
                             "(close the port at the Nth update); repeatable")
    parser.add_argument("--watchdog-ms", type=float, default=1200.0,
                        help="the device's watchdog: stop stimulating after this long without an update "
                             "or a Watchdog packet (ms, default 1200)")


def run(args: argparse.Namespace) -> int:
    from fesloop.nodes.rehastim2_emulator import Emulator, parse_fault

    try:
        faults = tuple(parse_fault(text) for text in args.fault)
    except ValueError as error:
        raise UserError(f"--fault: {error}") from None
    if not 0 < args.watchdog_ms <= 60_000:
        raise UserError(f"--watchdog-ms: expected a number in (0, 60000] ms, got {args.watchdog_ms:g}")
    try:
        emulator = Emulator(args.log, faults, watchdog_s=args.watchdog_ms / 1000.0)
    except OSError as error:
        raise UserError(f"--log {args.log}: {error.strerror}") from None

    def _leave(signum, frame):
        raise SystemExit(0)

    signal.signal(signal.SIGTERM, _leave)
    print(emulator.path, flush=True)
    try:
        emulator.serve()
    except (SystemExit, KeyboardInterrupt):
        pass
    finally:
        emulator.close()
    return 0
