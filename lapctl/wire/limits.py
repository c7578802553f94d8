"""Range limits the decoders enforce, derived from a configuration."""

from __future__ import annotations

from dataclasses import dataclass

from lapctl.config.models import LapctlConfig

# Schema-level caps (independent of the configuration): anything larger is refused unread.
MAX_PAYLOAD_BYTES = 64 * 1024
MAX_ARRAY_LEN = 256
MAX_MAP_LEN = 32
MAX_STR_LEN = 256
MAX_ID_LEN = 64
MAX_POINTS = 64
MAX_TIPS = 16
MAX_JOINTS = 32
UINT64_MAX = 2**64 - 1
INT63_MAX = 2**63 - 1


@dataclass(frozen=True)
class WireLimits:
    """Bounds of physically plausible values [rad, rad/s, px, m] for one robot and camera.

    Joint positions may lie ``q_tolerance_rad`` outside the configured limits (a real arm can
    sit just beyond its soft limits); anything further is garbage. Image points must lie in the
    image, widened by ``image_margin_px``.
    """

    n_joints: int
    q_min_rad: tuple[float, ...]
    q_max_rad: tuple[float, ...]
    qd_max_rad_s: tuple[float, ...]
    width_px: float
    height_px: float
    min_depth_m: float
    max_depth_m: float
    q_tolerance_rad: float = 0.5
    measured_qd_factor: float = 10.0
    image_margin_px: float = 0.0
    position_abs_max_m: float = 5.0
    # A wrench reading beyond these is garbage, not a push on a scope (a laparoscope's F/T
    # sensor saturates at 20-300 N, 1-10 N m: ATI Nano43 to Mini40).
    force_abs_max_n: float = 1000.0
    torque_abs_max_nm: float = 100.0

    @classmethod
    def from_config(cls, cfg: LapctlConfig) -> WireLimits:
        """Limits of ``cfg``'s robot and camera."""
        r, c = cfg.robot, cfg.camera
        return cls(
            n_joints=r.n_joints,
            q_min_rad=tuple(r.q_min_rad),
            q_max_rad=tuple(r.q_max_rad),
            qd_max_rad_s=tuple(r.qd_max_rad_s),
            width_px=float(c.width_px),
            height_px=float(c.height_px),
            min_depth_m=c.min_depth_m,
            max_depth_m=c.max_depth_m,
        )
