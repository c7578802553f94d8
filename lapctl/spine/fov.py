"""The one definition of "inside the FoV", and its tally (a leaf: numpy only).

A point is inside when its distance from the FoV centre is at most the radius (margin >= 0); a
point with no projection (NaN) is outside. The daemon's status and summary, the eval metrics
and the simulator's ground-truth score all use :func:`fov_margin_px` and :func:`inside_fov`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import ArrayLike

if TYPE_CHECKING:
    from lapctl.controller.types import CycleOutput


def fov_margin_px(s_px: ArrayLike, center_px: ArrayLike, radius_px: float) -> Any:
    """``r - |s - s_c|`` [px] for one point (2,) (a float) or many (K, 2) (an array (K,)).

    Positive inside the FoV disk; NaN where ``s`` is NaN.
    """
    s = np.asarray(s_px, dtype=float)
    c = np.asarray(center_px, dtype=float)
    if s.ndim == 1:
        return float(radius_px - math.hypot(s[0] - c[0], s[1] - c[1]))
    return radius_px - np.linalg.norm(s - c, axis=-1)


def inside_fov(margin_px: Any) -> Any:
    """The one definition of "inside the FoV": ``margin >= 0`` (NaN: outside). Scalar or array."""
    if isinstance(margin_px, np.ndarray):
        return np.nan_to_num(margin_px, nan=-np.inf) >= 0.0
    return bool(margin_px >= 0.0)


@dataclass(frozen=True, slots=True)
class FovJudgement:
    """The tracked point's estimate this tick [px], its FoV margin [px], inside or not, and the
    CBF value ``h`` [px^2] (EQ13) when the controller computed one."""

    s_px: tuple[float, float]
    margin_px: float
    inside: bool
    h_px2: float | None

    def as_dict(self, radius_px: float) -> dict[str, Any]:
        """The ``fov`` part of ``out/status``."""
        return {"s_px": list(self.s_px), "margin_px": round(self.margin_px, 1),
                "radius_px": radius_px, "inside": self.inside, "h_px2": self.h_px2}


def judge_fov(s_px: tuple[float, float] | None, h_px2: float, center_px: ArrayLike,
              radius_px: float) -> FovJudgement | None:
    """The judgement of one estimate (None when there is none)."""
    if s_px is None:
        return None
    m = fov_margin_px(s_px, center_px, radius_px)
    return FovJudgement((float(s_px[0]), float(s_px[1])), m, inside_fov(m),
                        h_px2 if math.isfinite(h_px2) else None)


#: The classes of one point in one engaged tick, in report order (issue 13): ``fresh_*`` when
#: a camera frame measured it within ``estimator.fresh_s``, ``predicted_*`` when the filter is
#: coasting or runs on kinematics only (not confirmed), ``lost`` without an estimate.
FOV_CLASSES = ("fresh_inside", "fresh_outside", "predicted_inside", "predicted_outside", "lost")
#: The tracked point's name in the per-point tally (the virtual point, or the one tip).
TRACKED = "vp"


def fov_class(
    s_px: tuple[float, float] | None, fresh: bool, center_px: ArrayLike, radius_px: float
) -> str:
    """The class (:data:`FOV_CLASSES`) of one point's estimate in one tick."""
    if s_px is None or not (math.isfinite(s_px[0]) and math.isfinite(s_px[1])):
        return "lost"
    ins = inside_fov(fov_margin_px(s_px, center_px, radius_px))
    return ("fresh_" if fresh else "predicted_") + ("inside" if ins else "outside")


def tick_fov_classes(
    out: CycleOutput, center_px: ArrayLike, radius_px: float, tips: tuple[str, ...] = ()
) -> dict[str, str]:
    """``{point: class}`` of one controller output: :data:`TRACKED` and every tip of ``tips``
    (``lost`` when it has no estimate this tick) or that the output reports."""
    res = {TRACKED: fov_class(out.s_px, out.vp_fresh, center_px, radius_px)}
    for tid in dict.fromkeys((*tips, *out.tips_px)):
        res[tid] = fov_class(out.tips_px.get(tid), out.tips_fresh.get(tid, False),
                             center_px, radius_px)
    return res


class FovTally:
    """Counts ticks with an estimate while autonomy is on (``active`` / ``hold``) and how many
    of them had it inside the FoV: the controller's own (estimated) FoVSR; and, the honest
    self-report, every engaged tick per point (tracked point and each tip) by
    :data:`FOV_CLASSES`: only ``fresh_inside`` is confirmed in view."""

    def __init__(
        self, tips: tuple[str, ...] = (), center_px: ArrayLike = (0.0, 0.0),
        radius_px: float = 0.0,
    ) -> None:
        self.seen = 0
        self.inside = 0
        self.tips = tips  # the tracked tips (each counted every tick, lost or not)
        self._c = np.asarray(center_px, dtype=float)
        self._r = float(radius_px)
        self.counts: dict[str, dict[str, int]] = {}

    def add(self, j: FovJudgement | None, engaged: bool, out: CycleOutput | None = None) -> None:
        """Count one tick's judgement (ignored without an estimate or autonomy) and, with the
        controller's output, each point's class (a tick without output is ``lost``)."""
        if not engaged:
            return
        classes = (tick_fov_classes(out, self._c, self._r, self.tips) if out is not None
                   else dict.fromkeys((TRACKED, *self.tips), "lost"))
        for point, cls in classes.items():
            self.counts.setdefault(point, dict.fromkeys(FOV_CLASSES, 0))[cls] += 1
        if j is None:
            return
        self.seen += 1
        self.inside += int(j.inside)

    @property
    def rate(self) -> float | None:
        """Inside / seen (None before the first counted tick)."""
        return self.inside / self.seen if self.seen else None

    def points(self) -> dict[str, dict[str, float | int | None]]:
        """Per point: ``ticks``, ``fovsr_fresh`` (fresh_inside / ticks: confirmed in view),
        ``predicted_inside_share``, ``fresh_share`` and the raw class counts."""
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


__all__ = [
    "FOV_CLASSES",
    "TRACKED",
    "FovJudgement",
    "FovTally",
    "fov_class",
    "fov_margin_px",
    "inside_fov",
    "judge_fov",
    "tick_fov_classes",
]
