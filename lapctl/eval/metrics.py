"""Evaluation metrics of the paper's section IV (docs/method.md section 8).

Image trajectories are arrays ``(K, 2)`` [px] sampled once per control cycle, NaN where the point
has no projection (behind the camera). Distances are reported in units of the FoV radius ``r``.
All metrics are computed on the true, noise-free positions.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from lapctl.spine.fov import fov_margin_px as _margin
from lapctl.spine.fov import inside_fov as _inside

Array = NDArray[np.float64]


def _points(s_px: ArrayLike) -> Array:
    s = np.asarray(s_px, dtype=float)
    if s.ndim != 2 or s.shape[1] != 2:
        raise ValueError(f"image trajectory must have shape (K, 2), got {s.shape}")
    return s


def radial_distance(s_px: ArrayLike, center_px: ArrayLike, radius_px: float) -> Array:
    """``|s_k - s_c| / r`` (K,) [r]; NaN where ``s_k`` is NaN."""
    s = _points(s_px)
    return np.asarray(np.linalg.norm(s - np.asarray(center_px, dtype=float), axis=1) / radius_px)


def inside_fov(s_px: ArrayLike, center_px: ArrayLike, radius_px: float) -> NDArray[np.bool_]:
    """True where the point is inside the FoV disk; a NaN point is outside (the one definition,
    :func:`lapctl.spine.fov.inside_fov`)."""
    s = _points(s_px)
    return np.asarray(_inside(np.asarray(_margin(s, center_px, radius_px))))


def fovsr(s_px: ArrayLike, center_px: ArrayLike, radius_px: float) -> float:
    """FoV satisfaction rate: share of steps with the point inside the FoV, in [0, 1]."""
    ins = inside_fov(s_px, center_px, radius_px)
    return float(np.mean(ins)) if ins.size else float("nan")


def violation(s_px: ArrayLike, center_px: ArrayLike, radius_px: float) -> Array:
    """Violation severity of each step, ``max(0, |s_k - s_c| / r - 1)`` (K,) [r]: 0 inside the
    FoV, the distance beyond its edge outside; NaN where ``s_k`` has no projection."""
    return np.asarray(np.maximum(0.0, radial_distance(s_px, center_px, radius_px) - 1.0))


def avss(s_px: ArrayLike, center_px: ArrayLike, radius_px: float) -> float:
    """Average violation severity (paper IV-A): the mean of :func:`violation` over the steps
    where the point has a projection [r]; NaN when it has none.

    A step without a projection (the point behind the camera) is left out: it has no distance
    from the centre to measure. It is not left unscored: FoVSR and the out-of-view events count
    it as outside. The eval, the sweep and the simulator's summary (:class:`ViewScore`) use
    this one definition.
    """
    v = violation(s_px, center_px, radius_px)
    v = v[np.isfinite(v)]
    return float(np.mean(v)) if v.size else float("nan")


def deviation(s_px: ArrayLike, s_ref_px: ArrayLike, radius_px: float) -> tuple[float, float]:
    """``(MAE, RMSE)`` of ``|s_k - s_ref_k| / r`` over steps where both exist [r].

    The paper's robustness metric: the disturbed closed-loop image trajectory ``s`` against the
    nominal (undisturbed) closed loop ``s_ref`` of the same controller and instrument motion.
    """
    a, b = _points(s_px), _points(s_ref_px)
    k = min(a.shape[0], b.shape[0])
    e = np.linalg.norm(a[:k] - b[:k], axis=1) / radius_px
    e = e[np.isfinite(e)]
    if not e.size:
        return float("nan"), float("nan")
    return float(np.mean(e)), float(np.sqrt(np.mean(e * e)))


def mac_series(qd_rad_s: ArrayLike, inertia_diag: ArrayLike, dt_s: float) -> Array:
    """Cumulative motion activity cost ``E_k = sum_{tau<=k} qd^T M qd dt`` (K,) [kg m^2 / s].

    ``M = diag(inertia_diag)`` is the mass matrix at the reference pose (paper IV-B).
    """
    qd = np.asarray(qd_rad_s, dtype=float)
    m = np.asarray(inertia_diag, dtype=float)
    if qd.ndim != 2 or qd.shape[1] != m.shape[0]:
        raise ValueError(f"qd must be (K, {m.shape[0]}), got {qd.shape}")
    return np.asarray(np.cumsum((qd * qd) @ m) * dt_s)


def mac(qd_rad_s: ArrayLike, inertia_diag: ArrayLike, dt_s: float) -> float:
    """Total motion activity cost ``sum qd^T M qd dt`` [kg m^2 / s]."""
    series = mac_series(qd_rad_s, inertia_diag, dt_s)
    return float(series[-1]) if series.size else 0.0


def path_length(p_m: ArrayLike) -> float:
    """Length of a polyline ``(K, 3)`` [m] (the camera origin's path)."""
    p = np.asarray(p_m, dtype=float)
    if p.ndim != 2 or p.shape[0] < 2:
        return 0.0
    return float(np.sum(np.linalg.norm(np.diff(p, axis=0), axis=1)))


def out_of_view_events(s_px: ArrayLike, center_px: ArrayLike, radius_px: float) -> int:
    """Number of inside -> outside transitions of the FoV disk (a run that starts outside
    has no transition at its first step)."""
    ins = inside_fov(s_px, center_px, radius_px)
    return int(np.sum(ins[:-1] & ~ins[1:]))


class ViewScore:
    """:func:`fovsr`, :func:`avss` and :func:`out_of_view_events` of a run scored one step at
    a time, by the same functions (the simulator's ground truth over a run of any length:
    nothing is kept per step). ``center_px`` (2,), ``radius_px`` the FoV [px]."""

    def __init__(self, center_px: ArrayLike, radius_px: float) -> None:
        self.center_px = np.asarray(center_px, dtype=float)
        self.radius_px = float(radius_px)
        self.steps = 0
        self.inside = 0
        self.out_of_view_events = 0
        self._violation_sum = 0.0
        self._projected = 0
        self._was_inside: bool | None = None
        self._nan = np.full((1, 2), np.nan)

    def add(self, s_px: ArrayLike | None) -> bool:
        """Score one step's point (2,) [px] (None: no projection); True when inside."""
        s = self._nan if s_px is None else np.asarray(s_px, dtype=float).reshape(1, 2)
        ins = bool(inside_fov(s, self.center_px, self.radius_px)[0])
        v = float(violation(s, self.center_px, self.radius_px)[0])
        self.steps += 1
        self.inside += int(ins)
        if np.isfinite(v):
            self._violation_sum += v
            self._projected += 1
        if self._was_inside and not ins:
            self.out_of_view_events += 1
        self._was_inside = ins
        return ins

    @property
    def fovsr(self) -> float:
        """Share of the steps inside (NaN before the first)."""
        return self.inside / self.steps if self.steps else float("nan")

    @property
    def avss(self) -> float:
        """Mean violation over the steps with a projection (NaN without one)."""
        return self._violation_sum / self._projected if self._projected else float("nan")


def pred_rmse(
    s_pred_px: ArrayLike, s_true_px: ArrayLike, radius_px: float, steps: int = 1
) -> float:
    """RMS prediction error [r]: row k of ``s_pred`` predicts row k + ``steps`` of ``s_true``
    (1: the one-step prediction; the horizon's length: the plan's end point).

    Rows where the controller made no prediction (NaN) are left out.
    """
    p, t = _points(s_pred_px), _points(s_true_px)
    steps = max(int(steps), 1)
    k = min(p.shape[0], t.shape[0]) - steps
    if k < 1:
        return float("nan")
    e = np.linalg.norm(p[:k] - t[steps : k + steps], axis=1) / radius_px
    e = e[np.isfinite(e)]
    return float(np.sqrt(np.mean(e * e))) if e.size else float("nan")


def pred_disp_rmse(
    s_pred_px: ArrayLike, s_est_px: ArrayLike, s_true_px: ArrayLike, radius_px: float
) -> float:
    """RMS error of the predicted one-step displacement [r], free of the estimate's offset.

    ``(s_pred_k - s_est_k) - (s_true_{k+1} - s_true_k)``: what the model (J_s, drift, GP mean)
    got wrong about the motion over one cycle, whatever the error of the estimate itself.
    """
    p, e, t = _points(s_pred_px), _points(s_est_px), _points(s_true_px)
    k = min(p.shape[0], e.shape[0], t.shape[0]) - 1
    if k < 1:
        return float("nan")
    err = np.linalg.norm((p[:k] - e[:k]) - (t[1 : k + 1] - t[:k]), axis=1) / radius_px
    err = err[np.isfinite(err)]
    return float(np.sqrt(np.mean(err * err))) if err.size else float("nan")


def est_rmse(s_est_px: ArrayLike, s_true_px: ArrayLike, radius_px: float) -> float:
    """RMS error of the controller's estimate of the current point against the truth [r]."""
    a, b = _points(s_est_px), _points(s_true_px)
    k = min(a.shape[0], b.shape[0])
    err = np.linalg.norm(a[:k] - b[:k], axis=1) / radius_px
    err = err[np.isfinite(err)]
    return float(np.sqrt(np.mean(err * err))) if err.size else float("nan")


def gp_explained(true: ArrayLike, mean: ArrayLike, mask: ArrayLike | None = None) -> float:
    """``1 - MSE(true - mean) / MSE(true)`` over rows (K, 2) where both exist (and ``mask``).

    The share of the true model residual's power the GP mean removes: 1 = perfect, 0 = no better
    than predicting zero, negative = worse than zero. NaN without rows or with a zero residual.
    """
    t, g = _points(true), _points(mean)
    ok = np.isfinite(t).all(axis=1) & np.isfinite(g).all(axis=1)
    if mask is not None:
        ok &= np.asarray(mask, dtype=bool)
    if not ok.any():
        return float("nan")
    power = float(np.mean(t[ok] ** 2))
    if power <= 0.0:
        return float("nan")
    return 1.0 - float(np.mean((t[ok] - g[ok]) ** 2)) / power


def gp_coverage(
    true: ArrayLike, mean: ArrayLike, var: ArrayLike, k_sigma: float, mask: ArrayLike | None = None
) -> float:
    """Share of true residual components within ``k_sigma`` posterior std of the GP mean.

    ``true``, ``mean`` (K, 2), ``var`` (K,) shared by both outputs; each output counts once, so
    a calibrated Gaussian gives 0.683 at 1 sigma and 0.954 at 2. NaN without rows.
    """
    t, g = _points(true), _points(mean)
    v = np.asarray(var, dtype=float)
    ok = np.isfinite(t).all(axis=1) & np.isfinite(g).all(axis=1) & np.isfinite(v)
    if mask is not None:
        ok &= np.asarray(mask, dtype=bool)
    if not ok.any():
        return float("nan")
    sd = np.sqrt(np.maximum(v[ok], 0.0))[:, None]
    return float(np.mean(np.abs(t[ok] - g[ok]) <= k_sigma * sd))


def gp_truth_metrics(
    true: ArrayLike, mean: ArrayLike, var: ArrayLike, active: ArrayLike
) -> dict[str, float]:
    """``gp_explained`` and coverage at 1 and 2 sigma, overall and over ``active`` cycles, and
    the RMS of the true residual [f-units/s]; empty when the run has no GP record."""
    g = np.asarray(mean, dtype=float)
    if g.size == 0 or not np.isfinite(g).any():
        t = np.asarray(true, dtype=float)
        ok = np.isfinite(t).all(axis=1) if t.size else np.zeros(0, dtype=bool)
        return {"true_residual_rms": float(np.sqrt(np.mean(t[ok] ** 2)))} if ok.any() else {}
    act = np.asarray(active, dtype=bool)
    t = np.asarray(true, dtype=float)
    ok = np.isfinite(t).all(axis=1)
    out = {"true_residual_rms": float(np.sqrt(np.mean(t[ok] ** 2))) if ok.any() else float("nan")}
    for suffix, mask in (("", None), ("_active", act)):
        out[f"gp_explained{suffix}"] = gp_explained(t, g, mask)
        out[f"gp_in_1sigma{suffix}"] = gp_coverage(t, g, var, 1.0, mask)
        out[f"gp_in_2sigma{suffix}"] = gp_coverage(t, g, var, 2.0, mask)
    return out


def gap_closed(baseline: float, learned: float, oracle: float) -> float:
    """Share of the ``baseline -> oracle`` gap that ``learned`` closes: ``(b - l) / (b - o)``.

    1 = as good as the oracle, 0 = no better than the baseline; NaN when the gap is not positive.
    """
    gap = baseline - oracle
    if not (np.isfinite(gap) and gap > 0.0 and np.isfinite(learned)):
        return float("nan")
    return float((baseline - learned) / gap)


def rcm_error_max_mm(rcm_error_m: ArrayLike) -> float:
    """Largest lateral RCM error of a run [mm] (distance of the port to the shaft line; NaN
    entries, cycles without an estimate, are left out; NaN when none is left)."""
    e = np.asarray(rcm_error_m, dtype=float)
    e = e[np.isfinite(e)]
    return float(np.max(e) * 1e3) if e.size else float("nan")


def rcm_error_rms_mm(rcm_error_m: ArrayLike) -> float:
    """Root mean square lateral RCM error over a run [mm]."""
    e = np.asarray(rcm_error_m, dtype=float)
    e = e[np.isfinite(e)]
    return float(np.sqrt(np.mean(e * e)) * 1e3) if e.size else float("nan")


def mean_std(values: ArrayLike) -> dict[str, float]:
    """``{"mean", "std", "min", "max"}`` over finite values (NaN when none; std with ddof 0)."""
    v = np.asarray(values, dtype=float)
    v = v[np.isfinite(v)]
    if not v.size:
        nan = float("nan")
        return {"mean": nan, "std": nan, "min": nan, "max": nan}
    return {
        "mean": float(np.mean(v)),
        "std": float(np.std(v)),
        "min": float(np.min(v)),
        "max": float(np.max(v)),
    }


__all__ = [
    "avss",
    "deviation",
    "est_rmse",
    "fovsr",
    "gap_closed",
    "gp_coverage",
    "gp_explained",
    "gp_truth_metrics",
    "inside_fov",
    "mac",
    "mac_series",
    "mean_std",
    "out_of_view_events",
    "path_length",
    "pred_disp_rmse",
    "pred_rmse",
    "radial_distance",
    "rcm_error_max_mm",
    "rcm_error_rms_mm",
]
