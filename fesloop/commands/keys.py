"""``fesloop keys DIR [--node NAME ...] [--host HOST ...] [--days N]``: a secured session's credentials.

Makes a throw-away certificate authority, a certificate and private key per node for mutual TLS
(common name = the node's name, which the access-control subjects name) and Zenoh's
user-password dictionary, in DIR (see `fesloop.nodes.credentials` for the layout). The CA's
private key is not kept: nobody can sign another certificate the nodes trust. Point a session's
``[zenoh] keys`` at DIR (``secure = true``); `fesloop run` makes them itself when DIR has none.
"""

from __future__ import annotations

import argparse

from fesloop.nodes.credentials import DEFAULT_DAYS, IDENTITIES


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("directory", metavar="DIR", help="where to write them (made if missing; never overwritten)")
    parser.add_argument("--node", action="append", default=None, metavar="NAME",
                        help=f"an identity to make credentials for (repeatable; default: {', '.join(IDENTITIES)})")
    parser.add_argument("--host", action="append", default=[], metavar="HOST",
                        help="a DNS name or IP address the nodes are reached at, besides loopback (repeatable)")
    parser.add_argument("--days", type=int, default=DEFAULT_DAYS, help=f"validity in days (default {DEFAULT_DAYS})")


def run(args: argparse.Namespace) -> int:
    from fesloop.errors import UserError
    from fesloop.nodes.credentials import make_keys

    if args.days < 1:
        raise UserError(f"--days: expected at least 1, got {args.days}")
    names = tuple(dict.fromkeys(args.node)) if args.node else IDENTITIES
    written = make_keys(args.directory, names=names, hosts=tuple(args.host), days=args.days)
    print(f"keys: {args.directory}: a CA and credentials for {', '.join(names)}, valid {args.days} days "
          f"({len(written)} files; the CA's private key was not kept)")
    return 0
