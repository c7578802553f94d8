"""docs/hazards.md: every row names a mitigation that exists in the code and a test that exists."""

from __future__ import annotations

import ast
import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
DOC = ROOT / "docs" / "hazards.md"
HAZARDS = ("unintended or excessive camera motion", "motion on stale or wrong data",
           "loss of view", "estop not effective", "command after the controller died",
           "wrong robot or wrong config", "unauthorised command")


def _rows() -> list[list[str]]:
    rows = []
    for line in DOC.read_text().splitlines():
        if re.match(r"^\| H\d+ \|", line):
            rows.append([c.strip() for c in line.strip().strip("|").split("|")])
    return rows


def _defined(path: Path) -> set[str]:
    """Every function and class of ``path``, methods as ``Class.method``."""
    tree = ast.parse(path.read_text())
    names: set[str] = set()
    for node in tree.body:
        if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
            names.add(node.name)
        elif isinstance(node, ast.ClassDef):
            names.add(node.name)
            for sub in node.body:
                if isinstance(sub, ast.FunctionDef | ast.AsyncFunctionDef):
                    names.add(f"{node.name}.{sub.name}")
    return names


def test_every_hazard_of_the_issue_has_rows() -> None:
    rows = _rows()
    assert len(rows) >= len(HAZARDS)
    assert {r[1] for r in rows} == set(HAZARDS)
    assert [r[0] for r in rows] == [f"H{i}" for i in range(1, len(rows) + 1)]
    assert all(len(r) == 5 and all(r) for r in rows)


def test_every_row_names_existing_code_and_existing_tests() -> None:
    missing: list[str] = []
    for hid, _, _, mitigation, tests in _rows():
        mits = re.findall(r"`([\w/.]+\.py):([\w.]+)`", mitigation)
        assert mits, f"{hid}: no mitigation as `path:function`"
        for path, name in mits:
            p = ROOT / path
            if not p.is_file() or name not in _defined(p):
                missing.append(f"{hid}: mitigation {path}:{name}")
        refs = re.findall(r"`(tests/[\w/.]+\.py)::(\w+)`", tests)
        assert refs, f"{hid}: no test as `path::test_name`"
        for path, name in refs:
            p = ROOT / path
            if not p.is_file() or name not in _defined(p) or not name.startswith("test_"):
                missing.append(f"{hid}: test {path}::{name}")
    assert missing == []
