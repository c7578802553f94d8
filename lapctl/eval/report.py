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

Array = np.ndarray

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


#: The trocar's columns (issue 15): the simulated port's displacement by the TRUE shaft, the
#: controller's model error at the reported joints, the insertion's largest change [mm].
_TROCAR_COLUMNS = [
    ("rcm_error_max_mm", "true RCM max [mm]"),
    ("rcm_error_rms_mm", "true RCM rms [mm]"),
    ("rcm_model_error_max_mm", "model RCM max [mm]"),
    ("insertion_change_max_mm", "insertion change max [mm]"),
]


def trocar_table(summary: dict[str, Any]) -> str | None:
    """The RCM error per strategy (None when no run had a trocar: every value 0 or missing)."""
    rows = summary["strategies"]
    if not any(math.isfinite(s.get(k, {}).get("mean", math.nan)) and s[k]["mean"] > 0.0
               for s in rows.values() for k, _ in _TROCAR_COLUMNS):
        return None
    heads = ["strategy"] + [h for _, h in _TROCAR_COLUMNS]
    lines = ["| " + " | ".join(heads) + " |", "|" + "---|" * len(heads)]
    for name, stats in rows.items():
        cells = [name] + [_cell(stats.get(k), "{:.3f}", 1.0) for k, _ in _TROCAR_COLUMNS]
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
    rt = trocar_table(summary)
    if rt is not None:
        out += ["The trocar: the simulated port's displacement by the true shaft (RCM error), "
                "the controller's own model of it, and the insertion's largest change:",
                "", rt, ""]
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


# One line style per preset, so that lines lying on top of each other stay distinguishable.
_STYLE: dict[str, dict[str, Any]] = {
    "classical": {"color": "tab:red", "ls": "-"},
    "fully_tracking": {"color": "tab:purple", "ls": "-."},
    "visionsafe": {"color": "tab:blue", "ls": "--"},
    "visionsafe_enhanced": {"color": "tab:green", "ls": ":"},
}
_FALLBACK_COLORS = ("tab:brown", "tab:pink", "tab:olive", "tab:cyan", "tab:gray")
THIN_LW, BOLD_LW = 0.6, 1.9


def _style(strategy: str, k: int) -> dict[str, Any]:
    return dict(_STYLE.get(strategy, {"color": _FALLBACK_COLORS[k % len(_FALLBACK_COLORS)],
                                      "ls": "-"}))


def _image_limits(paths: list[Array], w: float, h: float) -> tuple[float, float, float, float]:
    """Axis limits [px] showing the whole image and every excursion, at most one image size
    beyond each edge (farther points are counted, not drawn)."""
    lo_u, hi_u, lo_v, hi_v = 0.0, w, 0.0, h
    for s in paths:
        ok = np.isfinite(s).all(axis=1)
        if ok.any():
            lo_u, hi_u = min(lo_u, float(s[ok, 0].min())), max(hi_u, float(s[ok, 0].max()))
            lo_v, hi_v = min(lo_v, float(s[ok, 1].min())), max(hi_v, float(s[ok, 1].max()))
    pad_u, pad_v = 0.04 * w, 0.04 * h
    return (max(lo_u, -w) - pad_u, min(hi_u, 2 * w) + pad_u,
            max(lo_v, -h) - pad_v, min(hi_v, 2 * h) + pad_v)


