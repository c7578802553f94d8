"""Convert EndoVis'15 pose labels (``train<N>_labels.json``, ``test<N>_labels.json``) to the
compact CSV lapctl ships.

One row per labelled point: ``frame,tool,point,x_px,y_px,occluded`` (source image pixels, 720x576,
floats written with Python's shortest round-trip repr, so nothing is lost). Unlabelled frames are
left out, and so are labels that name no tool (a few ``EndPoint`` labels of test5 and test6;
the JSON loader skips them too). A point labelled twice in one frame record keeps the last label
(as the JSON loader does). Usage::

    python tools/endovis_to_csv.py DATASET_DIR OUT_DIR

``DATASET_DIR`` holds ``train_labels/`` (and ``test_labels/``); ``OUT_DIR`` receives
``train<N>.csv`` (and ``test<N>.csv``).
"""

from __future__ import annotations

import json
import re
import sys
from pathlib import Path

_FRAME_RE = re.compile(r"img_(\d+)")
HEADER = "frame,tool,point,x_px,y_px,occluded"


def convert(src: Path, dst: Path) -> int:
    """Write ``dst`` from the labels JSON ``src``; returns the number of rows."""
    entries = json.loads(src.read_text(encoding="utf-8"))
    lines = [HEADER]
    for entry in entries:
        m = _FRAME_RE.search(str(entry["filename"]))
        if m is None:
            continue
        frame = int(m.group(1))
        pts: dict[tuple[str, str], tuple[float, float, bool]] = {}
        for a in entry.get("annotations", []):
            if "id" not in a:  # no tool named (some EndPoint labels of test5/test6): unusable
                continue
            pts[(str(a["id"]), str(a["class"]))] = (
                float(a["x"]), float(a["y"]), bool(a.get("occluded", False)))
        for (tool, point), (x, y, occ) in pts.items():
            lines.append(f"{frame},{tool},{point},{x!r},{y!r},{int(occ)}")
    dst.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return len(lines) - 1


def main(argv: list[str]) -> int:
    """Convert every ``train<N>_labels.json`` and ``test<N>_labels.json`` under
    ``argv[0]/train_labels`` and ``argv[0]/test_labels`` into ``argv[1]``."""
    if len(argv) != 2:
        print(__doc__, file=sys.stderr)
        return 2
    out_dir = Path(argv[1])
    out_dir.mkdir(parents=True, exist_ok=True)
    for split in ("train", "test"):
        src_dir = Path(argv[0]) / f"{split}_labels"
        for src in sorted(src_dir.glob(f"{split}*_labels.json")):
            n = re.search(rf"{split}(\d+)_labels", src.name)
            assert n is not None
            dst = out_dir / f"{split}{n.group(1)}.csv"
            print(f"{src.name} -> {dst}: {convert(src, dst)} rows")
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
