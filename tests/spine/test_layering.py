"""Imports follow the layers: messages and wire at the bottom, the tick Zenoh-free, the daemon on
top, the robot side (hw_adapters, the simulated plant) apart from the loop, the view and the
bench outside it. Read from the source (every ``import`` and ``from ... import``,
function-level ones too), and for the simulator also from what an import really loads."""

from __future__ import annotations

import ast
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
ROOT = REPO / "lapctl"


@dataclass(frozen=True)
class Rule:
    """A package's forbidden imports (a module or any below it), the exceptions, and why."""

    forbidden: tuple[str, ...]
    why: str
    allowed: tuple[str, ...] = ()


#: package directory (under the repository) -> what it must never import.
RULES = {
    "lapctl/wire": Rule(
        ("lapctl.controller", "lapctl.safety", "lapctl.spine", "lapctl.daemon",
         "lapctl.recorder", "zenoh"),
        "the wire format is the bottom layer: every node decodes with it, none of them with the "
        "loop"),
    "lapctl/safety": Rule(
        ("lapctl.controller", "lapctl.spine", "lapctl.daemon", "lapctl.recorder", "zenoh"),
        "the supervisor and the filter judge the controller; they cannot depend on it"),
    "lapctl/controller": Rule(
        ("lapctl.spine", "lapctl.daemon", "lapctl.recorder", "zenoh"),
        "the controller is stepped by the tick; it does not know the tick or the transport"),
    "lapctl/spine": Rule(
        ("lapctl.daemon", "lapctl.recorder", "lapctl.eval", "lapctl.bench", "zenoh"),
        "one tick for every runner: no runner's code and no transport inside it"),
    "lapctl/recorder": Rule(("lapctl.daemon", "zenoh"),
                            "a recording is replayed without a daemon or a network"),
    "lapctl/eval": Rule(("lapctl.daemon", "zenoh"),
                        "eval runs the tick in lockstep, without a daemon or a network"),
    "hw_adapters": Rule(
        ("lapctl.spine", "lapctl.safety", "lapctl.controller", "lapctl.vpc", "lapctl.gp",
         "lapctl.estimation", "lapctl.daemon", "lapctl.recorder", "lapctl.eval"),
        "an adapter is the robot's side of the boundary: the tick's supervisor and safety "
        "filter are the last word on a command and an adapter must not reach around them; the "
        "simulator's ground truth must not see the controller's model",
        allowed=("lapctl.spine.clock", "lapctl.eval.metrics")),
    "lapctl/sim": Rule(
        ("lapctl.spine", "lapctl.safety", "lapctl.controller", "lapctl.vpc", "lapctl.gp",
         "lapctl.daemon", "lapctl.eval", "lapctl.recorder", "lapctl.wire", "hw_adapters",
         "zenoh"),
        "the plant is the world the controller acts on: its truth must not depend on the "
        "controller or the loop, and it has no transport (its runners encode what it shows)"),
    "lapctl/view": Rule(
        ("lapctl.daemon", "lapctl.bench", "lapctl.commands", "hw_adapters", "zenoh"),
        "the view shows the snapshots the daemon and eval hand it: the daemon builds the view "
        "(importing it back would be a cycle) and a display must not reach into the loop"),
    "lapctl/bench": Rule(
        ("lapctl.safety",),
        "the bench measures the deployed tick, whose supervisor and filter the spine builds; "
        "a supervisor or filter of its own would measure something else"),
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


def _under(mod: str, prefixes: tuple[str, ...]) -> bool:
    return any(mod == x or mod.startswith(x + ".") for x in prefixes)


@pytest.mark.parametrize("package", sorted(RULES))
def test_no_import_against_the_layers(package: str) -> None:
    rule = RULES[package]
    files = sorted((REPO / package).rglob("*.py"))
    assert files, f"no sources under {package}"
    bad = [f"{f.relative_to(REPO)} imports {mod}"
           for f in files for mod in sorted(imports_of(f))
           if _under(mod, rule.forbidden) and not _under(mod, rule.allowed)]
    assert bad == [], f"{package} must not import these: {rule.why}"


#: What importing the simulator (the adapter and the plant) must not load: the tick, the
#: supervisor and filter, the controller and its planner, the daemon, the eval runner.
HEAVY = ("lapctl.spine.tick", "lapctl.spine.inputs", "lapctl.safety", "lapctl.controller",
         "lapctl.vpc", "lapctl.gp", "lapctl.daemon", "lapctl.eval.runner")


def loaded_by(stmt: str) -> list[str]:
    """The lapctl and hw_adapters modules a fresh interpreter has after ``stmt``."""
    code = (f"import sys; {stmt}; print('\\n'.join(sorted(m for m in sys.modules "
            "if m.split('.')[0] in ('lapctl', 'hw_adapters'))))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True, cwd=REPO)
    return out.stdout.split()


@pytest.mark.parametrize("stmt", ["import hw_adapters.sim",
                                  "import hw_adapters.sim, lapctl.sim, lapctl.eval.metrics"])
def test_the_simulator_does_not_load_the_loop(stmt: str) -> None:
    mods = loaded_by(stmt)
    assert "hw_adapters.sim" in mods
    assert [m for m in mods if _under(m, HEAVY)] == []


# --------------------------------------------------------------------------- who builds what

#: The classes only the spine builds (lapctl/spine/tick.py): one supervisor and one filter per
#: tick, so every runner judges and limits a command the same way.
BUILT_BY_THE_SPINE = {"Supervisor", "SafetyFilter"}


def constructions(source: str) -> list[str]:
    """Calls in ``source`` that build a Supervisor or a SafetyFilter: ``Supervisor(...)``,
    ``SafetyFilter(...)``, ``SafetyFilter.for_config(...)``, through any module path or import
    alias (``from lapctl.safety import SafetyFilter as F``; ``safety.Supervisor(...)``)."""
    tree = ast.parse(source)
    alias = {n: n for n in BUILT_BY_THE_SPINE}
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.module and node.module.startswith(
                "lapctl.safety"):
            for a in node.names:
                if a.name in BUILT_BY_THE_SPINE:
                    alias[a.asname or a.name] = a.name

    def cls_of(e: ast.expr) -> str | None:
        if isinstance(e, ast.Name):
            return alias.get(e.id)
        if isinstance(e, ast.Attribute) and e.attr in BUILT_BY_THE_SPINE:
            return e.attr
        return None

    out = []
    for node in ast.walk(tree):
        if not isinstance(node, ast.Call):
            continue
        f = node.func
        if (c := cls_of(f)) is not None:
            out.append(f"{c}( at line {node.lineno}")
        elif isinstance(f, ast.Attribute) and f.attr == "for_config" and cls_of(f.value):
            out.append(f"{cls_of(f.value)}.for_config( at line {node.lineno}")
    return out


def test_the_construction_check_finds_every_spelling() -> None:
    src = """
from lapctl.safety import SafetyFilter as F, Supervisor
import lapctl.safety as s
a = Supervisor(wd)
b = F.for_config(cfg, 0.01)
c = s.SafetyFilter(robot, 0.01)
d = lapctl.safety.supervisor.Supervisor(wd)
e = SupervisorState("idle")   # not a construction
"""
    assert constructions(src) == ["Supervisor( at line 4", "SafetyFilter.for_config( at line 5",
                                  "SafetyFilter( at line 6", "Supervisor( at line 7"]


def test_only_the_spine_builds_the_supervisor_and_the_filter() -> None:
    files = [f for d in ("lapctl", "hw_adapters", "scripts", "tools")
             for f in sorted((REPO / d).rglob("*.py"))
             if not f.is_relative_to(ROOT / "spine")]
    assert len(files) > 100
    bad = [f"{f.relative_to(REPO)}: {c}" for f in files
           for c in constructions(f.read_text(encoding="utf-8"))]
    assert bad == []
    spine = [c for f in sorted((ROOT / "spine").rglob("*.py"))
             for c in constructions(f.read_text(encoding="utf-8"))]
    assert len(spine) == 2  # tick.py: the supervisor and the filter of each tick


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
