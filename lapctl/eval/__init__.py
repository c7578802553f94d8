"""Evaluation of the controller presets in closed loop with the simulator (paper section IV).

- :mod:`~lapctl.eval.metrics`: the metrics (a leaf: numpy and :mod:`lapctl.spine.fov` only; the
  simulator scores through it)
- :mod:`~lapctl.eval.runner`: the closed-loop runs and :func:`~lapctl.eval.runner.evaluate`
- :mod:`~lapctl.eval.report`, :mod:`~lapctl.eval.sweep`, :mod:`~lapctl.eval.parallel`

The names below are imported lazily (PEP 562): ``import lapctl.eval.metrics`` does not load the
runner, the tick and the controller.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from lapctl.eval.runner import EvalResult, Trace, evaluate, run_closed_loop, run_metrics

_LAZY = {name: "lapctl.eval.runner"
         for name in ("EvalResult", "Trace", "evaluate", "run_closed_loop", "run_metrics")}


def __getattr__(name: str) -> Any:
    mod = _LAZY.get(name)
    if mod is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(mod), name)
    globals()[name] = value
    return value


__all__ = ["EvalResult", "Trace", "evaluate", "run_closed_loop", "run_metrics"]
