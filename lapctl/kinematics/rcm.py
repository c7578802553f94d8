"""Remote centre of motion: the scope's shaft against the trocar point (docs/method.md section 10).

The shaft is the line through the camera origin ``p_c`` along ``z = R_camera_in_base a``, with
``a`` the shaft axis in ``camera`` (hand-eye calibration). With the trocar point ``p_t`` (base)
and ``w = p_t - p_c``:

- lateral error ``e = (I - z z^T) w`` (3,) [m]: its norm is the distance from ``p_t`` to the shaft
  line; the RCM holds when it is zero;
- insertion ``d = z^T (p_c - p_t) = -z^T w`` [m]: how far the lens is ahead of the trocar point.

Rates with the base-frame linear / angular Jacobians ``J_v``, ``J_w`` of the camera frame
(``p_c' = J_v qd``, ``z' = w_c x z = -[z]x J_w qd``)::

    e' = J_e qd,  J_e = -(I - z z^T) J_v + ((z^T w) I + z w^T) [z]x J_w
    d' = J_d qd,  J_d = z^T J_v + w^T [z]x J_w

docs/method.md ("Trocar") derives both; tests/kinematics/test_rcm.py checks them against
central finite differences.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from functools import cached_property

import numpy as np
from numpy.typing import NDArray

from lapctl.config.models import LapctlConfig
from lapctl.kinematics.dh import DHArm
from lapctl.kinematics.transforms import make_transform, rpy_to_matrix

Array = NDArray[np.float64]


def skew(v: Array) -> Array:
    """``[v]x`` (3x3): ``[v]x b = v x b``."""
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def plane_basis(axis: Array) -> Array:
    """Orthonormal basis (3, 2) of the plane normal to the unit vector ``axis``.

    For ``axis = z`` of a frame it is that frame's ``[x, y]``, so the lateral error of a
    0-degree scope reads in camera x (right) and y (down).
    """
    a = axis / np.linalg.norm(axis)
    ref = np.array([1.0, 0.0, 0.0]) if abs(a[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    b1 = ref - (ref @ a) * a
    b1 /= np.linalg.norm(b1)
    b2 = np.cross(a, b1)
    return np.stack([b1, b2], axis=1)


@dataclass(frozen=True)
class RcmState:
    """RCM error of one joint position and its Jacobians (all in ``base``).

    ``lateral_m`` (3,) ``e``; ``insertion_m`` ``d``; ``axis`` (3,) the shaft direction ``z``;
    ``basis`` (3, 2) of the plane normal to ``z`` (camera-fixed); ``J_lateral`` (3, n)
    [m/rad]; ``J_insertion`` (n,) [m/rad] (per joint unit: m/m for prismatic joints).
    """

    lateral_m: Array
    insertion_m: float
    axis: Array
    basis: Array
    J_lateral: Array
    J_insertion: Array

    @property
    def error_m(self) -> float:
        """``|e|``: distance from the trocar point to the shaft line [m]."""
        return float(np.sqrt(self.lateral_m @ self.lateral_m))


@dataclass(frozen=True)
class RcmModel:
    """Arm + hand-eye + shaft axis + trocar point: the RCM error as a function of the joints."""

    arm: DHArm
    T_camera_in_flange: Array
    axis_in_camera: Array        # unit (3,)
    basis_in_camera: Array       # (3, 2), normal to axis_in_camera
    p_trocar_in_base_m: Array    # (3,)

    @classmethod
    def create(
        cls,
        arm: DHArm,
        T_camera_in_flange: Array,
        p_trocar_in_base_m: Sequence[float] | Array,
        axis_in_camera: Sequence[float] | Array = (0.0, 0.0, 1.0),
    ) -> RcmModel:
        """Model with the shaft axis normalized and its plane basis fixed in ``camera``."""
        a = np.asarray(axis_in_camera, dtype=float)
        a = a / np.linalg.norm(a)
        return cls(arm, np.asarray(T_camera_in_flange, dtype=float), a, plane_basis(a),
                   np.asarray(p_trocar_in_base_m, dtype=float).copy())

    @classmethod
    def from_config(cls, cfg: LapctlConfig, arm: DHArm | None = None) -> RcmModel:
        """Model of ``cfg`` (needs ``[robot.trocar]``); ``arm`` overrides the config's DH table."""
        tr = cfg.robot.trocar
        if tr is None:
            raise ValueError("robot.trocar is not configured")
        return cls.create(arm or DHArm.from_config(cfg.robot), hand_eye(cfg),
                          tr.p_in_base_m, tr.shaft_axis_in_camera)

    def with_trocar(self, p_trocar_in_base_m: Sequence[float] | Array) -> RcmModel:
        """The same arm and shaft with another trocar point."""
        m = RcmModel(self.arm, self.T_camera_in_flange, self.axis_in_camera,
                     self.basis_in_camera, np.asarray(p_trocar_in_base_m, dtype=float).copy())
        if "_reach_parts" in self.__dict__:  # the same arm: its reach carries over
            m.__dict__["_reach_parts"] = self.__dict__["_reach_parts"]
        return m

    def same_geometry(self, other: RcmModel | None) -> bool:
        """True when ``other`` has the same arm, hand-eye and shaft axis (the trocar may
        differ): the same RCM error function up to the trocar point."""
        if other is None:
            return False
        a, b = self.arm, other.arm
        return (a.convention == b.convention
                and all(np.array_equal(getattr(a, f), getattr(b, f)) for f in
                        ("a_m", "d_m", "alpha_rad", "theta_offset_rad", "prismatic"))
                and np.array_equal(self.T_camera_in_flange, other.T_camera_in_flange)
                and np.array_equal(self.axis_in_camera, other.axis_in_camera))

    # ------------------------------------------------------------------ geometry

    def shaft_line(self, q: Sequence[float] | Array) -> tuple[Array, Array]:
        """``(p_c, z)``: a point of the shaft line (the camera origin) and its unit direction."""
        T = self.arm.fk(q) @ self.T_camera_in_flange
        return T[:3, 3].copy(), T[:3, :3] @ self.axis_in_camera

    def error(self, q: Sequence[float] | Array) -> tuple[Array, float]:
        """``(e (3,), d)``: lateral error and insertion [m] at ``q`` (forward kinematics only)."""
        p_c, z = self.shaft_line(q)
        return lateral_and_insertion(p_c, z, self.p_trocar_in_base_m)

    @cached_property
    def _reach_parts(self) -> tuple[float, tuple[int, ...]]:
        """(the fixed part of :meth:`reach_m` [m], the prismatic joints' indices)."""
        arm = self.arm
        fixed = float(np.sum(np.abs(arm.a_m)) + np.sum(np.abs(arm.d_m))
                      + np.linalg.norm(self.T_camera_in_flange[:3, 3]))
        return fixed, tuple(int(i) for i in np.flatnonzero(arm.prismatic))

    def reach_m(self, q: Array, dq: Array) -> float:
        """A bound on the distance from any joint axis to the camera origin along ``q + t dq``,
        ``t`` in [0, 1] [m] (at least 1 m, which also bounds a prismatic joint's unit motion):
        the DH link lengths, a prismatic joint's largest extension and the hand-eye offset."""
        r, prismatic = self._reach_parts
        for i in prismatic:
            a, b = float(q[i]), float(q[i] + dq[i])
            r += max(abs(a), abs(b))
        return max(r, 1.0)

    def remainder_bound_m(self, q: Array, dq: Array, w_norm_m: float) -> float:
        """Bound on ``|e(q + dq) - e(q) - J_e(q) dq|`` [m] (the linearization's remainder).

        With ``s = |dq|_1``, ``R`` = :meth:`reach_m` and ``W = |w| + s R`` (``w = p_t - p_c``
        at ``q``, its norm ``w_norm_m``): along ``q + t dq`` the camera origin's acceleration is
        at most ``2 s^2 R``, the shaft direction's ``2 s^2`` (its rate ``s``), so
        ``|e''| <= s^2 (8 R + 6 W)`` and the remainder is at most half of it (Taylor, integral
        form). docs/method.md section 10 derives it; tests/kinematics/test_rcm.py checks it
        against the exact error."""
        s = float(np.abs(dq).sum())
        R = self.reach_m(q, dq)
        return 0.5 * s * s * (8.0 * R + 6.0 * (w_norm_m + s * R))

    def state(self, q: Sequence[float] | Array) -> RcmState:
        """Error, insertion and their Jacobians at ``q``."""
        T, J_b = self.arm.fk_and_jacobian(q, self.T_camera_in_flange)
        return self.state_from_pose(T, J_b)

    def state_from_pose(self, T_camera_in_base: Array, J_b: Array) -> RcmState:
        """:meth:`state` from the camera pose and its base-frame Jacobian ``[J_v; J_w]`` (6, n)."""
        R = T_camera_in_base[:3, :3]
        z = R @ self.axis_in_camera
        w = self.p_trocar_in_base_m - T_camera_in_base[:3, 3]
        zw = float(z @ w)
        e = w - zw * z
        # [z]x from three floats (np.cross and row-by-row products cost more than the rest).
        z0, z1, z2 = float(z[0]), float(z[1]), float(z[2])
        S = np.array([[0.0, -z2, z1], [z2, 0.0, -z0], [-z1, z0, 0.0]])
        Jv, Jw = J_b[:3], J_b[3:]
        J_d = z @ Jv + (w @ S) @ Jw           # z^T J_v + w^T [z]x J_w
        J_e = (zw * S) @ Jw
        J_e -= Jv
        J_e += z[:, None] * J_d[None, :]       # -J_v + ((z^T w) I + z w^T) [z]x J_w, regrouped
        return RcmState(e, -zw, z, R @ self.basis_in_camera, J_e, J_d)


