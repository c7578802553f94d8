"""The calibration excitation: small, faded, stops to keep the view, and collects the real
controller's residual samples."""

from __future__ import annotations

import numpy as np
import pytest

from lapctl.config import LapctlConfig
from lapctl.controller import Controller
from lapctl.daemon.calibration import ExcitationController
from lapctl.messages import CycleStatus, Keypoint, KeypointFrame

T0 = 1_700_000_000_000_000_000
MS = 1_000_000


def feed(exc: ExcitationController, cfg: LapctlConfig, cycles: int, u_px: float = 660.0,
         q: np.ndarray | None = None) -> list:
    q = np.asarray(cfg.robot.q_home_rad, dtype=float) if q is None else q
    outs = []
    for i in range(cycles):
        now = T0 + i * 10 * MS
        if i % 3 == 0:
            fr = KeypointFrame(now - 20 * MS, (Keypoint("tool1", u_px, 500.0, 0.08, 1.0),))
            exc.on_keypoints(fr, now)
        out = exc.step(q, now)
        exc.note_applied(out.qd, now)
        outs.append(out)
    return outs


def test_excitation_is_small_and_faded(cfg: LapctlConfig) -> None:
    exc = ExcitationController(cfg, Controller(cfg), samples=50, amplitude_frac=0.1)
    qd_max = np.asarray(cfg.robot.qd_max_rad_s)
    np.testing.assert_array_equal(exc.excitation(0.0), 0.0)
    ts = np.arange(0.0, 10.0, 0.01)
    u = np.array([exc.excitation(t) for t in ts])
    assert np.all(np.abs(u) <= 0.1 * qd_max + 1e-12)
    assert np.max(np.abs(u[ts > 1.0]), axis=0).min() > 0.05 * qd_max.min()
    # Position excursion of each joint (the integral) stays within tens of mrad.
    excursion = np.max(np.abs(np.cumsum(u, axis=0) * 0.01), axis=0)
    assert np.all(excursion < 0.03)


def test_collects_the_controllers_samples_then_stops(cfg: LapctlConfig) -> None:
    done = []
    exc = ExcitationController(cfg, Controller(cfg), samples=10, on_done=lambda: done.append(1))
    outs = feed(exc, cfg, 200)
    assert done and exc.stop_reason == "collected"
    Z, Y = exc.samples()
    assert Z.shape == (10, 2 + cfg.robot.n_joints) and Y.shape == (10, 2)
    assert np.isfinite(Z).all() and np.isfinite(Y).all()
    moving = [o for o in outs if o.status is CycleStatus.OK and o.qd.any()]
    assert moving, "the excitation never ran"
    # The sample inputs carry the excitation actually applied (u columns), not zeros.
    assert np.abs(Z[:, 2:]).max() > 1e-3
    assert exc.counters["samples_rejected"] == 0
    # Collected through the GP's hook (the controller's own add_sample is not replaced), and
    # exactly what the controller's GP took in: the first 10 of its online samples.
    gp = exc.ctrl.gp
    assert "add_sample" not in vars(gp) and exc._on_sample in gp.on_sample
    Zw, Yw = gp.data()
    np.testing.assert_array_equal(Z, Zw[gp.n_offline : gp.n_offline + 10])
    np.testing.assert_array_equal(Y, Yw[gp.n_offline : gp.n_offline + 10])


def test_a_rejected_sample_is_counted_and_not_collected(cfg: LapctlConfig) -> None:
    ctrl = Controller(cfg)
    exc = ExcitationController(cfg, ctrl, samples=10)
    exc._t0_ns = T0  # the excitation runs
    d = ctrl.gp.n_inputs
    assert not ctrl.gp.add_sample(np.full(d, np.nan), np.zeros(2))
    assert ctrl.gp.add_sample(np.zeros(d), np.ones(2))
    assert exc.counters["samples_rejected"] == 1 and exc.counters["samples"] == 1
    Z, Y = exc.samples()
    np.testing.assert_array_equal(Z, np.zeros((1, d)))
    np.testing.assert_array_equal(Y, np.ones((1, 2)))


def test_the_wrapper_forwards_the_controllers_trocar_model(cfg: LapctlConfig) -> None:
    ctrl = Controller(cfg)
    exc = ExcitationController(cfg, ctrl, samples=10)
    assert exc.rcm is ctrl.rcm


def test_fades_out_when_the_view_margin_is_small(cfg: LapctlConfig) -> None:
    exc = ExcitationController(cfg, Controller(cfg), samples=1000, min_margin_frac=0.3)
    # The tip 330 px from the centre: margin 90 px < 0.3 * 420 px.
    outs = feed(exc, cfg, 150, u_px=640.0 + 330.0)
    assert exc.stop_reason.startswith("FoV margin")
    assert not outs[-1].qd.any()


def test_no_motion_without_a_view(cfg: LapctlConfig) -> None:
    exc = ExcitationController(cfg, Controller(cfg), samples=10)
    q = np.asarray(cfg.robot.q_home_rad, dtype=float)
    out = exc.step(q, T0)
    assert out.status is CycleStatus.VIEW_LOST and not out.qd.any()


@pytest.mark.parametrize("side", [-1, 1])
def test_stops_near_joint_limits(cfg: LapctlConfig, side: int) -> None:
    exc = ExcitationController(cfg, Controller(cfg), samples=1000)
    q = np.asarray(cfg.robot.q_home_rad, dtype=float).copy()
    r = cfg.robot
    q[0] = (r.q_max_rad[0] if side > 0 else r.q_min_rad[0]) - side * r.joint_limit_margin_rad
    feed(exc, cfg, 120, q=q)
    assert exc.stop_reason == "near a joint limit"


def test_excitation_pivots_about_the_trocar() -> None:
    from lapctl.config import load_config
    from lapctl.controller import Controller
    from lapctl.daemon.calibration import ExcitationController
    from lapctl.kinematics.rcm import RcmModel
    from tests.conftest import DEFAULT_CONFIG_PATH

    cfg = load_config(DEFAULT_CONFIG_PATH)
    assert cfg.robot.rcm == "software" and cfg.robot.trocar is not None
    exc = ExcitationController(cfg, Controller(cfg), 10, amplitude_frac=0.2)
    model = RcmModel.from_config(cfg)
    q = np.asarray(cfg.robot.q_home_rad, dtype=float)
    moved = 0.0
    for k in range(600):  # 6 s of excitation applied to a kinematic arm
        qd = exc.rcm_consistent(q, exc.excitation(k * 0.01))
        q = q + 0.01 * qd
        moved = max(moved, float(np.max(np.abs(q - cfg.robot.q_home_rad))))
        assert np.linalg.norm(model.error(q)[0]) < 0.2 * cfg.robot.trocar.lateral_tolerance_m
    assert moved > 0.02  # it still excites (tens of mrad)
