"""Issue 26: paper-ready output of ``lapctl eval``.

Tables as CSV and LaTeX beside the Markdown (numbers checked against the summary they come
from); no spread with one seed; figures in every ``--figure-format`` at the size of a two-column
paper with print-size text; one colour and line style per strategy in every figure, the sweep
included; shading means "controller active" only; equal curves named in the legend, their
markers apart. The figures are inspected as matplotlib objects (captured before they are saved).
"""

from __future__ import annotations

import csv
import io
import math
from pathlib import Path
from typing import Any

import matplotlib
import numpy as np
import pytest

matplotlib.use("Agg")
from matplotlib.colors import to_rgba
from matplotlib.lines import Line2D

from lapctl.eval import style
from lapctl.eval.report import (
    main_table,
    render_csv,
    render_latex,
    results_json,
    results_markdown,
    tables,
    write_plots,
    write_tables,
)
from lapctl.eval.runner import EvalResult, evaluate
from lapctl.eval.sweep import SweepResult, write_sweep_plot
from lapctl.sim.scenario import load_scenario, load_scenario_config, scenario_with

STRATS = ["no_controller", "classical", "visionsafe_enhanced"]


@pytest.fixture(scope="module")
def run() -> tuple[EvalResult, Any]:
    scn = scenario_with(load_scenario("paper-sim"), duration_s=4.5)
    cfg = load_scenario_config(scn)
    return evaluate(cfg, scn, STRATS, [0, 1], jobs=2), cfg


def _summary(seeds: int) -> dict[str, Any]:
    st = {"mean": 0.5, "std": 0.25, "min": 0.25, "max": 0.75}
    return {"scenario": "s", "seeds": seeds, "seed_list": list(range(seeds)),
            "strategies": {"visionsafe_enhanced": {"fovsr": st, "avss": {**st, "mean": 1.5e-3},
                                                   "mac": {**st, "mean": math.nan}},
                           "classical": {"fovsr": {**st, "mean": 1.0, "std": 0.0}}}}


def test_csv_holds_the_summary_s_numbers_in_the_header_s_units() -> None:
    s = _summary(3)
    rows = list(csv.reader(io.StringIO(render_csv(main_table(s), spread=True))))
    assert rows[0][:5] == ["strategy", "FoVSR [%] mean", "FoVSR [%] std", "AVSS mean", "AVSS std"]
    ve = dict(zip(rows[0], rows[1], strict=True))
    assert float(ve["FoVSR [%] mean"]) == 50.0 and float(ve["FoVSR [%] std"]) == 25.0
    assert float(ve["AVSS mean"]) == 1.5e-3
    assert ve["MAC mean"] == "" and ve["MAE [r] mean"] == ""   # NaN / absent: empty cells
    one = list(csv.reader(io.StringIO(render_csv(main_table(_summary(1)), spread=False))))
    assert "FoVSR [%]" in one[0] and not any("std" in h for h in one[0])


def test_latex_is_a_booktabs_tabular_with_escaped_names() -> None:
    tex = render_latex(main_table(_summary(3)), spread=True, provenance_line="lapctl 0.1.0")
    lines = tex.splitlines()
    assert lines[0].startswith("% s: closed-loop metrics") and "% lapctl 0.1.0" in lines
    assert "\\begin{tabular}{l" + "r" * 11 + "}" in lines and "\\bottomrule" in lines
    body = lines[lines.index("\\midrule") + 1: lines.index("\\bottomrule")]
    assert len(body) == 2
    for row in body:
        assert row.endswith(" \\\\") and row.count(" & ") == 11
    assert body[0].startswith("visionsafe\\_enhanced & $50.00 \\pm 25.00$ & "
                              "$1.50\\times10^{-3} \\pm 2.50\\times10^{-1}$")
    assert "FoVSR [\\%]" in tex and "sigma\\_s" in tex
    single = render_latex(main_table(_summary(1)), spread=False)
    assert "\\pm" not in single.split("\\midrule")[1] and "One seed" in single


def test_one_seed_prints_no_spread_anywhere() -> None:
    s = _summary(1)
    md = results_markdown(s)
    assert "±" not in md.split("| strategy |", 1)[1]
    assert "no spread" in md
    doc = __import__("json").loads(results_json(s))
    assert all(v["std"] is None for st in doc["strategies"].values() for v in st.values())
    assert "±" in results_markdown(_summary(2))


def test_write_tables_writes_csv_and_tex_for_every_table(run: tuple[EvalResult, Any],
                                                         tmp_path: Path) -> None:
    res, _ = run
    s = res.summary()
    files = write_tables(s, tmp_path)
    names = {t.name for t in tables(s)}
    assert {"results", "results_trocar", "results_gp"} <= names
    assert sorted(f.name for f in files) == sorted(f"{n}.{e}" for n in names
                                                   for e in ("csv", "tex"))
    rows = list(csv.DictReader((tmp_path / "results.csv").open()))
    assert [r["strategy"] for r in rows] == STRATS
    for r in rows:
        st = s["strategies"][r["strategy"]]
        assert float(r["FoVSR [%] mean"]) == pytest.approx(100 * st["fovsr"]["mean"], abs=0)
        assert float(r["MAC std"]) == pytest.approx(st["mac"]["std"], abs=0)


def _figures(monkeypatch: pytest.MonkeyPatch) -> list[tuple[str, Any]]:
    """Every figure handed to style.save, with its file stem."""
    got: list[tuple[str, Any]] = []
    real = style.save

    def spy(fig: Any, stem: Any, formats: Any) -> list[Path]:
        got.append((Path(str(stem)).name, fig))
        return real(fig, stem, formats)

    monkeypatch.setattr(style, "save", spy)
    return got