def write_plots(res: EvalResult, cfg: LapctlConfig, out_dir: Path, seed: int | None = None) -> list[Path]:
    """PNG figures of the disturbed runs; returns the files written.

    Every seed is drawn thin, ``seed`` (default the first) bold; MAC also has its mean over the
    seeds bold. Each preset keeps one colour and line style in every figure.
    ``image_paths.png``: the tracked point's image path per strategy, with the image border,
    the FoV and comfort circles, and the samples outside the image marked;
    ``mac.png``: cumulative MAC over time, shaded where visionsafe_enhanced is active or inactive;
    ``h_sigma.png``: the barrier value h of the true point and the uncertainty sigma_s.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch, Rectangle

    seed = res.seeds[0] if seed is None else seed
    seeds = list(res.seeds)
    out_dir.mkdir(parents=True, exist_ok=True)
    c = np.asarray(cfg.fov_center_px)
    r, rc = cfg.fov.radius_px, cfg.fov.comfort_radius_px
    w, hgt = float(cfg.camera.width_px), float(cfg.camera.height_px)
    inertia = cfg.robot.mac_inertia_diag or [1.0] * cfg.robot.n_joints
    runs = {st: [res.traces[(st, sd, False)] for sd in seeds if (st, sd, False) in res.traces]
            for st in res.strategies}
    styles = {st: _style(st, k) for k, st in enumerate(res.strategies)}
    seed_note = (f"thin: each of {len(seeds)} seeds, bold: seed {seed}" if len(seeds) > 1
                 else f"seed {seed}")
    files = []

    # ---- image paths
    ns = len(res.strategies)
    cols = min(ns, 4)
    rows = math.ceil(ns / cols)
    lims = _image_limits([tr.s_true_px for trs in runs.values() for tr in trs], w, hgt)
    aspect = (lims[1] - lims[0]) / max(lims[3] - lims[2], 1.0)
    fig, axes = plt.subplots(rows, cols, figsize=(3.4 * aspect * cols + 0.6, 4.3 * rows + 0.5),
                             squeeze=False)
    th = np.linspace(0, 2 * np.pi, 200)
    for ax, st in zip(axes.flat, res.strategies, strict=False):
        sty = styles[st]
        ax.add_patch(Rectangle((0, 0), w, hgt, fill=False, ec="black", lw=1.0))
        ax.plot(c[0] + r * np.cos(th), c[1] + r * np.sin(th), color="red", ls="-", lw=1.1)
        ax.plot(c[0] + rc * np.cos(th), c[1] + rc * np.sin(th), color="darkgreen", ls="--",
                lw=1.0)
        n_out = n_far = 0
        fvs = []
        for tr in runs[st]:
            sp = tr.s_true_px
            bold = tr.seed == seed
            ax.plot(sp[:, 0], sp[:, 1], color=sty["color"], ls=sty["ls"],
                    lw=BOLD_LW if bold else THIN_LW, alpha=1.0 if bold else 0.5,
                    zorder=3 if bold else 2)
            fvs.append(m.fovsr(sp, c, r))
            ok = np.isfinite(sp).all(axis=1)
            out = ok & ((sp[:, 0] < 0) | (sp[:, 0] > w) | (sp[:, 1] < 0) | (sp[:, 1] > hgt))
            far = ok & ((sp[:, 0] < lims[0]) | (sp[:, 0] > lims[1])
                        | (sp[:, 1] < lims[2]) | (sp[:, 1] > lims[3]))
            n_out += int(out.sum())
            n_far += int(far.sum()) + int((~ok).sum())
            if out.any():
                step = max(1, int(out.sum()) // 60)
                idx = np.flatnonzero(out)[::step]
                ax.plot(sp[idx, 0], sp[idx, 1], "x", color="black", ms=3.5, mew=0.8, zorder=4)
            if bold and ok.any():
                k0 = int(np.argmax(ok))
                ax.plot(sp[k0, 0], sp[k0, 1], "o", color="black", ms=4, zorder=5)
        title = f"{st}\nFoVSR {100 * float(np.mean(fvs)):.1f}%"
        if len(fvs) > 1:
            title += f" (mean of {len(fvs)})"
        if n_out:
            title += f", {n_out} samples off the image"
        ax.set_title(title, fontsize=8)
        if n_far:
            ax.text(0.02, 0.02, f"{n_far} samples beyond the axes", transform=ax.transAxes,
                    fontsize=6.5)
        ax.set_xlim(lims[0], lims[1])
        ax.set_ylim(lims[3], lims[2])
        ax.set_aspect("equal")
        ax.set_xlabel("u [px]")
        ax.set_ylabel("v [px]")
        ax.tick_params(labelsize=7)
    for ax in list(axes.flat)[ns:]:
        ax.axis("off")
    handles = [
        Rectangle((0, 0), 1, 1, fill=False, ec="black", lw=1.0, label=f"image {w:.0f}x{hgt:.0f}"),
        Line2D([], [], color="red", ls="-", lw=1.1, label=f"FoV circle r = {r:.0f} px"),
        Line2D([], [], color="darkgreen", ls="--", lw=1.0,
               label=f"comfort circle {rc:.0f} px"),
        Line2D([], [], marker="o", color="black", ls="", ms=4, label="start"),
        Line2D([], [], marker="x", color="black", ls="", ms=4, label="off the image"),
    ] + [Line2D([], [], lw=BOLD_LW, **styles[st], label=st) for st in res.strategies]
    fig.legend(handles=handles, loc="lower center", ncol=min(len(handles), 5), fontsize=7,
               frameon=False)
    fig.suptitle(f"{res.scenario}: image path of the true tracked point (disturbed; {seed_note})",
                 fontsize=10)
    fig.tight_layout(rect=(0, 0.09 if rows == 1 else 0.05, 1, 1), h_pad=2.0)
    files.append(out_dir / "image_paths.png")
    fig.savefig(files[-1], dpi=110)
    plt.close(fig)

    traces = [res.traces[(st, seed, False)] for st in res.strategies]
    if len(traces[0].tips_px) > 1:
        files.append(_tip_paths(plt, traces, cfg, out_dir, res.scenario, seed))

    # ---- MAC over time
    fig, ax = plt.subplots(figsize=(7.5, 3.9))
    ve = next((tr for tr in runs.get("visionsafe_enhanced", []) if tr.seed == seed), None)
    if ve is not None:
        _shade_active(ax, ve.t_s, ve.active)
    for st in res.strategies:
        sty = styles[st]
        series = [m.mac_series(tr.qd_rad_s, inertia, tr.dt_s) for tr in runs[st]]
        for tr, e in zip(runs[st], series, strict=True):
            if len(series) > 1:
                ax.plot(tr.t_s, e, color=sty["color"], ls=sty["ls"], lw=THIN_LW, alpha=0.5)
        k = min(len(e) for e in series)
        mean = np.mean([e[:k] for e in series], axis=0)
        ax.plot(runs[st][0].t_s[:k], mean, color=sty["color"], ls=sty["ls"], lw=BOLD_LW,
                label=st if len(series) == 1 else f"{st} (mean)")
    handles, _ = ax.get_legend_handles_labels()
    if ve is not None:
        handles += [Patch(color="tab:orange", alpha=0.25, label="visionsafe_enhanced active"),
                    Patch(color="tab:blue", alpha=0.12, label="... inactive (zero command)")]
    ax.legend(handles=handles, fontsize=7.5, loc="upper left")
    ax.set_xlabel("t [s]")
    ax.set_ylabel("cumulative MAC [kg m^2 / s]")
    note = (f"thin: each of {len(seeds)} seeds, bold: mean" if len(seeds) > 1
            else f"seed {seed}")
    ax.set_title(f"{res.scenario}: motion activity cost over time ({note}; shading: seed {seed})",
                 fontsize=9)
    fig.tight_layout()
    files.append(out_dir / "mac.png")
    fig.savefig(files[-1], dpi=110)
    plt.close(fig)

    # ---- barrier value and uncertainty
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(7.5, 5.6), sharex=True)
    for st in res.strategies:
        sty = styles[st]
        for tr in runs[st]:
            bold = tr.seed == seed
            kw = {"color": sty["color"], "ls": sty["ls"], "lw": BOLD_LW if bold else THIN_LW,
                  "alpha": 1.0 if bold else 0.5, "label": st if bold else None}
            h_true = r * r - np.sum((tr.s_true_px - c) ** 2, axis=1)
            a1.plot(tr.t_s, h_true / (r * r), **kw)
            if np.isfinite(tr.sigma_s_px).any() and np.nanmax(tr.sigma_s_px) > 0:
                a2.plot(tr.t_s, tr.sigma_s_px, **kw)
    a1.axhline(0.0, color="red", lw=0.9, label="FoV edge (h = 0)")
    a1.axhline(1.0 - (rc / r) ** 2, color="darkgreen", lw=0.9, ls="--", label="comfort circle")
    a1.set_ylabel("h / r^2 (true point)")
    a1.set_ylim(bottom=max(-1.5, float(a1.get_ylim()[0])))
    a1.legend(fontsize=7, loc="lower left", ncol=2)
    a2.set_ylabel("sigma_s [px]")
    a2.set_xlabel("t [s]")
    if a2.lines:
        a2.legend(fontsize=7, loc="upper left")
    else:
        a2.text(0.5, 0.5, "no preset with the GP in this run", ha="center", va="center",
                transform=a2.transAxes, fontsize=8)
    a1.set_title(f"{res.scenario}: barrier value h and uncertainty sigma_s ({seed_note})",
                 fontsize=9)
    fig.tight_layout()
    files.append(out_dir / "h_sigma.png")
    fig.savefig(files[-1], dpi=110)
    plt.close(fig)
    return files


def _shade_active(ax: Any, t: np.ndarray, active: np.ndarray) -> None:
    """Shade where ``active`` (orange) and where not (blue) along ``t``."""
    if not active.size:
        return
    edges = np.flatnonzero(np.diff(active.astype(int))) + 1
    starts = np.concatenate([[0], edges])
    ends = np.concatenate([edges, [active.size]])
    dt = float(t[1] - t[0]) if t.size > 1 else 0.0
    for a, b in zip(starts, ends, strict=True):
        if active[a]:
            ax.axvspan(t[a], t[b - 1] + dt, color="tab:orange", alpha=0.25, lw=0)
        else:
            ax.axvspan(t[a], t[b - 1] + dt, color="tab:blue", alpha=0.12, lw=0)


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
