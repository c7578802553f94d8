"""The learned actuator model's cost per controller cycle (issue 27): compiled against numpy.

What a controller cycle will call (issue 27's second phase): :meth:`ActuatorModel.update` with
the adapter's joint state, then :meth:`ActuatorModel.plan_commands` on the QP's plan (the
compensated commands along the horizon, what the arm will execute and its variance). The model
is first calibrated on the simulated plant (the paper-sim scenario's actuator: dead band, gain,
lag, velocity noise; :func:`lapctl.gp.actuator.excitation`), then two copies of it, one on each
path of :mod:`lapctl.accel` (the compiled kernels, the numpy code), are fed the same recorded
joint states and plans, interleaved in chunks so that both see the same load. The plan of a
cycle is the next ``Np`` commands of a controller-like sequence (smooth moves with rests), so
its steps are what a rate-limited controller sends. Per cycle the thread's CPU time
(preemption by other processes not counted) and the wall time; the two paths' outputs are
compared on every cycle (the commands must be equal, the prediction to rounding).
"""

from __future__ import annotations

import math
import os
import time
from typing import Any

import numpy as np
from numpy.typing import NDArray

from lapctl import accel
from lapctl.bench.stats import summary_us
from lapctl.config.models import LapctlConfig
from lapctl.gp.actuator import ActuatorModel, excitation
from lapctl.sim.plant import SimPlant
from lapctl.sim.scenario import load_scenario

Array = NDArray[np.float64]

PATHS = ("numpy", "compiled")


def controller_like_commands(n: int, duration_s: float, dt_s: float,
                             rng: np.random.Generator) -> Array:
    """Joint velocity commands (K, n) [rad/s] as a camera holder's controller sends them: smooth
    minimum-jerk moves of a few joints at once (0.3-1.5 s, peaks 8-100 mrad/s log-uniform) with
    rests between (zero), the shape of visionsafe's commands in closed loop on paper-sim."""
    K = math.ceil(duration_s / dt_s)
    U = np.zeros((K + math.ceil(1.5 / dt_s), n))
    k = int(rng.uniform(0.1, 0.5) / dt_s)
    while k < K:
        m = max(2, int(rng.uniform(0.3, 1.5) / dt_s))
        direction = rng.normal(size=n) * (rng.random(n) < 0.7)
        direction /= max(float(np.abs(direction).max()), 1e-9)
        peak = math.exp(rng.uniform(math.log(0.008), math.log(0.1)))
        t = np.linspace(0.0, 1.0, m)
        shape = 30.0 * t**2 * (1 - t) ** 2 / 1.875  # minimum-jerk velocity, peak 1
        U[k : k + m] += peak * shape[:, None] * direction[None, :]
        k += m + int(rng.uniform(0.0, 0.8) / dt_s)
    return U[:K]


def _record(cfg: LapctlConfig, U: Array, seed: int) -> tuple[Array, Array]:
    """``U`` (K, n) through the paper-sim plant: the joint state the adapter reports before each
    command, ``(q (K, n), qd (K, n))``."""
    scn = load_scenario("paper-sim")
    dt = 1.0 / cfg.loop.rate_hz
    plant = SimPlant(cfg, scn.model_copy(update={"duration_s": U.shape[0] * dt + 1.0}), seed)
    q, qd = np.zeros_like(U), np.zeros_like(U)
    for k, u in enumerate(U):
        obs = plant.observe()
        q[k], qd[k] = obs.q_rad, obs.qd_rad_s
        plant.step(u, dt)
    return q, qd


