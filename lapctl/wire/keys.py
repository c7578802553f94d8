"""Zenoh key expressions of the wire contract (docs/wire.md), under ``lapctl/<robot>``."""

from __future__ import annotations

import re
from dataclasses import dataclass

_NAME = re.compile(r"^[A-Za-z0-9_\-]+$")

#: The nodes that declare liveliness tokens under ``alive/<node>``.
NODES = ("controller", "vision", "robot", "sim")


def root_for(robot_name: str) -> str:
    """The key root ``lapctl/<robot_name>`` of one robot."""
    if not _NAME.match(robot_name):
        raise ValueError(f"robot name {robot_name!r} is not a valid key segment")
    return f"lapctl/{robot_name}"


@dataclass(frozen=True)
class Keys:
    """Every key of one robot; build it with :func:`keys`."""

    root: str
    keypoints: str
    joint_state: str
    instruments: str
    target: str
    deadman: str
    # The flange F/T sensor (robot.trocar.adapt): the robot bridge or the simulator.
    wrench: str
    joint_velocity: str
    status: str
    telemetry: str
    ctl: str
    # Emergency stop (issue 11): a put any operator console may publish, highest priority,
    # express; the daemon reads it first in every tick, apart from the ctl queryable.
    estop: str
    alive_prefix: str

    def alive(self, node: str) -> str:
        """Liveliness key of ``node`` (``controller``, ``vision``, ``robot``, ``sim``, ...)."""
        if not _NAME.match(node):
            raise ValueError(f"node name {node!r} is not a valid key segment")
        return f"{self.alive_prefix}/{node}"

    @property
    def alive_all(self) -> str:
        """Key expression matching every liveliness token of this robot."""
        return f"{self.alive_prefix}/*"

    def node_of(self, alive_key: str) -> str | None:
        """The node name of a liveliness key, None when the key is not under ``alive/``."""
        prefix = self.alive_prefix + "/"
        return alive_key[len(prefix):] if alive_key.startswith(prefix) else None


def keys(root: str) -> Keys:
    """The keys under ``root`` (``lapctl/<robot.name>``, see :func:`root_for`)."""
    root = root.rstrip("/")
    if not root or any(ch in root for ch in "*$?#"):
        raise ValueError(f"key root {root!r} must be a plain key expression")
    return Keys(
        root=root,
        keypoints=f"{root}/in/keypoints",
        joint_state=f"{root}/in/joint_state",
        instruments=f"{root}/in/instruments",
        target=f"{root}/in/target",
        deadman=f"{root}/in/deadman",
        wrench=f"{root}/in/wrench",
        joint_velocity=f"{root}/out/joint_velocity",
        status=f"{root}/out/status",
        telemetry=f"{root}/out/telemetry",
        ctl=f"{root}/ctl",
        estop=f"{root}/estop",
        alive_prefix=f"{root}/alive",
    )
