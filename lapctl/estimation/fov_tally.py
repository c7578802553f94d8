"""The daemon's honest FoV self-report: a tick is "in view" only on a fresh measurement.

Per tracked point (``vp``, the tracked point, and each instrument tip), every engaged tick falls
in exactly one class: ``fresh_inside`` / ``fresh_outside`` (a camera frame measured it within
``estimator.fresh_s``, and that estimate is inside / outside the FoV disk), ``predicted_inside``
/ ``predicted_outside`` (the filter is coasting or runs on kinematics only: not confirmed), or
``lost`` (no estimate). Only ``fresh_inside`` counts as in view; the predicted share is shown
beside it, never folded in.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field

from lapctl.controller.types import CycleOutput

#: The classes of a tick, in report order.
CLASSES = ("fresh_inside", "fresh_outside", "predicted_inside", "predicted_outside", "lost")
#: The name of the tracked point (the virtual point, or the one tip in tip mode).
VP = "vp"


def classify(
    s_px: tuple[float, float] | None, fresh: bool, center_px: tuple[float, float], radius_px: float
) -> str:
    """The class of one point in one tick (see the module docstring)."""
    if s_px is None or not (math.isfinite(s_px[0]) and math.isfinite(s_px[1])):
        return "lost"
    inside = math.hypot(s_px[0] - center_px[0], s_px[1] - center_px[1]) <= radius_px
    return ("fresh_" if fresh else "predicted_") + ("inside" if inside else "outside")


def tick_classes(
    out: CycleOutput, center_px: tuple[float, float], radius_px: float, tips: tuple[str, ...] = ()
) -> dict[str, str]:
    """``{point: class}`` of one cycle's output: ``vp`` and each tip of ``tips`` (a tip without an
    estimate this cycle is ``lost``) plus any other tip the output reports."""
    res = {VP: classify(out.s_px, out.vp_fresh, center_px, radius_px)}
    for tid in dict.fromkeys((*tips, *out.tips_px)):
        res[tid] = classify(
            out.tips_px.get(tid), out.tips_fresh.get(tid, False), center_px, radius_px
        )
    return res


@dataclass
class FovTally:
    """Counts of engaged ticks per point and class; :meth:`add` is the only mutation."""

    counts: dict[str, dict[str, int]] = field(default_factory=dict)

    def add(self, classes: Mapping[str, str]) -> None:
        """Count one tick's classes (from :func:`tick_classes`)."""
        for point, cls in classes.items():
            row = self.counts.setdefault(point, dict.fromkeys(CLASSES, 0))
            row[cls] += 1

    def summary(self) -> dict[str, dict[str, float | int | None]]:
        """Per point: ``ticks``, ``fovsr_fresh`` (fresh_inside / ticks: confirmed in view),
        ``predicted_inside_share``, ``fresh_share`` (ticks with a fresh measurement), and the
        raw counts. Shares are None before the first tick."""
        out: dict[str, dict[str, float | int | None]] = {}
        for point, row in self.counts.items():
            n = sum(row.values())
            fresh = row["fresh_inside"] + row["fresh_outside"]
            out[point] = {
                "ticks": n,
                "fovsr_fresh": row["fresh_inside"] / n if n else None,
                "predicted_inside_share": row["predicted_inside"] / n if n else None,
                "fresh_share": fresh / n if n else None,
                **row,
            }
        return out


__all__ = ["CLASSES", "VP", "FovTally", "classify", "tick_classes"]
