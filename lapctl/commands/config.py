"""``lapctl config check FILE``: validate a configuration and print a summary;
``lapctl config init FILE``: write a starting config for a real robot."""

from __future__ import annotations

import argparse
import sys
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from lapctl.config import LapctlConfig

NAME = "config"
HELP = "check a configuration file, or write a starting config for a real robot"
EPILOG = """exit codes: 0 the config passes every check `lapctl run` makes; 2 a problem (each with its
TOML path), or FILE cannot be read. FILE may be lapctl:NAME, a config lapctl carries.
A config for a real arm (any adapter but "sim") needs a filled-in [robot.calibration]."""

INIT_HEADER = """\
# lapctl configuration for a real robot, written by `lapctl config init` from the packaged
# default (every key commented). Complete on its own: no `extends`, so every safety limit is
# written here. The robot, camera and trocar values below are the packaged UR5e EXAMPLE, not
# yours. Before the first run, replace the values of YOUR robot and camera in:
#   [robot]             name, kinematics (DH), q_home_rad, joint windows, speed and
#                       acceleration limits
#   [robot.trocar]      the trocar point (lapctl calibrate trocar)
#   [robot.calibration] when and how you measured them: its "REPLACE: ..." placeholders are
#                       refused by `lapctl config check` and `lapctl run` until you replace them
#   [camera]            intrinsics, image size, hand-eye calibration (camera_in_flange_*), depths
#   [zenoh]             the endpoints the vision node and the robot bridge reach (and
#                       [zenoh.tls] off loopback, docs/security.md)
#   [adapter]           "zenoh": a robot bridge executes out/joint_velocity (docs/wire.md), or
#                       "toumai"
# then check it:  lapctl config check FILE
# and run it:     lapctl run --config FILE   (autonomy waits for `lapctl ctl enable`)

"""


def add_arguments(p: argparse.ArgumentParser) -> None:
    sub = p.add_subparsers(dest="config_cmd", required=True)
    c = sub.add_parser("check", help="validate FILE; print every problem with its TOML path",
                       description="validate FILE (a path, or lapctl:NAME) with every check "
                                   "`lapctl run` makes; exit 2 with every problem and its TOML "
                                   "path")
    c.add_argument("file", help="the config: a file, or lapctl:NAME (e.g. lapctl:sim.toml)")
    i = sub.add_parser("init", help="write a commented starting config for a real robot to FILE")
    i.add_argument("file")
    i.add_argument("--force", action="store_true", help="overwrite FILE if it exists")


def init_text() -> str:
    """The starting config: the packaged default.toml for the zenoh adapter, recorder on, and
    a ``[robot.calibration]`` of placeholders (refused until replaced)."""
    from lapctl.config.calibration import template_table
    from lapctl.resources import packaged_file

    text = packaged_file("default.toml").read_text(encoding="utf-8")
    lines = text.splitlines()
    out: list[str] = []
    table = ""
    for line in lines:
        stripped = line.strip()
        if stripped.startswith("[") and stripped.endswith("]"):
            table = stripped
            if table == "[camera]":
                out += [*template_table().splitlines(), ""]
            if table == "[sim]":
                out.append("# The simulator's table; unused with a real robot.")
        if table == "[adapter]" and stripped == 'name = "sim"':
            out += ['name = "zenoh"', "", "[adapter.options]",
                    "# The bridge's liveliness token alive/<robot_node>; fault while it is absent.",
                    'robot_node = "robot"', "require_robot_alive = true"]
            continue
        if table == "[recorder]" and stripped == "enabled = false":
            line = "enabled = true"
        out.append(line)
    body = "\n".join(out) + "\n"
    # Drop the default's own title lines (the header above replaces them).
    if body.startswith("# lapctl default configuration."):
        body = body.split("\n", 1)[1]
    return INIT_HEADER + body.replace("lapctl config check configs/default.toml",
                                      "lapctl config check FILE")


def _init(args: argparse.Namespace) -> int:
    from pathlib import Path

    from lapctl.config.load import config_from_dict, read_toml

    target = Path(args.file)
    if target.exists() and not args.force:
        print(f"lapctl config init: {target} exists; pass --force to overwrite it", file=sys.stderr)
        return 2
    text = init_text()
    try:
        target.parent.mkdir(parents=True, exist_ok=True)
        target.write_text(text, encoding="utf-8")
        cfg = config_from_dict(read_toml(target), str(target))
    except OSError as e:
        print(f"lapctl config init: cannot write {target}: {e.strerror}", file=sys.stderr)
        return 2
    print(f"wrote {target}: adapter {cfg.adapter.name if cfg.adapter else '-'}, robot "
          f"{cfg.robot.name!r}. Its robot, camera and trocar values are the packaged example's: "
          f"replace them with your arm's, and the REPLACE placeholders of [robot.calibration] "
          f"with when and how you measured them (config check and run refuse the file until "
          f"then), then: lapctl config check {target}")
    return 0


