"""The ``--listen``/``--connect`` options every command that opens a Zenoh session shares.

`add_endpoint_arguments` declares them (and ``--no-gossip``, ``--keys``/``--as`` where asked), `endpoint_settings`
turns them into the `ZenohSettings` a `NodeBus` opens with (command-line endpoints replace the
config's ``[zenoh]`` ones), and `endpoint_arguments` writes settings back as the arguments of a
child node (the launcher, the tests). An endpoint is a Zenoh locator, e.g. tcp/127.0.0.1:7447;
a secured session's (``--keys``, or ``[zenoh] secure``) a TLS one, tls/127.0.0.1:7447.
"""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path
from typing import TYPE_CHECKING

from fesloop.errors import UserError

if TYPE_CHECKING:  # not imported for real: every command declares its options, and Zenoh loads slowly
    from fesloop.nodes.bus import ZenohSettings

__all__ = ["add_endpoint_arguments", "endpoint_settings", "endpoint_arguments", "check_endpoints"]


def add_endpoint_arguments(parser: argparse.ArgumentParser, *, listen: str | None = "Zenoh endpoint to listen on",
                           connect: str = "Zenoh endpoint to connect to", connect_required: bool = False,
                           gossip_flag: bool = False, keys_flag: bool = False, identity: str = "operator") -> None:
    """Declare ``--connect`` (and ``--listen`` unless `listen` is None; ``--no-gossip`` with
    `gossip_flag`; ``--keys DIR`` and ``--as NAME`` (default `identity`) with `keys_flag`, for a
    command that joins a secured session from outside), each repeatable, with these help texts."""
    parser.add_argument("--connect", action="append", default=None, required=connect_required, metavar="ENDPOINT",
                        help=f"{connect} (repeatable)")
    if listen is not None:
        parser.add_argument("--listen", action="append", default=None, metavar="ENDPOINT",
                            help=f"{listen} (repeatable)")
    if gossip_flag:
        parser.add_argument("--no-gossip", action="store_true",
                            help="connect only to the --connect endpoints (the launcher's full mesh)")
    if keys_flag:
        parser.add_argument("--keys", metavar="DIR", help="a secured session's keys directory (made by `fesloop keys` "
                            "or `fesloop run`): join it over mutual TLS with user-password authentication")
        parser.add_argument("--as", dest="identity", default=identity, metavar="NAME",
                            help=f"whose credentials in --keys to present (default: {identity})")


def endpoint_settings(args: argparse.Namespace, base: "ZenohSettings") -> "ZenohSettings":
    """`base` with the endpoints given on the command line in place of its own; `UserError`
    for one that is not a Zenoh locator."""
    settings = base
    if args.connect is not None:
        settings = dataclasses.replace(settings, connect=tuple(args.connect))
    if getattr(args, "listen", None) is not None:
        settings = dataclasses.replace(settings, listen=tuple(args.listen))
    if getattr(args, "no_gossip", False):
        settings = dataclasses.replace(settings, gossip=False)
    if getattr(args, "keys", None):
        settings = dataclasses.replace(settings, keys=str(Path(args.keys).expanduser().resolve()), identity=args.identity)
    check_endpoints(settings.listen + settings.connect, "", secure=settings.keys is not None)
    return settings


def check_endpoints(endpoints, source: str, secure: bool = False) -> None:
    """`UserError` (prefixed with `source`) for the first endpoint that is not a locator, or,
    in a secured session, not a TLS one (a tcp/ link would carry no authentication)."""
    for endpoint in endpoints:
        if "/" not in endpoint:
            raise UserError(f"{source}{endpoint!r}: not a Zenoh endpoint (expected e.g. tcp/127.0.0.1:7447)")
        if secure and not endpoint.startswith("tls/"):
            raise UserError(f"{source}{endpoint!r}: a secured session ([zenoh] secure = true) takes tls/ endpoints "
                            "only, e.g. tls/127.0.0.1:7447")


def endpoint_arguments(settings: "ZenohSettings") -> list[str]:
    """The command-line arguments that give a child node `settings`' endpoints and gossip."""
    arguments = []
    for endpoint in settings.listen:
        arguments += ["--listen", endpoint]
    for endpoint in settings.connect:
        arguments += ["--connect", endpoint]
    return arguments + ([] if settings.gossip else ["--no-gossip"])
