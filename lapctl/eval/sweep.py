"""Mismatch sweep (``lapctl eval --sweep``): the metrics against the size of the model error.

Every systematic error of the scenario is scaled by one factor ``scale`` (0 = the exact model,
1 = the scenario as shipped): DH error ``rel``, Coulomb dead band and viscous share of the
friction, cable-lag time constant, payload mass, and two errors the shipped scenarios do not have
(a hand-eye error of 2 deg / 3 mm and a keypoint depth bias of 10% at scale 1, their
``HandEyeError`` / ``DepthBias`` defaults). Image noise is either as in the scenario or zero; the
other random disturbances (execution noise, latency, dropouts) stay as they are. The nominal twin
(every disturbance off) does not depend on the scale, so it runs once per strategy and seed.
"""

from __future__ import annotations

import math
import multiprocessing as mp
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from lapctl.config.models import LapctlConfig
from lapctl.eval import metrics as m
from lapctl.eval.runner import Trace, run_closed_loop, run_metrics
from lapctl.sim.scenario import Disturbances, Scenario

#: Metrics plotted against the scale: (key, axis label).
SWEEP_METRICS = [
    ("fovsr", "FoVSR [%]"),
    ("avss", "AVSS"),
    ("rmse", "RMSE [r]"),
    ("mac", "MAC"),
    ("pred_rmse", "one-step pred. error [r]"),
    ("horizon_pred_rmse", "horizon pred. error [r]"),
    ("gp_explained", "gp_explained"),
]
DEFAULT_SCALES = (0.0, 1.0, 2.0, 3.0)


def scaled_disturbances(d: Disturbances, scale: float, image_noise: bool) -> Disturbances:
    """``d`` with every systematic error multiplied by ``scale`` and image noise on or off.

    At ``scale`` 0 the systematic errors are off. Hand-eye error and depth bias are switched on
    (their default sizes times ``scale``) even where ``d`` had them off.
    """
    if not (math.isfinite(scale) and scale >= 0.0):
        raise ValueError(f"scale must be finite and >= 0, got {scale}")
    on = scale > 0.0
    fr = d.friction
    # The viscous share must stay below 1: at most 0.9.
    upd: dict[str, Any] = {
        "dh_perturbation": d.dh_perturbation.model_copy(
            update={"enabled": on, "rel": d.dh_perturbation.rel * scale}),
        "friction": fr.model_copy(update={
            "enabled": on, "coulomb_rad_s": fr.coulomb_rad_s * scale,
            "viscous_ratio": min(fr.viscous_ratio * scale, 0.9)}),
        "cable_elasticity": d.cable_elasticity.model_copy(update={
            "enabled": on, "time_constant_s": d.cable_elasticity.time_constant_s * max(scale, 1e-9)}),
        "payload": d.payload.model_copy(update={"enabled": on, "mass_kg": d.payload.mass_kg * scale}),
        "hand_eye": d.hand_eye.model_copy(update={
            "enabled": on, "rotation_deg": type(d.hand_eye)().rotation_deg * scale,
            "translation_m": type(d.hand_eye)().translation_m * scale}),
        "depth_bias": d.depth_bias.model_copy(update={
            "enabled": on, "rel": type(d.depth_bias)().rel * scale}),
        "image_noise": d.image_noise.model_copy(
            update={"enabled": d.image_noise.enabled and image_noise}),
    }
    return d.model_copy(update=upd)


@dataclass(frozen=True)
class SweepJob:
    """One closed-loop run of the sweep (``scale`` and ``noise`` unused for a nominal twin)."""

    strategy: str
    seed: int
    scale: float
    noise: bool
    nominal: bool


def _run(args: tuple[LapctlConfig, Scenario, SweepJob]) -> Trace:
    cfg, scn, job = args
    if not job.nominal:
        scn = scn.model_copy(
            update={"disturbances": scaled_disturbances(scn.disturbances, job.scale, job.noise)}
        )
    return run_closed_loop(cfg, scn, job.strategy, job.seed, job.nominal)


@dataclass
class SweepResult:
    """Per (scale, noise) and strategy: the metrics of every seed."""

    scenario: str
    scales: list[float]
    noises: list[bool]
    strategies: list[str]
    seeds: list[int]
    per_seed: dict[tuple[float, bool, str], list[dict[str, float]]]

    def mean(self, scale: float, noise: bool, strategy: str, key: str) -> float:
        """Mean over seeds of one metric (NaN when absent)."""
        vals = [r.get(key, np.nan) for r in self.per_seed[(scale, noise, strategy)]]
        return m.mean_std(vals)["mean"]

    def summary(self) -> dict[str, Any]:
        """JSON document: per noise level, scale and strategy, mean/std/min/max of each metric."""
        rows: list[dict[str, Any]] = []
        for noise in self.noises:
            for scale in self.scales:
                for s in self.strategies:
                    per = self.per_seed[(scale, noise, s)]
                    keys = sorted({k for r in per for k in r})
                    stats: dict[str, Any] = {k: m.mean_std([r.get(k, np.nan) for r in per]) for k in keys}
                    if len(self.seeds) == 1:  # one seed: no spread (not a spread of 0)
                        stats = {k: {**v, "std": None} for k, v in stats.items()}
                    rows.append({
                        "scale": scale, "image_noise": noise, "strategy": s, "metrics": stats,
                    })
        return {"scenario": self.scenario, "scales": self.scales, "image_noise": self.noises,
                "strategies": self.strategies, "seeds": self.seeds, "rows": rows}


