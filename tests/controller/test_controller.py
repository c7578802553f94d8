"""The controller cycle in closed loop with a kinematic plant (the nominal arm)."""

from __future__ import annotations

import numpy as np
import pytest

from lapctl.camera import EyeInHand
from lapctl.config import LapctlConfig
from lapctl.controller import Controller, CycleStatus, Keypoint, KeypointFrame
from lapctl.exceptions import ConfigError
from lapctl.kinematics.rcm import RcmModel
from tests.vpc.problems import default_cfg, no_trocar_cfg

DT = 0.01


def run_loop(
    strategy: str,
    tip_vel_cam_m_s: tuple[float, float, float],
    duration_s: float = 6.0,
    move_s: float = 4.0,
    frame_every: int = 3,
    start_cam_m: tuple[float, float, float] = (0.0, 0.0, 0.08),
    jitter_m: float = 0.0,
    cfg: LapctlConfig | None = None,
) -> dict[str, object]:
    """Closed loop: a tip moving at a constant velocity (camera axes at the start) for
    ``move_s``, plus a 1.5 Hz circular jitter of radius ``jitter_m``; returns radii [px],
    commands, outputs."""
    cfg = cfg or default_cfg()
    eye = EyeInHand.from_config(cfg)
    ctl = Controller(cfg, strategy=strategy)
    q = np.array(cfg.robot.q_home_rad)
    T = eye.camera_pose(q)
    p0 = T[:3, :3] @ np.array(start_cam_m) + T[:3, 3]
    v = T[:3, :3] @ np.array(tip_vel_cam_m_s)
    c = np.array(cfg.fov_center_px)
    radii, cmds, outs, q_path = [], [], [], []
    for k in range(int(duration_s / DT)):
        t = k * DT
        now = round(t * 1e9)
        tip = p0 + v * min(t, move_s)
        if jitter_m:
            w = 2 * np.pi * 1.5 * t
            tip = tip + T[:3, :3] @ np.array([np.cos(w) - 1.0, np.sin(w), 0.0]) * jitter_m
        s, d = eye.project_base_point(q, tip)
        radii.append(float(np.hypot(*(s - c))))
        if k % frame_every == 0:
            ctl.on_keypoints(KeypointFrame(now, (Keypoint("tool1", s[0], s[1], d),)), now)
        q_path.append(q.copy())
        out = ctl.step(q, now)
        ctl.note_applied(out.qd, now)
        cmds.append(out.qd.copy())
        outs.append(out)
        q = q + out.qd * DT
    return {"r": np.array(radii), "qd": np.array(cmds), "out": outs, "cfg": cfg, "q": q,
            "q_path": q_path}


def test_point_inside_comfort_disk_gives_exactly_zero() -> None:
    for strategy in ["visionsafe", "visionsafe_enhanced"]:
        res = run_loop(strategy, (0.0, 0.0, 0.0), duration_s=1.0, start_cam_m=(0.006, -0.004, 0.08))
        qd = res["qd"]
        assert isinstance(qd, np.ndarray)
        assert np.array_equal(qd, np.zeros_like(qd)), strategy
        statuses = {o.status for o in res["out"]}  # type: ignore[attr-defined]
        assert statuses <= {CycleStatus.INACTIVE, CycleStatus.VIEW_LOST}
        assert CycleStatus.INACTIVE in statuses


def test_barrier_presets_keep_an_escaping_instrument_in_view() -> None:
    # 20 mm/s sideways at 80 mm depth: about 260 px/s, out of the 420 px FoV within 2 s.
    # Without a trocar (the barrier alone; the RCM's own test is below).
    cfg = no_trocar_cfg()
    radius = cfg.fov.radius_px
    classical = run_loop("classical", (0.02, 0.008, 0.0), cfg=cfg)
    assert float(np.mean(classical["r"] <= radius)) < 0.5  # type: ignore[operator]
    assert float(np.max(classical["r"])) > 2 * radius  # type: ignore[arg-type]
    for strategy in ["visionsafe", "visionsafe_enhanced"]:
        res = run_loop(strategy, (0.02, 0.008, 0.0), cfg=cfg)
        r = res["r"]
        assert float(np.max(r)) < radius, strategy  # type: ignore[arg-type]
        # The dead band: the camera lets the point approach the comfort radius before it moves.
        assert float(np.max(r)) > 0.9 * default_cfg().fov.comfort_radius_px  # type: ignore[arg-type]


