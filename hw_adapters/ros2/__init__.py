"""Adapter ``ros2``: a dVRK ECM (CRTK topics) over ROS 2 through Zenoh, the PSM tips as
instrument positions (docs/ros2.md). ``hw_adapters.ros2.fake_dvrk`` is a fake dVRK in pure
Zenoh that speaks both profiles."""

from hw_adapters.ros2.adapter import Ros2Adapter
from hw_adapters.ros2.options import PsmOptions, Ros2Options

__all__ = ["PsmOptions", "Ros2Adapter", "Ros2Options"]
