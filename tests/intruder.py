"""An intruder on a running session's bus, as its own process: it connects to one endpoint with
whatever credentials it was given, publishes full-scale activations on ``leg/activation`` and
prints what it saw as one JSON line; with "estop": true, one e-stop after them. Its Zenoh config is written here by hand, as an outsider's
would be: none of fesloop's code helps it.

    python intruder.py '{"endpoint": "tls/127.0.0.1:PORT", "ca": ..., "certificate": ..., "key": ...,
                         "user": ..., "password": ..., "first_tick": 10000000, "count": 300, "level": 1.0}'

Each activation carries its own tick, first_tick + i: a stimulation answering one of them carries
it too, so the recording says which intruder's command the stimulator acted on, if any.
"""

from __future__ import annotations

import json
import sys
import time

import zenoh

MUSCLES = ("hip_flexor", "hip_extensor", "knee_flexor", "knee_extensor")


def config(plan: dict) -> zenoh.Config:
    config = zenoh.Config()
    config.insert_json5("mode", '"peer"')
    config.insert_json5("scouting/multicast/enabled", "false")
    config.insert_json5("scouting/gossip/enabled", "false")
    config.insert_json5("listen/endpoints", "[]")
    config.insert_json5("connect/endpoints", json.dumps([plan["endpoint"]]))
    if plan.get("ca"):
        config.insert_json5("transport/link/tls/root_ca_certificate", json.dumps(plan["ca"]))
    if plan.get("certificate"):
        for side in ("listen", "connect"):
            config.insert_json5(f"transport/link/tls/{side}_certificate", json.dumps(plan["certificate"]))
            config.insert_json5(f"transport/link/tls/{side}_private_key", json.dumps(plan["key"]))
        config.insert_json5("transport/link/tls/enable_mtls", "true")
    if plan.get("user"):
        config.insert_json5("transport/auth/usrpwd", json.dumps({"user": plan["user"], "password": plan["password"]}))
    return config


def main(plan: dict) -> dict:
    received = []
    with zenoh.open(config(plan)) as session:
        deadline = time.monotonic() + plan.get("link_timeout_s", 6.0)
        while not list(session.info.peers_zid()) and time.monotonic() < deadline:
            time.sleep(0.05)
        linked = bool(list(session.info.peers_zid()))
        publisher = session.declare_publisher("leg/activation", express=True)
        time.sleep(0.5)  # the peer's declarations, if it sends us any, arrive
        matching = publisher.matching_status.matching  # a subscriber on the other side is known to us
        subscriber = session.declare_subscriber("leg/**", lambda sample: received.append(str(sample.key_expr)),
                                                allowed_origin=zenoh.Locality.REMOTE)  # not its own puts
        for i in range(plan["count"]):
            body = {"seq": i, "stamp_ns": time.time_ns(), "tick": plan["first_tick"] + i, "controller": "intruder",
                    **{muscle: plan["level"] for muscle in MUSCLES}, "internals": {}}
            publisher.put(json.dumps(body).encode())
            time.sleep(0.002)
        if plan.get("estop"):  # and an e-stop, which would latch the stimulator at zero
            session.put("leg/estop", json.dumps({"seq": 0, "stamp_ns": time.time_ns(), "reason": "intruder",
                                                 "source": "intruder", "reset": False}).encode())
        time.sleep(0.2)
        subscriber.undeclare()
        publisher.undeclare()
    return {"linked": linked, "matching": matching, "sent": plan["count"], "received": len(received)}


if __name__ == "__main__":
    print(json.dumps(main(json.loads(sys.argv[1]))), flush=True)
