"""lapctl.security.roles: the role table is the issue's matrix, and zenoh accepts its ACL."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import pytest
import zenoh

from lapctl.security.roles import ROLES, access_control_config, grants_table, is_allowed
from lapctl.wire.keys import NODES, keys, root_for


def _grants(role: str) -> set[tuple[str, str]]:
    return {(g.action, g.key) for g in ROLES[role]}


def test_role_matrix_is_the_specification() -> None:
    assert _grants("vision") == {("publish", "in/keypoints"), ("liveliness", "alive/vision")}
    assert _grants("robot") == {
        ("publish", "in/joint_state"),
        ("publish", "in/instruments"),
        # The flange F/T sensor for the trocar adaptation (robot.trocar.adapt).
        ("publish", "in/wrench"),
        ("subscribe", "out/joint_velocity"),
        ("liveliness", "alive/robot"),
        # The Toumai bridge contract (docs/toumai-bridge.md).
        ("publish", "bridge/state"),
        ("subscribe", "bridge/cmd"),
        ("subscribe", "bridge/estop"),
        ("serve", "bridge/ctl"),
    }
    assert _grants("operator") == {
        ("query", "ctl"),
        ("publish", "estop"),
        ("publish", "in/deadman"),
        ("publish", "in/target"),
        ("subscribe", "out/status"),
        ("subscribe", "out/telemetry"),
    }
    assert _grants("monitor") == {("subscribe", "out/status"), ("subscribe", "out/telemetry")}
    # Only the operator (and the daemon) may send ctl; nobody but the controller publishes out/.
    queriers = {r for r in ROLES if any(g.action == "query" for g in ROLES[r])}
    assert queriers == {"operator", "controller"}
    for role in ROLES:
        if role != "controller":
            assert not any(g.action == "publish" and g.key.startswith("out/") for g in ROLES[role])
    assert is_allowed("operator", "query", "ctl")
    # The estop key (issue 11): any operator console publishes it, only the controller reads it.
    publishers = {r for r in ROLES if is_allowed(r, "publish", "estop")}
    assert publishers == {"operator", "controller"}
    assert {r for r in ROLES if is_allowed(r, "subscribe", "estop")} == {"controller"}
    assert not is_allowed("vision", "query", "ctl")
    assert not is_allowed("vision", "publish", "in/joint_state")
    assert not is_allowed("nobody", "subscribe", "out/status")


def test_grant_keys_are_wire_keys() -> None:
    k = keys(root_for("lap0"))
    wire = {
        getattr(k, f.name) for f in dataclasses.fields(k) if f.name not in ("root", "alive_prefix")
    }
    wire |= {k.alive(n) for n in NODES} | {k.alive_all}
    # The Toumai bridge's own keys (hw_adapters/toumai, docs/toumai-bridge.md).
    wire |= {f"{k.root}/bridge/{name}" for name in ("state", "cmd", "ctl", "estop")}
    for role, grants in ROLES.items():
        for g in grants:
            assert g.absolute(k.root) in wire, (role, g)


def test_access_control_config_shape_and_zenoh_accepts_it() -> None:
    acl = access_control_config("or7")
    assert acl["enabled"] is True and acl["default_permission"] == "deny"
    assert {s["id"]: s["cert_common_names"] for s in acl["subjects"]} == {r: [r] for r in ROLES}
    rule_ids = {r["id"] for r in acl["rules"]}
    assert len(rule_ids) == len(acl["rules"])
    for p in acl["policies"]:
        assert p["subjects"] == [p["id"]]
        assert set(p["rules"]) <= rule_ids
    for r in acl["rules"]:
        assert r["permission"] == "allow" and len(r["flows"]) == 1 and len(r["messages"]) == 1
        assert all(k.startswith("lapctl/or7/") for k in r["key_exprs"])
    by_id = {r["id"]: r for r in acl["rules"]}
    assert by_id["vision/put/ingress"]["key_exprs"] == ["lapctl/or7/in/keypoints"]
    assert by_id["operator/query/ingress"]["key_exprs"] == ["lapctl/or7/ctl"]
    assert "vision/query/ingress" not in by_id and "monitor/put/ingress" not in by_id
    assert by_id["robot/put/egress"]["key_exprs"] == [
        "lapctl/or7/out/joint_velocity", "lapctl/or7/bridge/cmd", "lapctl/or7/bridge/estop"
    ]
    # The real zenoh parser is strict about every field name and message kind.
    zenoh.Config.from_json5(json.dumps({"access_control": acl}))


def test_subset_of_roles_and_unknown_role() -> None:
    acl = access_control_config("lap0", roles=("operator", "monitor"))
    assert [s["id"] for s in acl["subjects"]] == ["operator", "monitor"]
    with pytest.raises(ValueError, match="unknown role"):
        access_control_config("lap0", roles=("operator", "janitor"))


def test_grants_table_lists_every_grant() -> None:
    table = grants_table("lap0").splitlines()
    assert len(table) == 2 + sum(len(g) for g in ROLES.values())
    assert "| `vision` | publish | `lapctl/lap0/in/keypoints` |" in table


def test_docs_show_the_same_table() -> None:
    doc = (Path(__file__).resolve().parents[2] / "docs" / "security.md").read_text()
    assert grants_table("lap0") in doc