def run_sweep(
    cfg: LapctlConfig,
    scenario: Scenario,
    strategies: Sequence[str],
    seeds: Sequence[int],
    scales: Sequence[float] = DEFAULT_SCALES,
    noises: Sequence[bool] = (True, False),
    jobs: int = 1,
    on_done: Callable[[SweepJob], None] | None = None,
) -> SweepResult:
    """Run the grid (``scales`` x ``noises`` x ``strategies`` x ``seeds``) plus one nominal twin
    per strategy and seed; metrics as in ``lapctl eval``."""
    todo = [SweepJob(s, seed, 0.0, True, True) for s in strategies for seed in seeds]
    todo += [
        SweepJob(s, seed, float(sc), bool(nz), False)
        for nz in noises for sc in scales for s in strategies for seed in seeds
    ]
    payload = [(cfg, scenario, j) for j in todo]
    traces: dict[SweepJob, Trace] = {}
    if jobs > 1 and len(todo) > 1:
        with mp.get_context("spawn").Pool(min(jobs, len(todo))) as pool:
            for job, tr in zip(todo, pool.imap(_run, payload), strict=True):
                traces[job] = tr
                if on_done:
                    on_done(job)
    else:
        for p in payload:
            traces[p[2]] = _run(p)
            if on_done:
                on_done(p[2])
    per_seed: dict[tuple[float, bool, str], list[dict[str, float]]] = {}
    for job, tr in traces.items():
        if job.nominal:
            continue
        nominal = traces[SweepJob(job.strategy, job.seed, 0.0, True, True)]
        per_seed.setdefault((job.scale, job.noise, job.strategy), []).append(
            run_metrics(cfg, tr, nominal)
        )
    return SweepResult(scenario.name, [float(s) for s in scales], [bool(n) for n in noises],
                       list(strategies), list(seeds), per_seed)


def breach_check(res: SweepResult) -> list[dict[str, Any]]:
    """Per noise level and scale where visionsafe breaches (FoVSR < 99.5% or AVSS > 0): the
    target of issue 14 for visionsafe_enhanced (FoVSR >= 99.9% and AVSS at least 10x lower)."""
    out: list[dict[str, Any]] = []
    if not {"visionsafe", "visionsafe_enhanced"} <= set(res.strategies):
        return out
    for noise in res.noises:
        for scale in res.scales:
            vs_f = res.mean(scale, noise, "visionsafe", "fovsr")
            vs_a = res.mean(scale, noise, "visionsafe", "avss")
            if not (vs_f < 0.995 or vs_a > 0.0):
                continue
            ve_f = res.mean(scale, noise, "visionsafe_enhanced", "fovsr")
            ve_a = res.mean(scale, noise, "visionsafe_enhanced", "avss")
            out.append({
                "scale": scale, "image_noise": noise, "visionsafe_fovsr": vs_f,
                "visionsafe_avss": vs_a, "enhanced_fovsr": ve_f, "enhanced_avss": ve_a,
                "met": bool(ve_f >= 0.999 and ve_a * 10.0 <= vs_a),
            })
    return out


def sweep_markdown(res: SweepResult) -> str:
    """``sweep.md``: one table per noise level (means over seeds) and the breach check."""
    lines = [f"# lapctl eval --sweep: {res.scenario}", "",
             f"Scales {res.scales} of every systematic error (module lapctl.eval.sweep); seeds "
             f"{res.seeds}; means over seeds.", ""]
    for noise in res.noises:
        lines += [f"## image noise {'as in the scenario' if noise else 'off'}", ""]
        heads = ["scale", "strategy"] + [lab for _, lab in SWEEP_METRICS] + ["gap closed"]
        lines += ["| " + " | ".join(heads) + " |", "|" + "---|" * len(heads)]
        for scale in res.scales:
            gap = float("nan")
            if {"visionsafe", "visionsafe_enhanced", "oracle"} <= set(res.strategies):
                gap = m.gap_closed(*(res.mean(scale, noise, s, "rmse")
                                     for s in ("visionsafe", "visionsafe_enhanced", "oracle")))
            for s in res.strategies:
                cells = [f"{scale:g}", s]
                for key, _ in SWEEP_METRICS:
                    v = res.mean(scale, noise, s, key)
                    cells.append("-" if not math.isfinite(v) else
                                 f"{100 * v:.2f}" if key == "fovsr" else
                                 f"{v:.2e}" if key == "avss" else f"{v:.4f}")
                g = gap if s == "visionsafe_enhanced" and math.isfinite(gap) else None
                cells.append(f"{100 * g:.0f}%" if g is not None else "")
                lines.append("| " + " | ".join(cells) + " |")
        lines.append("")
    checks = breach_check(res)
    lines += ["## Where visionsafe breaches the FoV", ""]
    if not checks:
        lines.append("visionsafe keeps FoVSR >= 99.5% and AVSS = 0 at every scale of this grid.")
    for c in checks:
        lines.append(
            f"- scale {c['scale']:g}, image noise {'on' if c['image_noise'] else 'off'}: visionsafe "
            f"FoVSR {100 * c['visionsafe_fovsr']:.2f}% AVSS {c['visionsafe_avss']:.2e}; "
            f"visionsafe_enhanced {100 * c['enhanced_fovsr']:.2f}% {c['enhanced_avss']:.2e}: "
            f"{'met' if c['met'] else 'MISSED'}"
        )
    return "\n".join(lines) + "\n"


