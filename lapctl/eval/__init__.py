"""Evaluation of the controller presets in closed loop with the simulator (paper section IV).

- :mod:`~lapctl.eval.metrics`: the metrics (a leaf: numpy and :mod:`lapctl.spine.fov` only; the
  simulator scores through it)
- :mod:`~lapctl.eval.runner`: the closed-loop runs and :func:`~lapctl.eval.runner.evaluate`
- :mod:`~lapctl.eval.report`, :mod:`~lapctl.eval.sweep`, :mod:`~lapctl.eval.parallel`

The names below are imported lazily (PEP 562): ``import lapctl.eval.metrics`` does not load the
runner, the tick and the controller.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from lapctl.lazy import lazy_attributes

if TYPE_CHECKING:
    from lapctl.eval.runner import EvalResult, Trace, evaluate, run_closed_loop, run_metrics

_LAZY = {name: "lapctl.eval.runner"
         for name in ("EvalResult", "Trace", "evaluate", "run_closed_loop", "run_metrics")}


__getattr__ = lazy_attributes(__name__, _LAZY, globals())


__all__ = ["EvalResult", "Trace", "evaluate", "run_closed_loop", "run_metrics"]
