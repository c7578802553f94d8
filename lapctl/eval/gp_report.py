"""What the GP learned against the simulator's ground truth: table and plot (issue 14).

``gp_explained`` = 1 - MSE(true residual - GP mean) / MSE(true residual), the share of the 2-sigma
and 1-sigma intervals that hold the true residual, and the share of the visionsafe -> oracle RMSE
gap that visionsafe_enhanced closes.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from lapctl.config.models import LapctlConfig
from lapctl.eval import metrics as m
from lapctl.eval.runner import EvalResult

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


def gp_markdown(summary: dict[str, Any]) -> str:
    """The GP-against-truth table of the strategies that have a GP record, and the gap line."""
    rows = [(n, s) for n, s in summary["strategies"].items() if "gp_explained" in s]
    lines: list[str] = []
    if rows:
        heads = ["strategy"] + [c[1] for c in _GP_COLUMNS]
        lines += ["| " + " | ".join(heads) + " |", "|" + "---|" * len(heads)]
        for name, stats in rows:
            cells = [name]
            for k, _, f, sc in _GP_COLUMNS:
                st = stats.get(k)
                ok = st is not None and math.isfinite(st["mean"])
                cells.append(f"{f.format(st['mean'] * sc)} ± {f.format(st['std'] * sc)}" if ok else "-")
            lines.append("| " + " | ".join(cells) + " |")
    g = gap_share(summary)
    if math.isfinite(g):
        lines += ["", f"visionsafe_enhanced closes {100 * g:.0f}% of the visionsafe -> oracle RMSE gap "
                  "(means over seeds)."]
    return "\n".join(lines)


def write_gp_plot(res: EvalResult, cfg: LapctlConfig, out_dir: Path, seed: int | None = None) -> Path | None:
    """``gp_truth.png``: per image axis, the true residual, the GP mean and its 2-sigma band
    over time (one seed, visionsafe_enhanced, active cycles shaded); None without that run."""
    seed = res.seeds[0] if seed is None else seed
    tr = res.traces.get(("visionsafe_enhanced", seed, False))
    if tr is None or tr.gp_mean.size == 0:
        return None
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    f = cfg.camera.f_px
    fig, axes = plt.subplots(2, 1, figsize=(10, 5.5), sharex=True)
    sd = np.sqrt(np.maximum(tr.gp_var, 0.0)) * f
    for i, (ax, name) in enumerate(zip(axes, ("u", "v"), strict=True)):
        ax.plot(tr.t_s, tr.true_residual[:, i] * f, color="k", lw=0.7, label="true residual")
        ax.plot(tr.t_s, tr.gp_mean[:, i] * f, color="tab:orange", lw=0.9, label="GP mean")
        ax.fill_between(tr.t_s, (tr.gp_mean[:, i] * f) - 2 * sd, (tr.gp_mean[:, i] * f) + 2 * sd,
                        color="tab:orange", alpha=0.25, lw=0, label="GP mean ± 2 sigma")
        a = tr.active
        edges = np.flatnonzero(np.diff(np.concatenate([[0], a.astype(int), [0]])))
        for s0, s1 in zip(edges[::2], edges[1::2], strict=True):
            ax.axvspan(tr.t_s[s0], tr.t_s[s1 - 1] + tr.dt_s, color="tab:blue", alpha=0.07, lw=0)
        ax.set_ylabel(f"residual {name} [px/s]")
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8, loc="upper right")
    axes[1].set_xlabel("t [s] (shaded: controller active)")
    axes[0].set_title(f"{res.scenario}: what the GP learns against the true residual (seed {seed})",
                      fontsize=10)
    fig.tight_layout()
    out_dir.mkdir(parents=True, exist_ok=True)
    path = out_dir / "gp_truth.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


__all__ = ["gap_share", "gp_markdown", "write_gp_plot"]
