"""Evaluation outputs: ``results.json``, a Markdown table and the PNG figures."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from lapctl.config.models import LapctlConfig
from lapctl.eval import metrics as m
from lapctl.eval.runner import EvalResult

# Table columns: (key, header, format, scale).
_COLUMNS = [
    ("fovsr", "FoVSR [%]", "{:.2f}", 100.0),
    ("avss", "AVSS", "{:.2e}", 1.0),
    ("mae", "MAE [r]", "{:.4f}", 1.0),
    ("rmse", "RMSE [r]", "{:.4f}", 1.0),
    ("pred_rmse", "pred RMSE [r]", "{:.4f}", 1.0),
    ("mac", "MAC", "{:.4f}", 1.0),
    ("path_length_m", "camera path [m]", "{:.3f}", 1.0),
    ("out_of_view_events", "out-of-view events", "{:.1f}", 1.0),
    ("active_share", "active [%]", "{:.1f}", 100.0),
    ("slack_share", "slack used [%]", "{:.2f}", 100.0),
    ("sigma_s_mean_px", "mean sigma_s [px]", "{:.2f}", 1.0),
]


def _cell(stat: dict[str, float] | None, fmt: str, scale: float) -> str:
    if stat is None or not math.isfinite(stat["mean"]):
        return "-"
    return f"{fmt.format(stat['mean'] * scale)} ± {fmt.format(stat['std'] * scale)}"


def markdown_table(summary: dict[str, Any]) -> str:
    """The results as a Markdown table, mean ± std over seeds."""
    heads = ["strategy"] + [c[1] for c in _COLUMNS]
    lines = ["| " + " | ".join(heads) + " |", "|" + "---|" * len(heads)]
    for name, stats in summary["strategies"].items():
        cells = [name] + [_cell(stats.get(k), f, s) for k, _, f, s in _COLUMNS]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def tips_table(summary: dict[str, Any]) -> str | None:
    """Two or more instruments: each tip's FoVSR, the true midpoint's, every tip at once, and
    the camera motion, per strategy (None for one instrument)."""
    keys: list[str] = []
    for stats in summary["strategies"].values():
        keys += [k for k in stats if k.startswith("fovsr_") and k not in keys]
    if not keys:
        return None
    tips = sorted(k for k in keys if k not in ("fovsr_midpoint", "fovsr_all_tips"))
    cols = [("fovsr_midpoint", "midpoint FoVSR [%]")] + [
        (k, f"{k[len('fovsr_'):]} FoVSR [%]") for k in tips
    ] + [("fovsr_all_tips", "all tips in view [%]")]
    heads = ["strategy"] + [h for _, h in cols] + ["camera path [m]", "MAC"]
    lines = ["| " + " | ".join(heads) + " |", "|" + "---|" * len(heads)]
    for name, stats in summary["strategies"].items():
        cells = [name] + [_cell(stats.get(k), "{:.2f}", 100.0) for k, _ in cols]
        cells += [_cell(stats.get("path_length_m"), "{:.3f}", 1.0),
                  _cell(stats.get("mac"), "{:.4f}", 1.0)]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def results_markdown(summary: dict[str, Any], scenario_description: str = "") -> str:
    """``results.md``: title, what was run, and the table."""
    out = [
        f"# lapctl eval: {summary['scenario']}",
        "",
        scenario_description,
        "",
        f"{summary['seeds']} seed(s): {summary.get('seed_list')}. Mean ± std over seeds. "
        "FoVSR, AVSS, MAE, RMSE and pred RMSE on the true (noise-free) tracked point; MAE and RMSE "
        "of the disturbed against the nominal closed loop, in units of the FoV radius r; "
        "MAC = sum qd^T M qd dt of the commanded joint velocities.",
        "",
        markdown_table(summary),
        "",
    ]
    tt = tips_table(summary)
    if tt is not None:
        out += ["Every instrument tip on its own (true positions) and the true midpoint of the tips:",
                "", tt, ""]
    return "\n".join(out)


def _json_safe(x: Any) -> Any:
    if isinstance(x, dict):
        return {k: _json_safe(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_json_safe(v) for v in x]
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x


def results_json(summary: dict[str, Any]) -> str:
    """``results.json`` text (non-finite numbers as null)."""
    return json.dumps(_json_safe(summary), indent=2, sort_keys=False)


def write_plots(res: EvalResult, cfg: LapctlConfig, out_dir: Path, seed: int | None = None) -> list[Path]:
    """PNG figures of one seed's disturbed runs; returns the files written.

    ``image_paths.png``: the tracked point's image path with the FoV and comfort circles per
    strategy; ``mac.png``: cumulative MAC over time; ``h_sigma.png``: the CBF value h and sigma_s.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    seed = res.seeds[0] if seed is None else seed
    out_dir.mkdir(parents=True, exist_ok=True)
    c = np.asarray(cfg.fov_center_px)
    r, rc = cfg.fov.radius_px, cfg.fov.comfort_radius_px
    inertia = cfg.robot.mac_inertia_diag or [1.0] * cfg.robot.n_joints
    traces = [res.traces[(s, seed, False)] for s in res.strategies]
    files = []

    ns = len(traces)
    cols = min(ns, 4)
    rows = math.ceil(ns / cols)
    fig, axes = plt.subplots(rows, cols, figsize=(4.2 * cols, 3.9 * rows), squeeze=False)
    th = np.linspace(0, 2 * np.pi, 200)
    for ax, tr in zip(axes.flat, traces, strict=False):
        s = tr.s_true_px
        ax.plot(c[0] + r * np.cos(th), c[1] + r * np.sin(th), "r-", lw=1.2, label="FoV r")
        ax.plot(c[0] + rc * np.cos(th), c[1] + rc * np.sin(th), "g--", lw=1.0, label="comfort")
        ax.plot(s[:, 0], s[:, 1], "-", color="tab:blue", lw=0.9, label="tracked point")
        if np.isfinite(s).any():
            k0 = int(np.argmax(np.isfinite(s[:, 0])))
            ax.plot(s[k0, 0], s[k0, 1], "ko", ms=4)
        fv = m.fovsr(s, c, r)
        ax.set_title(f"{tr.strategy}  FoVSR {100 * fv:.1f}%", fontsize=9)
        ax.set_xlim(0, cfg.camera.width_px)
        ax.set_ylim(cfg.camera.height_px, 0)
        ax.set_aspect("equal")
        ax.set_xlabel("u [px]")
        ax.set_ylabel("v [px]")
        ax.tick_params(labelsize=7)
    for ax in list(axes.flat)[ns:]:
        ax.axis("off")
    axes.flat[0].legend(fontsize=7, loc="lower left")
    fig.suptitle(f"{res.scenario}: image path of the tracked point (seed {seed}, disturbed)", fontsize=10)
    fig.tight_layout()
    files.append(out_dir / "image_paths.png")
    fig.savefig(files[-1], dpi=110)
    plt.close(fig)

    if len(traces[0].tips_px) > 1:
        files.append(_tip_paths(plt, traces, cfg, out_dir, res.scenario, seed))

    fig, ax = plt.subplots(figsize=(7, 3.6))
    for tr in traces:
        ax.plot(tr.t_s, m.mac_series(tr.qd_rad_s, inertia, tr.dt_s), lw=1.2, label=tr.strategy)
    ve = next((tr for tr in traces if tr.strategy == "visionsafe_enhanced"), None)
    if ve is not None:
        _shade_active(ax, ve.t_s, ve.active)
    ax.set_xlabel("t [s]")
    ax.set_ylabel("cumulative MAC")
    ax.set_title(f"{res.scenario}: MAC over time (shaded: visionsafe_enhanced active)", fontsize=10)
    ax.legend(fontsize=8)
    fig.tight_layout()
    files.append(out_dir / "mac.png")
    fig.savefig(files[-1], dpi=110)
    plt.close(fig)

    fig, (a1, a2) = plt.subplots(2, 1, figsize=(7, 5.2), sharex=True)
    for tr in traces:
        h_true = r * r - np.sum((tr.s_true_px - c) ** 2, axis=1)
        a1.plot(tr.t_s, h_true / (r * r), lw=1.0, label=tr.strategy)
        a2.plot(tr.t_s, tr.sigma_s_px, lw=1.0, label=tr.strategy)
    a1.axhline(0.0, color="r", lw=0.8)
    a1.axhline(1.0 - (rc / r) ** 2, color="g", lw=0.8, ls="--")
    a1.set_ylabel("h / r^2 (true point)")
    a1.set_ylim(bottom=max(-1.5, float(a1.get_ylim()[0])))
    a2.set_ylabel("sigma_s [px]")
    a2.set_xlabel("t [s]")
    a1.legend(fontsize=7)
    a1.set_title(f"{res.scenario}: CBF value h and uncertainty sigma_s (seed {seed})", fontsize=10)
    fig.tight_layout()
    files.append(out_dir / "h_sigma.png")
    fig.savefig(files[-1], dpi=110)
    plt.close(fig)
    return files


