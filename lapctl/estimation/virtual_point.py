"""The virtual point of two instrument tips and the target (experiment section, docs/method.md section 5)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]


@dataclass(frozen=True)
class WeightedPoint:
    """An image point [px] and its depth [m] with the weight it got."""

    s_px: Array
    depth_m: float
    weights: dict[str, float]


def virtual_point(
    tips: dict[str, tuple[Array, float]],
    target: tuple[Array, float] | None,
    w_max: float,
    d0_px: float,
) -> WeightedPoint | None:
    """``s_v = sum w_j s_j``, ``d_v = sum w_j d_j`` over the visible tips and the target.

    ``tips`` maps a tip id to ``(s_px (2,), depth_m)``. The target weight grows as the tip
    nearest to it approaches: ``w_l = w_max clip(1 - dist / d0, 0, 1)``; the rest is shared
    equally by the visible tips. Missing tips renormalize; no tip and no target gives None;
    a target alone gives the target.
    """
    if not tips:
        if target is None:
            return None
        return WeightedPoint(np.asarray(target[0], dtype=float), float(target[1]), {"target": 1.0})
    weights: dict[str, float] = {}
    w_l = 0.0
    if target is not None:
        s_t = np.asarray(target[0], dtype=float)
        dist = min(float(np.linalg.norm(np.asarray(s) - s_t)) for s, _ in tips.values())
        w_l = w_max * float(np.clip(1.0 - dist / d0_px, 0.0, 1.0))
    w_tip = (1.0 - w_l) / len(tips)
    s_v = np.zeros(2)
    d_v = 0.0
    for tid, (s, d) in tips.items():
        weights[tid] = w_tip
        s_v += w_tip * np.asarray(s, dtype=float)
        d_v += w_tip * float(d)
    if target is not None and w_l > 0.0:
        weights["target"] = w_l
        s_v += w_l * np.asarray(target[0], dtype=float)
        d_v += w_l * float(target[1])
    return WeightedPoint(s_v, d_v, weights)
