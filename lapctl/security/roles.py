"""The roles of a lapctl deployment and what each may do on the Zenoh fabric: the one place.

Keys are relative to the root ``lapctl/<robot.name>`` (docs/wire.md). A node's role is the
common name (CN) of its certificate (:mod:`lapctl.security.certs`). :func:`access_control_config`
turns :data:`ROLES` into Zenoh 1.x ``access_control`` for the controller's router, which every
other node connects to; anything not granted here is denied.

Zenoh ACL rules are written from the router's side: ``ingress`` is a message arriving from the
remote node, ``egress`` one the router forwards to it. Each :class:`Grant` expands to the
messages that capability needs in both directions (for example publishing also needs the
router to tell the publisher that a subscriber exists, or a client never sends).

A rule's key expression must *include* the message's key: a subscription to
``lapctl/lap0/out/*`` is denied even for a role allowed ``out/status``; nodes declare the
exact keys they use.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Literal

Action = Literal["publish", "subscribe", "query", "serve", "liveliness", "watch_liveliness"]

# (message, flow) pairs each action needs, from the router's point of view.
_MESSAGES: dict[str, tuple[tuple[str, str], ...]] = {
    # The node puts; the router forwards matching subscriber declarations so the node sends.
    "publish": (("put", "ingress"), ("declare_subscriber", "egress")),
    "subscribe": (("declare_subscriber", "ingress"), ("put", "egress")),
    # The node queries a queryable it learns of through its declaration; replies come back.
    "query": (("query", "ingress"), ("declare_queryable", "egress"), ("reply", "egress")),
    "serve": (("declare_queryable", "ingress"), ("query", "egress"), ("reply", "ingress")),
    "liveliness": (("liveliness_token", "ingress"),),
    # Liveliness subscribers and liveliness queries are answered with liveliness tokens.
    "watch_liveliness": (
        ("declare_liveliness_subscriber", "ingress"),
        ("liveliness_query", "ingress"),
        ("liveliness_token", "egress"),
    ),
}


@dataclass(frozen=True)
class Grant:
    """One permission: ``action`` on ``key`` (relative to ``lapctl/<robot>``)."""

    action: Action
    key: str

    def absolute(self, root: str) -> str:
        return f"{root}/{self.key}"


def _g(action: Action, *keys: str) -> tuple[Grant, ...]:
    return tuple(Grant(action, k) for k in keys)


_IN = ("in/keypoints", "in/joint_state", "in/instruments", "in/target", "in/deadman",
       "in/wrench")
_OUT = ("out/joint_velocity", "out/status", "out/telemetry")
# The Toumai bridge contract (docs/toumai-bridge.md): state up, commands and e-stop down,
# the enable handshake as a queryable served by the bridge.
_BRIDGE_DOWN = ("bridge/cmd", "bridge/estop")

ROLES: dict[str, tuple[Grant, ...]] = {
    # The vision node (instrument keypoints in the image).
    "vision": (*_g("publish", "in/keypoints"), *_g("liveliness", "alive/vision")),
    # The robot-side bridge: joint state, tip positions and the flange F/T sensor's wrench in,
    # velocity commands out.
    "robot": (
        *_g("publish", "in/joint_state", "in/instruments", "in/wrench"),
        *_g("subscribe", "out/joint_velocity"),
        *_g("liveliness", "alive/robot"),
        # A Toumai bridge (hw_adapters/toumai) speaks its own keys.
        *_g("publish", "bridge/state"),
        *_g("subscribe", *_BRIDGE_DOWN),
        *_g("serve", "bridge/ctl"),
    ),
    # The operator console: commands (enable, ...), the estop key, deadman, target; reads
    # status. Any operator console may publish an estop (issue 11).
    "operator": (
        *_g("query", "ctl"),
        *_g("publish", "estop"),
        *_g("publish", "in/deadman", "in/target"),
        *_g("subscribe", "out/status", "out/telemetry"),
    ),
    # A display or logger: read only.
    "monitor": _g("subscribe", "out/status", "out/telemetry"),
    # The simulator (hw_adapters/sim.py) stands in for the robot, the vision node and the
    # scripted targets of its scenario.
    "sim": (
        *_g("publish", "in/keypoints", "in/joint_state", "in/instruments", "in/target",
            "in/wrench"),
        *_g("subscribe", "out/joint_velocity"),
        *_g("liveliness", "alive/sim"),
    ),
    # The daemon. It is normally the router itself, whose own messages are not filtered. These
    # grants apply to the client sessions that run with its certificate: its in-process
    # adapters (the sim adapter opens its own session, publishing in/* like a robot), tools on
    # the controller host (``lapctl ctl``, ``lapctl status``), and the daemon connected to a
    # separate router. Whoever holds this key can stand in for the router anyway.
    "controller": (
        *_g("subscribe", *_IN, *_OUT),
        *_g("publish", *_IN, *_OUT),
        *_g("serve", "ctl"),
        *_g("query", "ctl"),
        *_g("subscribe", "estop"),
        *_g("publish", "estop"),
        *_g("publish", *_BRIDGE_DOWN),
        *_g("subscribe", "bridge/state"),
        *_g("query", "bridge/ctl"),
        *_g("liveliness", "alive/controller", "alive/sim"),
        *_g("watch_liveliness", "alive/*"),
    ),
}


def root_key(robot_name: str) -> str:
    """The key root of one robot: ``lapctl/<robot_name>``."""
    return f"lapctl/{robot_name}"


def is_allowed(role: str, action: Action, key: str) -> bool:
    """Whether ``role`` holds ``action`` on ``key`` (relative to the root)."""
    return Grant(action, key) in ROLES.get(role, ())


def access_control_config(robot_name: str, roles: tuple[str, ...] | None = None) -> dict[str, Any]:
    """Zenoh 1.x ``access_control`` (as a dict) for the controller's router.

    One subject per role, matched by certificate common name (= the role); default deny.
    ``roles`` limits the roles admitted (default: all of :data:`ROLES`).
    """
    root = root_key(robot_name)
    names = tuple(ROLES) if roles is None else roles
    unknown = [r for r in names if r not in ROLES]
    if unknown:
        raise ValueError(f"unknown role(s) {unknown}; roles are {list(ROLES)}")
    rules: list[dict[str, Any]] = []
    subjects: list[dict[str, Any]] = []
    policies: list[dict[str, Any]] = []
    for role in names:
        # Group by (message, flow) so each role has a handful of rules.
        keys_by_msg_flow: dict[tuple[str, str], list[str]] = {}
        for grant in ROLES[role]:
            for msg_flow in _MESSAGES[grant.action]:
                keys = keys_by_msg_flow.setdefault(msg_flow, [])
                k = grant.absolute(root)
                if k not in keys:
                    keys.append(k)
        rule_ids = []
        for (message, flow), keys in keys_by_msg_flow.items():
            rid = f"{role}/{message}/{flow}"
            rule_ids.append(rid)
            rules.append(
                {
                    "id": rid,
                    "permission": "allow",
                    "flows": [flow],
                    "messages": [message],
                    "key_exprs": keys,
                }
            )
        subjects.append({"id": role, "cert_common_names": [role]})
        policies.append({"id": role, "rules": rule_ids, "subjects": [role]})
    return {
        "enabled": True,
        "default_permission": "deny",
        "rules": rules,
        "subjects": subjects,
        "policies": policies,
    }


def grants_table(robot_name: str = "lap0") -> str:
    """A Markdown table of every role's grants (what ``docs/security.md`` shows)."""
    root = root_key(robot_name)
    lines = ["| role (certificate CN) | action | key |", "| --- | --- | --- |"]
    for role, grants in ROLES.items():
        for g in grants:
            lines.append(f"| `{role}` | {g.action} | `{g.absolute(root)}` |")
    return "\n".join(lines)
