"""The actuator model (issue 27) against independent truth: the simulator's own actuator.

The truth is the real :class:`SimPlant` (friction_velocity's dead band and viscous loss, the cable
lag integrated in 1 ms substeps, process noise) and its noise-free lag state; the model sees only
what an adapter reports (command, measured q and qd).
"""

from __future__ import annotations

import numpy as np
import pytest

from lapctl.config.models import LapctlConfig
from lapctl.eval.actuator_oracle import oracle_actuator, true_actuator_params
from lapctl.exceptions import LapctlError
from lapctl.gp.actuator import (
    ActuatorModel,
    ActuatorParams,
    KnownActuator,
    excitation,
    forward,
    image_variance,
    lag_maps,
    static_inverse,
    static_map,
)
from lapctl.sim.plant import SimPlant, friction_velocity, friction_velocity_inverse
from lapctl.sim.scenario import Scenario, load_scenario, load_scenario_config

DT = 0.01


def _scenario(**disturbances: dict[str, object]) -> tuple[LapctlConfig, Scenario]:
    scn = load_scenario("paper-sim")
    cfg = load_scenario_config(scn)
    d = scn.disturbances
    upd = {k: getattr(d, k).model_copy(update=v) for k, v in disturbances.items()}
    scn = scn.model_copy(update={"duration_s": 200.0,
                                 "disturbances": d.model_copy(update=upd)})
    return cfg, scn


def closed_loop_like(n: int, duration_s: float, rng: np.random.Generator) -> np.ndarray:
    """Commands as a camera holder's controller gives them: smooth minimum-jerk moves of a few
    joints at once (0.3-1.5 s, peaks 8-100 mrad/s log-uniform), rests between (zero). Sized on
    visionsafe's commands in closed loop on paper-sim and paper-experiment (median |u| 6-25
    mrad/s and 90th percentile 30-60 mrad/s while moving, active 40-57% of the cycles)."""
    K = int(duration_s / DT)
    U = np.zeros((K + int(1.5 / DT), n))
    k = int(rng.uniform(0.1, 0.5) / DT)
    while k < K:
        m = int(rng.uniform(0.3, 1.5) / DT)
        direction = rng.normal(size=n) * (rng.random(n) < 0.7)
        direction /= max(np.abs(direction).max(), 1e-9)
        peak = np.exp(rng.uniform(np.log(0.008), np.log(0.1)))
        t = np.linspace(0.0, 1.0, m)
        shape = 30.0 * t**2 * (1 - t) ** 2 / 1.875  # minimum-jerk velocity, peak 1
        U[k : k + m] += peak * shape[:, None] * direction[None, :]
        k += m + int(rng.uniform(0.0, 0.8) / DT)
    return U[:K]


def drive(cfg: LapctlConfig, scn: Scenario, U: np.ndarray, model: ActuatorModel,
          seed: int = 0) -> dict[str, np.ndarray]:
    """Run ``U`` through the real plant; the model learns from what the adapter reports. Per
    cycle: the true executed mean velocity (the oracle's exact one-step prediction), the model's
    one-step prediction before the step, and the command."""
    plant = SimPlant(cfg, scn, seed)
    oracle = oracle_actuator(plant, cfg)
    prev = np.zeros(plant.n)
    true_m, pred_m = np.zeros_like(U), np.zeros_like(U)
    for k, u in enumerate(U):
        obs = plant.observe()
        model.update(obs.q_rad, obs.qd_rad_s, prev, DT)
        true_m[k] = oracle.predict(u[None, :])[0][0]
        pred_m[k] = model.predict(u[None, :])[0][0]
        plant.step(u, DT)
        prev = u
    return {"true": true_m, "pred": pred_m, "u": U}


def explained(run: dict[str, np.ndarray], start: int = 0) -> float:
    """Share of the true actuator residual (executed minus commanded) the model explains on
    active cycles (any joint commanded) from cycle ``start`` on."""
    u, t, p = run["u"][start:], run["true"][start:], run["pred"][start:]
    active = np.any(u != 0.0, axis=1)
    r, rh = (t - u)[active], (p - u)[active]
    return float(1.0 - np.sum((r - rh) ** 2) / np.sum(r**2))


@pytest.fixture(scope="module")
def paper_plant() -> tuple[LapctlConfig, Scenario]:
    return _scenario()


