"""Regenerate the figures of docs/img from the commands that make them.

Usage: python scripts/docs_img.py [--dry-run] [--only SCENARIO,...] [--jobs auto]
    [--work out/docs-img] [--formats png]

Each evaluation below runs as ``lapctl eval`` (the same commands as docs/results.md, "current
figures"), into ``--work``; its figures are then copied to ``docs/img/<scenario>-<figure>.png``
(every format in ``--formats`` is written in the work directory; only PNG goes to docs/img,
which the Markdown shows). ``rcm-paper-sim.png`` comes from ``scripts/plot_rcm.py``. The
``issue14-*`` figures are a past session's, made with configs of that session (docs/results.md
says which): kept as they are. ``--dry-run`` prints the commands and the files without running.
A full run takes about an hour on a quiet 2-core machine.
"""

from __future__ import annotations

import argparse
import shutil
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
IMG = ROOT / "docs" / "img"
ALL = "classical,fully_tracking,visionsafe,visionsafe_enhanced,oracle,no_controller"


@dataclass(frozen=True)
class Eval:
    """One ``lapctl eval`` and the figures docs/img takes from it."""

    scenario: str
    strategies: str
    seeds: int
    figures: tuple[str, ...]


EVALS = (
    Eval("paper-sim", ALL, 10, ("gp_truth", "h_sigma", "image_paths", "mac")),
    Eval("paper-experiment", ALL, 10, ("gp_truth", "h_sigma", "image_paths", "mac", "tip_paths")),
    Eval("endovis-replay", ALL, 5, ("gp_truth", "h_sigma", "image_paths", "mac")),
    Eval("csv-replay", ALL, 3, ("gp_truth", "h_sigma", "image_paths", "mac", "tip_paths")),
    Eval("endovis-two-tools-zoom", "no_controller,visionsafe,visionsafe_enhanced", 2,
         ("image_paths", "mac", "tip_paths")),
)
#: docs/img files this script does not make, and why.
KEPT = {
    "issue14-": "issue 14's figures, made with that session's configs (docs/results.md)",
}
RCM = "rcm-paper-sim.png"


def plan(work: Path, jobs: str, formats: str,
         only: set[str] | None = None) -> list[tuple[list[str], list[tuple[Path, Path]]]]:
    """``(command, [(made, docs/img target)])`` per step."""
    steps = []
    for e in EVALS:
        if only and e.scenario not in only:
            continue
        out = work / e.scenario
        cmd = [sys.executable, "-m", "lapctl", "eval", "--scenario", e.scenario, "--strategies",
               e.strategies, "--seeds", str(e.seeds), "--jobs", jobs, "--figure-format",
               formats, "--out", str(out)]
        steps.append((cmd, [(out / f"{f}.png", IMG / f"{e.scenario}-{f}.png")
                            for f in e.figures]))
    if not only or "rcm" in only:
        made = work / RCM
        steps.append(([sys.executable, str(ROOT / "scripts" / "plot_rcm.py"), "--out",
                       str(made)], [(made, IMG / RCM)]))
    return steps


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--dry-run", action="store_true", help="print the commands and files only")
    ap.add_argument("--only", help="comma list of scenarios (and 'rcm') to remake")
    ap.add_argument("--jobs", default="auto", help="lapctl eval --jobs (default auto)")
    ap.add_argument("--work", type=Path, default=ROOT / "out" / "docs-img",
                    help="where the evaluations write (default out/docs-img)")
    ap.add_argument("--formats", default="png",
                    help="lapctl eval --figure-format; png is always included (default png)")
    a = ap.parse_args(argv)
    formats = ",".join(dict.fromkeys(["png", *[f for f in a.formats.split(",") if f]]))
    only = set(a.only.split(",")) if a.only else None
    for cmd, copies in plan(a.work, a.jobs, formats, only):
        print("$ " + " ".join(cmd), flush=True)
        for made, target in copies:
            print(f"  {made} -> {target.relative_to(ROOT)}")
        if a.dry_run:
            continue
        if subprocess.run(cmd, check=False).returncode != 0:
            print(f"failed: {' '.join(cmd)}", file=sys.stderr)
            return 1
        for made, target in copies:
            shutil.copyfile(made, target)
    return 0


if __name__ == "__main__":
    sys.exit(main())