def actuator_cost(cfg: LapctlConfig, n_cycles: int, *, chunk: int = 50, seed: int = 0,
                  calibration_s: float = 20.0, warmup: int = 100,
                  commands: Array | None = None) -> dict[str, Any]:
    """Cost of ``update`` + ``plan_commands`` per cycle [us] on each path, the GP off and on.

    ``cfg``'s arm, loop period, horizon (``controller.horizon_np``) and ``[actuator]`` table;
    the GP "on" is the squared exponential with the table's values. ``commands`` (K, n): the
    measured part's command sequence (default: :func:`controller_like_commands`); the first
    ``warmup`` cycles after the calibration are not timed. ``{"gp_off" | "gp_on": {path:
    {"update_plan" | "update" | "plan_commands" | "update_plan_wall": summary}, "p50_ratio",
    "max_diff"}, "compiled_kernels", "load", ...}``.
    """
    dt = 1.0 / cfg.loop.rate_hz
    n = cfg.robot.n_joints
    Np = cfg.controller.horizon_np
    rng = np.random.default_rng(seed)
    U_cal = excitation(n, calibration_s, dt, 0.1, rng)
    need = warmup + n_cycles + Np
    if commands is None:
        U_run = controller_like_commands(n, need * dt, dt, rng)
    else:
        U_run = np.asarray(commands, dtype=float)[:need]
        if U_run.ndim != 2 or U_run.shape[1] != n or U_run.shape[0] < Np + 2:
            raise ValueError(f"commands must be (K >= {Np + 2}, {n}), got {U_run.shape}")
    U = np.vstack([U_cal, U_run])
    q, qd = _record(cfg, U, seed)
    compiled = accel.enabled()
    load = [os.getloadavg()[0]]
    out: dict[str, Any] = {"compiled_kernels": compiled, "n_joints": n, "horizon_np": Np,
                           "cycles": 0, "clock": "thread CPU time (update_plan_wall: wall)"}
    try:
        for name, kernel in (("gp_off", "none"), ("gp_on", "squared_exponential")):
            acfg = cfg.actuator.model_copy(update={"gp_kernel": kernel})
            c = cfg.model_copy(update={"actuator": acfg})
            out[name] = _measure(c, U, q, qd, U_cal.shape[0], warmup, chunk, compiled)
            out["cycles"] = out[name]["numpy"]["update_plan"]["n"]
    finally:
        accel.set_enabled(compiled)
    load.append(os.getloadavg()[0])
    out["load"] = [round(x, 2) for x in load]
    return out


def _measure(cfg: LapctlConfig, U: Array, q: Array, qd: Array, n_cal: int, warmup: int,
             chunk: int, compiled: bool) -> dict[str, Any]:
    """One GP setting: calibrate, then both paths over the same cycles, interleaved."""
    dt = 1.0 / cfg.loop.rate_hz
    Np = cfg.controller.horizon_np
    cal = ActuatorModel.from_config(cfg)
    for k in range(n_cal):
        cal.update(q[k], qd[k], U[k - 1] if k else np.zeros(U.shape[1]), dt)
    snap = cal.snapshot()
    models = {p: ActuatorModel.from_config(cfg) for p in PATHS}
    for m in models.values():
        m.restore(snap)
    clock, wall = time.thread_time_ns, time.perf_counter_ns
    t: dict[str, dict[str, list[float]]] = {
        p: {"update_plan": [], "update": [], "plan_commands": [], "update_plan_wall": []}
        for p in PATHS}
    diff = {"U_abs": 0.0, "M_rel": 0.0, "var_rel": 0.0}
    last = U.shape[0] - Np
    k0 = n_cal
    while k0 < last:
        k1 = min(k0 + chunk, last)
        res: dict[str, list[tuple[Array, Array, Array]]] = {}
        for p, m in models.items():
            accel.set_enabled(compiled and p == "compiled")
            rows = []
            tp = t[p]
            for k in range(k0, k1):
                u_prev, plan = U[k - 1], U[k : k + Np]
                w0 = wall()
                a = clock()
                m.update(q[k], qd[k], u_prev, dt)
                b = clock()
                r = m.plan_commands(plan, u_prev)
                c = clock()
                w1 = wall()
                rows.append(r)
                if k >= n_cal + warmup:
                    tp["update"].append((b - a) / 1e3)
                    tp["plan_commands"].append((c - b) / 1e3)
                    tp["update_plan"].append((c - a) / 1e3)
                    tp["update_plan_wall"].append((w1 - w0) / 1e3)
            res[p] = rows
        for (Ur, Mr, vr), (Ug, Mg, vg) in zip(res["numpy"], res["compiled"], strict=True):
            diff["U_abs"] = max(diff["U_abs"], float(np.max(np.abs(Ur - Ug))))
            diff["M_rel"] = max(diff["M_rel"], float(np.max(np.abs(Mr - Mg)))
                                / max(float(np.max(np.abs(Mr))), 1e-300))
            diff["var_rel"] = max(diff["var_rel"], float(np.max(np.abs(vr - vg)))
                                  / max(float(np.max(np.abs(vr))), 1e-300))
        k0 = k1
    summ = {p: {k: summary_us(v) for k, v in t[p].items()} for p in PATHS}
    p50_np, p50_c = summ["numpy"]["update_plan"]["p50"], summ["compiled"]["update_plan"]["p50"]
    return {**summ, "p50_ratio": round(p50_np / p50_c, 2) if p50_np and p50_c else None,
            "max_diff": {k: float(f"{v:.3g}") for k, v in diff.items()},
            "confidence": [round(float(x), 3) for x in models["compiled"].confidence],
            "gp_samples": 0 if models["compiled"].gp is None else models["compiled"].gp.n_factored}


__all__ = ["actuator_cost", "controller_like_commands"]
