"""Builders of the messages one tick records: ``cycle``, ``out/joint_velocity``, ``state``.

They return plain dicts of Python numbers and lists, so the loop may reuse its numpy buffers
right after the recorder's ``record`` (the writer thread encodes later). ``lapctl replay`` reads
these fields: ``cycle`` (index), ``now_ns`` (the time given to ``Controller.step``), ``send_ns``
(the command's instant: its stamp, ``valid_until_ns - valid_for``), ``q`` [rad] (its joint
positions), ``qd_ctrl`` [rad/s] (its output before the safety filter), and what the tick read from
outside that a replay cannot recompute: ``late``, ``stalled``, the adapter's ``adapter_ok`` /
``adapter_detail`` / ``adapter_active``.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

from lapctl.controller.types import CycleOutput


def _floats(x: Sequence[float] | np.ndarray) -> list[float]:
    return [float(v) for v in np.asarray(x, dtype=np.float64).ravel()]


def cycle_message(
    cycle: int,
    now_ns: int,
    q_rad: Sequence[float] | np.ndarray,
    out: CycleOutput,
    *,
    state: str,
    strategy: str,
    qd_cmd_rad_s: Sequence[float] | np.ndarray | None = None,
    cycle_us: float | None = None,
    late_us: float | None = None,
    extra: Mapping[str, object] | None = None,
) -> dict[str, object]:
    """The ``cycle`` message of one control cycle.

    ``q_rad`` (n,) is what was passed to ``step``; ``out`` its result; ``qd_cmd_rad_s`` (n,) the
    command sent after the safety filter; ``cycle_us`` the cycle's compute time and ``late_us``
    how late it started against its deadline [us].
    """
    msg: dict[str, object] = {
        "cycle": int(cycle),
        "now_ns": int(now_ns),
        "state": str(state),
        "strategy": str(strategy),
        "status": out.status.value,
        "q": _floats(q_rad),
        "qd_ctrl": _floats(out.qd),
        "s_px": None if out.s_px is None else [float(out.s_px[0]), float(out.s_px[1])],
        "h_px2": float(out.h_px2),
        "sigma_s_px": float(out.sigma_s_px),
        "slack": float(out.slack),
        "solve_us": float(out.solve_us),
        "active": bool(out.active),
        "stage_us": {str(k): float(v) for k, v in out.stage_us.items()},
    }
    if qd_cmd_rad_s is not None:
        msg["qd_cmd"] = _floats(qd_cmd_rad_s)
    if cycle_us is not None:
        msg["cycle_us"] = float(cycle_us)
    if late_us is not None:
        msg["late_us"] = float(late_us)
    if out.error:
        msg["error"] = out.error
    if extra:
        msg.update(extra)
    return msg


def command_message(
    cycle: int, qd_rad_s: Sequence[float] | np.ndarray, valid_until_ns: int
) -> dict[str, object]:
    """The ``out/joint_velocity`` record of the command sent in ``cycle`` (rad/s, (n,))."""
    return {"cycle": int(cycle), "qd": _floats(qd_rad_s), "valid_until_ns": int(valid_until_ns)}


def state_message(
    cycle: int, from_state: str, to_state: str, reason: str, strategy: str
) -> dict[str, object]:
    """The ``state`` record of one supervisor transition."""
    return {
        "cycle": int(cycle),
        "from": str(from_state),
        "to": str(to_state),
        "reason": str(reason),
        "strategy": str(strategy),
    }
