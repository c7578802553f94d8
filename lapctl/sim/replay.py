"""Recorded instrument motion: EndoVis'15 2-D pose labels and CSV files of 3-D tip paths.

EndoVis, two forms of the same labels. The original ``train<N>_labels.json`` is a list with one
entry per video frame (25 fps, about one in five labelled): ``{"filename": ".../img_000123_raw.png",
"annotations": [{"class": "HeadPoint", "id": "tool1", "x": .., "y": ..}, ...]}``. The compact
``train<N>.csv`` lapctl ships (``configs/scenarios/data/endovis15-pose``, written by
``tools/endovis_to_csv.py`` without loss) has one row per labelled point:
``frame,tool,point,x_px,y_px,occluded``. The camera was static, so the pixel motion is the
instrument's own.
"""

from __future__ import annotations

import csv
import json
import math
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from lapctl.camera.pinhole import PinholeCamera
from lapctl.exceptions import ConfigError
from lapctl.sim.paths import SampledPath
from lapctl.sim.scenario import ENDOVIS_ENV, CsvInstrument, EndoVisInstrument

Array = NDArray[np.float64]

_FRAME_RE = re.compile(r"img_(\d+)")
CSV_COLUMNS = ("t_s", "tool", "x_m", "y_m", "z_m")
ENDOVIS_CSV_COLUMNS = ("frame", "tool", "point", "x_px", "y_px", "occluded")


@dataclass(frozen=True)
class EndoVisTrack:
    """One tool's labelled image positions: frame numbers and pixels ``(K, 2)`` in the source image."""

    frames: NDArray[np.int64]
    s_px: Array
    source: Path


def endovis_labels_file(data_path: Path, sequence: int) -> Path:
    """The labels of ``sequence`` under ``data_path``: the file itself, else in the directory
    ``train<N>.csv`` (packaged form), ``train_labels/train<N>_labels.json`` or
    ``train<N>_labels.json`` (the original dataset)."""
    p = Path(data_path)
    if not p.exists():
        raise ConfigError(
            f"EndoVis data not found at {p}: set the instrument's data_path in the scenario "
            f"or the environment variable {ENDOVIS_ENV} to an endovis15-pose directory "
            "(unset, the tracks lapctl carries are used)"
        )
    if p.is_file():
        return p
    json_name = f"train{sequence}_labels.json"
    cands = (p / f"train{sequence}.csv", p / "train_labels" / json_name, p / json_name)
    for cand in cands:
        if cand.is_file():
            return cand
    raise ConfigError(f"EndoVis labels of sequence {sequence} not found in {p} "
                      f"(looked for {', '.join(c.name if c.parent == p else str(c.relative_to(p)) for c in cands)})")


def load_endovis_track(path: Path, tool: str, point: str = "HeadPoint") -> EndoVisTrack:
    """Labelled positions of ``tool``'s ``point`` (``clasper_mean``: mean of the two clasper points).

    ``path`` is a ``.csv`` (packaged form) or the original JSON. Frames labelled twice are averaged.
    Raises :class:`ConfigError` on unreadable data or when the tool has fewer than two labelled
    frames.
    """
    if Path(path).suffix == ".csv":
        return _track_from_points(path, _endovis_csv_points(path, tool), tool, point)
    try:
        entries = json.loads(Path(path).read_text(encoding="utf-8"))
    except OSError as e:
        raise ConfigError(f"cannot read EndoVis labels {path}: {e.strerror}") from e
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise ConfigError(f"{path}: not valid JSON: {e}") from e
    if not isinstance(entries, list):
        raise ConfigError(f"{path}: expected a JSON list of frames")
    frames_pts: list[tuple[int, dict[str, tuple[float, float]]]] = []
    for k, entry in enumerate(entries):
        try:
            m = _FRAME_RE.search(str(entry["filename"]))
            anns = entry.get("annotations", [])
        except (KeyError, TypeError, AttributeError) as e:
            raise ConfigError(f"{path}: entry {k} is not a frame record") from e
        if m is None or not anns:
            continue
        pts: dict[str, tuple[float, float]] = {}
        for a in anns:
            if not isinstance(a, dict) or a.get("id") != tool:
                continue
            try:
                xy = (float(a["x"]), float(a["y"]))
            except (KeyError, TypeError, ValueError):
                continue
            if math.isfinite(xy[0]) and math.isfinite(xy[1]):
                pts[str(a.get("class"))] = xy
        frames_pts.append((int(m.group(1)), pts))
    return _track_from_points(path, frames_pts, tool, point)