def summary(cfg: LapctlConfig) -> str:
    """A one-screen summary of a valid configuration."""
    r, cam, fov, c, gp = cfg.robot, cfg.camera, cfg.fov, cfg.controller, cfg.gp
    wd = cfg.watchdog
    cx, cy = cfg.fov_center_px
    lines = [
        f"robot      {r.name}: {r.n_joints} joints, {r.dh_convention} DH, "
        f"qd_max {min(r.qd_max_rad_s):.2f}-{max(r.qd_max_rad_s):.2f} rad/s, "
        f"margin {r.joint_limit_margin_rad} rad",
        f"rcm        {r.rcm}" + ("" if r.trocar is None else (
            f": trocar at {[round(x, 4) for x in r.trocar.p_in_base_m]} m, tolerance "
            f"{r.trocar.lateral_tolerance_m * 1e3:.2f} mm, hold {r.trocar.hold_error_m * 1e3:.1f} / "
            f"fault {r.trocar.fault_error_m * 1e3:.1f} mm, insertion "
            f"{r.trocar.insertion_min_m * 1e3:.0f}-{r.trocar.insertion_max_m * 1e3:.0f} mm")),
        f"camera     {cam.width_px}x{cam.height_px} px, f {cam.fx_px:.0f}/{cam.fy_px:.0f} px, "
        f"working depth {cam.working_depth_m * 1000:.0f} mm, {cam.frame_rate_hz:.0f} Hz",
        f"fov        centre ({cx:.0f}, {cy:.0f}) px, radius {fov.radius_px:.0f} px, "
        f"comfort {fov.comfort_radius_px:.0f} px",
        f"controller {c.strategy} via {c.solver}: Np {c.horizon_np}, Nc {c.horizon_nc}, "
        f"dt {c.prediction_step_s * 1000:.1f} ms, Q {c.q_weight}, R {c.r_weight}, "
        f"alpha {c.alpha}, beta {c.beta}, p_s {c.p_s}, p_u {c.p_u}",
        f"gp         {gp.kernel} sigma_f^2 {gp.signal_variance}, l {gp.length_scale}, "
        f"sigma_n^2 {gp.noise_variance}, {gp.offline_max} offline + {gp.window} window, "
        f"features {'+'.join(gp.features)}, offline file {gp.offline_samples_path or '-'}",
        f"estimator  {cfg.estimator.tracked} ({cfg.estimator.tip_id}), "
        f"noise {cfg.estimator.measurement_std_px} px",
        f"loop       {cfg.loop.rate_hz:.0f} Hz, status {cfg.loop.status_rate_hz:.0f} Hz, "
        f"telemetry {'on' if cfg.loop.telemetry else 'off'}",
        f"watchdog   keypoints {wd.keypoint_timeout_s * 1000:.0f} ms, joints "
        f"{wd.joint_state_timeout_s * 1000:.0f}/{wd.joint_state_fault_s * 1000:.0f} ms, "
        f"stall {wd.stall_timeout_s * 1000:.0f} ms, deadman "
        f"{'required' if wd.deadman_required else 'off'}",
        f"zenoh      {cfg.zenoh.mode}, listen {cfg.zenoh.listen}, connect {cfg.zenoh.connect}, "
        f"tls {'on' if cfg.zenoh.tls else 'off'}",
        f"adapter    {cfg.adapter.name if cfg.adapter else '-'}",
        f"recorder   {'on: ' + str(cfg.recorder.directory) if cfg.recorder.enabled else 'off'}",
    ]
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    if args.config_cmd == "init":
        return _init(args)
    from lapctl.config import load_config
    from lapctl.exceptions import ConfigError
    from lapctl.preflight import preflight

    try:
        cfg = load_config(args.file)
        # Every check `lapctl run` makes before it starts (adapter, scenario, TLS, ...).
        pf = preflight(cfg)
        pf.raise_if_failed(str(args.file))
    except ConfigError as e:
        print(f"{e}", file=sys.stderr)
        return 2
    for w in pf.warnings:
        print(f"warning: {w}", file=sys.stderr)
    print(f"{args.file}: OK")
    print(summary(cfg))
    return 0
