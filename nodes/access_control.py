"""A secured session's Zenoh ``access_control`` section, derived from what the nodes declare.

Nothing here is written by hand per session: who may put on which key comes from the nodes'
ports (`fesloop.nodes.node.PORTS`, a node may put only its declared outputs), the keys from
`fesloop.msgs.topics.TOPICS` under the session's namespace, the queryables from the ports'
``serves``, and the liveliness tokens from the names the nodes' buses carry. The operator (the
person running the session: the launcher's own session and `fesloop swap`) is declared here, as
the operator (`fesloop.nodes.credentials.HUB_IDENTITY`): it may put the e-stop and ask the queryables, nothing else. The replayer may put the
recorded topics only under ``replay/<namespace>/`` (`fesloop.nodes.replayer.DEFAULT_PREFIX`),
keys no node of the session reads: a replay never commands a live stimulator under its own name.
The viewer (`fesloop run --live`) reads and declares its token; it puts nothing.

Subjects are certificate common names (`fesloop keys` makes a certificate per identity, named
after it; the TLS links are mutual, so each side knows the other's name). Every node applies the
rules to what each peer sends it (ingress) and what it sends each peer (egress): Zenoh peers do
not route for others. Default deny: an identity not named here gets nothing and is sent nothing.
"""

from __future__ import annotations

from fesloop.msgs.topics import TOPICS, check_namespace
from fesloop.msgs.types import EStop

from fesloop.nodes.credentials import HUB_IDENTITY as OPERATOR

__all__ = ["access_control", "puts_of", "sets_access_control", "OPERATOR_NODES", "LAUNCHER_NODE", "SWAP_CLIENT_NODE"]

LAUNCHER_NODE = "launcher"
SWAP_CLIENT_NODE = "swap-client"
OPERATOR_NODES = (LAUNCHER_NODE, SWAP_CLIENT_NODE)
"""The bus names (liveliness tokens) the operator's credentials are presented under."""
# Zenoh never matches a chunk starting with "@" by ** (the liveliness tokens), so both are named
_ALL_MESSAGES = ["put", "declare_subscriber", "declare_queryable", "query", "reply", "liveliness_token",
                 "liveliness_query", "declare_liveliness_subscriber"]


def access_control(namespace: str = "leg", ports=None) -> dict:
    """Zenoh's ``access_control`` section for a secured session in `namespace` (JSON-able).

    `ports`: node name -> `fesloop.nodes.node.Ports` (default: `PORTS`). Each node may put its
    declared outputs and declare its own liveliness token; a node that serves a queryable may
    declare it and reply; the operator may put the e-stop, ask the queryables and declare the
    launcher's and `fesloop swap`'s tokens; the replayer may put every topic under the replay
    prefix and declare its token there. Everyone may subscribe and look for nodes in the
    namespace (and its replay prefix). `ValueError` if a topic of `TOPICS` has no identity
    allowed to put it (it would be refused everywhere: declare its writer in the ports).
    """
    from fesloop.nodes.node import PORTS
    from fesloop.nodes.replayer import DEFAULT_PREFIX, NODE_NAME as REPLAYER  # its identity is its bus name
    from fesloop.nodes.viewer import NODE_NAME as VIEWER  # reads the session for Foxglove; puts nothing

    ports = PORTS if ports is None else ports
    ns = check_namespace(namespace)
    replay = f"{DEFAULT_PREFIX}{ns}"
    served = [f"{ns}/{key}" for port in ports.values() for key in port.serves]
    rules = [
        {"id": "send to the session", "permission": "allow", "flows": ["egress"], "messages": _ALL_MESSAGES,
         "key_exprs": [f"{ns}/**", f"{ns}/@node/*", f"{replay}/**", f"{replay}/@node/*"]},
        {"id": "subscribe", "permission": "allow", "flows": ["ingress"], "messages": ["declare_subscriber"],
         "key_exprs": [f"{ns}/**", f"{replay}/**"]},
        {"id": "look for nodes", "permission": "allow", "flows": ["ingress"],
         "messages": ["liveliness_query", "declare_liveliness_subscriber"],
         "key_exprs": [f"{ns}/@node/*", f"{replay}/@node/*"]},
    ]
    shared = [rule["id"] for rule in rules]
    puts = {name: [f"{ns}/{TOPICS[cls]}" for cls in port.outputs] for name, port in ports.items()}
    puts[OPERATOR] = [f"{ns}/{TOPICS[EStop]}"]
    puts[REPLAYER] = [f"{replay}/{key}" for key in TOPICS.values()]
    puts[VIEWER] = []
    tokens = {name: [f"{ns}/@node/{name}"] for name in ports}
    tokens[OPERATOR] = [f"{ns}/@node/{node}" for node in OPERATOR_NODES]
    tokens[REPLAYER] = [f"{replay}/@node/{REPLAYER}"]
    tokens[VIEWER] = [f"{ns}/@node/{VIEWER}"]
    unwritten = [key for key in TOPICS.values() if not any(f"{ns}/{key}" in keys for keys in puts.values())]
    if unwritten:
        raise ValueError(f"no identity may put {', '.join(unwritten)}: declare its writer in the nodes' ports")
    policies = []
    for name in puts:
        own = [_rule(f"{name} puts", ["put"], puts[name])] if puts[name] else []
        own.append(_rule(f"{name} alive", ["liveliness_token"], tokens[name]))
        serves = ports[name].serves if name in ports else ()
        if serves:
            own.append(_rule(f"{name} answers", ["declare_queryable", "reply"], [f"{ns}/{key}" for key in serves]))
        if name == OPERATOR and served:
            own.append(_rule(f"{name} asks", ["query"], served))
        rules += own
        policies.append({"subjects": [name], "rules": [*shared, *(rule["id"] for rule in own)]})
    return {"enabled": True, "default_permission": "deny", "rules": rules,
            "subjects": [{"id": name, "cert_common_names": [name]} for name in puts], "policies": policies}


def puts_of(identity: str, namespace: str = "leg") -> set[str]:
    """The keys `identity` may put in a secured session in `namespace` (none for a stranger)."""
    section = access_control(namespace)
    rules = {rule["id"]: rule for rule in section["rules"]}
    return {key for policy in section["policies"] if identity in policy["subjects"]
            for rule in map(rules.__getitem__, policy["rules"])
            if rule["flows"] == ["ingress"] and "put" in rule["messages"] for key in rule["key_exprs"]}


def _rule(rule_id: str, messages: list[str], key_exprs: list[str]) -> dict:
    return {"id": rule_id, "permission": "allow", "flows": ["ingress"], "messages": messages, "key_exprs": key_exprs}


def sets_access_control(config_file: str) -> bool:
    """Whether the Zenoh JSON5 config `config_file` enables an ``access_control`` of its own
    (which a secured session replaces: the launcher says so). False for a file Zenoh cannot
    read: opening the session reports that."""
    import json

    import zenoh

    try:
        section = json.loads(zenoh.Config.from_file(config_file).get_json("access_control"))
    except Exception:  # zenoh's own ZError, with the parser's message
        return False
    return bool(section.get("enabled"))
