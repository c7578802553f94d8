"""The Foxglove layout of the view's panels (``deploy/foxglove-layout.json``), built with the SDK's
layout API so that its panel configs follow Foxglove's own schema.

``python -m lapctl.view.layout [N_JOINTS] > deploy/foxglove-layout.json`` regenerates the file
(a test checks that the shipped file is what this module builds for the default arm).
"""

from __future__ import annotations

import json
import sys

import foxglove.layouts as fl

from lapctl.view.scene import TOPIC_ANNOTATIONS, TOPIC_IMAGE, TOPIC_LOG, TOPIC_PLOTS

_JOINT_COLORS = ("#e6194b", "#3cb44b", "#ffe119", "#4363d8", "#f58231", "#911eb4", "#46f0f0",
                 "#f032e6")


def _series(path: str, label: str, color: str | None = None,
            dashed: bool = False) -> fl.PlotSeries:
    return fl.PlotSeries(value=f"{TOPIC_PLOTS}.{path}", label=label, color=color,
                         line_style="dashed" if dashed else None)


def _plot(title: str, series: list[fl.PlotSeries], y_label: str,
          y_min: float | None = None, y_max: float | None = None) -> fl.PlotPanel:
    return fl.PlotPanel(title=title, config=fl.PlotConfig(
        paths=series, show_legend=True, legend_display="top", y_axis_label=y_label,
        min_y_value=y_min, max_y_value=y_max, following_view_width=30.0))


def build_layout(n_joints: int = 6) -> fl.Layout:
    """Image-plane scene on the left; plots, state and log on the right."""
    image = fl.ImagePanel(title="Image plane: FoV, instruments, plan", config=fl.ImageConfig(
        image_mode=fl.ImageModeConfig(
            image_topic=TOPIC_IMAGE,
            annotations={TOPIC_ANNOTATIONS: fl.ImageAnnotationSettings(visible=True)})))
    barrier = _plot("Barrier: h / R^2 (0 = FoV boundary) and active rows", [
        _series("h_norm", "h / R^2", "#2ecc40"),
        _series("barrier_active", "barrier active", "#ff851b"),
        _series("controller_active", "controller active", "#7fdbff", dashed=True),
    ], "h / R^2", -0.2, 1.1)
    uncert = _plot("Uncertainty sigma_s [px] and slack", [
        _series("sigma_s_px", "sigma_s [px]", "#f012be"),
        _series("slack", "slack", "#ff4136"),
    ], "px / f-units^2")
    joints = _plot("|qd| / limit per joint (1 = at the limit)", [
        *[_series(f"qd_ratio[{j}]", f"joint {j + 1}", _JOINT_COLORS[j % len(_JOINT_COLORS)])
          for j in range(n_joints)],
        _series("limit", "limit", "#ffffff", dashed=True),
    ], "|qd| / qd_max", 0.0, 1.1)
    timing = _plot("Loop timing [us]", [
        _series("cycle_us", "cycle time", "#0074d9"),
        _series("period_error_us", "period error", "#ff851b"),
        _series("solve_us", "QP solve", "#b10dc9"),
    ], "us", 0.0)
    states = fl.StateTransitionsPanel(title="Supervisor state and controller status",
                                      config=fl.StateTransitionsConfig(paths=[
                                          fl.StateTransitionsSeries(
                                              value=f"{TOPIC_PLOTS}.state", label="supervisor"),
                                          fl.StateTransitionsSeries(
                                              value=f"{TOPIC_PLOTS}.status", label="controller"),
                                          fl.StateTransitionsSeries(
                                              value=f"{TOPIC_PLOTS}.strategy", label="strategy"),
                                      ]))
    log = fl.LogPanel(title="Supervisor transitions", config=fl.LogConfig(
        topic_to_render=TOPIC_LOG, show_level=True))

    def item(panel: object, p: float = 1.0) -> fl.SplitItem:
        return fl.SplitItem(proportion=p, content=panel)  # type: ignore[arg-type]

    right = fl.SplitContainer(direction="column", items=[
        item(barrier), item(uncert), item(joints), item(timing), item(states, 0.6),
        item(log, 0.8)])
    return fl.Layout(content=fl.SplitContainer(direction="row", items=[
        item(image, 1.4), item(right, 1.0)]))


def layout_json(n_joints: int = 6) -> str:
    """:func:`build_layout` as the JSON text of ``deploy/foxglove-layout.json``."""
    return json.dumps(json.loads(build_layout(n_joints).to_json()), indent=2) + "\n"


if __name__ == "__main__":
    sys.stdout.write(layout_json(int(sys.argv[1]) if len(sys.argv) > 1 else 6))

__all__ = ["build_layout", "layout_json"]
