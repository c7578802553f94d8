"""Every test here runs on both kernel paths (tests/accel/paths.py): compiled and numpy."""

from tests.accel.paths import kernel_path

__all__ = ["kernel_path"]
