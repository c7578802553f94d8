"""The controller's estimate of the tracked point (docs/method.md section 5): the camera frames,
instrument kinematics and target that feed it, the Kalman filters (one on the tracked point,
one per tip in virtual mode), the virtual point, and its image Jacobian.

Image points in f-units: pixels relative to the FoV centre over the focal length ``f``; times in
s on the caller's clock (frames carry their capture stamps). Output: :class:`ViewState`, the
start of the prediction (``s_0``, ``s_dot_inst`` and ``J_s`` of EQpred, ``Sigma_0`` of EQcov).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray

from lapctl.camera.eye_in_hand import EyeInHand
from lapctl.config.models import LapctlConfig
from lapctl.estimation.kalman import ImagePointFilter
from lapctl.estimation.tips import TipState, TipTracker
from lapctl.estimation.virtual_point import virtual_point
from lapctl.messages import KeypointFrame, Target

Array = NDArray[np.float64]

#: ``on_frame(capture_s, z (2,) [f-units], kf, q (n,))``: called after each frame of the tracked
#: point is fused into ``kf`` (the GP's sample formation, :mod:`lapctl.gp.sampler`).
OnFrame = Callable[[float, Array, ImagePointFilter, Array], None]


@dataclass
class Frame:
    """One measurement of the tracked point: capture time [s], ``z`` (2,) [f-units], depth [m]."""

    capture_s: float
    z: Array
    depth_m: float


@dataclass
class _TipFrame:
    capture_s: float
    points: dict[str, tuple[Array, float | None]]  # id -> (z [f-units], depth_m or None)


class Motion(NamedTuple):
    """How the filters were rolled forward this cycle: over ``dt_s`` [s] through ``J`` (2, n)
    [f-units/rad] with the realized joint velocity ``v`` (n,) [rad/s]."""

    dt_s: float
    J: Array
    v: Array


@dataclass(frozen=True)
class ViewState:
    """The tracked point at this cycle, where the prediction starts (EQpred, EQcov).

    ``s0`` (2,) [f-units]; ``drift`` (2,) the point's own image velocity ``s_dot_inst``
    [f-units/s]; ``Sigma0`` (2, 2) its position covariance [f-units^2]; ``J`` (2, n) its image
    Jacobian ``J_s = L_s J_r / f`` (EQ4) [f-units/rad]; ``depth_m`` along the optical axis;
    ``fresh`` when it rests on recent camera measurements only. Virtual mode: ``tips`` the
    tips' states per slot (None: no track), ``tip_J`` each live tip's ``J_s`` (2, n), and the
    per-tip outputs in px.
    """

    s0: Array
    drift: Array
    Sigma0: Array
    J: Array
    depth_m: float
    fresh: bool
    tips: list[TipState | None] = field(default_factory=list)
    tip_J: dict[str, Array] = field(default_factory=dict)
    tips_px: dict[str, tuple[float, float]] = field(default_factory=dict)
    tips_fresh: dict[str, bool] = field(default_factory=dict)
    tips_sigma_px: dict[str, float] = field(default_factory=dict)


class Estimator:
    """The estimate of the point the controller keeps in view (``estimator.tracked``: one tip,
    or the virtual point of several tips and the target, docs/method.md section 5).

    ``counters`` (shared with the controller) gets the frame counters; ``on_frame`` is told
    of every frame of the tracked point once it is fused.
    """

    def __init__(self, cfg: LapctlConfig, model: EyeInHand, counters: dict[str, int],
                 on_frame: OnFrame | None = None) -> None:
        self.cfg = cfg
        self.model = model
        self.counters = counters
        self.on_frame = on_frame
        self.n = cfg.robot.n_joints
        self.f = cfg.camera.f_px
        self.c_px = np.asarray(cfg.fov_center_px, dtype=float)
        est = cfg.estimator
        self.kf = ImagePointFilter(
            est.measurement_std_px / self.f,
            est.accel_std_px_s2 / self.f,
            est.initial_velocity_std_px_s / self.f,
        )
        # Virtual point of several tips: one filter per tip.
        self.virtual = est.tracked == "virtual"
        self.tracker = TipTracker(
            list(est.tools), est.max_tips,
            est.measurement_std_px / self.f, est.accel_std_px_s2 / self.f,
            est.initial_velocity_std_px_s / self.f, est.max_coast_s, est.fresh_s,
            cfg.camera.working_depth_m,
        )
        self.reset()

    def reset(self) -> None:
        """Forget the tracks, the queued inputs and the latched target."""
        self.kf.reset()
        self.tracker.reset()
        self._pending: list[Frame] = []
        self._last_frame: Frame | None = None
        #: The tracked point's ``J_s`` (2, n) of the last cycle with a view (rolls the filter).
        self.J_last: Array | None = None
        self.t_last_s: float | None = None
        self._qd_meas_prev: Array | None = None
        #: The joints (n,) [rad] of the last cycle (the target's back-projection; the caller's).
        self.q: Array | None = None
        self.depth_m = self.cfg.camera.working_depth_m
        self._target: Target | None = None
        self._target_base: Array | None = None
        self._tips: dict[str, Array] = {}
        self.tip_J: dict[str, Array] = {}
        self._pending_tips: list[_TipFrame] = []
        self._last_tip_capture_s = -np.inf
        self._pending_kin: tuple[float | None, dict[str, Array]] | None = None

    # ------------------------------------------------------------------ inputs

    def on_target(self, target: Target) -> None:
        """The current surgical target; an image-only target is latched in ``base`` at once."""
        self._target = target
        if target.p_in_base_m is not None:
            self._target_base = np.asarray(target.p_in_base_m, dtype=float)
        elif target.s_px is not None and self.q is not None:
            self._target_base = self._pixel_to_base(np.asarray(target.s_px), self.depth_m)
        else:
            self._target_base = None

    def on_instruments(
        self, tips: dict[str, tuple[float, float, float]], stamp_ns: int | None = None
    ) -> None:
        """Instrument tip positions in ``base`` [m] reported at ``stamp_ns`` (None: now); in
        virtual mode fused at the next :meth:`fuse`, ``estimator.instruments_latency_s`` old."""
        self._tips = {k: np.asarray(v, dtype=float) for k, v in tips.items()}
        if self.virtual and self.cfg.estimator.use_instruments:
            cap = None if stamp_ns is None else stamp_ns * 1e-9
            self._pending_kin = (cap, dict(self._tips))

    def on_keypoints(self, frame: KeypointFrame, now_ns: int) -> None:
        """Queue a camera frame (stale, out-of-order and empty frames counted and dropped)."""
        self.counters["frames"] += 1
        for _, why in frame.dropped:
            key = f"points_dropped_{why}"
            self.counters[key] = self.counters.get(key, 0) + 1
            self.counters["points_dropped"] += 1
        cap_s = frame.frame_stamp_ns * 1e-9
        now_s = now_ns * 1e-9
        est = self.cfg.estimator
        if now_s - cap_s > est.max_latency_s:
            self.counters["frames_stale"] += 1
            return
        if self.virtual:
            if cap_s <= self._last_tip_capture_s:
                self.counters["frames_out_of_order"] += 1
                return
            self._last_tip_capture_s = cap_s
            pts = self._tip_points(frame)
            if not pts:
                self.counters["frames_without_point"] += 1
            self._pending_tips.append(_TipFrame(cap_s, pts))
            return
        last = self._pending[-1] if self._pending else self._last_frame
        if last is not None and cap_s <= last.capture_s:
            self.counters["frames_out_of_order"] += 1
            return
        meas = self._measure(frame)
        if meas is None:
            self.counters["frames_without_point"] += 1
            return
        s_px, depth = meas
        self._pending.append(Frame(cap_s, (s_px - self.c_px) / self.f, depth))

    def tracker_depth(self, tip_id: str, default: float) -> float:
        """The depth [m] the tip's track holds (``default`` without a track)."""
        st = self.tracker.live().get(tip_id)
        return default if st is None else st.depth_m

    # ------------------------------------------------------------------ the cycle

    def advance(self, t_s: float, qd_meas: Array | None, u_applied: Array) -> Motion | None:
        """Roll the filters forward to ``t_s`` with the camera motion since the last cycle
        (``dt J_s v``; ``v`` the mean of the two measured joint velocities when the robot
        reports them, else the command ``u_applied``). None when nothing was rolled."""
        moved = None
        if self.t_last_s is not None and self.J_last is not None:
            dt = t_s - self.t_last_s
            if dt > 0:
                if qd_meas is not None and self._qd_meas_prev is not None:
                    v = 0.5 * (qd_meas + self._qd_meas_prev)
                else:
                    v = u_applied
                self.kf.predict(t_s, dt * (self.J_last @ v))
                if self.virtual:
                    self.tracker.predict(t_s, {k: dt * (Jk @ v) for k, Jk in self.tip_J.items()})
                moved = Motion(dt, self.J_last, v)
        self._qd_meas_prev = qd_meas
        self.t_last_s = t_s
        return moved

    def fuse(self, T: Array, t_s: float) -> None:
        """Fuse the queued inputs at camera pose ``T`` (4, 4) and time ``t_s``."""
        if self.virtual:
            self.tracker.t_s = t_s
            self._fuse_tips(T, t_s)
        for fr in self._pending:
            self.fuse_frame(fr)
        self._pending.clear()

    def fuse_frame(self, fr: Frame) -> None:
        """Kalman update with a frame of the tracked point, then :attr:`on_frame`."""
        self.kf.update(fr.z, fr.capture_s)
        self.depth_m = fr.depth_m
        self._last_frame = fr
        if self.on_frame is not None:
            assert self.q is not None
            self.on_frame(fr.capture_s, fr.z, self.kf, self.q)

    @property
    def lost_reason(self) -> str:
        """Why :meth:`view` has no view."""
        return "no tip tracked" if self.virtual else "no recent keypoints"

    def view(self, T: Array, J_r: Array, t_s: float) -> ViewState | None:
        """The tracked point at pose ``T`` with the camera Jacobian ``J_r`` (6, n); None when
        there is none (no live tip, or no frame within ``watchdog.keypoint_timeout_s``)."""
        if self.virtual:
            tips = self.tracker.states()
            vs = self._virtual_state(T, J_r, tips)
            if vs is None:
                self.J_last = None
                self.tip_J = {}
                return None
            self.depth_m = vs.depth_m
        else:
            kf = self.kf
            coast_limit = self.cfg.watchdog.keypoint_timeout_s
            if not kf.initialized or t_s - kf.last_update_s > coast_limit:
                if kf.initialized and t_s - kf.last_update_s > 4 * coast_limit:
                    kf.reset()
                self.J_last = None
                return None
            s0 = kf.s.copy()
            s0_px = self.c_px + self.f * s0
            J = self.model.image_jacobian(s0_px, self.depth_m, J_r) / self.f
            last = self._last_frame
            fresh = last is not None and t_s - last.capture_s <= self.cfg.estimator.fresh_s
            vs = ViewState(s0, kf.s_dot.copy(), kf.position_cov, J, self.depth_m, fresh)
        self.J_last = vs.J
        return vs

    def target_feature(self, T: Array, J_r: Array, s0: Array) -> tuple[Array, Array]:
        """Classical VPC's feature (2,) [f-units] and its ``J_s`` (2, n): the target (or the
        tracked point ``s0``, latched in ``base`` the first time)."""
        if self._target_base is None:
            self._target_base = self._pixel_to_base(self.c_px + self.f * s0, self.depth_m)
        tp = self._target_px(T)
        if tp is None:
            raise ValueError("target behind the camera")
        s_px, d = tp
        J_t = self.model.image_jacobian(s_px, d, J_r) / self.f
        return (s_px - self.c_px) / self.f, J_t

    # ------------------------------------------------------------------ pieces

    def _pixel_to_base(self, s_px: Array, depth_m: float) -> Array:
        assert self.q is not None
        T = self.model.camera_pose(self.q)
        p_cam = self.model.camera.backproject(s_px, depth_m)
        return np.asarray(T[:3, :3] @ p_cam + T[:3, 3], dtype=float)

    def _target_px(self, T: Array) -> tuple[Array, float] | None:
        """The target's pixel and depth [m] at camera pose ``T`` (None: none, or behind)."""
        if self._target_base is None:
            return None
        p_cam = T[:3, :3].T @ (self._target_base - T[:3, 3])
        if p_cam[2] <= 1e-6:
            return None
        return self.model.camera.project(p_cam), float(p_cam[2])

    def _measure(self, frame: KeypointFrame) -> tuple[Array, float] | None:
        """The tracked point [px] and its depth [m] of a frame, or None when it is not visible."""
        est, cam = self.cfg.estimator, self.cfg.camera

        def depth_of(d: float | None) -> float:
            if d is not None and cam.min_depth_m <= d <= cam.max_depth_m:
                return float(d)
            return cam.working_depth_m

        pts = [k for k in frame.points if k.conf >= est.min_confidence]
        if est.tracked == "tip":
            for k in pts:
                if k.id == est.tip_id:
                    return np.array([k.u_px, k.v_px]), depth_of(k.depth_m)
            return None
        target_id = self._target.id if self._target is not None else None
        tips = {
            k.id: (np.array([k.u_px, k.v_px]), depth_of(k.depth_m))
            for k in pts
            if k.id != target_id
        }
        tgt = None
        if self._target is not None and self.q is not None:
            if self._target_base is None and self._target.s_px is not None:
                self.on_target(self._target)
            tp = self._target_px(self.model.camera_pose(self.q))
            if tp is not None:
                tgt = tp
        vp = virtual_point(tips, tgt, est.target_weight_max, est.target_weight_distance_px)
        if vp is None:
            return None
        return vp.s_px, vp.depth_m

    def _tip_points(self, frame: KeypointFrame) -> dict[str, tuple[Array, float | None]]:
        """The frame's instrument points by id [f-units] (target and low-confidence left out)."""
        est, cam = self.cfg.estimator, self.cfg.camera
        target_id = self._target.id if self._target is not None else None
        out: dict[str, tuple[Array, float | None]] = {}
        for k in frame.points:
            if k.conf < est.min_confidence or k.id == target_id:
                continue
            d = k.depth_m
            if d is not None and not cam.min_depth_m <= d <= cam.max_depth_m:
                d = None
            out[k.id] = ((np.array([k.u_px, k.v_px]) - self.c_px) / self.f, d)
        return out

    def _fuse_tips(self, T: Array, t_s: float) -> None:
        """Fuse queued kinematic reports and camera frames into the tips' filters; a frame that
        measured every live tip also becomes a virtual-point frame (Kalman + GP samples)."""
        tr = self.tracker
        est = self.cfg.estimator
        if self._pending_kin is not None:
            stamp_s, tips = self._pending_kin
            self._pending_kin = None
            cap = (t_s if stamp_s is None else min(stamp_s, t_s)) - est.instruments_latency_s
            R, o = T[:3, :3], T[:3, 3]
            for tid, p_base in tips.items():
                p_cam = R.T @ (p_base - o)
                d = float(p_cam[2])
                if d < 1e-3:  # behind or at the lens: no image point
                    continue
                z = (self.model.camera.project(p_cam) - self.c_px) / self.f
                std = est.instruments_std_m / d  # [f-units]: f * std / d / f
                tr.update_kinematic(tid, z, cap, std * std, d)
        for fr in self._pending_tips:
            for tid, (z, dz) in fr.points.items():
                tr.update_camera(tid, z, fr.capture_s, dz)
            live = [st.id for st in tr.states() if st is not None]
            if live and all(tid in fr.points for tid in live):
                vp = self._vp_measure(T, {tid: fr.points[tid] for tid in live}, fr.capture_s)
                if vp is not None:
                    self._pending.append(vp)
            elif fr.points:
                self.counters["frames_partial"] += 1
        self._pending_tips.clear()

    def _vp_measure(
        self, T: Array, pts: dict[str, tuple[Array, float | None]], capture_s: float
    ) -> Frame | None:
        """The virtual point measured by one frame that saw every live tip (for the GP)."""
        wd = self.cfg.camera.working_depth_m
        tips = {
            k: (self.c_px + self.f * z, d if d is not None else self.tracker_depth(k, wd))
            for k, (z, d) in pts.items()
        }
        est = self.cfg.estimator
        vp = virtual_point(
            tips, self._target_px(T), est.target_weight_max, est.target_weight_distance_px
        )
        if vp is None:
            return None
        return Frame(capture_s, (vp.s_px - self.c_px) / self.f, vp.depth_m)

    def _virtual_state(
        self, T: Array, J_r: Array, tips: list[TipState | None]
    ) -> ViewState | None:
        """The view of ``p_v`` formed from the tips' STATES (not from what is visible now):
        weights as in :func:`virtual_point` over the live tracks; ``J = sum w_j J_j (+ w_l
        J_target)``, ``Sigma0 = sum w_j^2 P_j``, ``drift = sum w_j s_dot_j``."""
        live = [st for st in tips if st is not None]
        if not live:
            return None
        est = self.cfg.estimator
        tgt = self._target_px(T)
        px = {st.id: (self.c_px + self.f * st.s, st.depth_m) for st in live}
        vp = virtual_point(px, tgt, est.target_weight_max, est.target_weight_distance_px)
        assert vp is not None
        J = np.zeros((2, self.n))
        drift = np.zeros(2)
        Sigma0 = np.zeros((2, 2))
        self.tip_J = {}
        for st in live:
            w = vp.weights.get(st.id, 0.0)
            Jj = self.model.image_jacobian(px[st.id][0], st.depth_m, J_r) / self.f
            self.tip_J[st.id] = Jj
            J += w * Jj
            drift += w * st.s_dot
            Sigma0 += w * w * st.cov
        w_l = vp.weights.get("target", 0.0)
        if w_l > 0.0 and tgt is not None:
            J += w_l * self.model.image_jacobian(tgt[0], tgt[1], J_r) / self.f
        f, c = self.f, self.c_px
        return ViewState(
            (vp.s_px - c) / f, drift, Sigma0, J, float(vp.depth_m), all(st.fresh for st in live),
            tips=tips, tip_J=self.tip_J,
            tips_px={st.id: (float(c[0] + f * st.s[0]), float(c[1] + f * st.s[1]))
                     for st in live},
            tips_fresh={st.id: st.fresh for st in live},
            tips_sigma_px={
                st.id: float(f * np.sqrt(max(float(np.linalg.eigvalsh(st.cov)[-1]), 0.0)))
                for st in live},
        )


__all__ = ["Estimator", "Frame", "Motion", "OnFrame", "ViewState"]
