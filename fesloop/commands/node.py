"""``fesloop node NAME --config CONFIG``: run one node alone (HIL, or another machine).

``fesloop node viewer --config CONFIG [--port PORT]`` serves a session running elsewhere to the
Foxglove app (`fesloop.nodes.viewer`), e.g. with ``--connect`` to one of its nodes.

The session config's ``[zenoh]`` table (or --connect/--listen here) decides where the node
meets the others; on one machine, start one node with ``--listen tcp/127.0.0.1:7447`` and the
others with ``--connect tcp/127.0.0.1:7447``.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys

from fesloop.nodes.endpoints import add_endpoint_arguments, endpoint_settings

NODES = ("plant", "controller", "stimulator", "recorder", "viewer")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("name", choices=NODES, help="which node to run")
    parser.add_argument("--config", required=True, help="session config (TOML)")
    add_endpoint_arguments(parser, listen="Zenoh endpoint to listen on, in place of [zenoh] listen",
                           connect="Zenoh endpoint to connect to, in place of [zenoh] connect", gossip_flag=True)
    parser.add_argument("--port", type=int, default=None, metavar="PORT",
                        help="viewer: the loopback port to serve Foxglove on (default 8765; 0: any free port)")


def run(args: argparse.Namespace) -> int:
    from fesloop.errors import UserError
    from fesloop.nodes.config import load_session

    if args.port is not None and (args.name != "viewer" or not 0 <= args.port <= 65535):
        raise UserError(f"--port {args.port}: " + ("expected a port in 0..65535" if args.name == "viewer"
                                                    else "only the viewer serves on a port"))

    # only the plant and the controller host build from the subject, the controller and the reference
    # tables; the stimulator reads no subject file, so it never loads the compiled model (numba)
    config = load_session(args.config, check_parts=args.name in ("plant", "controller"))
    # a secured session's node presents its own credentials: its name is its certificate's
    config = dataclasses.replace(config, zenoh=dataclasses.replace(endpoint_settings(args, config.zenoh),
                                                                   identity=args.name))
    if args.name == "plant":
        from fesloop.nodes.plant import run_plant as run_node
    elif args.name == "controller":
        from fesloop.nodes.controller_host import run_controller as run_node
    elif args.name == "stimulator":
        from fesloop.nodes.stimulator import run_stimulator as run_node
    elif args.name == "viewer":
        from fesloop.nodes.viewer import DEFAULT_PORT, run_viewer

        def run_node(config):
            return run_viewer(config, DEFAULT_PORT if args.port is None else args.port)
    else:
        from fesloop.nodes.recorder import run_recorder as run_node
    from fesloop.nodes.bus import NodesUnreachable

    try:
        return run_node(config)
    except NodesUnreachable as error:
        print(f"fesloop node {args.name}: {error}", file=sys.stderr)
        return 3
