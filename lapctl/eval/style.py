"""The one style table of every figure ``lapctl eval`` writes, and the paper's figure sizes.

- Each strategy has ONE colour, line style and marker in every figure (:data:`STRATEGY_STYLE`;
  colours from the Okabe-Ito colour-blind-safe palette), so a reader who learnt that
  visionsafe_enhanced is the green solid line with diamonds finds it so in the image paths, the
  MAC, the barrier and the sweep.
- Shading (a vertical span) means one thing: the controller is active (:data:`ACTIVE_SHADE`).
  An uncertainty band around a curve is a band, drawn in that curve's colour, never a shade.
- No curve hides another: markers are staggered per strategy (:func:`marker_phase`), so two
  equal curves still show both marker sets, and equal curves are named in the legend
  (:func:`equal_curves`, "classical (= no_controller)").
- Sizes are those of a two-column paper (IEEE: column 3.5 in, text 7.16 in) with 8 pt text at
  print size (:func:`paper_rc`): a figure is made at the size it is printed, never scaled down.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

#: Column and text width of a two-column paper (IEEE transactions) [in].
COLUMN_IN = 3.5
TEXT_IN = 7.16
#: Text size at print size [pt]: captions are 8 pt in IEEE papers.
FONT_PT = 8.0
#: Raster resolution of the PNG figures [dpi] (print quality at their printed size).
PNG_DPI = 200
FIGURE_FORMATS = ("png", "pdf", "svg")

STRATEGY_STYLE: dict[str, dict[str, Any]] = {
    "no_controller": {"color": "#000000", "ls": (0, (1, 1.5)), "marker": "x"},
    "classical": {"color": "#D55E00", "ls": "-", "marker": "s"},
    "fully_tracking": {"color": "#CC79A7", "ls": "-.", "marker": "^"},
    "visionsafe": {"color": "#0072B2", "ls": "--", "marker": "o"},
    "visionsafe_enhanced": {"color": "#009E73", "ls": "-", "marker": "D"},
    "oracle": {"color": "#E69F00", "ls": (0, (3, 1, 1, 1, 1, 1)), "marker": "v"},
}
_FALLBACK = ("#56B4E9", "#F0E442", "#999999", "#882255", "#44AA99")

#: The one meaning of shading: where the controller is active.
ACTIVE_SHADE: dict[str, Any] = {"color": "0.86", "lw": 0, "zorder": 0}

#: Line widths: every seed thin, the one drawn bold.
THIN_LW, BOLD_LW = 0.5, 1.3


def style(strategy: str, k: int = 0) -> dict[str, Any]:
    """``{color, ls, marker}`` of ``strategy`` (an unknown name: the ``k``-th fallback colour)."""
    s = STRATEGY_STYLE.get(strategy)
    if s is None:
        return {"color": _FALLBACK[k % len(_FALLBACK)], "ls": "-", "marker": "P"}
    return dict(s)


def order(strategies: Sequence[str]) -> list[str]:
    """``strategies`` in the table's order (unknown names last, as given)."""
    known = [s for s in STRATEGY_STYLE if s in strategies]
    return known + [s for s in strategies if s not in STRATEGY_STYLE]