def test_software_rcm_keeps_the_shaft_in_the_trocar_while_following() -> None:
    # The same escape with the default software RCM: the camera may only pivot about the
    # trocar 0.10 m behind the lens, which is slower (the whole arm moves), so the barrier's
    # slack lets the point graze the edge; the shaft stays in the port all along.
    cfg = default_cfg()
    assert cfg.robot.rcm == "software" and cfg.robot.trocar is not None
    tol = cfg.robot.trocar.lateral_tolerance_m
    radius = cfg.fov.radius_px
    free = run_loop("visionsafe", (0.02, 0.008, 0.0), cfg=no_trocar_cfg())
    res = run_loop("visionsafe", (0.02, 0.008, 0.0), cfg=cfg)
    model = RcmModel.from_config(cfg)
    e_free = max(float(np.linalg.norm(model.error(q)[0])) for q in free["q_path"])  # type: ignore[attr-defined]
    e_rcm = max(float(np.linalg.norm(model.error(q)[0])) for q in res["q_path"])  # type: ignore[attr-defined]
    assert e_free > 10 * tol  # without the rows the shaft levers the port by millimetres
    assert e_rcm <= tol * 1.02  # with them it stays in the tolerance (+ second-order gap)
    assert float(np.max(res["r"])) < 1.02 * radius  # type: ignore[arg-type]
    outs = [o for o in res["out"] if o.status == CycleStatus.OK]  # type: ignore[attr-defined]
    assert outs and all(o.rcm_gap_m < 1e-6 for o in outs)
    assert all(abs(o.rcm_error_m - float(np.linalg.norm(model.error(q)[0]))) < 1e-12
               for o, q in zip(res["out"], res["q_path"], strict=True))  # type: ignore[arg-type]


def test_fully_tracking_follows_every_twitch_visionsafe_does_not() -> None:
    # Suturing-like jitter (5 mm circles) inside the comfort disk.
    ft = run_loop("fully_tracking", (0.0, 0.0, 0.0), duration_s=3.0, jitter_m=0.005)
    vs = run_loop("visionsafe", (0.0, 0.0, 0.0), duration_s=3.0, jitter_m=0.005)
    # The 5 mm circle spans 131 px; fully tracking follows (lagging behind the filter),
    # visionsafe leaves it alone.
    assert float(np.max(ft["r"])) < 0.9 * float(np.max(vs["r"]))  # type: ignore[arg-type]
    assert float(np.max(vs["r"])) > 125.0  # type: ignore[arg-type]
    assert float(np.sum(ft["qd"] ** 2)) > 0.1  # type: ignore[operator]
    assert float(np.sum(np.abs(vs["qd"]))) == 0.0  # type: ignore[arg-type]


def test_infeasible_escape_uses_slack_reports_it_and_stays_in_limits() -> None:
    # 1 m/s: ~13000 px/s, beyond what the joint velocity limits can follow.
    res = run_loop("visionsafe_enhanced", (1.0, 0.0, 0.0), duration_s=0.5, move_s=0.5,
                   start_cam_m=(0.02, 0.0, 0.08))
    outs = res["out"]
    cfg = res["cfg"]
    qd_max = np.array(cfg.robot.qd_max_rad_s)  # type: ignore[attr-defined]
    assert any(o.slack_used for o in outs)  # type: ignore[attr-defined]
    for o in outs:  # type: ignore[attr-defined]
        assert np.all(np.isfinite(o.qd))
        assert np.all(np.abs(o.qd) <= qd_max + 1e-12)
    # (A solve over its time budget on this shared VM would give a zero command, not a raise.)
    for o in outs:  # type: ignore[attr-defined]
        if o.status == CycleStatus.SOLVE_FAILED:
            assert o.error and not np.any(o.qd)


def test_view_lost_and_bad_state_give_zero() -> None:
    cfg = default_cfg()
    ctl = Controller(cfg)
    q = np.array(cfg.robot.q_home_rad)
    out = ctl.step(q, 0)
    assert out.status == CycleStatus.VIEW_LOST and not np.any(out.qd)
    bad = q.copy()
    bad[2] = np.nan
    out = ctl.step(bad, 10_000_000)
    assert out.status == CycleStatus.NO_STATE and np.all(out.qd == 0.0)
    out = ctl.step(q[:3], 20_000_000)
    assert out.status == CycleStatus.NO_STATE


def test_keypoints_stop_then_view_lost_after_timeout() -> None:
    cfg = default_cfg()
    ctl = Controller(cfg, strategy="fully_tracking")
    q = np.array(cfg.robot.q_home_rad)
    ctl.on_keypoints(KeypointFrame(0, (Keypoint("tool1", 900.0, 512.0, 0.08),)), 0)
    assert ctl.step(q, 0).status == CycleStatus.OK
    timeout_ns = int(cfg.watchdog.keypoint_timeout_s * 1e9)
    assert ctl.step(q, timeout_ns - 10_000_000).status == CycleStatus.OK  # coasting on the filter
    out = ctl.step(q, timeout_ns + 10_000_000)
    assert out.status == CycleStatus.VIEW_LOST and not np.any(out.qd)