def _sweep() -> SweepResult:
    per: dict[tuple[float, bool, str], list[dict[str, float]]] = {}
    for sc in (0.0, 1.0, 2.0):
        for s in ("classical", "visionsafe", "visionsafe_enhanced", "oracle"):
            # classical and visionsafe equal at every scale: the legend must say so.
            v = 0.9 if s in ("classical", "visionsafe") else 0.95 + 0.01 * sc
            per[(sc, True, s)] = [{"fovsr": v, "avss": 0.0, "rmse": 0.1, "mac": 0.2}]
    return SweepResult("s", [0.0, 1.0, 2.0], [True],
                       ["classical", "visionsafe", "visionsafe_enhanced", "oracle"], [0], per)


def test_figures_share_one_style_table_and_one_meaning_of_shading(
        run: tuple[EvalResult, Any], tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from lapctl.eval.gp_report import write_gp_plot

    res, cfg = run
    figs = _figures(monkeypatch)
    files = write_plots(res, cfg, tmp_path, formats=("png", "pdf", "svg"))
    files += write_gp_plot(res, cfg, tmp_path, formats=("png", "pdf", "svg"))
    files += write_sweep_plot(_sweep(), tmp_path, formats=("png", "pdf", "svg"))
    stems = [n for n, _ in figs]
    assert stems == ["image_paths", "mac", "h_sigma", "gp_truth", "sweep"]
    assert sorted(f.name for f in files) == sorted(f"{s}.{e}" for s in stems
                                                   for e in ("png", "pdf", "svg"))
    seen: dict[str, set[str]] = {}
    shades = 0
    for stem, fig in figs:
        for ax in fig.axes:
            for line in ax.get_lines():
                gid = line.get_gid()
                if gid in style.STRATEGY_STYLE:
                    want = style.STRATEGY_STYLE[gid]
                    assert to_rgba(line.get_color())[:3] == to_rgba(want["color"])[:3], (stem, gid)
                    assert line.get_linestyle() == Line2D([], [], ls=want["ls"]).get_linestyle()
                    seen.setdefault(gid, set()).add(stem)
            for p in ax.patches:
                if stem == "image_paths":
                    assert p.get_gid() is None      # the image border, no shading
                    continue
                # Every shaded span (axvspan) means "controller active", in its one colour.
                assert p.get_gid() == "active", (stem, p)
                assert to_rgba(p.get_facecolor()) == to_rgba(style.ACTIVE_SHADE["color"])
                shades += 1
        for text in fig.findobj(matplotlib.text.Text):
            if text.get_text().strip():
                assert text.get_fontsize() >= 6.9, (stem, text.get_text())  # print size
    assert shades > 0
    assert seen["visionsafe_enhanced"] == {"image_paths", "mac", "h_sigma", "gp_truth", "sweep"}
    assert seen["classical"] >= {"image_paths", "mac", "h_sigma", "sweep"}


def test_equal_curves_are_named_and_their_markers_apart(
        run: tuple[EvalResult, Any], tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    res, cfg = run
    figs = _figures(monkeypatch)
    write_plots(res, cfg, tmp_path)
    write_sweep_plot(_sweep(), tmp_path)
    mac = dict(figs)["mac"]
    labels = [t.get_text() for leg in mac.legends for t in leg.get_texts()]
    # Neither classical nor the still camera moves before the instrument leaves the comfort
    # disk at ~3 s, and classical holds still until the target is far: equal MAC curves.
    assert "classical (= no_controller)" in labels, labels
    bold = {ln.get_gid(): ln for ln in mac.axes[0].get_lines() if ln.get_linewidth() ==
            style.BOLD_LW}
    a, b = bold["classical"].get_markevery(), bold["no_controller"].get_markevery()
    assert a[1] == b[1] and a[0] != b[0]          # same step, another phase
    sweep = dict(figs)["sweep"]
    note = " ".join(t.get_text() for t in sweep.texts)
    assert "Equal: classical = visionsafe (FoVSR [%])." in note
    xs = {ln.get_gid(): tuple(ln.get_xdata()) for ln in sweep.axes[0].get_lines()}
    assert xs["visionsafe"] != xs["classical"]      # equal values side by side, not on top


def test_figures_fit_a_two_column_paper(run: tuple[EvalResult, Any], tmp_path: Path) -> None:
    res, cfg = run
    write_plots(res, cfg, tmp_path, formats=("png", "pdf"))
    from matplotlib.image import imread

    widths = {f: imread(tmp_path / f"{f}.png").shape[1] / style.PNG_DPI
              for f in ("image_paths", "mac", "h_sigma")}
    assert widths["mac"] <= style.COLUMN_IN + 0.05 and widths["h_sigma"] <= style.COLUMN_IN + 0.05
    assert style.COLUMN_IN < widths["image_paths"] <= style.TEXT_IN + 0.1
    pdf = (tmp_path / "mac.pdf").read_bytes()
    assert pdf.startswith(b"%PDF")
    box = [float(x) for x in pdf.split(b"/MediaBox [")[1].split(b"]")[0].split()]
    assert box[2] / 72.0 <= style.COLUMN_IN + 0.05     # points -> inches


def test_equal_curves_helper() -> None:
    a = np.array([0.0, 1.0, np.nan])
    got = style.equal_curves({"x": a, "y": a.copy(), "z": a + 1e-3})
    assert got == {"x": [], "y": ["x"], "z": []}
    assert style.parse_formats("PNG, pdf,png") == ("png", "pdf")
    with pytest.raises(ValueError, match="eps"):
        style.parse_formats("png,eps")
