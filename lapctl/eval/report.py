"""Evaluation outputs: ``results.json``, the tables (Markdown, CSV, LaTeX) and the figures.

One table model (:class:`Table`: columns of metric keys with header, format and scale) renders
as the Markdown of ``results.md``, the CSV files (the numbers as the headers say, mean and,
with more than one seed, std) and the LaTeX ``tabular`` files (booktabs) beside it. With one
seed no spread is printed anywhere (``± 0.00`` would claim a spread that was not measured) and
``results.json`` has ``std: null``. Every document ends with its provenance
(:mod:`lapctl.provenance`) and names the warnings of a run too short to mean anything.

The figures use the one style table of :mod:`lapctl.eval.style` (one colour, line style and
marker per strategy; shading = controller active; staggered markers and a legend note where
curves are equal), at the size of a two-column paper, in every ``--figure-format``.
"""

from __future__ import annotations

import csv
import io
import json
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from lapctl.config.models import LapctlConfig
from lapctl.eval import metrics as m
from lapctl.eval import style as st_
from lapctl.eval.runner import EvalResult

Array = np.ndarray

Column = tuple[str, str, str, float]  # (key, header, format, scale)

# Table columns: (key, header, format, scale).
_COLUMNS: list[Column] = [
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


@dataclass(frozen=True)
class Table:
    """One results table: ``columns`` of metric keys, one row per strategy; ``name`` is the
    file stem of its CSV and LaTeX (``results``, ``results_tips``, ...)."""

    name: str
    caption: str
    columns: list[Column]
    rows: list[tuple[str, dict[str, Any]]]


def has_spread(summary: dict[str, Any]) -> bool:
    """More than one seed: a std means something (``seeds``: a count or the list)."""
    n = summary.get("seeds", 1)
    return (len(n) if isinstance(n, list | tuple) else int(n)) > 1


def _value(stat: dict[str, Any] | None, scale: float) -> tuple[float, float | None] | None:
    if stat is None or stat.get("mean") is None or not math.isfinite(stat["mean"]):
        return None
    sd = stat.get("std")
    return stat["mean"] * scale, (None if sd is None or not math.isfinite(sd) else sd * scale)


def _cell(stat: dict[str, Any] | None, fmt: str, scale: float, spread: bool = True) -> str:
    v = _value(stat, scale)
    if v is None:
        return "-"
    mean, sd = v
    if not spread or sd is None:
        return fmt.format(mean)
    return f"{fmt.format(mean)} ± {fmt.format(sd)}"


def main_table(summary: dict[str, Any]) -> Table:
    """The metrics of every strategy (results.md's first table)."""
    return Table("results", f"{summary['scenario']}: closed-loop metrics per strategy",
                 list(_COLUMNS), list(summary["strategies"].items()))


def render_markdown(t: Table, spread: bool) -> str:
    """``t`` as a Markdown table."""
    heads = ["strategy"] + [c[1] for c in t.columns]
    lines = ["| " + " | ".join(heads) + " |", "|" + "---|" * len(heads)]
    for name, stats in t.rows:
        cells = [name] + [_cell(stats.get(k), f, sc, spread) for k, _, f, sc in t.columns]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def render_csv(t: Table, spread: bool) -> str:
    """``t`` as CSV: ``strategy`` then each column's mean (and std with ``spread``), in the
    header's unit, full precision; empty where a value does not exist."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    heads = ["strategy"]
    for _, h, _, _ in t.columns:
        heads += [f"{h} mean", f"{h} std"] if spread else [h]
    w.writerow(heads)
    for name, stats in t.rows:
        row: list[Any] = [name]
        for k, _, _, sc in t.columns:
            v = _value(stats.get(k), sc)
            if v is None:
                row += ["", ""] if spread else [""]
            elif spread:
                row += [repr(v[0]), "" if v[1] is None else repr(v[1])]
            else:
                row.append(repr(v[0]))
        w.writerow(row)
    return buf.getvalue()


_TEX_ESCAPE = {"\\": r"\textbackslash{}", "&": r"\&", "%": r"\%", "$": r"\$", "#": r"\#",
               "_": r"\_", "{": r"\{", "}": r"\}", "~": r"\textasciitilde{}",
               "^": r"\textasciicircum{}"}


def tex_escape(text: str) -> str:
    """``text`` safe in LaTeX text mode."""
    return "".join(_TEX_ESCAPE.get(ch, ch) for ch in text)


def _tex_number(text: str) -> str:
    """A formatted number in math mode (``1.2e-03`` as ``1.2\\times10^{-3}``)."""
    try:
        if float(text) == 0.0:
            return "0"
    except ValueError:
        return text
    if "e" in text:
        mant, _, exp = text.partition("e")
        return f"{mant}\\times10^{{{int(exp)}}}"
    return text


def render_latex(t: Table, spread: bool, provenance_line: str = "") -> str:
    """``t`` as a booktabs ``tabular`` (``\\usepackage{booktabs}``), to ``\\input`` inside a
    ``table`` (11 columns: a ``table*`` across both columns of a two-column paper)."""
    cols = "l" + "r" * len(t.columns)
    lines = [f"% {tex_escape(t.caption)}",
             "% lapctl eval; needs \\usepackage{booktabs}. " + (
                 "Mean $\\pm$ std over seeds." if spread else "One seed: single values."),
             ]
    if provenance_line:
        lines.append("% " + provenance_line.replace("\n", " "))
    lines += [f"\\begin{{tabular}}{{{cols}}}", "\\toprule",
              " & ".join(["strategy"] + [tex_escape(h) for _, h, _, _ in t.columns]) + " \\\\",
              "\\midrule"]
    for name, stats in t.rows:
        cells = [tex_escape(name)]
        for k, _, f, sc in t.columns:
            v = _value(stats.get(k), sc)
            if v is None:
                cells.append("--")
            elif spread and v[1] is not None:
                cells.append(f"${_tex_number(f.format(v[0]))} \\pm {_tex_number(f.format(v[1]))}$")
            else:
                cells.append(f"${_tex_number(f.format(v[0]))}$")
        lines.append(" & ".join(cells) + " \\\\")
    lines += ["\\bottomrule", "\\end{tabular}", ""]
    return "\n".join(lines)


def markdown_table(summary: dict[str, Any]) -> str:
    """The results as a Markdown table (mean ± std over seeds; the value alone for one seed)."""
    return render_markdown(main_table(summary), has_spread(summary))


def _tips_table(summary: dict[str, Any]) -> Table | None:
    keys: list[str] = []
    for stats in summary["strategies"].values():
        keys += [k for k in stats if k.startswith("fovsr_") and k not in keys]
    if not keys:
        return None
    tips = sorted(k for k in keys if k not in ("fovsr_midpoint", "fovsr_all_tips"))
    cols: list[Column] = [("fovsr_midpoint", "midpoint FoVSR [%]", "{:.2f}", 100.0)] + [
        (k, f"{k[len('fovsr_'):]} FoVSR [%]", "{:.2f}", 100.0) for k in tips
    ] + [("fovsr_all_tips", "all tips in view [%]", "{:.2f}", 100.0),
         ("path_length_m", "camera path [m]", "{:.3f}", 1.0), ("mac", "MAC", "{:.4f}", 1.0)]
    return Table("results_tips", f"{summary['scenario']}: every instrument tip and their "
                 "midpoint", cols, list(summary["strategies"].items()))


def tips_table(summary: dict[str, Any]) -> str | None:
    """Two or more instruments: each tip's FoVSR, the true midpoint's, every tip at once, and
    the camera motion, per strategy (None for one instrument)."""
    t = _tips_table(summary)
    return None if t is None else render_markdown(t, has_spread(summary))


#: The trocar's columns (issue 15): the simulated port's displacement by the TRUE shaft, the
#: controller's model error at the reported joints, the insertion's largest change [mm].
_TROCAR_COLUMNS = [
    ("rcm_error_max_mm", "true RCM max [mm]"),
    ("rcm_error_rms_mm", "true RCM rms [mm]"),
    ("rcm_model_error_max_mm", "model RCM max [mm]"),
    ("insertion_change_max_mm", "insertion change max [mm]"),
]


def _trocar_table(summary: dict[str, Any]) -> Table | None:
    rows = summary["strategies"]
    if not any(math.isfinite(s.get(k, {}).get("mean") or math.nan) and s[k]["mean"] > 0.0
               for s in rows.values() for k, _ in _TROCAR_COLUMNS):
        return None
    return Table("results_trocar", f"{summary['scenario']}: the trocar (RCM error, insertion)",
                 [(k, h, "{:.3f}", 1.0) for k, h in _TROCAR_COLUMNS], list(rows.items()))


def trocar_table(summary: dict[str, Any]) -> str | None:
    """The RCM error per strategy (None when no run had a trocar: every value 0 or missing)."""
    t = _trocar_table(summary)
    return None if t is None else render_markdown(t, has_spread(summary))


def tables(summary: dict[str, Any]) -> list[Table]:
    """Every table of the summary (main, tips, trocar, and the GP's against the truth)."""
    from lapctl.eval.gp_report import gp_table

    out = [main_table(summary)]
    out += [t for t in (_tips_table(summary), _trocar_table(summary), gp_table(summary))
            if t is not None]
    return out


def write_tables(summary: dict[str, Any], out_dir: Path) -> list[Path]:
    """``<name>.csv`` and ``<name>.tex`` of every table; the files written."""
    from lapctl.provenance import provenance_markdown

    spread = has_spread(summary)
    prov = summary.get("provenance")
    line = provenance_markdown(prov) if prov else ""
    files = []
    for t in tables(summary):
        for ext, text in (("csv", render_csv(t, spread)),
                          ("tex", render_latex(t, spread, line))):
            p = out_dir / f"{t.name}.{ext}"
            p.write_text(text, encoding="utf-8")
            files.append(p)
    return files


def seeds_sentence(summary: dict[str, Any]) -> str:
    """How the numbers combine seeds: "Mean ± std over N seeds" or the one-seed note."""
    n = int(summary.get("seeds", 1))
    if n > 1:
        return f"{n} seeds: {summary.get('seed_list')}. Mean ± std over seeds."
    return (f"1 seed: {summary.get('seed_list')}. Single values, no spread: with one seed there "
            "is none to show (--seeds N for mean ± std).")


def results_markdown(summary: dict[str, Any], scenario_description: str = "") -> str:
    """``results.md``: title, warnings, what was run, the tables and the provenance."""

    out = [f"# lapctl eval: {summary['scenario']}", "", scenario_description, ""]
    for w in summary.get("warnings") or []:
        out += [f"**Warning:** {w}", ""]
    out += [
        seeds_sentence(summary) + " "
        "FoVSR, AVSS, MAE, RMSE and pred RMSE on the true (noise-free) tracked point; MAE and RMSE "
        "of the disturbed against the nominal closed loop, in units of the FoV radius r; "
        "MAC = sum qd^T M qd dt of the commanded joint velocities. The tables are also in "
        "results.csv and results.tex (and results_<table>.csv / .tex).",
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


def provenance_footer(summary: dict[str, Any]) -> str:
    """The foot of ``results.md``: what made it."""
    from lapctl.provenance import provenance_markdown

    p = summary.get("provenance")
    return "" if not p else "Made by " + provenance_markdown(p) + "\n"


def _json_safe(x: Any) -> Any:
    if isinstance(x, dict):
        return {k: _json_safe(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_json_safe(v) for v in x]
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x


def without_spread(summary: dict[str, Any]) -> dict[str, Any]:
    """``summary`` with ``std`` null in every statistic when it has one seed (a spread of one
    sample is not 0, it is not there)."""
    if has_spread(summary):
        return summary
    out = dict(summary)
    out["strategies"] = {
        name: {k: ({**v, "std": None} if isinstance(v, dict) and "std" in v else v)
               for k, v in stats.items()}
        for name, stats in summary["strategies"].items()}
    return out


def results_json(summary: dict[str, Any]) -> str:
    """``results.json`` text (non-finite numbers as null; ``std`` null with one seed)."""
    if isinstance(summary.get("strategies"), dict) and "seeds" in summary:
        summary = without_spread(summary)
    return json.dumps(_json_safe(summary), indent=2, sort_keys=False)


def _style(strategy: str, k: int) -> dict[str, Any]:
    """``{color, ls}`` of ``strategy`` from the one style table (:mod:`lapctl.eval.style`)."""
    sty = st_.style(strategy, k)
    return {"color": sty["color"], "ls": sty["ls"]}


THIN_LW, BOLD_LW = st_.THIN_LW, st_.BOLD_LW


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


def shade_active(ax: Any, t: np.ndarray, active: np.ndarray) -> bool:
    """Shade where ``active`` (the one meaning of shading, :data:`style.ACTIVE_SHADE`); True
    when anything was shaded."""
    if not active.size or not active.any():
        return False
    a = active.astype(int)
    edges = np.flatnonzero(np.diff(np.concatenate([[0], a, [0]])))
    dt = float(t[1] - t[0]) if t.size > 1 else 0.0
    for s0, s1 in zip(edges[::2], edges[1::2], strict=True):
        ax.axvspan(t[s0], t[s1 - 1] + dt, gid="active", **st_.ACTIVE_SHADE)
    return True


def _line(ax: Any, x: np.ndarray, y: np.ndarray, strategy: str, k: int, *, bold: bool = True,
          label: str | None = None, markers: bool = True, **kw: Any) -> None:
    """One strategy's curve in its style; bold curves carry its staggered markers."""
    sty = st_.style(strategy, k)
    args: dict[str, Any] = {"color": sty["color"], "ls": sty["ls"],
                            "lw": BOLD_LW if bold else THIN_LW, "alpha": 1.0 if bold else 0.45,
                            "zorder": 3 if bold else 2, "label": label, "gid": strategy}
    if bold and markers and x.size > 1:
        args.update(marker=sty["marker"], markevery=st_.marker_phase(strategy, x.size),
                    ms=3.2, mfc="white", mew=0.8)
    args.update(kw)
    ax.plot(x, y, **args)


def write_plots(res: EvalResult, cfg: LapctlConfig, out_dir: Path, seed: int | None = None,
                formats: Sequence[str] = ("png",)) -> list[Path]:
    """The figures of the disturbed runs, each in every format of ``formats``; returns the
    files written (in order: image_paths, [tip_paths], mac, h_sigma; each in every format).

    Every seed is drawn thin, ``seed`` (default the first) bold with its markers; MAC also has
    its mean over the seeds bold. Each strategy keeps one colour, line style and marker in every
    figure (:mod:`lapctl.eval.style`); the shading is where visionsafe_enhanced's controller is
    active; curves that are equal are named in the legend ("classical (= no_controller)").
    ``image_paths``: the tracked point's image path per strategy, with the image border, the FoV
    and comfort circles, and the samples outside the image marked; ``mac``: cumulative MAC over
    time; ``h_sigma``: the barrier value h of the true point and the uncertainty sigma_s.
    Sizes: the text width of a two-column paper (7.16 in) with 8 pt text.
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
    strategies = list(res.strategies)
    runs = {st: [res.traces[(st, sd, False)] for sd in seeds if (st, sd, False) in res.traces]
            for st in strategies}
    kidx = {st: k for k, st in enumerate(strategies)}
    seed_note = (f"thin: each of {len(seeds)} seeds, bold: seed {seed}" if len(seeds) > 1
                 else f"seed {seed}")
    files: list[Path] = []
    ve = next((tr for tr in runs.get("visionsafe_enhanced", []) if tr.seed == seed), None)
    shade_label = f"visionsafe_enhanced active (seed {seed})"

    with plt.rc_context(st_.paper_rc()):
        # ---- image paths: 3 panels per row across the text width
        ns = len(strategies)
        cols = min(ns, 3)
        rows = math.ceil(ns / cols)
        lims = _image_limits([tr.s_true_px for trs in runs.values() for tr in trs], w, hgt)
        aspect = (lims[3] - lims[2]) / max(lims[1] - lims[0], 1.0)
        panel_w = st_.TEXT_IN / cols
        fig, axes = plt.subplots(rows, cols, squeeze=False,
                                 figsize=(st_.TEXT_IN, rows * (panel_w * aspect + 0.55) + 1.0))
        th = np.linspace(0, 2 * np.pi, 200)
        for ax, st in zip(axes.flat, strategies, strict=False):
            sty = st_.style(st, kidx[st])
            ax.add_patch(Rectangle((0, 0), w, hgt, fill=False, ec="black", lw=0.8))
            ax.plot(c[0] + r * np.cos(th), c[1] + r * np.sin(th), color="0.35", ls="-", lw=0.9)
            ax.plot(c[0] + rc * np.cos(th), c[1] + rc * np.sin(th), color="0.35", ls="--",
                    lw=0.8)
            n_out = n_far = 0
            fvs = []
            for tr in runs[st]:
                sp = tr.s_true_px
                bold = tr.seed == seed
                ax.plot(sp[:, 0], sp[:, 1], color=sty["color"], ls=sty["ls"],
                        lw=BOLD_LW if bold else THIN_LW, alpha=1.0 if bold else 0.45,
                        zorder=3 if bold else 2, gid=st)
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
                    ax.plot(sp[idx, 0], sp[idx, 1], "x", color="black", ms=3.0, mew=0.7,
                            zorder=4)
                if bold and ok.any():
                    k0 = int(np.argmax(ok))
                    ax.plot(sp[k0, 0], sp[k0, 1], "o", color="black", ms=3.5, zorder=5)
            title = f"{st}\nFoVSR {100 * float(np.mean(fvs)):.1f}%"
            if len(fvs) > 1:
                title += f" (mean of {len(fvs)})"
            if n_out:
                title += f", {n_out} off the image"
            ax.set_title(title, color=sty["color"])
            if n_far:
                ax.text(0.02, 0.02, f"{n_far} samples beyond the axes", transform=ax.transAxes,
                        fontsize=st_.FONT_PT - 1)
            ax.set_xlim(lims[0], lims[1])
            ax.set_ylim(lims[3], lims[2])
            ax.set_aspect("equal")
            ax.set_xlabel("u [px]")
            ax.set_ylabel("v [px]")
        for ax in list(axes.flat)[ns:]:
            ax.axis("off")
        handles = [
            Rectangle((0, 0), 1, 1, fill=False, ec="black", lw=0.8,
                      label=f"image {w:.0f}x{hgt:.0f}"),
            Line2D([], [], color="0.35", ls="-", lw=0.9, label=f"FoV circle r = {r:.0f} px"),
            Line2D([], [], color="0.35", ls="--", lw=0.8, label=f"comfort circle {rc:.0f} px"),
            Line2D([], [], marker="o", color="black", ls="", ms=3.5, label="start"),
            Line2D([], [], marker="x", color="black", ls="", ms=3.5, label="off the image"),
        ] + [Line2D([], [], lw=BOLD_LW, **_style(st, kidx[st]), label=st, gid=st)
             for st in strategies]
        bottom = st_.legend_below(fig, handles, st_.TEXT_IN)
        fig.suptitle(f"{res.scenario}: image path of the true tracked point "
                     f"(disturbed; {seed_note})")
        fig.tight_layout(rect=(0, bottom, 1, 1))
        files += st_.save(fig, out_dir / "image_paths", formats)
        plt.close(fig)

        traces = [res.traces[(st, seed, False)] for st in strategies]
        if len(traces[0].tips_px) > 1:
            files += _tip_paths(plt, traces, cfg, out_dir, res.scenario, seed, formats)

        # ---- MAC over time (column width)
        fig, ax = plt.subplots(figsize=(st_.COLUMN_IN, 3.9))
        shaded = ve is not None and shade_active(ax, ve.t_s, ve.active)
        means: dict[str, np.ndarray] = {}
        t_of: dict[str, np.ndarray] = {}
        for st in strategies:
            series = [m.mac_series(tr.qd_rad_s, inertia, tr.dt_s) for tr in runs[st]]
            k = min(len(e) for e in series)
            means[st] = np.mean([e[:k] for e in series], axis=0)
            t_of[st] = runs[st][0].t_s[:k]
            if len(series) > 1:
                for tr, e in zip(runs[st], series, strict=True):
                    _line(ax, tr.t_s, e, st, kidx[st], bold=False)
        same = st_.equal_curves(means)
        for st in strategies:
            _line(ax, t_of[st], means[st], st, kidx[st], label=st_.label(st, same[st]))
        handles, _ = ax.get_legend_handles_labels()
        if shaded:
            handles.append(Patch(**{k: v for k, v in st_.ACTIVE_SHADE.items() if k != "zorder"},
                                 label=shade_label))
        bottom = st_.legend_below(fig, handles, st_.COLUMN_IN)
        ax.set_xlabel("t [s]")
        ax.set_ylabel("cumulative MAC [kg m$^2$/s]")
        note = (f"thin: each of {len(seeds)} seeds, bold: their mean" if len(seeds) > 1
                else f"seed {seed}")
        ax.set_title(f"{res.scenario}: motion activity cost\n({note})")
        fig.tight_layout(rect=(0, bottom, 1, 1))
        files += st_.save(fig, out_dir / "mac", formats)
        plt.close(fig)

        # ---- barrier value and uncertainty (column width)
        fig, (a1, a2) = plt.subplots(2, 1, figsize=(st_.COLUMN_IN, 5.2), sharex=True)
        shaded = ve is not None and shade_active(a1, ve.t_s, ve.active)
        if ve is not None:
            shade_active(a2, ve.t_s, ve.active)
        h_of: dict[str, np.ndarray] = {}
        sig_of: dict[str, np.ndarray] = {}
        for st in strategies:
            for tr in runs[st]:
                if tr.seed == seed:
                    h_of[st] = (r * r - np.sum((tr.s_true_px - c) ** 2, axis=1)) / (r * r)
                    sig_of[st] = tr.sigma_s_px
        same_h = st_.equal_curves(h_of)
        gp_strats = {st: v for st, v in sig_of.items()
                     if np.isfinite(v).any() and np.nanmax(v) > 0}
        same_s = st_.equal_curves(gp_strats)
        for st in strategies:
            for tr in runs[st]:
                bold = tr.seed == seed
                h_true = (r * r - np.sum((tr.s_true_px - c) ** 2, axis=1)) / (r * r)
                _line(a1, tr.t_s, h_true, st, kidx[st], bold=bold,
                      label=st_.label(st, same_h.get(st, [])) if bold else None)
                if st in gp_strats:
                    _line(a2, tr.t_s, tr.sigma_s_px, st, kidx[st], bold=bold)
        a1.axhline(0.0, color="0.35", lw=0.8, label="FoV edge (h = 0)")
        a1.axhline(1.0 - (rc / r) ** 2, color="0.35", lw=0.7, ls="--", label="comfort circle")
        a1.set_ylabel("h / r$^2$ (true point)")
        a1.set_ylim(bottom=max(-1.5, float(a1.get_ylim()[0])))
        handles, _ = a1.get_legend_handles_labels()
        if shaded:
            handles.append(Patch(**{k: v for k, v in st_.ACTIVE_SHADE.items() if k != "zorder"},
                                 label=shade_label))
        a2.set_ylabel("$\\sigma_s$ [px]")
        a2.set_xlabel("t [s]")
        bottom = st_.legend_below(fig, handles, st_.COLUMN_IN)
        equal_s = [f"{st} = {same_s[st][0]}" for st in gp_strats if same_s.get(st)]
        if not gp_strats:
            a2.text(0.5, 0.5, "no preset with the GP in this run", ha="center", va="center",
                    transform=a2.transAxes)
        elif equal_s:
            a2.text(0.98, 0.95, "equal: " + "; ".join(equal_s), ha="right", va="top",
                    transform=a2.transAxes, fontsize=st_.FONT_PT - 1)
        a1.set_title(f"{res.scenario}: barrier h and uncertainty $\\sigma_s$\n({seed_note})")
        fig.tight_layout(rect=(0, bottom, 1, 1))
        files += st_.save(fig, out_dir / "h_sigma", formats)
        plt.close(fig)
    return files


__all__ = ["Table", "has_spread", "markdown_table", "render_csv", "render_latex",
           "render_markdown", "results_json", "results_markdown", "shade_active", "tables",
           "write_plots", "write_tables"]


def _tip_paths(
    plt: Any, traces: list[Any], cfg: LapctlConfig, out_dir: Path, scenario: str, seed: int,
    formats: Sequence[str] = ("png",),
) -> list[Path]:
    """``tip_paths``: every tip's true image path and the midpoint's, per strategy (the tips in
    fixed greys and line styles, the midpoint in the strategy's colour)."""
    c = np.asarray(cfg.fov_center_px)
    r = cfg.fov.radius_px
    ns = len(traces)
    cols = min(ns, 3)
    rows = math.ceil(ns / cols)
    w, h = cfg.camera.width_px, cfg.camera.height_px
    panel_w = st_.TEXT_IN / cols
    fig, axes = plt.subplots(rows, cols, squeeze=False,
                             figsize=(st_.TEXT_IN, rows * (panel_w * h / w + 0.55) + 0.2))
    th = np.linspace(0, 2 * np.pi, 200)
    tip_styles = [("0.45", "-"), ("0.2", "--"), ("0.6", "-."), ("0.3", ":")]
    for k, (ax, tr) in enumerate(zip(axes.flat, traces, strict=False)):
        sty = st_.style(tr.strategy, k)
        ax.plot(c[0] + r * np.cos(th), c[1] + r * np.sin(th), color="0.35", lw=0.9,
                label="FoV r")
        parts = []
        for j, (tool, sp) in enumerate(tr.tips_px.items()):
            col, ls = tip_styles[j % len(tip_styles)]
            ax.plot(sp[:, 0], sp[:, 1], color=col, ls=ls, lw=0.6, label=tool)
            parts.append(f"{tool} {100 * m.fovsr(sp, c, r):.1f}%")
        mid = np.mean(np.stack(list(tr.tips_px.values())), axis=0)
        ax.plot(mid[:, 0], mid[:, 1], color=sty["color"], ls=sty["ls"], lw=BOLD_LW,
                label="midpoint", gid=tr.strategy)
        parts.append(f"mid {100 * m.fovsr(mid, c, r):.1f}%")
        ax.set_title(f"{tr.strategy}\n{', '.join(parts)}", color=sty["color"])
        ax.set_xlim(0, w)
        ax.set_ylim(h, 0)
        ax.set_aspect("equal")
        ax.set_xlabel("u [px]")
        ax.set_ylabel("v [px]")
    for ax in list(axes.flat)[ns:]:
        ax.axis("off")
    axes.flat[0].legend(loc="lower left")
    fig.suptitle(f"{scenario}: true image paths of the tips (seed {seed}, disturbed)")
    fig.tight_layout()
    paths: list[Path] = st_.save(fig, out_dir / "tip_paths", formats)
    plt.close(fig)
    return paths
