"""``fesloop replay FILE.mcap``: publish a recorded session back on Zenoh at its recorded timing.

    fesloop replay FILE.mcap [--rate 1|2.5|max] [--loop] [--start S] [--end S]
                             [--topics joint_state,stim] [--prefix replay/]
                             [--listen EP] [--connect EP] [--keys DIR [--as NAME]]
                             [--wait-for recorder] [--json R.json]

Messages go out byte for byte on ``<prefix><recorded topic>`` (default ``replay/leg/...``, so
a live session never sees them; ``--prefix ''`` feeds live nodes on purpose), paced by their
recorded log times divided by ``--rate``. Without ``--listen`` the replayer listens on a free
loopback port and prints it (``replay: listening on tcp/127.0.0.1:PORT``) so that a recorder or
another node can ``--connect`` to it; with ``--connect`` it connects too. ``--wait-for NODE``
(repeatable) holds the first message until that node's liveliness token
``<prefix><namespace>/@node/NODE`` is visible: a recorder started with ``namespace =
"replay/leg"`` records the whole replay. Prints progress about once a second and a summary
with the timing error (send time minus deadline) p50/p99/max. SIGINT/SIGTERM stop it; the
summary is still printed. Exit 3 if a --wait-for node never appears.

``--keys DIR`` joins a secured session (tls/ endpoints) with the replayer's credentials
(``--as NAME`` for another's): the access control lets the replayer put the recorded topics
under ``replay/<namespace>/`` only, never the live keys a stimulator reads. Every key the
replay would put must be the identity's to put, else exit 2 before anything is sent.
"""

from __future__ import annotations

import argparse
import json
import math
import sys

from fesloop.errors import UserError
from fesloop.nodes.endpoints import add_endpoint_arguments, endpoint_settings
from fesloop.progress import shown
from fesloop.whole_file import write_text

__all__ = ["add_arguments", "run", "parse_rate"]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("file", help="session recording (MCAP)")
    parser.add_argument("--rate", default="1", help="speed factor > 0 (2 = twice as fast), or 'max'; default 1")
    parser.add_argument("--loop", action="store_true", help="start again after the end, until interrupted")
    parser.add_argument("--start", type=float, default=0.0, metavar="S",
                        help="skip to S seconds after the recording's first message (default 0)")
    parser.add_argument("--end", type=float, default=None, metavar="S",
                        help="stop at S seconds after the recording's first message (default: the end)")
    parser.add_argument("--topics", default=None, metavar="A,B",
                        help="only these topics, relative to the session's namespace (e.g. joint_state,stim)")
    parser.add_argument("--prefix", default="replay/",
                        help="key prefix put before each recorded topic (default 'replay/'; '' for the live keys)")
    add_endpoint_arguments(parser, listen="Zenoh endpoint to listen on (default: a free loopback port, printed)",
                           keys_flag=True, identity="replayer")
    parser.add_argument("--wait-for", action="append", default=[], metavar="NODE",
                        help="wait for this node's liveliness (in the replay namespace) before sending (repeatable)")
    parser.add_argument("--wait-timeout", type=float, default=60.0, metavar="S",
                        help="how long --wait-for waits (default 60 s)")
    parser.add_argument("--json", help="also write the summary as JSON to this path")


def parse_rate(text: str) -> float:
    """'max' -> inf; otherwise a finite factor > 0; a `UserError` naming --rate otherwise."""
    if text.strip().lower() == "max":
        return math.inf
    try:
        rate = float(text)
    except ValueError:
        rate = math.nan
    if not (math.isfinite(rate) and rate > 0):
        raise UserError(f"--rate {text!r}: expected a speed factor > 0 (e.g. 1, 0.5, 10) or 'max'")
    return rate