def write_sweep_plot(res: SweepResult, out_dir: Path,
                     formats: Sequence[str] = ("png",)) -> list[Path]:
    """``sweep``: each metric against the scale, one curve per strategy in its one style
    (:mod:`lapctl.eval.style`: colour, line style, marker); image noise on: filled markers,
    off: open markers and a thinner line. Each strategy's points are shifted sideways by a
    small fixed offset, so that equal values stand side by side, and a panel whose curves are
    equal says so. In each of ``formats``, at the text width of a two-column paper."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from lapctl.eval import style as st_

    n = len(SWEEP_METRICS)
    cols = 4
    rows = (n + cols - 1) // cols
    strategies = list(res.strategies)
    span = (max(res.scales) - min(res.scales)) or 1.0
    shift = {s: 0.03 * span * (k - (len(strategies) - 1) / 2) for k, s in enumerate(strategies)}
    with plt.rc_context(st_.paper_rc()):
        fig, axes = plt.subplots(rows, cols, figsize=(st_.TEXT_IN, 1.8 * rows + 0.6),
                                 sharex=True)
        flat = list(np.atleast_1d(axes).ravel())
        equal: dict[str, list[str]] = {}   # "a = b = c" -> the panels where those are equal
        for ax, (key, label) in zip(flat, SWEEP_METRICS, strict=False):
            for noise in res.noises:
                ys = {s: np.array([res.mean(sc, noise, s, key) * (100.0 if key == "fovsr" else 1.0)
                                   for sc in res.scales]) for s in strategies}
                ys = {s: y for s, y in ys.items() if np.isfinite(y).any()}
                same = st_.equal_curves(ys)
                for s, y in ys.items():
                    k = strategies.index(s)
                    sty = st_.style(s, k)
                    ax.plot(np.asarray(res.scales) + shift[s], y, color=sty["color"],
                            ls=sty["ls"], lw=1.1 if noise else 0.7, marker=sty["marker"],
                            ms=3.5, mfc=sty["color"] if noise else "white", mew=0.8,
                            label=s + ("" if noise else " (no image noise)"), gid=s)
                groups: dict[str, list[str]] = {}
                for s in ys:
                    if same[s]:
                        groups.setdefault(same[s][0], [same[s][0]]).append(s)
                for g in groups.values():
                    name = " = ".join(g) + ("" if noise else " (no image noise)")
                    if label not in equal.setdefault(name, []):
                        equal[name].append(label)
            ax.set_ylabel(label)
            ax.grid(alpha=0.3)
        for ax in flat[max(0, n - cols):n]:
            ax.set_xlabel("mismatch scale")
            ax.xaxis.set_tick_params(labelbottom=True)
        for ax in flat[n:]:
            ax.axis("off")
        handles, labels = flat[0].get_legend_handles_labels()
        (flat[n] if len(flat) > n else flat[0]).legend(handles, labels, loc="center")
        fig.suptitle(f"{res.scenario}: metrics against the size of the model error (scale 1 = "
                     "the scenario as shipped)")
        note = ("Points of each strategy are shifted sideways so that equal values stand side "
                "by side." + "".join(f" Equal: {g} ({', '.join(p)})." for g, p in equal.items()))
        fig.text(0.01, 0.005, note, ha="left", va="bottom", wrap=True, fontsize=st_.FONT_PT - 1)
        lines = 1 + len(note) // 150
        fig.tight_layout(rect=(0, min(0.3, (0.14 * lines + 0.05) / fig.get_size_inches()[1]),
                               1, 1))
        out_dir.mkdir(parents=True, exist_ok=True)
        paths: list[Path] = st_.save(fig, out_dir / "sweep", formats)
        plt.close(fig)
    return paths


__all__ = [
    "DEFAULT_SCALES",
    "SWEEP_METRICS",
    "SweepJob",
    "SweepResult",
    "breach_check",
    "run_sweep",
    "scaled_disturbances",
    "sweep_markdown",
    "write_sweep_plot",
]
