"""The simulated plant: determinism, nominal twin, disturbance models with numbers, the camera."""

from __future__ import annotations

import math

import numpy as np
import pytest

from lapctl.config import LapctlConfig
from lapctl.sim.plant import SimObservation, SimPlant, friction_velocity
from lapctl.sim.scenario import load_scenario, load_scenario_config
from tests.sim.helpers import make_scenario, still_tool

DT = 0.01


def _command(k: int, n: int) -> np.ndarray:
    """A smooth, varied joint velocity command [rad/s]."""
    return 0.05 * np.sin(0.7 * k * DT + np.arange(n)) * (1 + 0.3 * np.cos(0.13 * k))


def _run(plant: SimPlant, steps: int) -> list[SimObservation]:
    obs = []
    for k in range(steps):
        obs.append(plant.observe())
        plant.step(_command(k, plant.n), DT)
    return obs


def _flat(obs: list[SimObservation]) -> list[object]:
    out: list[object] = []
    for o in obs:
        kp = None if o.keypoints is None else (o.keypoints.frame_stamp_ns, o.keypoints.points)
        out.append((o.t_s, tuple(o.q_rad), tuple(o.qd_rad_s), kp, o.true_s_px, o.target))
    return out


@pytest.fixture(scope="module")
def paper_sim() -> tuple[LapctlConfig, object]:
    scn = load_scenario("paper-sim")
    return load_scenario_config(scn), scn


def test_same_seed_same_run(paper_sim) -> None:  # type: ignore[no-untyped-def]
    cfg, scn = paper_sim
    a = _run(SimPlant(cfg, scn, seed=3), 150)
    b = _run(SimPlant(cfg, scn, seed=3), 150)
    assert _flat(a) == _flat(b)
    c = _run(SimPlant(cfg, scn, seed=4), 150)
    assert _flat(a) != _flat(c)


def test_disturbances_off_equals_nominal_twin(cfg: LapctlConfig) -> None:
    off = make_scenario(duration_s=2.0)
    a = _run(SimPlant(cfg, off, seed=5), 120)
    on = make_scenario(
        disturbances={
            "dh_perturbation": {},
            "friction": {},
            "cable_elasticity": {},
            "payload": {},
            "process_noise": {},
            "image_noise": {},
            "latency": {},
            "dropouts": {},
        }
    )
    b = _run(SimPlant(cfg, on, seed=5, nominal=True), 120)
    assert _flat(a) == _flat(b)
    c = _run(SimPlant(cfg, on, seed=5, nominal=False), 120)
    assert _flat(a) != _flat(c)


def test_view_anchor_same_start_image_under_dh_error(cfg: LapctlConfig) -> None:
    scn = make_scenario(disturbances={"dh_perturbation": {"rel": 0.1}})
    true = SimPlant(cfg, scn, seed=0).observe()
    nom = SimPlant(cfg, scn, seed=0, nominal=True).observe()
    assert true.true_s_px == pytest.approx((640.0, 512.0), abs=1e-6)
    assert nom.true_s_px == pytest.approx((640.0, 512.0), abs=1e-6)
    assert true.true_depth_m == pytest.approx(0.08, abs=1e-9)
    # ... although the true camera is centimetres away from the nominal one.
    p_true = np.array(true.camera_position_m)
    p_nom = np.array(nom.camera_position_m)
    assert np.linalg.norm(p_true - p_nom) > 0.01


def test_switching_one_stream_off_keeps_the_others(cfg: LapctlConfig) -> None:
    noisy = {"image_noise": {"std_m": 0.001}, "process_noise": {"joint_velocity_std_rad_s": 0.01}}
    a = SimPlant(cfg, make_scenario(disturbances={**noisy, "dropouts": {"probability": 0.0}}), 7)
    b = SimPlant(cfg, make_scenario(disturbances=noisy), 7)
    ka, kb = _frames(a, 60), _frames(b, 60)
    assert [f[1] for f in ka] == [f[1] for f in kb]  # same noisy pixels
    assert a.q_motor_rad.tolist() == b.q_motor_rad.tolist()  # same process noise draws