@pytest.fixture(scope="module")
def excited(paper_plant: tuple[LapctlConfig, Scenario]) -> tuple[ActuatorModel, dict[str, np.ndarray]]:
    cfg, scn = paper_plant
    model = ActuatorModel.from_config(cfg)
    U = excitation(6, 40.0, DT, 0.1, np.random.default_rng(1))
    return model, drive(cfg, scn, U, model)


# ----------------------------------------------------------------------------- the structure


def test_static_inverse_is_exact_and_matches_the_plants_friction() -> None:
    v = np.array([-0.2, -0.01, -0.0006, 0.0006, 0.003, 0.25])
    u = friction_velocity_inverse(v, 0.005, 0.1)
    assert np.allclose(friction_velocity(u, 0.005, 0.1), v, atol=1e-15)
    assert friction_velocity_inverse(np.zeros(1), 0.005, 0.1)[0] == 0.0
    g, c = np.full(6, 0.9), np.full(6, 0.005)
    assert np.allclose(static_inverse(v, g, c, 0.0), u, atol=1e-15)
    assert np.allclose(static_map(static_inverse(v, g, c, 0.0005), g, c), v, atol=1e-15)
    # Below inverse_min the line through zero: small plans are not lifted over the band.
    tiny = np.full(6, 1e-5)
    assert np.all(np.abs(static_inverse(tiny, g, c, 0.0005)) < 0.005)


def test_closed_form_roll_equals_the_loop() -> None:
    rng = np.random.default_rng(0)
    p = ActuatorParams.from_physical(rng.uniform(0.0, 0.1, 6), rng.uniform(0.6, 1.1, 6),
                                     rng.uniform(0.0, 0.01, 6), DT)
    x0 = rng.normal(0.0, 0.02, 6)
    U = rng.normal(0.0, 0.03, (10, 6))
    M, X = forward(p, x0, U)
    h, H = lag_maps(p.a, 10)
    f = static_map(U.T, p.gain[:, None], p.dead_band_rad_s[:, None])
    assert np.allclose((h * x0[:, None] + (H @ f[:, :, None])[:, :, 0]).T, X[:-1], atol=1e-15)
    cfg, _ = _scenario()
    known = KnownActuator(p, cfg.actuator, cfg.robot, lambda: x0)
    Mk, var = known.predict(U)
    assert np.allclose(Mk, M, atol=1e-15) and np.all(var == 0.0)
    # A prediction step of 2 dt is two loop steps with the command held.
    M2, _ = known.predict(U[:5], dt_s=2 * DT)
    Mloop, _ = forward(p, x0, np.repeat(U[:5], 2, axis=0))
    assert np.allclose(M2, 0.5 * (Mloop[0::2] + Mloop[1::2]), atol=1e-14)


def test_image_variance_is_the_largest_eigenvalue() -> None:
    rng = np.random.default_rng(2)
    J = rng.normal(size=(2, 6))
    var = rng.uniform(0.0, 1e-4, (10, 6))
    ref = [np.linalg.eigvalsh(J @ np.diag(v) @ J.T)[-1] for v in var]
    assert np.allclose(image_variance(J, var), ref, rtol=1e-12)


# ----------------------------------------------------------------------------- the simulator's truth


def test_oracle_predicts_what_the_plant_executes() -> None:
    """The true parameters and state predict the plant's motor displacement per step exactly
    (no process noise; the plant integrates the lag in 1 ms substeps and splits them at frames)."""
    cfg, scn = _scenario(process_noise={"enabled": False})
    plant = SimPlant(cfg, scn, 0)
    oracle = oracle_actuator(plant, cfg)
    U = closed_loop_like(6, 2.0, np.random.default_rng(3))
    plant.step(np.full(6, 0.02), DT)  # start from a moving arm
    M, _ = oracle.predict(U)
    q = [plant.q_motor_rad]
    for u in U:
        plant.step(u, DT)
        q.append(plant.q_motor_rad)
    assert np.allclose(np.diff(np.array(q), axis=0) / DT, M, atol=1e-9)