def test_stale_and_out_of_order_frames_are_dropped_and_counted() -> None:
    cfg = default_cfg()
    ctl = Controller(cfg)
    now = 10**9
    ctl.on_keypoints(KeypointFrame(now - 10**9, (Keypoint("tool1", 700.0, 512.0),)), now)
    assert ctl.counters["frames_stale"] == 1
    ctl.on_keypoints(KeypointFrame(now, (Keypoint("tool1", 700.0, 512.0),)), now)
    ctl.on_keypoints(KeypointFrame(now - 1000, (Keypoint("tool1", 700.0, 512.0),)), now)
    assert ctl.counters["frames_out_of_order"] == 1
    ctl.on_keypoints(KeypointFrame(now + 1000, (Keypoint("other", 700.0, 512.0),)), now)
    assert ctl.counters["frames_without_point"] == 1


def test_an_exception_inside_the_cycle_gives_zero_velocity() -> None:
    cfg = default_cfg()
    ctl = Controller(cfg, strategy="fully_tracking")
    q = np.array(cfg.robot.q_home_rad)

    def boom(qp: object) -> object:
        raise RuntimeError("injected")

    ctl.ws.solve = boom  # type: ignore[method-assign]
    ctl.on_keypoints(KeypointFrame(0, (Keypoint("tool1", 900.0, 512.0, 0.08),)), 0)
    out = ctl.step(q, 0)
    # An exception is the controller's own error, not a solver's verdict: its cause is kept.
    assert out.status == CycleStatus.INTERNAL_ERROR
    assert out.error == "RuntimeError: injected" and np.all(out.qd == 0.0)
    assert ctl.counters["internal_errors"] == 1 and ctl.counters["solve_failed"] == 0


def test_unknown_strategy_is_a_config_error() -> None:
    ctl = Controller(default_cfg())
    with pytest.raises(ConfigError, match="known"):
        ctl.set_strategy("fastest")
    ctl.set_strategy("classical")
    assert ctl.strategy == "classical"


def test_horizon_prediction_matches_a_rollout_of_the_plan() -> None:
    cfg = default_cfg()
    ctl = Controller(cfg, strategy="fully_tracking")
    q = np.array(cfg.robot.q_home_rad)
    ctl.on_keypoints(KeypointFrame(0, (Keypoint("tool1", 900.0, 560.0, 0.08),)), 0)
    out = ctl.step(q, 0)
    assert out.status == CycleStatus.OK and out.s_horizon_px is not None
    p = ctl.params
    U = ctl.planner.U.reshape(p.Nc, p.n)
    s = (np.array(out.s_px) - ctl.c_px) / ctl.f
    for i in range(p.Np):
        s = s + p.dt_s * (ctl.est.J_last @ U[min(i, p.Nc - 1)] + ctl.est.kf.s_dot)
    np.testing.assert_allclose(out.s_horizon_px, ctl.c_px + ctl.f * s, atol=1e-9)
    # The plan moves the point toward the centre.
    c = np.array(cfg.fov_center_px)
    assert np.linalg.norm(np.array(out.s_horizon_px) - c) < np.linalg.norm(np.array(out.s_px) - c)


def _one_active_step(ctl: Controller) -> object:
    q = np.array(ctl.cfg.robot.q_home_rad)
    # Outside the comfort disk, inside the FoV: the dead-band presets are active.
    ctl.on_keypoints(KeypointFrame(0, (Keypoint("tool1", 1000.0, 512.0, 0.08),)), 0)
    return ctl.step(q, 0)