def run(args: argparse.Namespace) -> int:
    from fesloop.nodes.bus import NodeBus, NodeStartError, ZenohSettings, free_port
    from fesloop.nodes.lifecycle import stop_on_signals
    from fesloop.nodes.replayer import NODE_NAME, Replayer, load_recording, normalise_prefix, plan_replay
    from fesloop.nodes.scheduling import prefer_short_waits

    rate = parse_rate(args.rate)
    prefix = normalise_prefix(args.prefix)
    if not (math.isfinite(args.wait_timeout) and args.wait_timeout > 0):
        raise UserError(f"--wait-timeout {args.wait_timeout!r}: expected a time > 0 s")
    topics = None
    if args.topics is not None:
        topics = [name.strip() for name in args.topics.split(",") if name.strip()]
        if not topics:
            raise UserError(f"--topics {args.topics!r}: expected topic names separated by commas")
    recording = load_recording(args.file)
    plan = plan_replay(recording, topics=topics, start_s=args.start, end_s=args.end)
    scheme = "tls" if args.keys else "tcp"
    settings = endpoint_settings(args, ZenohSettings(listen=(f"{scheme}/127.0.0.1:{free_port()}",)))
    listen, connect = settings.listen, settings.connect
    namespace = prefix + recording.namespace
    if settings.keys:
        _check_allowed(args.identity, prefix, plan, recording.namespace)
    stop = stop_on_signals()
    say = _printer()

    # a publisher on the recorded timing: its Zenoh threads must get the CPU when they wake, or
    # their transmission queues fill and the puts wait (BLOCK: late, not lost)
    prefer_short_waits()

    try:
        with NodeBus(NODE_NAME, settings, namespace=namespace, session_namespace=recording.namespace) as bus:
            say(f"replay: listening on {', '.join(listen)}"
                + (f"; connecting to {', '.join(connect)}" if connect else ""))
            if args.wait_for:
                say(f"replay: waiting for {', '.join(args.wait_for)} (liveliness under {namespace}/@node/)")
                missing = _wait_for(bus, args.wait_for, args.wait_timeout, stop)
                if missing and not stop.is_set():
                    print(f"fesloop replay: nodes not reachable after {args.wait_timeout:g} s: "
                          f"{', '.join(sorted(missing))}", file=sys.stderr)
                    return 3
            rate_text = "max" if math.isinf(rate) else f"{rate:g}x"
            say(f"replay: {recording.path}: {len(plan.messages)} messages on "
                f"{len({m.topic for m in plan.messages})} topics over {plan.span_s:.3f} s recorded, at {rate_text}"
                f"{', looping' if args.loop else ''}, on {prefix or '(no prefix) '}{recording.namespace}/...")
            with shown("replay") as progress:
                replayer = Replayer(plan, bus.session, prefix=prefix, rate=rate, loop=args.loop, stop=stop,
                                    progress=progress)
                if not stop.is_set():
                    replayer.run()
                else:
                    replayer.stats.interrupted = True
    except NodeStartError as error:  # an endpoint Zenoh cannot listen on or parse: the user's to fix
        raise UserError(f"--listen {', '.join(listen)} / --connect {', '.join(connect) or '(none)'}: "
                        f"Zenoh cannot open the session ({error.reason})") from None
    stats = replayer.stats
    summary = {
        "file": str(recording.path), "complete_file": recording.complete, "messages": stats.sent,
        "per_pass": len(plan.messages), "passes": stats.passes, "per_topic": stats.per_topic,
        "rate": None if math.isinf(rate) else rate, "prefix": prefix, "namespace": namespace,
        "start_s": plan.start_s, "end_s": plan.end_s, "recorded_span_s": plan.span_s, "wall_s": stats.wall_s,
        "timing_error_us": stats.timing_us(), "interrupted": stats.interrupted, "listen": list(listen),
        "connect": list(connect),
    }
    say(_format(summary))
    if args.json:
        try:
            write_text(args.json, json.dumps(summary, indent=2) + "\n")
        except OSError as error:
            raise UserError(f"{args.json}: cannot write the summary ({error.strerror})") from None
    return 0


def _check_allowed(identity: str, prefix: str, plan, session_namespace: str) -> None:
    """`UserError` unless the secured session's access control lets `identity` put every key the
    replay would: Zenoh would drop the others silently. The replayer's own credentials put only
    under replay/, which no live node reads; feeding live nodes takes a node's credentials, so
    the operator says so: ``--prefix '' --as plant --topics joint_state,diagnostics``."""
    from fesloop.nodes.access_control import puts_of

    allowed = puts_of(identity, session_namespace)
    refused = sorted({prefix + message.topic for message in plan.messages} - allowed)
    if refused:
        raise UserError(f"--as {identity}: a secured session lets {identity} put {', '.join(sorted(allowed)) or 'nothing'}"
                        f", not {', '.join(refused)} (--prefix replay/ with the replayer's credentials; live keys "
                        "only with the credentials of the node that publishes them and --topics)")


def _printer():
    def say(text: str) -> None:
        print(text, flush=True)  # a parent reading our pipe sees each line at once

    return say


def _wait_for(bus, names, timeout_s: float, stop) -> set[str]:
    """Wait for `names` in short slices so that SIGINT/SIGTERM end the wait."""
    import time

    deadline = time.monotonic() + timeout_s
    missing = set(names)
    while missing and not stop.is_set() and time.monotonic() < deadline:
        missing = bus.wait_for_nodes(missing, min(0.5, max(0.0, deadline - time.monotonic())))
    return missing


def _format(summary: dict) -> str:
    timing = summary["timing_error_us"]
    if timing["p50"] is None:
        timing_text = "not paced (--rate max)"
    else:
        timing_text = f"p50 {timing['p50']:.0f} us, p99 {timing['p99']:.0f} us, max {timing['max']:.0f} us"
    topics = ", ".join(f"{topic} {count}" for topic, count in summary["per_topic"].items())
    lines = [f"replay: sent {summary['messages']} messages ({summary['per_pass']} per pass, {summary['passes']} "
             f"complete pass{'es' if summary['passes'] != 1 else ''}) in {summary['wall_s']:.2f} s"
             f"{' (interrupted)' if summary['interrupted'] else ''}",
             f"  timing error (send - deadline): {timing_text}",
             f"  per topic: {topics or 'none'}"]
    return "\n".join(lines)
