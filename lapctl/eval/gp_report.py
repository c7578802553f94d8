"""What the GP learned against the simulator's ground truth: table and plot (issue 14).

``gp_explained`` = 1 - MSE(true residual - GP mean) / MSE(true residual), the share of the 2-sigma
and 1-sigma intervals that hold the true residual, and the share of the visionsafe -> oracle RMSE
gap that visionsafe_enhanced closes.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from lapctl.config.models import LapctlConfig
from lapctl.eval import metrics as m
from lapctl.eval import style as st_
from lapctl.eval.runner import EvalResult

if TYPE_CHECKING:
    from lapctl.eval.report import Table

_GP_COLUMNS = [
    ("true_residual_rms", "true residual RMS [f/s]", "{:.4f}", 1.0),
    ("gp_explained", "gp_explained", "{:.3f}", 1.0),
    ("gp_explained_active", "gp_explained (active)", "{:.3f}", 1.0),
    ("gp_in_1sigma", "in 1 sigma [%]", "{:.1f}", 100.0),
    ("gp_in_2sigma", "in 2 sigma [%]", "{:.1f}", 100.0),
    ("gp_in_1sigma_active", "in 1 sigma, active [%]", "{:.1f}", 100.0),
    ("gp_in_2sigma_active", "in 2 sigma, active [%]", "{:.1f}", 100.0),
]


def _mean(stats: dict[str, Any], key: str) -> float:
    v = stats.get(key)
    return float(v["mean"]) if v is not None else float("nan")


def gap_share(summary: dict[str, Any], key: str = "rmse") -> float:
    """Share of the visionsafe -> oracle gap in ``key`` (means over seeds) closed by
    visionsafe_enhanced; NaN unless all three ran and the gap is positive."""
    st = summary["strategies"]
    if not {"visionsafe", "visionsafe_enhanced", "oracle"} <= set(st):
        return float("nan")
    return m.gap_closed(
        _mean(st["visionsafe"], key), _mean(st["visionsafe_enhanced"], key), _mean(st["oracle"], key)
    )


def gp_table(summary: dict[str, Any]) -> Table | None:
    """The GP-against-truth table of the strategies that have a GP record (None: none has)."""
    from lapctl.eval.report import Table

    rows = [(n, s) for n, s in summary["strategies"].items() if "gp_explained" in s]
    if not rows:
        return None
    return Table("results_gp", f"{summary['scenario']}: what the GP learnt against the "
                 "simulator's true residual", list(_GP_COLUMNS), rows)


def gp_markdown(summary: dict[str, Any]) -> str:
    """The GP-against-truth table of the strategies that have a GP record, and the gap line
    (mean ± std over seeds; the value alone for one seed)."""
    from lapctl.eval.report import has_spread, render_markdown

    lines: list[str] = []
    t = gp_table(summary)
    if t is not None:
        lines.append(render_markdown(t, has_spread(summary)))
    g = gap_share(summary)
    if math.isfinite(g):
        lines += ["", f"visionsafe_enhanced closes {100 * g:.0f}% of the visionsafe -> oracle RMSE gap "
                  "(means over seeds)."]
    return "\n".join(lines)


def write_gp_plot(res: EvalResult, cfg: LapctlConfig, out_dir: Path, seed: int | None = None,
                  formats: Sequence[str] = ("png",)) -> list[Path]:
    """``gp_truth``: per image axis, the true residual, the GP mean and its 2-sigma band over
    time (one seed, visionsafe_enhanced; shaded where its controller is active, the one meaning
    of shading), in each of ``formats``; [] without that run."""
    seed = res.seeds[0] if seed is None else seed
    tr = res.traces.get(("visionsafe_enhanced", seed, False))
    if tr is None or tr.gp_mean.size == 0:
        return []
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Patch

    from lapctl.eval.report import shade_active

    f = cfg.camera.f_px
    col = st_.style("visionsafe_enhanced")["color"]
    with plt.rc_context(st_.paper_rc()):
        fig, axes = plt.subplots(2, 1, figsize=(st_.TEXT_IN, 3.9), sharex=True)
        sd = np.sqrt(np.maximum(tr.gp_var, 0.0)) * f
        shaded = False
        for i, (ax, name) in enumerate(zip(axes, ("u", "v"), strict=True)):
            shaded = shade_active(ax, tr.t_s, tr.active) or shaded
            ax.plot(tr.t_s, tr.true_residual[:, i] * f, color="k", lw=0.6, label="true residual")
            ax.plot(tr.t_s, tr.gp_mean[:, i] * f, color=col, lw=0.9,
                    ls=st_.style("visionsafe_enhanced")["ls"],
                    label="GP mean (visionsafe_enhanced)", gid="visionsafe_enhanced")
            ax.fill_between(tr.t_s, (tr.gp_mean[:, i] * f) - 2 * sd,
                            (tr.gp_mean[:, i] * f) + 2 * sd, color=col, alpha=0.25, lw=0,
                            label="band: GP mean ± 2 sigma")
            ax.set_ylabel(f"residual {name} [px/s]")
            ax.grid(alpha=0.3)
        handles, _ = axes[0].get_legend_handles_labels()
        if shaded:
            handles.append(Patch(**{k: v for k, v in st_.ACTIVE_SHADE.items() if k != "zorder"},
                                 label=f"visionsafe_enhanced active (seed {seed})"))
        bottom = st_.legend_below(fig, handles, st_.TEXT_IN)
        axes[1].set_xlabel("t [s]")
        axes[0].set_title(f"{res.scenario}: what the GP learns against the true residual "
                          f"(seed {seed})")
        fig.tight_layout(rect=(0, bottom, 1, 1))
        out_dir.mkdir(parents=True, exist_ok=True)
        paths: list[Path] = st_.save(fig, out_dir / "gp_truth", formats)
        plt.close(fig)
    return paths


__all__ = ["gap_share", "gp_markdown", "gp_table", "write_gp_plot"]