def test_oracle_of_zeros_is_visionsafe_and_its_mean_enters_the_prediction() -> None:
    # Without a trocar: the software RCM couples the joints, and from rest the first step sits
    # on the acceleration bounds, so "less camera motion" would not show in |qd|^2.
    from lapctl.eval.runner import lockstep_config

    cfg = lockstep_config(no_trocar_cfg())  # no wall-clock solve budget: load must not matter
    vs = _one_active_step(Controller(cfg, strategy="visionsafe"))
    calls: list[tuple[np.ndarray, np.ndarray, float]] = []

    def zeros(J: np.ndarray, U: np.ndarray, dt: float) -> np.ndarray:
        calls.append((J, U, dt))
        return np.zeros((U.shape[0], 2))

    zo = _one_active_step(Controller(cfg, strategy="visionsafe", residual_oracle=zeros))
    assert vs.status == zo.status == CycleStatus.OK  # type: ignore[attr-defined]
    np.testing.assert_allclose(zo.qd, vs.qd, atol=1e-9)  # type: ignore[attr-defined]
    J, U, dt = calls[0]
    assert J.shape == (2, cfg.robot.n_joints) and U.shape == (cfg.controller.horizon_np, 6)
    assert dt == cfg.controller.prediction_step_s
    assert zo.sigma_s_px == 0.0  # type: ignore[attr-defined]

    # A constant residual toward the FoV centre (-u): the plan needs less camera motion, and
    # the one-step prediction carries the residual.
    mu = np.array([-0.3, 0.0])
    ctl = Controller(cfg, strategy="visionsafe",
                     residual_oracle=lambda J, U, dt: np.tile(mu, (U.shape[0], 1)))
    out = _one_active_step(ctl)
    s0 = (np.array(out.s_px) - ctl.c_px) / ctl.f  # type: ignore[attr-defined]
    s1 = s0 + ctl.params.loop_dt_s * (ctl.est.J_last @ out.qd + ctl.est.kf.s_dot + mu)  # type: ignore[attr-defined]
    np.testing.assert_allclose(out.s_next_px, ctl.c_px + ctl.f * s1, atol=1e-9)  # type: ignore[attr-defined]
    assert np.sum(out.qd**2) < np.sum(vs.qd**2)  # type: ignore[attr-defined]


def test_plan_is_the_rollout_of_the_plan_at_every_step_with_its_sigma() -> None:
    # The view draws CycleOutput.plan_px: every point must be the rollout of the planned inputs
    # (EQpred), computed here independently step by step; plan_sigma_px[1] is sigma_s.
    cfg = default_cfg()
    ctl = Controller(cfg, strategy="visionsafe_enhanced")
    q = np.array(cfg.robot.q_home_rad)
    ctl.on_keypoints(KeypointFrame(0, (Keypoint("tool1", 1250.0, 760.0, 0.08),)), 0)
    out = ctl.step(q, 0)
    assert out.status == CycleStatus.OK
    assert out.plan_px is not None and out.plan_sigma_px is not None
    p = ctl.params
    assert out.plan_px.shape == (p.Np + 1, 2) and out.plan_sigma_px.shape == (p.Np + 1,)
    U = ctl.planner.U.reshape(p.Nc, p.n)
    mu = ctl.planner.mu_prev
    s = (np.array(out.s_px) - ctl.c_px) / ctl.f
    np.testing.assert_allclose(out.plan_px[0], out.s_px, atol=1e-9)
    for i in range(p.Np):
        s = s + p.dt_s * (ctl.est.J_last @ U[min(i, p.Nc - 1)] + ctl.est.kf.s_dot + mu[i])
        np.testing.assert_allclose(out.plan_px[i + 1], ctl.c_px + ctl.f * s, atol=1e-8)
    np.testing.assert_allclose(out.plan_px[-1], out.s_horizon_px, atol=1e-12)
    assert out.plan_sigma_px[1] == pytest.approx(out.sigma_s_px)
    assert np.all(np.diff(out.plan_sigma_px) >= -1e-12)  # the tube widens along the horizon


def test_inactive_plan_is_the_free_motion() -> None:
    res = run_loop("visionsafe_enhanced", (0.0, 0.0, 0.0), duration_s=0.3,
                   start_cam_m=(0.006, -0.004, 0.08))
    outs = [o for o in res["out"] if o.status == CycleStatus.INACTIVE]  # type: ignore[attr-defined]
    assert outs and all(o.plan_px is not None and not o.cbf_active for o in outs)
    o = outs[-1]
    np.testing.assert_allclose(o.plan_px[0], o.s_px, atol=1e-9)
    np.testing.assert_allclose(o.plan_px[-1], o.s_horizon_px, atol=1e-9)


def test_cbf_active_flags_a_binding_barrier_row() -> None:
    from lapctl.vpc.plan import rows_active
    from lapctl.vpc.problem import QP

    z = np.zeros(2)
    qp = QP(P=np.eye(2), c=z, A=np.array([[1.0, 0.0], [0.0, 1.0]]), l=np.array([-np.inf, -1.0]),
            u=np.array([1.0, 1.0]), lb=z - 9, ub=z + 9, S0=np.zeros((1, 2)),
            Gamma=np.zeros((2, 2)), rows={"cbf": slice(0, 1)})
    assert rows_active(qp, np.array([1.0, 0.0]), "cbf")
    assert not rows_active(qp, np.array([0.5, 1.0]), "cbf")  # row 1 binds but is not a CBF row
    assert not rows_active(qp, np.array([0.5, 0.0]), "chance")
    # In closed loop: an instrument escaping fast makes the barrier bind; classical has none.
    esc = run_loop("visionsafe_enhanced", (1.0, 0.0, 0.0), duration_s=0.5, move_s=0.5,
                   start_cam_m=(0.02, 0.0, 0.08))
    assert any(o.cbf_active for o in esc["out"])  # type: ignore[attr-defined]
    cl = run_loop("classical", (0.02, 0.0, 0.0), duration_s=0.5)
    assert not any(o.cbf_active for o in cl["out"])  # type: ignore[attr-defined]


