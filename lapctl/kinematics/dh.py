"""Serial arm from a Denavit-Hartenberg table: forward kinematics and geometric Jacobian."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from lapctl import accel
from lapctl.config.models import RobotConfig

Array = NDArray[np.float64]


@dataclass(frozen=True)
class DHArm:
    """A serial chain of revolute / prismatic joints described by DH parameters.

    ``convention`` is ``"standard"`` (T_i = Rz(theta) Tz(d) Tx(a) Rx(alpha)) or ``"modified"``
    (Craig: T_i = Rx(alpha) Tx(a) Rz(theta) Tz(d)). Lengths in m, angles in rad.
    """

    a_m: Array
    d_m: Array
    alpha_rad: Array
    theta_offset_rad: Array
    prismatic: NDArray[np.bool_]
    convention: str = "standard"

    @classmethod
    def from_config(cls, cfg: RobotConfig) -> DHArm:
        """Arm of a ``[robot]`` config table."""
        return cls(
            a_m=np.asarray(cfg.dh_a_m, dtype=float),
            d_m=np.asarray(cfg.dh_d_m, dtype=float),
            alpha_rad=np.asarray(cfg.dh_alpha_rad, dtype=float),
            theta_offset_rad=np.asarray(cfg.dh_theta_offset_rad, dtype=float),
            prismatic=np.array([t == "prismatic" for t in cfg.joint_types]),
            convention=cfg.dh_convention,
        )

    @property
    def n(self) -> int:
        """Number of joints."""
        return int(self.a_m.shape[0])

    def perturbed(self, rel: float, rng: np.random.Generator) -> DHArm:
        """Copy with every nonzero length and angle scaled by ``1 + U(-rel, rel)``."""

        def p(x: Array) -> Array:
            return x * (1.0 + rng.uniform(-rel, rel, size=x.shape))

        return DHArm(
            a_m=p(self.a_m),
            d_m=p(self.d_m),
            alpha_rad=p(self.alpha_rad),
            theta_offset_rad=self.theta_offset_rad.copy(),
            prismatic=self.prismatic.copy(),
            convention=self.convention,
        )

    def link_transforms(self, q: Sequence[float] | Array) -> Array:
        """``T_i^{i-1}(q_i)`` of every link, shape (n, 4, 4), built in one vectorized pass."""
        q = np.asarray(q, dtype=float)
        pr = self.prismatic
        theta = self.theta_offset_rad + np.where(pr, 0.0, q)
        d = self.d_m + np.where(pr, q, 0.0)
        ct, st = np.cos(theta), np.sin(theta)
        ca, sa = np.cos(self.alpha_rad), np.sin(self.alpha_rad)
        a = self.a_m
        T = np.zeros((self.n, 4, 4))
        T[:, 3, 3] = 1.0
        if self.convention == "standard":
            T[:, 0, 0], T[:, 0, 1], T[:, 0, 2], T[:, 0, 3] = ct, -st * ca, st * sa, a * ct
            T[:, 1, 0], T[:, 1, 1], T[:, 1, 2], T[:, 1, 3] = st, ct * ca, -ct * sa, a * st
            T[:, 2, 1], T[:, 2, 2], T[:, 2, 3] = sa, ca, d
        else:
            T[:, 0, 0], T[:, 0, 1], T[:, 0, 3] = ct, -st, a
            T[:, 1, 0], T[:, 1, 1], T[:, 1, 2], T[:, 1, 3] = st * ca, ct * ca, -sa, -sa * d
            T[:, 2, 0], T[:, 2, 1], T[:, 2, 2], T[:, 2, 3] = st * sa, ct * sa, ca, ca * d
        return T

    def frames(self, q: Sequence[float] | Array) -> Array:
        """``[T_0, T_1, ..., T_n]`` (n + 1, 4, 4): base (identity), then each link frame in ``base``."""
        F = np.empty((self.n + 1, 4, 4))
        if accel.enabled():
            c = accel.carr
            accel.dh_frames(c(self.a_m), c(self.d_m), c(self.alpha_rad), c(self.theta_offset_rad),
                            self.prismatic, self.convention == "standard",
                            accel.carr(q), F)
            return F
        links = self.link_transforms(q)
        F[0] = np.eye(4)
        for i in range(self.n):
            np.matmul(F[i], links[i], out=F[i + 1])
        return F

    def fk(self, q: Sequence[float] | Array) -> Array:
        """``T_flange_in_base(q)``, 4x4."""
        return self.frames(q)[-1]

    def jacobian(self, q: Sequence[float] | Array, T_tool_in_flange: Array | None = None) -> Array:
        """Geometric Jacobian of the tool origin, twist ``[v; w]`` in ``base``, shape (6, n).

        ``T_tool_in_flange`` defaults to identity (the flange itself).
        """
        frames = self.frames(q)
        T_tool = frames[-1] if T_tool_in_flange is None else frames[-1] @ T_tool_in_flange
        return self._jacobian_from_frames(frames, T_tool[:3, 3])

    def _jacobian_from_frames(self, frames: Array, p: Array) -> Array:
        if accel.enabled():
            J = np.empty((6, self.n))
            accel.dh_jacobian(accel.carr(frames), accel.carr(p), self.prismatic,
                              self.convention == "standard", J)
            return J
        # Standard DH: joint i moves about z of frame i-1; modified: about z of frame i.
        F = frames[:-1] if self.convention == "standard" else frames[1:]  # (n, 4, 4)
        z = F[:, :3, 2]
        r = p[None, :] - F[:, :3, 3]
        # z x r, written out: np.cross costs more than the whole Jacobian for 3-vectors.
        cross = np.empty_like(z)
        cross[:, 0] = z[:, 1] * r[:, 2] - z[:, 2] * r[:, 1]
        cross[:, 1] = z[:, 2] * r[:, 0] - z[:, 0] * r[:, 2]
        cross[:, 2] = z[:, 0] * r[:, 1] - z[:, 1] * r[:, 0]
        pr = self.prismatic
        J = np.empty((6, self.n))
        J[:3] = np.where(pr[:, None], z, cross).T
        J[3:] = np.where(pr[:, None], 0.0, z).T
        return J

    def fk_and_jacobian(self, q: Sequence[float] | Array, T_tool_in_flange: Array) -> tuple[Array, Array]:
        """``(T_tool_in_base (4x4), J_b (6 x n))`` in one pass over the chain."""
        frames = self.frames(q)
        T_tool = frames[-1] @ T_tool_in_flange
        return T_tool, self._jacobian_from_frames(frames, T_tool[:3, 3])
