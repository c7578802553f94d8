"""What one tick and a run of ticks mean to people: status and summary.

"Inside the FoV" is defined once, in :mod:`lapctl.spine.fov` (re-exported here).

:func:`status_body` and :func:`run_summary` read a :class:`lapctl.spine.tick.Tick` (and what only a
runner knows: its clock, the adapter, the liveliness set) and return plain data; nothing here
has a side effect on the tick.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from lapctl.safety.states import FAULT_REASONS, SupervisorState

if TYPE_CHECKING:
    from lapctl.spine.tick import Tick, TickResult

_FAULT_NAMES = frozenset(r.value for r in FAULT_REASONS)


def _ms(age_s: float) -> float | None:
    return None if math.isinf(age_s) else round(age_s * 1e3, 1)


def status_body(
    tick: Tick,
    now_ns: int,
    *,
    adapter_state: Mapping[str, Any],
    loop: Mapping[str, Any],
    cycle_us: Mapping[str, float],
    period_error_us: Mapping[str, float],
    alive: list[str],
    uptime_s: float,
    counters: Mapping[str, Any] | None = None,
) -> dict[str, Any]:
    """The ``out/status`` body (without the envelope) from the tick's state.

    ``loop``: the runner's clock figures (``overruns``, ``skipped``); ``counters``: the runner's
    own (publish errors, ...), merged into ``counters``.
    """
    sv = tick.supervisor
    last = tick.last
    out = None if last is None else last.output
    fov = None if last is None else last.fov
    inputs = tick.inputs
    c: dict[str, Any] = dict(tick.counters)
    if counters:
        c.update(counters)
    c.update(loop)
    c.update({
        "faults": sv.counters["faults"], "holds": sv.counters["holds"],
        "estops": sv.counters["estops"], "transitions": sv.counters["transitions"],
        "solve_failed": sv.counters["solve_failed"],
        "internal_errors": sv.counters["internal_errors"], "stalls": sv.counters["stalls"],
        "filter": dict(tick.filter.counters),
        "inputs": inputs.snapshots(),
    })
    ctrl_counters = getattr(tick.controller, "counters", None)
    if isinstance(ctrl_counters, dict):
        c["controller"] = dict(ctrl_counters)
    r = tick.cfg.fov.radius_px
    quiet = sv.state is SupervisorState.ACTIVE or sv.state is SupervisorState.IDLE
    ages = {"joint_state": _ms(inputs.joint_state.age_s(now_ns)),
            "keypoints": _ms(inputs.keypoints.age_s(now_ns))}
    body: dict[str, Any] = {
        "state": sv.state.value,
        "reason": "" if quiet else sv.reason.value,
        "detail": sv.detail,
        "strategy": tick.controller.strategy,
        "faults": {"last": sv.last_fault.as_dict() if sv.last_fault is not None else None,
                   "by_reason": dict(sv.reason_counts)},
        "counters": c,
        "cycle_us": dict(cycle_us),
        "period_error_us": dict(period_error_us),
        "fov": fov.as_dict(r) if fov is not None else {
            "s_px": None, "margin_px": None, "radius_px": r, "inside": None, "h_px2": None},
        "controller_status": None if out is None else out.status.value,
        "controller_error": "" if out is None else out.error,
        "adapter": dict(adapter_state),
        "alive": list(alive),
        "ages_ms": ages,
        "uptime_s": round(uptime_s, 3),
        "last_error": tick.last_error,
    }
    trocar = trocar_snapshot(tick)
    if trocar is not None:
        ages["wrench"] = _ms(inputs.wrench.age_s(now_ns))
        body["trocar"] = trocar
    return body


def trocar_snapshot(tick: Tick) -> dict[str, Any] | None:
    """The trocar adaptation (``robot.trocar.adapt``): its point, whether it adapts or holds and
    why (the wrench stale or never received, the arm at rest, the anti-windup bound), counters;
    None without the adaptation."""
    ctrl = tick.controller
    ad = getattr(getattr(ctrl, "inner", ctrl), "trocar_adapter", None)
    snap = getattr(ad, "snapshot", None)
    return None if snap is None else dict(snap())


def run_summary(
    tick: Tick,
    *,
    duration_s: float,
    loop: Mapping[str, Any],
    period_error_us: NDArray[np.float64],
    adapter_summary: Mapping[str, Any],
    stages_us: Mapping[str, Any],
    cycle_us: Mapping[str, float],
) -> dict[str, Any]:
    """End-of-run figures: cycles, overruns, timings, FoVSR, faults, adapter figures."""
    sv = tick.supervisor
    per = period_error_us
    absper = np.abs(per) if per.size else np.zeros(1)
    cycles = tick.counters["cycles"]
    return {
        "cycles": cycles,
        "duration_s": round(duration_s, 3),
        "rate_hz": round(cycles / duration_s, 2) if duration_s > 0 else 0.0,
        **dict(loop),
        "cycle_errors": tick.counters["cycle_errors"],
        "cycle_us": dict(cycle_us),
        "period_error_us": {
            "p50": round(float(np.median(per)), 1) if per.size else 0.0,
            "abs_p50": round(float(np.median(absper)), 1),
            "abs_p99": round(float(np.percentile(absper, 99)), 1),
        },
        "stages_us": dict(stages_us),
        "faults": sv.counters["faults"],
        "fault_reasons": {k: v for k, v in sv.reason_counts.items() if k in _FAULT_NAMES},
        "holds": sv.counters["holds"],
        "estops": sv.counters["estops"],
        "internal_errors": sv.counters["internal_errors"],
        "transitions": [t.as_dict() for t in sv.transitions],
        "state": sv.state.value,
        "strategy": tick.controller.strategy,
        "fovsr_estimated": tick.fov_tally.rate,
        "fov_points": tick.fov_tally.points(),
        "fovsr": adapter_summary.get("fovsr"),
        "adapter": dict(adapter_summary),
        "inputs": tick.inputs.snapshots(),
        "filter": dict(tick.filter.counters),
        **({"trocar": t} if (t := trocar_snapshot(tick)) is not None else {}),
    }


def _get(d: Mapping[str, Any], *path: str, default: Any = None) -> Any:
    cur: Any = d
    for p in path:
        if not isinstance(cur, Mapping) or p not in cur:
            return default
        cur = cur[p]
    return cur


def status_line(status: Mapping[str, Any]) -> str:
    """One line: state (and why), strategy, FoV margin [px], cycle time p50/p99 [ms], counters."""
    state = str(status.get("state", "?"))
    reason = str(status.get("reason", "") or "")
    head = state if state in ("active", "idle") or not reason else f"{state} ({reason})"
    margin = _get(status, "fov", "margin_px")
    fov = "fov --" if margin is None else f"fov margin {float(margin):+5.0f} px"
    cyc = status.get("cycle_us", {}) or {}
    p50 = float(cyc.get("p50", 0.0)) / 1e3
    p99 = float(cyc.get("p99", 0.0)) / 1e3
    cnt = status.get("counters", {}) or {}
    line = (
        f"{head:<24} {status.get('strategy', '?')!s:<20} {fov:<22} "
        f"cycle {p50:.2f}/{p99:.2f} ms  overruns {cnt.get('overruns', 0)}  "
        f"faults {cnt.get('faults', 0)}"
    )
    why = _get(status, "trocar", "why", default="")
    if why and str(why).startswith("wrench"):
        line += f"  trocar held ({why})"
    return line


def summary_text(summary: Mapping[str, Any]) -> str:
    """The multi-line end-of-run summary of :meth:`lapctl.daemon.node.Daemon.summary`."""
    cyc = summary.get("cycle_us", {})
    per = summary.get("period_error_us", {})
    lines = [
        f"cycles       {summary.get('cycles', 0)} in {summary.get('duration_s', 0.0):.1f} s "
        f"({summary.get('rate_hz', 0.0):.1f} Hz)",
        f"overruns     {summary.get('overruns', 0)} (deadlines skipped "
        f"{summary.get('skipped', 0)}), cycle errors {summary.get('cycle_errors', 0)}",
        f"cycle time   p50 {cyc.get('p50', 0.0):.0f} us, p99 {cyc.get('p99', 0.0):.0f} us, "
        f"max {cyc.get('max', 0.0):.0f} us",
        f"period error median |e| {per.get('abs_p50', 0.0):.0f} us, p99 |e| "
        f"{per.get('abs_p99', 0.0):.0f} us",
    ]
    fovsr = summary.get("fovsr")
    est = summary.get("fovsr_estimated")
    parts = []
    if fovsr is not None:
        parts.append(f"{100.0 * float(fovsr):.2f}% (true positions)")
    if est is not None:
        parts.append(f"{100.0 * float(est):.2f}% (estimated)")
    lines.append(f"FoVSR        {', '.join(parts) if parts else 'n/a'}")
    # In view on a fresh camera measurement only; predicted (coasting, kinematics) beside it.
    for point, row in (summary.get("fov_points") or {}).items():
        fr, pr = row.get("fovsr_fresh"), row.get("predicted_inside_share")
        if fr is None:
            continue
        lines.append(
            f"  {point:<10} in view (fresh) {100.0 * float(fr):.2f}%, inside but predicted "
            f"{100.0 * float(pr or 0.0):.2f}%, lost {row.get('lost', 0)} ticks"
        )
    faults = summary.get("fault_reasons", {})
    lines.append(
        f"faults       {summary.get('faults', 0)}"
        + (f" ({', '.join(f'{k} x{v}' for k, v in faults.items())})" if faults else "")
        + f", holds {summary.get('holds', 0)}, estops {summary.get('estops', 0)}"
    )
    lines.append(f"final state  {summary.get('state', '?')}, strategy {summary.get('strategy')}")
    return "\n".join(lines)


def result_fov_inside(result: TickResult) -> bool | None:
    """Whether the tick's estimate was inside the FoV (None without an estimate)."""
    return None if result.fov is None else result.fov.inside


__all__ = [
    "result_fov_inside",
    "run_summary",
    "status_body",
    "status_line",
    "summary_text",
]
