"""scripts/docs_img.py remakes every figure docs/ shows (issue 26), or says why one is kept."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def _script() -> object:
    import importlib.util

    spec = importlib.util.spec_from_file_location("docs_img", ROOT / "scripts" / "docs_img.py")
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    sys.modules["docs_img"] = mod  # dataclasses look their module up
    spec.loader.exec_module(mod)
    return mod


def test_every_figure_in_docs_is_made_by_the_script_or_kept_with_a_reason(tmp_path: Path) -> None:
    mod = _script()
    steps = mod.plan(tmp_path, "auto", "png")  # type: ignore[attr-defined]
    made = {target.name for _, copies in steps for _, target in copies}
    shown = {m for doc in (ROOT / "docs").glob("*.md")
             for m in re.findall(r"\(img/([^)]+\.png)\)", doc.read_text())}
    kept = {n for n in shown if any(n.startswith(k) for k in mod.KEPT)}  # type: ignore[attr-defined]
    assert shown - kept <= made, sorted(shown - kept - made)
    assert made <= {p.name for p in (ROOT / "docs" / "img").glob("*.png")}
    # The evaluations are the documented commands.
    cmds = [" ".join(c) for c, _ in steps]
    assert any("--scenario paper-sim --strategies classical,fully_tracking,visionsafe,"
               "visionsafe_enhanced,oracle,no_controller --seeds 10" in c for c in cmds)


def test_dry_run_prints_the_plan_and_runs_nothing(tmp_path: Path) -> None:
    r = subprocess.run([sys.executable, str(ROOT / "scripts" / "docs_img.py"), "--dry-run",
                        "--work", str(tmp_path), "--only", "csv-replay"],
                       capture_output=True, text=True, timeout=60, check=False)
    assert r.returncode == 0, r.stderr
    assert "lapctl eval --scenario csv-replay" in r.stdout
    assert "docs/img/csv-replay-tip_paths.png" in r.stdout
    assert list(tmp_path.iterdir()) == []
