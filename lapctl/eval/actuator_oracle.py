"""The simulator's TRUE actuator as an :class:`lapctl.gp.actuator.Actuator`, for the `oracle_actuator` variant (in eval: lapctl/sim must not import the learned parts).

The plant (:class:`lapctl.sim.plant.SimPlant`) runs each joint's command through
:func:`lapctl.sim.plant.friction_velocity` (dead band ``coulomb_rad_s``, gain
``1 - viscous_ratio``) and a first-order cable lag of ``time_constant_s``, integrated exactly, so
the learned model's structure holds it with ``c = coulomb``, ``g = 1 - viscous``,
``a = exp(-dt / tau)``. :func:`oracle_actuator` has those values and reads the plant's lag state:
its ``compensate`` is the exact inverse (the ``oracle_actuator`` variant, the bound on what a
learned model can give), its ``predict`` the exact executed velocity (no noise, no joint-limit
stops).
"""

from __future__ import annotations

import numpy as np

from lapctl.config.models import ActuatorConfig, LapctlConfig
from lapctl.gp.actuator import ActuatorParams, KnownActuator
from lapctl.sim.plant import SimPlant
from lapctl.sim.scenario import Disturbances


def true_actuator_params(dist: Disturbances, n: int, dt_s: float) -> ActuatorParams:
    """The plant's actuator at the loop period ``dt_s`` from its (effective) disturbances: the
    identity where friction or the cable lag are off."""
    fr, cb = dist.friction, dist.cable_elasticity
    c = fr.coulomb_rad_s if fr.enabled else 0.0
    g = 1.0 - fr.viscous_ratio if fr.enabled else 1.0
    tau = cb.time_constant_s if cb.enabled else 0.0
    return ActuatorParams.from_physical(np.full(n, tau), np.full(n, g), np.full(n, c), dt_s)


def oracle_actuator(plant: SimPlant, cfg: LapctlConfig | None = None,
                    actuator: ActuatorConfig | None = None) -> KnownActuator:
    """The exact actuator of ``plant``: its true parameters at the loop period of ``cfg``
    (default the plant's config) and its lag state (:meth:`SimPlant.actuator_state`). The
    compensation's bounds (``max_correction_rad_s``, ``inverse_min_rad_s``) are ``actuator``'s
    (default ``cfg.actuator``)."""
    full = plant.cfg if cfg is None else cfg
    params = true_actuator_params(plant.dist, plant.n, 1.0 / full.loop.rate_hz)
    return KnownActuator(params, actuator or full.actuator, full.robot, plant.actuator_state)


__all__ = ["oracle_actuator", "true_actuator_params"]