def _frames(plant: SimPlant, steps: int) -> list[tuple[float, tuple]]:
    out = []
    for k in range(steps):
        o = plant.observe()
        if o.keypoints is not None:
            out.append((o.t_s, tuple((p.u_px, p.v_px) for p in o.keypoints.points)))
        plant.step(_command(k, plant.n), DT)
    return out


def test_cable_lag_first_order_numbers(cfg: LapctlConfig) -> None:
    tau = 0.05
    scn = make_scenario(disturbances={"cable_elasticity": {"time_constant_s": tau}})
    plant = SimPlant(cfg, scn, seed=0)
    v = np.array([0.2, -0.1, 0.05, 0.0, 0.1, -0.2])
    q0 = plant.q_motor_rad
    for _ in range(10):
        plant.step(v, DT)
    t = 0.1
    e = math.exp(-t / tau)
    np.testing.assert_allclose(plant.observe().qd_rad_s, v * (1 - e), rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(plant.q_motor_rad - q0, v * (t - tau * (1 - e)), rtol=1e-9, atol=1e-12)


def test_friction_numbers(cfg: LapctlConfig) -> None:
    c, ratio = 0.02, 0.25
    np.testing.assert_allclose(
        friction_velocity(np.array([0.1, -0.1, 0.01, -0.019, 0.0]), c, ratio),
        [0.06, -0.06, 0.0, 0.0, 0.0],
    )
    scn = make_scenario(disturbances={"friction": {"coulomb_rad_s": c, "viscous_ratio": ratio}})
    plant = SimPlant(cfg, scn, seed=0)
    q0 = plant.q_motor_rad
    v = np.array([0.1, -0.1, 0.01, 0.3, 0.0, -0.05])
    for _ in range(50):
        plant.step(v, DT)
    np.testing.assert_allclose(
        plant.q_motor_rad - q0, 0.5 * np.array([0.06, -0.06, 0.0, 0.21, 0.0, -0.0225]), atol=1e-12
    )


def test_process_noise_std(cfg: LapctlConfig) -> None:
    std = 0.01
    scn = make_scenario(disturbances={"process_noise": {"joint_velocity_std_rad_s": std}})
    plant = SimPlant(cfg, scn, seed=1)
    v = np.array([0.1, -0.1, 0.05, 0.0, 0.2, 0.1])  # joint 3 commanded to rest
    incs = []
    for _ in range(400):
        qa = plant.q_motor_rad
        plant.step(v, DT)
        incs.append((plant.q_motor_rad - qa) / DT - v)
    noise = np.array(incs)
    moving = [0, 1, 2, 4, 5]
    assert np.std(noise[:, moving]) == pytest.approx(std, rel=0.08)
    assert np.abs(np.mean(noise[:, moving])) < 0.1 * std
    # A joint commanded to rest holds (a servo holds its set-point): no random walk.
    np.testing.assert_array_equal(noise[:, 3], 0.0)
    always = make_scenario(
        disturbances={
            "process_noise": {"joint_velocity_std_rad_s": std, "only_while_moving": False}
        }
    )
    still = SimPlant(cfg, always, seed=1)
    q0 = still.q_motor_rad
    still.step(np.zeros(still.n), DT)
    assert np.std((still.q_motor_rad - q0) / DT) > 0.2 * std


def test_payload_offset_follows_gravity_torque(cfg: LapctlConfig) -> None:
    mass, comp = 0.6, 0.003
    scn = make_scenario(disturbances={"payload": {"mass_kg": mass, "compliance_rad_per_nm": comp}})
    plant = SimPlant(cfg, scn, seed=0)
    q = plant.q_motor_rad
    J = plant.true_model.arm.jacobian(q, plant.true_model.T_camera_in_flange)
    tau = J[:3].T @ (mass * np.array([0.0, 0.0, -9.81]))
    np.testing.assert_allclose(plant.q_rad - q, comp * tau, atol=1e-15)
    assert np.max(np.abs(plant.q_rad - q)) > 1e-3  # the shoulder carries the scope's weight
    double = make_scenario(
        disturbances={"payload": {"mass_kg": 2 * mass, "compliance_rad_per_nm": comp}}
    )
    np.testing.assert_allclose(SimPlant(cfg, double, 0).q_rad - q, 2 * comp * tau, atol=1e-15)
    # The robot reports the motor side.
    np.testing.assert_array_equal(plant.observe().q_rad, q)


def test_image_noise_std_matches_config(cfg: LapctlConfig) -> None:
    scn = make_scenario(disturbances={"image_noise": {"std_m": 0.001}}, duration_s=30.0)
    plant = SimPlant(cfg, scn, seed=2)
    px = []
    while not plant.done:
        o = plant.observe()
        if o.keypoints is not None:
            (p,) = o.keypoints.points
            px.append((p.u_px - 640.0, p.v_px - 512.0))
        plant.step(np.zeros(plant.n), DT)
    px_arr = np.array(px)
    expected = cfg.camera.f_px * 0.001 / cfg.camera.working_depth_m  # 13.125 px
    assert len(px_arr) == 900
    assert np.std(px_arr) == pytest.approx(expected, rel=0.06)
    assert np.abs(np.mean(px_arr)) < 2.0


def test_dropout_rate(cfg: LapctlConfig) -> None:
    p, L = 0.05, 4
    scn = make_scenario(
        disturbances={"dropouts": {"probability": p, "burst_frames": L}}, duration_s=100.0
    )
    plant = SimPlant(cfg, scn, seed=3)
    present = []
    while not plant.done:
        o = plant.observe()
        if o.keypoints is not None:
            present.append(len(o.keypoints.points) == 1)
        plant.step(np.zeros(plant.n), DT)
    miss = 1.0 - np.mean(present)
    assert len(present) == 3000
    assert miss == pytest.approx(p * L / (p * L + 1 - p), abs=0.03)
    # Bursts: every run of missing frames is a multiple of L frames long.
    runs, k = [], 0
    for ok in [*present, True]:
        if not ok:
            k += 1
        elif k:
            runs.append(k)
            k = 0
    assert runs and all(r % L == 0 for r in runs)


def test_frames_at_rate_and_latency(cfg: LapctlConfig) -> None:
    latency = 0.045
    scn = make_scenario(disturbances={"latency": {"latency_s": latency}}, sensor={"frame_rate_hz": 25})
    plant = SimPlant(cfg, scn, seed=0)
    got = []
    for _ in range(100):
        o = plant.observe()
        if o.keypoints is not None:
            got.append((o.t_s, o.keypoints.frame_stamp_ns))
        plant.step(np.zeros(plant.n), DT)
    stamps = [s for _, s in got]
    assert stamps == [round(k * 0.04 * 1e9) for k in range(len(stamps))]
    assert len(stamps) == 24  # captures at 0..0.92 s delivered by t = 0.99 s
    for t, s in got:
        # Delivered at the first cycle at or after capture + latency.
        assert s * 1e-9 + latency <= t + 1e-9 < s * 1e-9 + latency + DT


def test_capture_sees_the_camera_at_capture_time(cfg: LapctlConfig) -> None:
    # A frame captured between two cycles shows the arm where it was at the capture instant.
    scn = make_scenario(sensor={"frame_rate_hz": 30})
    plant = SimPlant(cfg, scn, seed=0)
    q0 = plant.q_motor_rad
    qd = np.array([0.2, 0.0, 0.0, 0.0, 0.0, 0.0])  # base yaw: the view pans
    p_tip = np.array(plant.observe().tips_in_base_m["tool1"])
    frames = []
    for _ in range(10):
        plant.step(qd, DT)
        o = plant.observe()
        if o.keypoints is not None:
            frames.append(o.keypoints)
    assert [f.frame_stamp_ns for f in frames] == [33_333_333, 66_666_667, 100_000_000]
    for f in frames:
        t_cap = f.frame_stamp_ns * 1e-9
        s, _ = plant.true_model.project_base_point(q0 + qd * t_cap, p_tip)
        assert (f.points[0].u_px, f.points[0].v_px) == pytest.approx(tuple(s), abs=1e-6)
    u = [f.points[0].u_px for f in frames]
    assert abs(u[2] - u[0]) > 10.0  # the pan moved the tip in the image


def test_tool_outside_image_not_detected(cfg: LapctlConfig) -> None:
    scn = make_scenario(instruments=[still_tool((0.0, 0.0, 0.08)), still_tool((0.2, 0.0, 0.08), "tool2")])
    o = SimPlant(cfg, scn, seed=0).observe()
    assert o.keypoints is not None
    assert [p.id for p in o.keypoints.points] == ["tool1"]
    assert o.keypoints.points[0].depth_m == pytest.approx(0.08)
    assert "tool2" in o.tips_in_base_m


def test_virtual_point_truth_and_target_schedule(cfg: LapctlConfig) -> None:
    wps = [
        {"p_m": [-0.01, 0.0, 0.08], "dwell_s": 0.5, "target": "A"},
        {"p_m": [0.02, 0.0, 0.08], "dwell_s": 1.0, "target": "B"},
    ]
    scn = make_scenario(
        instruments=[
            {"kind": "scripted", "id": "tool1", "speed_m_s": 0.03, "waypoints": wps},
            still_tool((0.01, 0.0, 0.08), "tool2"),
        ],
        targets=[{"id": "A", "p_m": [0.0, 0.0, 0.08]}, {"id": "B", "p_m": [0.02, 0.01, 0.08]}],
        tracked={"mode": "virtual", "tip_id": "tool1"},
        duration_s=3.0,
    )
    plant = SimPlant(cfg, scn, seed=0)
    o = plant.observe()
    assert o.target is not None and (o.target.id, o.target.phase) == ("A", "work")
    # tool1 at u = 640 - 131.25, tool2 at 640 + 131.25, target A at 640; nearest tip 131.25 px away:
    # w_l = 0.4 (1 - 131.25 / 300) = 0.225, tips 0.3875 each -> the centre.
    assert o.true_s_px == pytest.approx((640.0, 512.0), abs=1e-6)
    for _ in range(60):  # t = 0.6 s: on the leg to B
        plant.step(np.zeros(plant.n), DT)
    o = plant.observe()
    assert o.target is not None and (o.target.id, o.target.phase) == ("B", "transit")
    for _ in range(100):  # t = 1.6 s: the leg took 1 s; dwelling at B
        plant.step(np.zeros(plant.n), DT)
    o = plant.observe()
    assert o.target is not None and (o.target.id, o.target.phase) == ("B", "work")
    s1 = np.array([640 + 262.5, 512.0])
    s2 = np.array([640 + 131.25, 512.0])
    st = np.array([640 + 262.5, 512 + 131.25])
    w_l = 0.4 * (1 - 131.25 / 300)
    expect = (1 - w_l) / 2 * (s1 + s2) + w_l * st
    assert o.true_s_px == pytest.approx(tuple(expect), abs=1e-6)


def test_bad_command_is_refused(cfg: LapctlConfig) -> None:
    plant = SimPlant(cfg, make_scenario(), seed=0)
    with pytest.raises(ValueError, match="finite"):
        plant.step(np.array([np.nan, 0, 0, 0, 0, 0]), DT)
    with pytest.raises(ValueError, match="6 finite"):
        plant.step(np.zeros(5), DT)


def test_done_after_duration(cfg: LapctlConfig) -> None:
    plant = SimPlant(cfg, make_scenario(duration_s=0.5), seed=0)
    steps = 0
    while not plant.done:
        plant.step(np.zeros(plant.n), DT)
        steps += 1
    assert steps == 50
    assert plant.t_s == pytest.approx(0.5)


def test_base_frame_paths_refused_on_an_arm_they_do_not_fit() -> None:
    """csv-replay's tip paths are in the default UR5e's base frame; the dVRK ECM's base is at
    its RCM, so they start behind its camera: refused with the scenario's TOML path, while the
    UR5e accepts them (they start at the centre of its image)."""
    from pathlib import Path

    from lapctl.exceptions import ConfigError

    scn = load_scenario("csv-replay")
    SimPlant(load_scenario_config(scn), scn, 0)  # the arm the paths were written for
    ecm = Path(__file__).resolve().parents[2] / "configs/robots/dvrk-ecm.toml"
    with pytest.raises(ConfigError) as ei:
        SimPlant(load_scenario_config(scn, ecm), scn, 0)
    paths = [p for p, _ in ei.value.problems]
    assert paths == ["instruments[0].frame", "instruments[1].frame"]
    assert "0.159 m behind the camera of robot ecm0" in ei.value.problems[0][1]
    # camera_home paths fit every arm: paper-sim on the ECM builds.
    ps = load_scenario("paper-sim")
    SimPlant(load_scenario_config(ps, ecm), ps, 0)