def _endovis_csv_points(path: Path, tool: str) -> list[tuple[int, dict[str, tuple[float, float]]]]:
    """``(frame, {point: (x, y)})`` of ``tool`` from a packaged ``train<N>.csv``, in file order."""
    try:
        text = Path(path).read_text(encoding="utf-8")
    except OSError as e:
        raise ConfigError(f"cannot read EndoVis labels {path}: {e.strerror}") from e
    reader = csv.reader(ln for ln in text.splitlines() if ln.strip() and not ln.startswith("#"))
    header = next(reader, None)
    if header is None or [h.strip() for h in header[:5]] != list(ENDOVIS_CSV_COLUMNS[:5]):
        raise ConfigError(f"{path}: expected the columns {','.join(ENDOVIS_CSV_COLUMNS)}")
    # A point repeated for a frame starts another record of it (the converter keeps one label per
    # point and record), averaged like a frame recorded twice in the JSON.
    records: list[tuple[int, dict[str, tuple[float, float]]]] = []
    last: dict[int, dict[str, tuple[float, float]]] = {}
    for lineno, row in enumerate(reader, start=2):
        try:
            frame, tid, cls = int(row[0]), row[1].strip(), row[2].strip()
            xy = (float(row[3]), float(row[4]))
        except (IndexError, ValueError) as e:
            raise ConfigError(f"{path}: line {lineno}: not a label row ({e})") from e
        if tid != tool:
            continue
        rec = last.get(frame)
        if rec is None or cls in rec:
            rec = last[frame] = {}
            records.append((frame, rec))
        rec[cls] = xy
    return [(f, {c: xy for c, xy in r.items() if math.isfinite(xy[0]) and math.isfinite(xy[1])})
            for f, r in records]


def _track_from_points(
    path: Path, frames_pts: list[tuple[int, dict[str, tuple[float, float]]]], tool: str, point: str
) -> EndoVisTrack:
    per_frame: dict[int, list[tuple[float, float]]] = {}
    for frame, pts in frames_pts:
        if point == "clasper_mean":
            if "LeftClasperPoint" in pts and "RightClasperPoint" in pts:
                lx, ly = pts["LeftClasperPoint"]
                rx, ry = pts["RightClasperPoint"]
                per_frame.setdefault(frame, []).append((0.5 * (lx + rx), 0.5 * (ly + ry)))
        elif point in pts:
            per_frame.setdefault(frame, []).append(pts[point])
    if len(per_frame) < 2:
        raise ConfigError(f"{path}: tool {tool!r} has {len(per_frame)} labelled {point} frames, need 2")
    frames = np.array(sorted(per_frame), dtype=np.int64)
    s = np.array([np.mean(per_frame[int(f)], axis=0) for f in frames], dtype=float)
    return EndoVisTrack(frames, s, Path(path))


def endovis_to_camera_px(
    s_src_px: Array, spec: EndoVisInstrument, camera: PinholeCamera
) -> Array:
    """Source pixels mapped into our image: scaled about the principal points.

    The EndoVis intrinsics are not published. Assuming both laparoscopes see the same angular field,
    a pixel maps by the image-size ratio about the image centre (taken as the source's principal
    point); 720x576 and 1280x1024 share the 5:4 aspect, so one scale keeps circles circles.
    """
    w, h = spec.source_size_px
    scale = spec.pixel_scale if spec.pixel_scale is not None else camera.width_px / w
    c_src = np.array([0.5 * w, 0.5 * h])
    return np.array([camera.u0_px, camera.v0_px]) + scale * (np.asarray(s_src_px) - c_src)