def test_classical_centres_its_target_then_holds_exactly_still() -> None:
    # A still tip 250 px off centre is the target Classical latches (no target given).
    res = run_loop("classical", (0.0, 0.0, 0.0), duration_s=4.0, start_cam_m=(0.019, 0.0, 0.08))
    qd, r = res["qd"], res["r"]
    assert isinstance(qd, np.ndarray) and isinstance(r, np.ndarray)
    assert r[0] > 240.0 and np.sum(qd[:50] ** 2) > 0.0  # it moves toward the target
    tol = default_cfg().controller.target_tolerance_px
    hold = int(np.argmax([o.status == CycleStatus.INACTIVE for o in res["out"]]))  # type: ignore[attr-defined]
    assert 0 < hold < 300
    assert r[hold] <= tol + 1.0  # held once within the tolerance (1 px: the latched estimate)
    assert not np.any(qd[hold:])  # and from then on commands exactly nothing


class _Delayed:
    """A QP workspace around ``inner`` that first either sleeps ``sleep_s`` (the thread is off
    the CPU, as when preempted by other processes) or burns ``burn_s`` of this thread's CPU
    time (a solver that really works that long)."""

    def __init__(self, inner: object, sleep_s: float = 0.0, burn_s: float = 0.0) -> None:
        self.inner, self.sleep_s, self.burn_s = inner, sleep_s, burn_s

    def solve(self, qp: object) -> object:
        import time

        t0 = time.perf_counter_ns()
        if self.sleep_s:
            time.sleep(self.sleep_s)
        end = time.thread_time_ns() + int(self.burn_s * 1e9)
        while time.thread_time_ns() < end:
            pass
        sol = self.inner.solve(qp)  # type: ignore[attr-defined]
        # As if the native call itself had taken that long (its wall time, ``solve_us``).
        sol.extras["solve_us"] = (time.perf_counter_ns() - t0) / 1e3
        return sol

    def reset(self) -> None:
        self.inner.reset()  # type: ignore[attr-defined]


def test_solve_budget_judges_the_solvers_cpu_time_not_the_wall_time() -> None:
    # The 4 ms budget of configs/default.toml. A solve whose thread is off the CPU for 20 ms
    # (preempted) is not a solver failure; one that spends 6 ms of CPU time is.
    base = no_trocar_cfg()
    cfg = base.model_copy(update={"controller": base.controller.model_copy(
        update={"max_solve_time_s": 0.004})})
    budget_us = cfg.controller.max_solve_time_s * 1e6

    ctl = Controller(cfg, strategy="visionsafe")
    ctl.ws = _Delayed(ctl.ws, sleep_s=0.020)  # type: ignore[assignment]
    out = _one_active_step(ctl)
    assert out.status == CycleStatus.OK, out.error  # type: ignore[attr-defined]
    assert out.solve_us >= 20_000 and out.stage_us["solve"] >= 20_000  # type: ignore[attr-defined]
    assert out.solve_cpu_us == out.stage_us["solve_cpu"] < budget_us  # type: ignore[attr-defined]
    assert np.any(out.qd)  # type: ignore[attr-defined]

    ctl = Controller(cfg, strategy="visionsafe")
    ctl.ws = _Delayed(ctl.ws, burn_s=0.006)  # type: ignore[assignment]
    out = _one_active_step(ctl)
    assert out.status == CycleStatus.SOLVE_FAILED  # type: ignore[attr-defined]
    assert out.error == "solve over budget"  # type: ignore[attr-defined]
    assert out.solve_cpu_us >= 6_000 > budget_us  # type: ignore[attr-defined]
    assert not np.any(out.qd)  # type: ignore[attr-defined]
    assert ctl.counters["solve_failed"] == 1

    # The rule itself, and a replay's recorded verdict replacing it.
    assert not ctl.over_budget(budget_us) and ctl.over_budget(budget_us + 1.0)
    ctl.budget_verdict = lambda _us: True
    assert ctl.over_budget(0.0)
