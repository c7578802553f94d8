"""Measure the learned actuator model (issue 27) against the simulator's true actuator.

1. Identification over time on a paper-sim-like joint trajectory: visionsafe's own commands in
   closed loop on paper-sim (seed 0), replayed into the same plant (same seed: the same
   actuator and noise), once from nothing and once after a calibration run (30 s of
   excitation). Per joint: gain, dead band and lag errors every second; the share of the true
   actuator residual (executed minus commanded, noise-free) explained on active cycles.
2. The GP's kernel and values by marginal likelihood on the calibration run's residuals.
3. Cost per cycle of update + plan_commands (the compensation along the horizon and its
   prediction), the compiled kernels against the numpy path in the same run, on the same
   closed-loop commands, the GP off and on (:func:`lapctl.bench.actuator.actuator_cost`, also
   in ``lapctl bench``): median and p99 of the thread's CPU time.
4. The actuator's size from 0 to 3x (dead band, viscous loss and lag scaled together): the
   identification quality on each plant's own closed-loop commands.

    python scripts/measure_actuator.py --out /tmp/actuator [--seed 0] [--quick]

Writes ``actuator.json`` and ``identification.png`` to ``--out``. Not a test: numbers, not
verdicts (docs/results.md takes them).
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path
from typing import Any

import numpy as np
from threadpoolctl import threadpool_limits

from lapctl.bench.actuator import actuator_cost
from lapctl.config.models import LapctlConfig
from lapctl.eval.actuator_oracle import oracle_actuator, true_actuator_params
from lapctl.eval.runner import run_closed_loop
from lapctl.gp.actuator import ActuatorModel, excitation
from lapctl.gp.actuator_gp import fit_actuator_gp
from lapctl.sim.plant import SimPlant
from lapctl.sim.scenario import Scenario, load_scenario, load_scenario_config


def scaled(scn: Scenario, k: float) -> Scenario:
    """``scn`` with its actuator ``k`` times as large (dead band, viscous loss, lag); 0: none."""
    d = scn.disturbances
    fr = d.friction.model_copy(update={"coulomb_rad_s": k * d.friction.coulomb_rad_s,
                                       "viscous_ratio": min(k * d.friction.viscous_ratio, 0.9),
                                       "enabled": k > 0})
    cb = d.cable_elasticity.model_copy(update={
        "time_constant_s": max(k, 1e-3) * d.cable_elasticity.time_constant_s, "enabled": k > 0})
    return scn.model_copy(update={"disturbances": d.model_copy(
        update={"friction": fr, "cable_elasticity": cb})})


def replay(cfg: LapctlConfig, scn: Scenario, U: np.ndarray, seed: int, model: ActuatorModel,
           every: int = 100) -> dict[str, Any]:
    """``U`` (K, n) through the plant; the model learns from the adapter's view. Returns the
    per-cycle true and predicted executed velocity and the parameters every ``every`` cycles."""
    plant = SimPlant(cfg, scn.model_copy(update={"duration_s": U.shape[0] * 0.01 + 1.0}), seed)
    oracle = oracle_actuator(plant, cfg)
    dt = 1.0 / cfg.loop.rate_hz
    prev = np.zeros(plant.n)
    true_m, pred_m, state, q = (np.zeros_like(U) for _ in range(4))
    hist: list[dict[str, Any]] = []
    for k, u in enumerate(U):
        obs = plant.observe()
        model.update(obs.q_rad, obs.qd_rad_s, prev, dt)
        q[k], state[k] = obs.q_rad, model.state
        true_m[k] = oracle.predict(u[None, :])[0][0]
        pred_m[k] = model.predict(u[None, :])[0][0]
        plant.step(u, dt)
        prev = u
        if k % every == every - 1:
            p = model.params
            hist.append({"t_s": (k + 1) * dt, "gain": p.gain.tolist(), "tau_s": p.tau_s.tolist(),
                         "dead_band_rad_s": p.dead_band_rad_s.tolist(),
                         "confidence": model.confidence.tolist()})
    measured = np.zeros_like(U)
    measured[:-1] = np.diff(q, axis=0) / dt  # the executed mean velocity the encoders saw
    return {"true": true_m, "pred": pred_m, "u": U, "hist": hist, "state": state,
            "measured": measured,
            "truth": true_actuator_params(plant.dist, plant.n, dt)}


def explained(run: dict[str, Any], start: int = 0) -> tuple[float, list[float]]:
    """Share of the true actuator residual explained on active cycles: all joints, per joint."""
    u, t, p = run["u"][start:], run["true"][start:], run["pred"][start:]
    act = np.any(u != 0.0, axis=1)
    r, rh = (t - u)[act], (p - u)[act]
    per = [float(1.0 - np.sum((r[:, j] - rh[:, j]) ** 2) / max(np.sum(r[:, j] ** 2), 1e-300))
           for j in range(u.shape[1])]
    return float(1.0 - np.sum((r - rh) ** 2) / np.sum(r**2)), per


def errors(run: dict[str, Any]) -> dict[str, Any]:
    """Final parameter errors per joint against the truth."""
    tr, h = run["truth"], run["hist"][-1]
    return {"gain_rel": (np.abs(np.array(h["gain"]) - tr.gain) / tr.gain).tolist(),
            "dead_band_mrad_s": (1e3 * (np.array(h["dead_band_rad_s"]) - tr.dead_band_rad_s)).tolist(),
            "tau_ms": (1e3 * (np.array(h["tau_s"]) - tr.tau_s)).tolist(),
            "confidence": h["confidence"]}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", required=True, type=Path)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--quick", action="store_true", help="sweep 0, 1, 3 only")
    args = ap.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    threadpool_limits(1)
    scn = load_scenario("paper-sim")
    cfg = load_scenario_config(scn)
    dt = 1.0 / cfg.loop.rate_hz
    res: dict[str, Any] = {"load_before": os.getloadavg()[0], "seed": args.seed}

    # 1. paper-sim's closed-loop commands, from nothing and after a calibration run.
    U_cl = run_closed_loop(cfg, scn, "visionsafe", args.seed).qd_rad_s
    res["closed_loop_active_share"] = float(np.mean(np.any(U_cl != 0.0, axis=1)))
    scratch = ActuatorModel.from_config(cfg)
    run0 = replay(cfg, scn, U_cl, args.seed, scratch)
    cal_model = ActuatorModel.from_config(cfg.model_copy(update={"actuator": cfg.actuator.model_copy(
        update={"gp_kernel": "none"})}))
    U_cal = excitation(cfg.robot.n_joints, 30.0, dt, 0.1, np.random.default_rng(100 + args.seed))
    cal = replay(cfg, scn, U_cal, args.seed + 1000, cal_model)
    warm = ActuatorModel.from_config(cfg)
    warm.restore(cal_model.snapshot())
    run1 = replay(cfg, scn, U_cl, args.seed, warm)
    res["paper_sim"] = {
        "from_nothing": {"explained": explained(run0)[0], "explained_per_joint": explained(run0)[1],
                         "explained_after_10s": explained(run0, 1000)[0], "final": errors(run0)},
        "after_calibration": {"explained": explained(run1)[0],
                              "explained_per_joint": explained(run1)[1], "final": errors(run1),
                              "calibration": errors(cal)},
        "history_from_nothing": run0["hist"], "history_after_calibration": run1["hist"],
    }

    # 2. The GP's kernel and values on the calibration run's residuals, as the GP sees them
    # online: inputs (command, the model's lag state), target the encoders' mean velocity over
    # the step minus the physical model's (every 20th cycle after the first 10 s; the last is
    # left out: no next position).
    Zs, ys = [], []
    sl = slice(1000, -1, 20)
    for j in range(cfg.robot.n_joints):
        Zs.append(np.stack([cal["u"][sl, j], cal["state"][sl, j]], axis=1))
        ys.append(cal["measured"][sl, j] - cal["pred"][sl, j])
    fit = fit_actuator_gp(Zs, ys)
    res["gp_fit"] = {"kernel": fit.kernel, "signal_variance": fit.signal_variance,
                     "length_scales_rad_s": list(fit.length_scales_rad_s),
                     "noise_variance": fit.noise_variance, "lml": fit.lml}

    # 3. Cost per cycle: a calibrated model fed visionsafe's closed-loop commands, both paths.
    res["cost"] = actuator_cost(cfg, U_cl.shape[0] - 120, commands=U_cl, seed=args.seed)

    # 4. The 0-3x sweep of the actuator's size.
    sweep = []
    for k in ((0.0, 1.0, 3.0) if args.quick else (0.0, 0.5, 1.0, 2.0, 3.0)):
        s = scaled(scn, k)
        U = run_closed_loop(cfg, s, "visionsafe", args.seed).qd_rad_s
        m = ActuatorModel.from_config(cfg)
        run = replay(cfg, s, U, args.seed, m)
        r = (run["true"] - run["u"])[np.any(run["u"] != 0, axis=1)]
        sweep.append({"scale": k, "explained": explained(run)[0] if k > 0 else None,
                      "explained_after_10s": explained(run, 1000)[0] if k > 0 else None,
                      "true_residual_rms_rad_s": float(np.sqrt(np.mean(r**2))),
                      "model_error_rms_rad_s": float(np.sqrt(np.mean(
                          (run["pred"] - run["true"])[np.any(run["u"] != 0, axis=1)] ** 2))),
                      "final": errors(run)})
        print(f"scale {k}: {sweep[-1]['explained']}", flush=True)
    res["sweep"] = sweep
    res["load_after"] = os.getloadavg()[0]
    (args.out / "actuator.json").write_text(json.dumps(res, indent=1))
    plot(res, args.out / "identification.png")
    print(json.dumps({k: res[k] for k in ("cost", "gp_fit")}, indent=1))
    print(json.dumps({k: {kk: vv for kk, vv in v.items() if "history" not in kk and kk != "final"}
                      if isinstance(v, dict) else v for k, v in res["paper_sim"].items()
                      if "history" not in k}, indent=1))
    return 0


def plot(res: dict[str, Any], path: Path) -> None:
    """Gain, dead band and lag per joint over time, from nothing and after a calibration."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(3, 2, figsize=(11, 8), sharex=True)
    truth = {"gain": 0.9, "dead_band_rad_s": 0.005, "tau_s": 0.05}
    for col, key in enumerate(("history_from_nothing", "history_after_calibration")):
        h = res["paper_sim"][key]
        t = [e["t_s"] for e in h]
        for row, (name, scale, unit) in enumerate((("gain", 1.0, "-"),
                                                   ("dead_band_rad_s", 1e3, "mrad/s"),
                                                   ("tau_s", 1e3, "ms"))):
            ax = axes[row, col]
            vals = np.array([e[name] for e in h]) * scale
            for j in range(vals.shape[1]):
                ax.plot(t, vals[:, j], lw=1, label=f"joint {j}")
            ax.axhline(truth[name] * scale, color="k", ls="--", lw=1, label="true")
            ax.set_ylabel(f"{name.split('_rad')[0].replace('_s', '')} [{unit}]")
            if row == 0:
                ax.set_title(key.replace("history_", "").replace("_", " "))
    axes[0, 0].legend(fontsize=7, ncol=4)
    for ax in axes[-1]:
        ax.set_xlabel("t [s] (paper-sim, visionsafe's closed-loop commands)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


if __name__ == "__main__":
    raise SystemExit(main())