def lateral_and_insertion(p_c: Array, z: Array, p_t: Array) -> tuple[Array, float]:
    """``(e, d)`` of the line through ``p_c`` along unit ``z`` against the point ``p_t`` [m]."""
    w = p_t - p_c
    zw = float(z @ w)
    return w - zw * z, -zw


def hand_eye(cfg: LapctlConfig) -> Array:
    """``T_camera_in_flange`` of a config (4x4)."""
    return make_transform(rpy_to_matrix(cfg.camera.camera_in_flange_rpy_rad),
                          cfg.camera.camera_in_flange_xyz_m)


def trocar_at_pose(
    arm: DHArm, T_camera_in_flange: Array, q: Sequence[float] | Array, insertion_m: float,
    axis_in_camera: Sequence[float] | Array = (0.0, 0.0, 1.0),
) -> Array:
    """The point on the shaft ``insertion_m`` behind the lens at ``q`` (base) [m]."""
    a = np.asarray(axis_in_camera, dtype=float)
    a = a / np.linalg.norm(a)
    T = arm.fk(q) @ T_camera_in_flange
    return np.asarray(T[:3, 3] - insertion_m * (T[:3, :3] @ a), dtype=float)


__all__ = [
    "RcmModel",
    "RcmState",
    "hand_eye",
    "lateral_and_insertion",
    "plane_basis",
    "skew",
    "trocar_at_pose",
]