def test_oracle_inverse_makes_the_plant_follow_the_plan() -> None:
    """forward(inverse(v)) == v on the real plant: the compensated command brings the lag state
    to the plan's next velocity, through the dead band, wherever the limits allow it."""
    cfg, scn = _scenario(process_noise={"enabled": False})
    plant = SimPlant(cfg, scn, 0)
    oracle = oracle_actuator(plant, cfg, cfg.actuator.model_copy(update={"inverse_min_rad_s": 0.0}))
    dqd = np.asarray(cfg.robot.qdd_max_rad_s2) * DT
    t = np.arange(300) * DT
    V = 0.03 * np.sin(2 * np.pi * 0.5 * t)[:, None] * np.linspace(0.3, 1.0, 6)[None, :]
    V[100:130] = 0.0008  # small planned velocities, inside the dead band
    prev = np.zeros(6)
    exact = 0
    for k in range(len(V) - 2):
        u = oracle.compensate(V[k : k + 2], prev)
        assert np.all(np.abs(u - prev) <= dqd + 1e-12)
        clamped = bool(np.any(np.abs(u - prev) >= dqd - 1e-12))
        plant.step(u, DT)
        prev = u
        if not clamped:
            assert np.allclose(plant.actuator_state(), V[k + 1], atol=1e-12), k
            exact += 1
    assert exact > 280  # only the jumps into and out of the small plateau hit the limit


def test_inverse_is_clamped_to_the_limits() -> None:
    cfg, scn = _scenario()
    plant = SimPlant(cfg, scn, 0)
    oracle = oracle_actuator(plant, cfg)
    robot = cfg.robot
    dqd = np.asarray(robot.qdd_max_rad_s2) * DT
    V = np.tile(np.array([0.25, -0.25, 0.1, 0.35, -0.05, 0.0]), (10, 1))  # a jump from rest
    U, M, _ = oracle.plan_commands(V, np.zeros(6))
    assert np.all(np.abs(U[0]) <= dqd + 1e-15)
    steps = np.diff(np.vstack([np.zeros(6), U]), axis=0)
    assert np.all(np.abs(steps) <= dqd + 1e-15)
    assert np.all(np.abs(U) <= np.asarray(robot.qd_max_rad_s) + 1e-15)
    # What the arm does with the clamped commands is what the model says it does.
    ref, _ = forward(oracle.params, plant.actuator_state(), U)
    assert np.allclose(M, ref, atol=1e-15)
    # The plan's own joint at zero stays at zero (no motion where none is planned).
    assert np.all(U[:, 5] == 0.0)
    # The correction itself is bounded: a 0.2 rad/s dead band is lifted by 0.1 rad/s at most.
    big = ActuatorParams.from_physical(np.zeros(6), np.ones(6), np.full(6, 0.2), DT)
    known = KnownActuator(big, cfg.actuator, robot, lambda: np.full(6, 0.01))
    V = np.full((10, 6), 0.01)
    u = known.compensate(V, np.full(6, 0.11))
    assert np.allclose(u, 0.01 + cfg.actuator.max_correction_rad_s, atol=1e-15)


# ----------------------------------------------------------------------------- learning


def test_without_data_the_model_is_the_identity() -> None:
    cfg, _ = _scenario()
    model = ActuatorModel.from_config(cfg)
    rng = np.random.default_rng(4)
    V = rng.normal(0.0, 0.05, (10, 6))
    M, var = model.predict(V)
    assert np.array_equal(M, V) and np.all(var == 0.0)
    assert np.array_equal(model.compensate(V, np.zeros(6)), V[0])
    U, M2, var2 = model.plan_commands(V, np.zeros(6))
    assert np.array_equal(U, V) and np.array_equal(M2, V) and np.all(var2 == 0.0)
    # A still arm teaches nothing: still the identity after many cycles.
    for _ in range(500):
        model.update(np.zeros(6), np.zeros(6), np.zeros(6), DT)
    assert np.all(model.confidence == 0.0)
    assert np.array_equal(model.predict(V)[0], V)


def test_bad_input_is_refused_and_changes_nothing() -> None:
    cfg, _ = _scenario()
    model = ActuatorModel.from_config(cfg)
    model.update(np.zeros(6), np.zeros(6), np.zeros(6), DT)
    x = model.state
    model.update(np.full(6, np.nan), np.zeros(6), np.zeros(6), DT)
    model.update(np.zeros(6), np.zeros(6), np.array([0.0, np.inf, 0, 0, 0, 0]), DT)
    model.update(np.zeros(5), np.zeros(6), np.zeros(6), DT)
    model.update(np.zeros(6), np.zeros(6), np.zeros(6), float("nan"))
    assert model.n_rejected == 4 and np.array_equal(model.state, x)
    with pytest.raises(LapctlError):
        model.predict(np.zeros((10, 5)))
    with pytest.raises(LapctlError):
        model.compensate(np.zeros((10, 6)), np.zeros(5))


