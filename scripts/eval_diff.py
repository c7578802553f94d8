#!/usr/bin/env python
"""Compare two sets of ``lapctl eval`` results exactly: every figure of every ``results.json``.

For a change that must leave the closed loop unchanged (a refactoring): run the same short eval
of every scenario before and after, then

    python scripts/eval_diff.py BEFORE_DIR AFTER_DIR

with each directory holding ``<scenario>/results.json`` (``lapctl eval --out DIR/<scenario>``).
Every leaf is compared with ``==`` (NaN equals NaN). Wall-clock figures (``solve_us_*``, and
``solve_over_budget``, which counts solves over the configured budget by their wall time) vary
run to run on the same code and are listed, not compared. Exit status 1 when a figure differs
or a file is missing.
"""

from __future__ import annotations

import json
import math
import re
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

WALL_CLOCK = re.compile(r"(_us\b|_us_|solve_over_budget|speed|real_time)")


def leaves(x: Any, path: str = "") -> Iterator[tuple[str, Any]]:
    """``(path, value)`` of every leaf of a JSON tree."""
    if isinstance(x, dict):
        for k, v in x.items():
            yield from leaves(v, f"{path}/{k}")
    elif isinstance(x, list):
        for i, v in enumerate(x):
            yield from leaves(v, f"{path}[{i}]")
    else:
        yield path, x


def same(a: Any, b: Any) -> bool:
    if isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b):
        return True
    return type(a) is type(b) and a == b


def main(argv: list[str]) -> int:
    if len(argv) != 2:
        print(__doc__, file=sys.stderr)
        return 2
    before, after = Path(argv[0]), Path(argv[1])
    bad = compared = skipped = 0
    files = sorted(before.glob("*/results.json"))
    if not files:
        print(f"no */results.json under {before}", file=sys.stderr)
        return 2
    for fb in files:
        name = fb.parent.name
        fa = after / name / "results.json"
        if not fa.exists():
            print(f"{name}: missing in {after}")
            bad += 1
            continue
        A = dict(leaves(json.loads(fb.read_text())))
        B = dict(leaves(json.loads(fa.read_text())))
        for k in sorted(A.keys() ^ B.keys()):
            print(f"{name}{k}: only in {'before' if k in A else 'after'}")
            bad += 1
        n = nd = nw = 0
        for k in sorted(A.keys() & B.keys()):
            if WALL_CLOCK.search(k):
                nw += 1
                continue
            n += 1
            if not same(A[k], B[k]):
                nd += 1
                print(f"{name}{k}: {A[k]!r} -> {B[k]!r}")
        print(f"{name}: {n} figures compared exactly, {nd} differ ({nw} wall-clock figures not compared)")
        compared, bad, skipped = compared + n, bad + nd, skipped + nw
    print(f"total: {compared} figures compared, {bad} differ, {skipped} wall-clock figures skipped")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