def endovis_path(spec: EndoVisInstrument, camera: PinholeCamera) -> SampledPath:
    """Tip path in ``camera_home`` [m]: labels interpolated (cubic), back-projected at the depth."""
    if spec.data_path is None:
        raise ConfigError("EndoVis instrument has no data_path (load the scenario with load_scenario)")
    track = load_endovis_track(endovis_labels_file(spec.data_path, spec.sequence), spec.tool, spec.point)
    s_px = endovis_to_camera_px(track.s_px, spec, camera)
    p_cam = camera.backproject(s_px, spec.working_depth_m)
    t_s = (track.frames - track.frames[0]) / spec.source_fps
    if spec.start_s >= t_s[-1]:
        raise ConfigError(f"{track.source}: start_s {spec.start_s} is past the end ({t_s[-1]:.1f} s)")
    return SampledPath(t_s, p_cam, cubic=True, time_scale=spec.time_scale, t0_s=spec.start_s)


def load_tip_csv(path: Path) -> dict[str, tuple[Array, Array]]:
    """Per tool ``(t_s (K,), p_m (K, 3))`` from a CSV with columns ``t_s, tool, x_m, y_m, z_m``.

    Rows are sorted by time per tool; repeated or non-finite times are errors (with the line).
    """
    try:
        text = Path(path).read_text(encoding="utf-8")
    except OSError as e:
        raise ConfigError(f"cannot read tip CSV {path}: {e.strerror}") from e
    lines = [ln for ln in text.splitlines() if ln.strip() and not ln.lstrip().startswith("#")]
    reader = csv.DictReader(lines)
    cols = [c.strip() for c in (reader.fieldnames or [])]
    missing = [c for c in CSV_COLUMNS if c not in cols]
    if missing:
        raise ConfigError(f"{path}: missing column(s) {missing}; need {list(CSV_COLUMNS)}")
    rows: dict[str, list[tuple[float, float, float, float]]] = {}
    for lineno, row in enumerate(reader, start=2):
        row = {k.strip(): (v or "").strip() for k, v in row.items() if k is not None}
        try:
            vals = tuple(float(row[c]) for c in ("t_s", "x_m", "y_m", "z_m"))
        except ValueError as e:
            raise ConfigError(f"{path}: data row {lineno}: not a number ({e})") from e
        if not all(math.isfinite(v) for v in vals):
            raise ConfigError(f"{path}: data row {lineno}: non-finite value")
        tool = row["tool"]
        if not tool:
            raise ConfigError(f"{path}: data row {lineno}: empty tool")
        rows.setdefault(tool, []).append((vals[0], vals[1], vals[2], vals[3]))
    out: dict[str, tuple[Array, Array]] = {}
    for tool, r in rows.items():
        a = np.array(sorted(r), dtype=float)
        if np.any(np.diff(a[:, 0]) <= 0):
            raise ConfigError(f"{path}: tool {tool!r} has repeated sample times")
        out[tool] = (a[:, 0], a[:, 1:])
    if not out:
        raise ConfigError(f"{path}: no data rows")
    return out


def csv_path(spec: CsvInstrument) -> SampledPath:
    """Tip path of one CSV tool (linear interpolation; the CSV's ``t_s`` is sim time)."""
    data = load_tip_csv(spec.path)
    tool = spec.tool or spec.id
    if tool not in data:
        raise ConfigError(f"{spec.path}: no rows for tool {tool!r} (tools: {sorted(data)})")
    t, p = data[tool]
    return SampledPath(t, p, cubic=False, time_scale=spec.time_scale, t0_s=0.0)


__all__ = [
    "CSV_COLUMNS",
    "ENDOVIS_CSV_COLUMNS",
    "EndoVisTrack",
    "csv_path",
    "endovis_labels_file",
    "endovis_path",
    "endovis_to_camera_px",
    "load_endovis_track",
    "load_tip_csv",
]