def test_identifies_the_plants_actuator_from_excitation(
    excited: tuple[ActuatorModel, dict[str, np.ndarray]],
) -> None:
    """40 s of calibration excitation on the real plant (paper-sim's actuator: 5 mrad/s dead
    band, 10% viscous loss, 50 ms lag, 5 mrad/s velocity noise): every joint's parameters."""
    model, run = excited
    truth = true_actuator_params(_scenario()[1].disturbances, 6, DT)
    p = model.params
    assert np.all(model.confidence == 1.0)
    assert np.all(np.abs(p.gain - truth.gain) < 0.03), p.gain
    assert np.all(np.abs(p.tau_s - truth.tau_s) < 0.006), p.tau_s
    assert np.all(np.abs(p.dead_band_rad_s - truth.dead_band_rad_s) < 0.0012), p.dead_band_rad_s
    # The reported standard errors are of the size of the errors (not 10x off either way).
    err = np.abs(p.gain - truth.gain)
    assert np.median(err / model.parameter_std[:, 1]) < 3.0
    assert explained(run, start=1000) > 0.95


def test_identifies_from_closed_loop_like_commands(
    paper_plant: tuple[LapctlConfig, Scenario],
    excited: tuple[ActuatorModel, dict[str, np.ndarray]],
) -> None:
    """Smooth commands with rests, as the controller sends them: after a calibration run the
    model explains at least 80% of the true actuator residual on active cycles (issue 27's
    target) from the first cycle; from nothing it gets there after its first 20 s."""
    cfg, scn = paper_plant
    U = closed_loop_like(6, 60.0, np.random.default_rng(5))
    model = ActuatorModel.from_config(cfg)
    run = drive(cfg, scn, U, model)
    assert explained(run, start=2000) > 0.8, explained(run, start=2000)
    assert explained(run, start=2000) > explained(run)  # it learns as it goes
    p = model.params
    conf = model.confidence > 0.0
    assert conf.sum() >= 5
    assert np.all(np.abs(p.gain[conf] - 0.9) < 0.05), p.gain
    assert np.all(np.abs(p.dead_band_rad_s[conf] - 0.005) < 0.0015), p.dead_band_rad_s
    assert np.all(np.abs(p.tau_s[conf] - 0.05) < 0.01), p.tau_s
    warm = ActuatorModel.from_config(cfg)
    warm.restore(excited[0].snapshot())
    run_warm = drive(cfg, scn, U[:2000], warm, seed=1)
    assert explained(run_warm) > 0.9, explained(run_warm)


def test_a_perfect_actuator_stays_the_identity() -> None:
    """No friction, no lag (the sweep's 0x): the model must not invent a dead band or a lag."""
    cfg, scn = _scenario(friction={"enabled": False}, cable_elasticity={"enabled": False})
    model = ActuatorModel.from_config(cfg)
    run = drive(cfg, scn, excitation(6, 30.0, DT, 0.1, np.random.default_rng(6)), model)
    p = model.params
    assert np.all(np.abs(p.gain - 1.0) < 0.03)
    assert np.all(p.dead_band_rad_s < 0.001)
    assert np.all(p.tau_s < 0.006)
    err = run["pred"][1000:] - run["true"][1000:]
    # Left: the lag state filtered from 5 mrad/s of velocity noise (a 2-6 ms lag weighs it in).
    assert np.sqrt(np.mean(err**2)) < 0.0025


def test_learned_compensation_makes_the_plant_follow(
    paper_plant: tuple[LapctlConfig, Scenario],
    excited: tuple[ActuatorModel, dict[str, np.ndarray]],
) -> None:
    """With the learned model, the compensated command brings the true lag state close to the
    plan (the uncompensated plan leaves the dead band's and the gain's loss)."""
    cfg, scn = paper_plant
    model, _ = excited
    V = closed_loop_like(6, 8.0, np.random.default_rng(7))
    errs = {}
    for mode in ("plain", "compensated"):
        plant = SimPlant(cfg, scn.model_copy(update={"disturbances": scn.disturbances.model_copy(
            update={"process_noise": scn.disturbances.process_noise.model_copy(
                update={"enabled": False})})}), 0)
        prev = np.zeros(6)
        e = []
        for k in range(len(V) - 2):
            if mode == "plain":
                u = V[k]
            else:
                model._x = plant.actuator_state()  # the state from the plant: isolates the params
                u = model.compensate(V[k : k + 2], prev)
            plant.step(u, DT)
            prev = u
            e.append(plant.actuator_state() - V[k + 1])
        errs[mode] = float(np.sqrt(np.mean(np.square(e))))
    assert errs["compensated"] < 0.15 * errs["plain"], errs
