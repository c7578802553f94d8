"""Imports follow the layers: messages and wire at the bottom, the tick Zenoh-free, the daemon on
top. Read from the source (every ``import`` and ``from ... import``, function-level ones too)."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2] / "lapctl"

#: package -> packages it must never import (directly, anywhere in its modules).
FORBIDDEN = {
    "wire": ("lapctl.controller", "lapctl.safety", "lapctl.spine", "lapctl.daemon",
             "lapctl.recorder", "zenoh"),
    "safety": ("lapctl.controller", "lapctl.spine", "lapctl.daemon", "lapctl.recorder", "zenoh"),
    "controller": ("lapctl.spine", "lapctl.daemon", "lapctl.recorder", "zenoh"),
    "spine": ("lapctl.daemon", "lapctl.recorder", "lapctl.eval", "lapctl.bench", "zenoh"),
    "recorder": ("lapctl.daemon", "zenoh"),
    "eval": ("lapctl.daemon", "zenoh"),
}


def imports_of(path: Path) -> set[str]:
    tree = ast.parse(path.read_text(encoding="utf-8"))
    out: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            out.add(node.module)
    return out


@pytest.mark.parametrize("package", sorted(FORBIDDEN))
def test_no_import_against_the_layers(package: str) -> None:
    bad = []
    for f in sorted((ROOT / package).rglob("*.py")):
        for mod in imports_of(f):
            if any(mod == x or mod.startswith(x + ".") for x in FORBIDDEN[package]):
                bad.append(f"{f.relative_to(ROOT.parent)} imports {mod}")
    assert bad == []


def test_message_types_have_one_home() -> None:
    """Message dataclasses are defined in lapctl/messages.py only (a leaf; wire re-exports)."""
    names = {"Keypoint", "KeypointFrame", "Target", "CycleStatus", "JointState", "Envelope",
             "CtlReply", "CtlRequest", "Deadman", "InstrumentTips", "JointVelocityCommand"}
    homes: dict[str, list[str]] = {}
    for f in ROOT.rglob("*.py"):
        for node in ast.walk(ast.parse(f.read_text(encoding="utf-8"))):
            if isinstance(node, ast.ClassDef) and node.name in names:
                homes.setdefault(node.name, []).append(str(f.relative_to(ROOT.parent)))
    assert homes == {n: ["lapctl/messages.py"] for n in names}