def _shade_active(ax: Any, t: np.ndarray, active: np.ndarray) -> None:
    if not active.size:
        return
    edges = np.flatnonzero(np.diff(active.astype(int))) + 1
    starts = np.concatenate([[0], edges])
    ends = np.concatenate([edges, [active.size]])
    dt = float(t[1] - t[0]) if t.size > 1 else 0.0
    for a, b in zip(starts, ends, strict=True):
        color = "tab:orange" if active[a] else "tab:blue"
        ax.axvspan(t[a], t[b - 1] + dt, color=color, alpha=0.08, lw=0)


__all__ = ["markdown_table", "results_json", "results_markdown", "write_plots"]


def _tip_paths(
    plt: Any, traces: list[Any], cfg: LapctlConfig, out_dir: Path, scenario: str, seed: int
) -> Path:
    """``tip_paths.png``: every tip's true image path and the midpoint's, per strategy."""
    c = np.asarray(cfg.fov_center_px)
    r = cfg.fov.radius_px
    ns = len(traces)
    cols = min(ns, 4)
    rows = math.ceil(ns / cols)
    fig, axes = plt.subplots(rows, cols, figsize=(4.2 * cols, 3.9 * rows), squeeze=False)
    th = np.linspace(0, 2 * np.pi, 200)
    for ax, tr in zip(axes.flat, traces, strict=False):
        ax.plot(c[0] + r * np.cos(th), c[1] + r * np.sin(th), "r-", lw=1.2, label="FoV r")
        parts = []
        for tool, sp in tr.tips_px.items():
            ax.plot(sp[:, 0], sp[:, 1], "-", lw=0.7, label=tool)
            parts.append(f"{tool} {100 * m.fovsr(sp, c, r):.1f}%")
        mid = np.mean(np.stack(list(tr.tips_px.values())), axis=0)
        ax.plot(mid[:, 0], mid[:, 1], "k-", lw=0.8, label="midpoint")
        parts.append(f"mid {100 * m.fovsr(mid, c, r):.1f}%")
        ax.set_title(f"{tr.strategy}\n{', '.join(parts)}", fontsize=8)
        ax.set_xlim(0, cfg.camera.width_px)
        ax.set_ylim(cfg.camera.height_px, 0)
        ax.set_aspect("equal")
        ax.set_xlabel("u [px]")
        ax.set_ylabel("v [px]")
        ax.tick_params(labelsize=7)
    for ax in list(axes.flat)[ns:]:
        ax.axis("off")
    axes.flat[0].legend(fontsize=7, loc="lower left")
    fig.suptitle(f"{scenario}: true image paths of the tips (seed {seed}, disturbed)", fontsize=10)
    fig.tight_layout()
    path = out_dir / "tip_paths.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
