"""A real robot's config cannot run on placeholders: the ``[robot.calibration]`` check.

With any adapter but ``sim`` (the in-process simulator, whose values are its own model), the
config must say when and how the values that decide where the arm goes were measured:

- ``robot.calibration.date``: a TOML date, not in the future;
- ``robot.calibration.geometry``: the DH table, ``q_home_rad`` and the joint limits;
- ``robot.calibration.camera``: the intrinsics and the hand-eye transform (``camera_in_flange_*``);
- ``robot.calibration.trocar``: ``robot.trocar.p_in_base_m`` (when there is a ``[robot.trocar]``).

``lapctl config init`` writes each as a ``"REPLACE: ..."`` placeholder; :func:`check_calibration`
(called by :func:`lapctl.preflight.preflight`, so by ``config check``, ``run`` and ``calibrate
gp``) refuses a missing table, a missing or placeholder entry, each with its TOML path and what
it covers. ``simulated = true`` instead marks a config whose robot is the simulator (``lapctl
sim``, test benches): accepted with a warning. Values still equal to the packaged example's
trocar point or hand-eye transform are warned about.
"""

from __future__ import annotations

import datetime
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from lapctl.config.models import LapctlConfig

#: The prefix of the template's placeholders (``lapctl config init``).
PLACEHOLDER = "REPLACE:"
_EMPTY_WORDS = {"", "todo", "tbd", "fixme", "unknown", "?", "-", "n/a", "none"}

#: What each entry vouches for (printed with a refusal).
COVERS = {
    "geometry": "robot.dh_*, robot.joint_types, robot.q_home_rad and the joint limits",
    "camera": "camera.fx_px, fy_px, u0_px, v0_px and the hand-eye transform "
              "camera.camera_in_flange_xyz_m / _rpy_rad",
    "trocar": "robot.trocar.p_in_base_m and shaft_axis_in_camera (lapctl calibrate trocar)",
}

#: The packaged example's values (configs/default.toml), which a real arm never has by chance.
EXAMPLE_TROCAR_M = (-0.4919, -0.1333, 0.2379)
EXAMPLE_HAND_EYE_XYZ_M = (0.0, 0.0, 0.35)


def is_placeholder(text: str) -> bool:
    """True for the template's ``REPLACE: ...`` text and for empty or to-do words."""
    t = text.strip()
    return t.upper().startswith(PLACEHOLDER) or t.lower() in _EMPTY_WORDS


def template_table() -> str:
    """The ``[robot.calibration]`` table ``lapctl config init`` writes (every entry a
    placeholder, refused until replaced)."""
    return "\n".join([
        "[robot.calibration]",
        "# When and how the values of YOUR arm and camera were measured. `lapctl config check`",
        "# and `lapctl run` refuse this file with a real adapter until every entry below is",
        "# replaced (each is named with its TOML path); a file whose robot is the simulator",
        "# (`lapctl sim`) says `simulated = true` instead.",
        f'date = "{PLACEHOLDER} the calibration date as a TOML date, e.g. 2025-03-14 (no quotes)"',
        f'geometry = "{PLACEHOLDER} how the DH table, q_home_rad and the joint limits were '
        "obtained (e.g. the arm's factory-calibrated DH, serial number)\"",
        f'camera = "{PLACEHOLDER} how the intrinsics and camera_in_flange_* were measured (e.g. '
        'checkerboard, 25 views, 0.3 px reprojection error; hand-eye by Tsai-Lenz)"',
        f'trocar = "{PLACEHOLDER} how robot.trocar.p_in_base_m was found (e.g. lapctl calibrate '
        'trocar, residual 0.4 mm)"',
        "",
    ])


def _close(a: list[float], b: tuple[float, ...], tol: float = 1e-9) -> bool:
    return len(a) == len(b) and all(abs(x - y) <= tol for x, y in zip(a, b, strict=True))


def check_calibration(cfg: LapctlConfig, problems: list[tuple[str, str]],
                      warnings: list[str], today: datetime.date | None = None) -> None:
    """Append to ``problems`` (``(toml_path, message)``) and ``warnings`` what the
    ``[robot.calibration]`` of ``cfg`` lacks; nothing for the ``sim`` adapter or no adapter."""
    if cfg.adapter is None or cfg.adapter.name == "sim":
        return
    name = cfg.adapter.name
    cal = cfg.robot.calibration
    if cal is None:
        problems.append(("robot.calibration", (
            f"required with the {name!r} adapter: a table saying when and how the arm's "
            "geometry, the camera and the trocar were measured (date, geometry, camera, "
            "trocar; `lapctl config init FILE` writes one to fill in), or `simulated = true` "
            "when the robot is the simulator (lapctl sim)")))
        return
    measured = [k for k in ("geometry", "camera", "trocar") if getattr(cal, k).strip()]
    if cal.simulated:
        if measured or cal.date is not None:
            problems.append(("robot.calibration.simulated", (
                "true, yet the table also gives a measured calibration "
                f"({', '.join(measured) or 'date'}): say one or the other")))
            return
        warnings.append(
            f"robot.calibration.simulated = true: the {name!r} adapter must drive the "
            "simulator (lapctl sim), never a real arm: nothing in this file was measured")
        return
    today = today or datetime.date.today()
    d = cal.date
    if d is None:
        problems.append(("robot.calibration.date", "required: the date of the calibration "
                         "(a TOML date, e.g. 2025-03-14)"))
    elif isinstance(d, str):
        if is_placeholder(d):
            problems.append(("robot.calibration.date", "still the template's placeholder: "
                             "write the calibration date (a TOML date, e.g. 2025-03-14)"))
        else:
            try:
                d = datetime.date.fromisoformat(d.strip())
            except ValueError:
                problems.append(("robot.calibration.date",
                                 f"{d!r} is not a date (write e.g. 2025-03-14)"))
    if isinstance(d, datetime.date) and d > today:
        problems.append(("robot.calibration.date", f"{d.isoformat()} is in the future"))
    needed = ["geometry", "camera"] + (["trocar"] if cfg.robot.trocar is not None else [])
    for key in needed:
        text = getattr(cal, key)
        if not text.strip():
            problems.append((f"robot.calibration.{key}",
                             f"required: how {COVERS[key]} were measured"))
        elif is_placeholder(text):
            problems.append((f"robot.calibration.{key}",
                             f"still the template's placeholder: say how {COVERS[key]} were "
                             "measured on this arm"))
    tr = cfg.robot.trocar
    if tr is not None and _close(list(tr.p_in_base_m), EXAMPLE_TROCAR_M):
        warnings.append("robot.trocar.p_in_base_m is the packaged example's value: was it "
                        "measured on this arm (lapctl calibrate trocar)?")
    if _close(list(cfg.camera.camera_in_flange_xyz_m), EXAMPLE_HAND_EYE_XYZ_M):
        warnings.append("camera.camera_in_flange_xyz_m is the packaged example's value: was the "
                        "hand-eye transform measured on this arm?")


__all__ = ["COVERS", "PLACEHOLDER", "check_calibration", "is_placeholder", "template_table"]
