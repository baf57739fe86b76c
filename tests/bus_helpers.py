"""A test's own Zenoh session and node processes, all on loopback, for the bus tests."""

from __future__ import annotations

import json
import os
import queue
import signal
import subprocess
import sys
import time
from contextlib import contextmanager

import zenoh

from fesloop.nodes.bus import ZenohSettings, free_port, zenoh_config
from fesloop.nodes.endpoints import endpoint_arguments


class Peer:
    """The test's side of the bus: publish raw payloads, collect samples per topic."""

    def __init__(self, port: int, namespace: str = "leg", connect: tuple[str, ...] = ()):
        self.endpoint = f"tcp/127.0.0.1:{port}"
        self.namespace = namespace
        self.session = zenoh.open(zenoh_config(ZenohSettings(listen=(self.endpoint,), connect=connect, gossip=False)))
        self.inbox: queue.SimpleQueue = queue.SimpleQueue()
        self._subscriber = self.session.declare_subscriber(
            f"{namespace}/**", lambda s: self.inbox.put((str(s.key_expr)[len(namespace) + 1:], s.payload.to_bytes(),
                                                          time.monotonic())))
        self._publishers = {}

    def put(self, topic: str, payload: bytes) -> None:
        if topic not in self._publishers:
            self._publishers[topic] = self.session.declare_publisher(
                f"{self.namespace}/{topic}", congestion_control=zenoh.CongestionControl.DROP, express=True)
        self._publishers[topic].put(payload)

    def wait_alive(self, name: str, timeout_s: float = 60.0) -> None:
        deadline = time.monotonic() + timeout_s
        key = f"{self.namespace}/@node/{name}"
        while time.monotonic() < deadline:
            replies = self.session.liveliness().get(key, timeout=0.5)
            if any(r.ok is not None for r in replies):
                return
            time.sleep(0.05)
        raise TimeoutError(f"node {name} did not come alive within {timeout_s} s")

    def collect(self, topic: str, seconds: float) -> list[tuple[bytes, float]]:
        """Samples of `topic` arriving within `seconds` (others are dropped)."""
        out = []
        deadline = time.monotonic() + seconds
        while (remaining := deadline - time.monotonic()) > 0:
            try:
                got_topic, payload, when = self.inbox.get(timeout=remaining)
            except queue.Empty:
                break
            if got_topic == topic:
                out.append((payload, when))
        return out

    def collect_all(self, seconds: float) -> list[tuple[str, bytes, float]]:
        """(topic, payload, monotonic receive time) of every sample arriving within `seconds`."""
        out = []
        deadline = time.monotonic() + seconds
        while (remaining := deadline - time.monotonic()) > 0:
            try:
                out.append(self.inbox.get(timeout=remaining))
            except queue.Empty:
                break
        return out

    def drain(self) -> None:
        while True:
            try:
                self.inbox.get_nowait()
            except queue.Empty:
                return

    def close(self) -> None:
        self._subscriber.undeclare()
        for publisher in self._publishers.values():
            publisher.undeclare()
        self.session.close()


@contextmanager
def open_peer(connect: tuple[str, ...] = ()):
    """A `Peer` on a free port, connecting to `connect` (nodes already listening) too."""
    peer = Peer(free_port(), connect=connect)
    try:
        yield peer
    finally:
        peer.close()


def start_node(name: str, config, connect: list[str], listen: str | None = None, env=None) -> subprocess.Popen:
    """Start node `name` (`env`: extra environment variables, e.g. the session key)."""
    settings = ZenohSettings(listen=(listen or f"tcp/127.0.0.1:{free_port()}",), connect=tuple(connect), gossip=False)
    command = [sys.executable, "-m", "fesloop.cli", "node", name, "--config", str(config), *endpoint_arguments(settings)]
    return subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env={**os.environ, **env} if env else None)


@contextmanager
def stimulator_and_controller(config, peer):
    """The stimulator and a controller host that reaches it directly (as in a session) and the
    peer, both alive; stopped on the way out (a node the test already stopped is left as it is)."""
    stimulator_endpoint = f"tcp/127.0.0.1:{free_port()}"
    stimulator = start_node("stimulator", config, [peer.endpoint], listen=stimulator_endpoint)
    controller = None
    try:
        peer.wait_alive("stimulator")
        controller = start_node("controller", config, [peer.endpoint, stimulator_endpoint])
        peer.wait_alive("controller")
        yield stimulator, controller
    finally:
        if controller is not None:
            stop_node(controller)
        stop_node(stimulator)


def stop_node(process: subprocess.Popen, sig=signal.SIGTERM, timeout: float = 20.0) -> tuple[str, str]:
    if process.poll() is None:
        os.kill(process.pid, sig)
    try:
        return process.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        process.kill()
        return process.communicate()


def read_until_ticking(session: subprocess.Popen) -> list[str]:
    """The lines a running `fesloop run` printed up to its first progress line, which comes at
    the plant's first diagnostics: the loop ticks. (Its endpoints are printed before the nodes
    are up, and its recording exists while they still start.) Fails with what it printed if
    the session ends first."""
    lines = []
    for line in session.stdout:
        lines.append(line)
        if " ticks, late " in line:
            return lines
    raise AssertionError(f"the session never ticked: {''.join(lines)}{session.communicate(timeout=60)}")


def activation_payload(seq: int, tick: int, levels, controller: str = "test") -> bytes:
    muscles = ("hip_flexor", "hip_extensor", "knee_flexor", "knee_extensor")
    body = {"seq": seq, "stamp_ns": time.time_ns(), "tick": tick, "controller": controller,
            **dict(zip(muscles, levels)), "internals": {}}
    return json.dumps(body).encode()