def marker_phase(strategy: str, n_points: int, per_curve: int = 8) -> tuple[int, int]:
    """``markevery=(start, step)`` for ``strategy``'s curve of ``n_points``: about ``per_curve``
    markers, each strategy's shifted by a share of the step, so that markers of equal curves
    never fall on each other."""
    step = max(1, n_points // per_curve)
    names = list(STRATEGY_STYLE)
    i = names.index(strategy) if strategy in names else len(names)
    return (int(step * i / (len(names) + 1)) % step, step)


def equal_curves(series: Mapping[str, np.ndarray], rtol: float = 1e-9) -> dict[str, list[str]]:
    """For each strategy, the earlier strategies whose curve is the same (all finite values
    within ``rtol`` of the largest magnitude), for a note in the legend."""
    names = list(series)
    out: dict[str, list[str]] = {n: [] for n in names}
    for i, a in enumerate(names):
        ya = np.asarray(series[a], dtype=float)
        for b in names[:i]:
            yb = np.asarray(series[b], dtype=float)
            if ya.shape != yb.shape:
                continue
            scale = max(float(np.nanmax(np.abs(ya), initial=0.0)), 1e-300)
            fa, fb = np.isfinite(ya), np.isfinite(yb)
            if np.array_equal(fa, fb) and np.all(np.abs(ya[fa] - yb[fb]) <= rtol * scale):
                out[a].append(b)
    return out


def label(strategy: str, equal_to: Sequence[str] = (), suffix: str = "") -> str:
    """A legend label, naming the first curve it equals (drawn underneath it)."""
    text = strategy + suffix
    if equal_to:
        text += f" (= {equal_to[0]})"
    return text


def legend_below(fig: Any, handles: Sequence[Any], width_in: float) -> float:
    """The legend under the axes of ``fig`` (outside them: it hides no curve), in as many
    columns as fit in ``width_in`` at 7 pt; returns the share of the figure's height it takes
    (the bottom of ``tight_layout``'s rect)."""
    labels = [str(h.get_label()) for h in handles]
    col_in = 0.055 * max((len(t) for t in labels), default=1) + 0.5
    ncol = max(1, min(len(labels), int(width_in // col_in)))
    rows = -(-len(labels) // ncol)
    fig.legend(handles=list(handles), loc="lower center", ncol=ncol, borderaxespad=0.1,
               handlelength=2.6, columnspacing=1.0)
    return min(0.6, (rows * 0.14 + 0.03) / fig.get_size_inches()[1])


def paper_rc() -> Any:
    """matplotlib rcParams for figures made at print size (8 pt text, thin lines, vector text
    kept as text in SVG and PDF)."""
    return {
        "font.size": FONT_PT, "axes.titlesize": FONT_PT, "axes.labelsize": FONT_PT,
        "xtick.labelsize": FONT_PT - 1, "ytick.labelsize": FONT_PT - 1,
        "legend.fontsize": FONT_PT - 1, "figure.titlesize": FONT_PT + 1,
        "axes.linewidth": 0.6, "lines.linewidth": 1.0, "lines.markersize": 3.5,
        "grid.linewidth": 0.4, "legend.frameon": False, "savefig.bbox": "tight",
        "savefig.pad_inches": 0.02, "pdf.fonttype": 42, "ps.fonttype": 42,
        "svg.fonttype": "none",
    }


def parse_formats(text: str) -> tuple[str, ...]:
    """``"png,pdf"`` -> ``("png", "pdf")``; :class:`ValueError` naming the unknown ones."""
    items = tuple(dict.fromkeys(t.strip().lower() for t in text.split(",") if t.strip()))
    bad = [t for t in items if t not in FIGURE_FORMATS]
    if bad or not items:
        raise ValueError(f"--figure-format: {', '.join(bad) or 'nothing'} not among "
                         f"{', '.join(FIGURE_FORMATS)}")
    return items


def save(fig: Any, path_stem: Any, formats: Sequence[str]) -> list[Any]:
    """Save ``fig`` as ``<stem>.<fmt>`` for each format (PNG at :data:`PNG_DPI`); the paths."""
    from pathlib import Path

    out = []
    for fmt in formats:
        p = Path(f"{path_stem}.{fmt}")
        fig.savefig(p, dpi=PNG_DPI if fmt == "png" else None, format=fmt,
                    metadata={"Software": None} if fmt == "png" else None)
        out.append(p)
    return out


__all__ = ["ACTIVE_SHADE", "BOLD_LW", "COLUMN_IN", "FIGURE_FORMATS", "FONT_PT", "PNG_DPI",
           "STRATEGY_STYLE", "TEXT_IN", "THIN_LW", "equal_curves", "label", "legend_below",
           "marker_phase",
           "order", "paper_rc", "parse_formats", "save", "style"]
