"""``fesloop swap CONTROLLER.toml --connect ENDPOINT``: swap the controller of a running session.

CONTROLLER.toml holds a ``[controller]`` table (a session config will do). The controller host
checks it and switches at a tick boundary without a bump, or refuses and keeps the running one;
either way it answers and records the event. ``fesloop run`` prints each node's endpoint; the
controller host's is the one to connect to. A secured session (``[zenoh] secure``) answers only
the operator: ``--keys DIR`` (its keys directory) presents the operator's credentials.
"""

from __future__ import annotations

import argparse
import json
import sys

from fesloop.nodes.endpoints import add_endpoint_arguments, endpoint_settings


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("controller", help="TOML file with a [controller] table")
    add_endpoint_arguments(parser, listen=None, connect="the controller host's Zenoh endpoint, e.g. tcp/127.0.0.1:7447",
                           connect_required=True, keys_flag=True)
    parser.add_argument("--namespace", default="leg", help="the session's topic prefix (default: leg)")
    parser.add_argument("--timeout", type=float, default=10.0, help="seconds to wait for the answer")


def run(args: argparse.Namespace) -> int:
    from fesloop.errors import UserError
    from fesloop.msgs.codec import decode
    from fesloop.msgs.topics import SWAP_KEY
    from fesloop.msgs.types import ControllerSwap
    from fesloop.nodes.access_control import SWAP_CLIENT_NODE
    from fesloop.nodes.bus import NodeBus, ZenohSettings
    from fesloop.schema import read_toml

    data, _ = read_toml(args.controller, "controller file")
    table = data.get("controller", data)
    if not isinstance(table, dict) or "type" not in table:
        raise UserError(f"{args.controller}: expected a [controller] table with a type")
    settings = endpoint_settings(args, ZenohSettings(listen=(), gossip=False))
    with NodeBus(SWAP_CLIENT_NODE, settings, namespace=args.namespace) as bus:
        if bus.wait_for_nodes(["controller"], args.timeout):
            raise UserError(f"no controller host reachable at {', '.join(args.connect)} within {args.timeout:g} s")
        replies = bus.session.get(f"{args.namespace}/{SWAP_KEY}", payload=json.dumps(table).encode(),
                                  timeout=args.timeout)
        for reply in replies:
            if reply.ok is None:
                continue
            event = decode(ControllerSwap, reply.ok.payload.to_bytes())
            if event.accepted:
                print(f"swapped {event.from_controller} -> {event.to_controller} at tick {event.tick}")
                return 0
            print(f"refused: {event.reason} ({event.from_controller} keeps running)", file=sys.stderr)
            return 2
    raise UserError(f"the controller host did not answer within {args.timeout:g} s")
