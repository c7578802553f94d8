"""One state per instrument tip: camera frames and instrument kinematics fused, bounded coasting.

Each tracked tip has its own :class:`ImagePointFilter` (state ``[s; s_dot_inst]`` in f-units,
camera motion as the known input through the tip's own image Jacobian). A tip that leaves the
image or is occluded keeps being predicted; its covariance grows, and after ``max_coast_s``
without any measurement (camera or kinematics) its track ends. Where the instrument arms report
the tip in ``base`` (``in/instruments``), the caller projects it through the current camera pose
and fuses it here with its own latency and noise, so a tip outside the image stays known.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from lapctl.estimation.kalman import ImagePointFilter

Array = NDArray[np.float64]


@dataclass(frozen=True)
class TipState:
    """A tip's estimate at the filter time: ``s`` (2,) [f-units], ``s_dot`` (2,) [f-units/s],
    ``cov`` (2, 2) position covariance [f-units^2], ``depth_m``; ``fresh`` when a camera frame
    captured within ``fresh_s`` measured it; ``source`` of its last measurement
    (``camera``/``kinematics``); ``age_s`` since that measurement's capture."""

    id: str
    s: Array
    s_dot: Array
    cov: Array
    depth_m: float
    fresh: bool
    source: str
    age_s: float


@dataclass
class _Track:
    kf: ImagePointFilter
    depth_m: float
    last_meas_s: float = -np.inf      # capture time of the last measurement of any kind
    last_camera_s: float = -np.inf    # capture time of the last camera measurement
    last_kin_s: float = -np.inf       # capture time of the last kinematic measurement
    source: str = ""


class TipTracker:
    """Per-tip filters in fixed slots (``ids``; empty = the first ``max_tips`` ids seen).

    Slots keep their order so the QP's per-tip rows stay in place cycle to cycle.
    """

    def __init__(
        self,
        ids: list[str],
        max_tips: int,
        meas_std: float,
        accel_std: float,
        init_vel_std: float,
        max_coast_s: float,
        fresh_s: float,
        default_depth_m: float,
    ) -> None:
        if max_tips < 1:
            raise ValueError("max_tips must be at least 1")
        self.fixed = bool(ids)
        self.slots: list[str] = list(ids)
        self.max_tips = len(ids) if ids else max_tips
        self._filter_args = (meas_std, accel_std, init_vel_std)
        self.max_coast_s = max_coast_s
        self.fresh_s = fresh_s
        self.default_depth_m = default_depth_m
        self._tracks: dict[str, _Track] = {}
        self.t_s = 0.0
        self.counters = {"tips_unknown": 0, "tracks_expired": 0, "kinematic_updates": 0}

    # ------------------------------------------------------------------ slots

    def slot_of(self, tip_id: str) -> int | None:
        """The slot of ``tip_id``, assigning a free one when slots are dynamic; None if none."""
        if tip_id in self.slots:
            return self.slots.index(tip_id)
        if self.fixed or len(self.slots) >= self.max_tips:
            self.counters["tips_unknown"] += 1
            return None
        self.slots.append(tip_id)
        return len(self.slots) - 1

    def reset(self) -> None:
        """Forget every track (dynamic slots are freed too)."""
        self._tracks.clear()
        if not self.fixed:
            self.slots = []

    # ------------------------------------------------------------------ time update

    def predict(self, t_s: float, camera_disp: dict[str, Array]) -> None:
        """Advance every track to ``t_s``; ``camera_disp[id]`` (2,) is the camera-induced
        displacement of that tip since the last call [f-units] (zero when absent)."""
        for tid, tr in self._tracks.items():
            tr.kf.predict(t_s, camera_disp.get(tid, np.zeros(2)))
        self.t_s = t_s
        for tid in [k for k, tr in self._tracks.items() if t_s - tr.last_meas_s > self.max_coast_s]:
            del self._tracks[tid]
            self.counters["tracks_expired"] += 1

    # ------------------------------------------------------------------ measurements

    def _track(self, tip_id: str, z: Array, capture_s: float, depth_m: float) -> _Track | None:
        if self.slot_of(tip_id) is None:
            return None
        tr = self._tracks.get(tip_id)
        if tr is None:
            kf = ImagePointFilter(*self._filter_args)
            kf.t_s = self.t_s
            tr = self._tracks[tip_id] = _Track(kf, depth_m)
        return tr

    def update_camera(
        self, tip_id: str, z: Array, capture_s: float, depth_m: float | None
    ) -> bool:
        """Fuse a keypoint ``z`` (2,) [f-units] captured at ``capture_s``; False if not tracked."""
        tr = self._track(tip_id, z, capture_s, depth_m or self.default_depth_m)
        if tr is None:
            return False
        tr.kf.update(np.asarray(z, dtype=float), capture_s)
        if depth_m is not None:
            tr.depth_m = float(depth_m)
        tr.last_camera_s = max(tr.last_camera_s, capture_s)
        tr.last_meas_s = max(tr.last_meas_s, capture_s)
        tr.source = "camera"
        return True

    def update_kinematic(
        self, tip_id: str, z: Array, capture_s: float, meas_var: float, depth_m: float
    ) -> bool:
        """Fuse a kinematic tip ``z`` (2,) [f-units], projected through the CURRENT camera pose,
        measured at ``capture_s`` (report stamp minus the kinematic latency), variance
        ``meas_var`` [f-units^2]. A report not newer than the last one is ignored."""
        tr = self._track(tip_id, z, capture_s, depth_m)
        if tr is None or capture_s <= tr.last_kin_s:
            return False
        if not tr.kf.initialized:
            tr.kf.initialize(np.asarray(z, dtype=float), self.t_s, pos_var=meas_var)
        else:
            tr.kf.update(np.asarray(z, dtype=float), capture_s, meas_var, camera_compensated=True)
        if tr.last_camera_s < capture_s - self.fresh_s:
            # No recent camera depth: the kinematic depth is the better one.
            tr.depth_m = float(depth_m)
        tr.last_kin_s = capture_s
        tr.last_meas_s = max(tr.last_meas_s, capture_s)
        if tr.last_camera_s < capture_s:
            tr.source = "kinematics"
        self.counters["kinematic_updates"] += 1
        return True

    # ------------------------------------------------------------------ views

    def states(self) -> list[TipState | None]:
        """The state of each slot in slot order (None: no live track)."""
        out: list[TipState | None] = []
        for tid in self.slots:
            tr = self._tracks.get(tid)
            if tr is None or not tr.kf.initialized:
                out.append(None)
                continue
            out.append(
                TipState(
                    id=tid,
                    s=tr.kf.s.copy(),
                    s_dot=tr.kf.s_dot.copy(),
                    cov=tr.kf.position_cov.copy(),
                    depth_m=tr.depth_m,
                    fresh=self.t_s - tr.last_camera_s <= self.fresh_s,
                    source=tr.source,
                    age_s=self.t_s - tr.last_meas_s,
                )
            )
        return out

    def live(self) -> dict[str, TipState]:
        """Live tracks by id."""
        return {st.id: st for st in self.states() if st is not None}

    def __len__(self) -> int:
        return len(self.slots)


__all__ = ["TipState", "TipTracker"]
