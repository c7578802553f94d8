"""``lapctl calibrate [gp] --config FILE --out FILE``: GP offline samples from a small excitation;
``lapctl calibrate trocar --joints FILE --out FRAGMENT.toml``: the trocar point from pivots.

``gp`` runs the daemon loop (supervisor, watchdog, safety filter, adapter) with an excitation
instead of the controller's command; the instruments should be held still in view meanwhile.
The file is what ``gp.offline_samples_path`` names for the daemon to load.

``trocar`` reads joint states recorded while the scope was pivoted by hand in the port (a flight
recording's ``in/joint_state``, or a CSV with one joint state per row), intersects the shaft
lines in the least-squares sense (:mod:`lapctl.kinematics.pivot`), prints the residual and the
conditioning, and writes a ``[robot.trocar]`` fragment with ``p_in_base_m``.

``camera`` and ``hand-eye`` (:mod:`lapctl.vision.calibrate`, docs/vision.md section 9): the lens's
intrinsics and distortion from target views (a ``[lens]`` and ``[camera]`` fragment), and
``camera_in_flange_*`` from flange poses and target views (a ``[camera]`` fragment).
"""

from __future__ import annotations

import argparse
import logging
import sys
from typing import TYPE_CHECKING

from lapctl.commands import CONFIG_HELP, add_log_level

if TYPE_CHECKING:
    import numpy as np

NAME = "calibrate"
HELP = ("record GP offline samples with a small excitation (gp), estimate the trocar point "
        "from pivots (trocar), the lens from target views (camera) or camera_in_flange from "
        "flange poses and target views (hand-eye)")
EPILOG = """\
exit codes: 0 done; 1 fewer samples than asked (gp); 2 a config or input problem (a real arm
needs a filled-in [robot.calibration] for gp, which moves it; trocar, camera and hand-eye only
read)."""


def add_arguments(p: argparse.ArgumentParser) -> None:
    from lapctl.vision.calibrate import add_arguments as add_vision_arguments

    p.add_argument("what", nargs="?", choices=("gp", "trocar", "camera", "hand-eye"),
                   default="gp", help="gp (default): GP offline samples; trocar: the trocar "
                   "point; camera: intrinsics and distortion; hand-eye: camera_in_flange")
    p.add_argument("--config", help=CONFIG_HELP + "; default: lapctl:sim.toml")
    p.add_argument("--out", required=True,
                   help="gp: output .npz file (lapctl-gp-offline format); trocar: output .toml "
                   "fragment; camera/hand-eye: output .toml fragment, and a .png beside it")
    p.add_argument("--joints", help="trocar: joint states while pivoting (.mcap recording(s) "
                   "directory or file, or .csv with one state per row); hand-eye: the recording "
                   "of the stations")
    p.add_argument("--min-eigenvalue", type=float, default=None,
                   help="trocar: smallest accepted eigenvalue of the normalized line matrix "
                   "(default 3e-3, about 3 deg of spread)")
    p.add_argument("--samples", type=int, default=None,
                   help="samples to collect (default: gp.offline_max, the paper's 50)")
    p.add_argument("--amplitude", type=float, default=0.1,
                   help="excitation amplitude as a fraction of each joint's speed limit (0.1)")
    p.add_argument("--timeout", type=float, default=30.0, help="give up after S seconds (30)")
    p.add_argument("--scenario", default="calibration-still",
                   help="sim adapter only: the scenario to calibrate in (default: "
                   "calibration-still, the instrument held still)")
    add_log_level(p)
    add_vision_arguments(p)


def run(args: argparse.Namespace) -> int:
    if args.what == "trocar":
        return run_trocar(args)
    if args.what in ("camera", "hand-eye"):
        from lapctl.vision.calibrate import run as run_vision

        return run_vision(args)
    return run_gp(args)


def read_joint_states(path: str, n: int) -> np.ndarray:
    """Joint states (m, n) [rad] from a recording (``in/joint_state``) or a CSV file."""
    from pathlib import Path

    import numpy as np

    from lapctl.exceptions import ConfigError

    p = Path(path)
    if p.is_dir() or p.suffix == ".mcap":
        from lapctl.recorder.reader import read_recordings, recording_files

        rows = [m["q"] for _, _, m in read_recordings(recording_files([p]),
                                                      channels=["in/joint_state"])]
    elif p.suffix == ".csv":
        try:
            data = np.genfromtxt(p, delimiter=",", names=None, dtype=float, comments="#")
        except (OSError, ValueError) as e:
            raise ConfigError(f"{p}: cannot read joint states: {e}") from e
        data = np.atleast_2d(data)
        if data.size and np.all(np.isnan(data[0])):  # a header row
            data = data[1:]
        rows = list(data)
    else:
        raise ConfigError(f"{p}: joint states must be a .mcap recording or a .csv file")
    Q = np.array([np.asarray(r, dtype=float) for r in rows if len(r) == n])
    if len(rows) and Q.shape[0] != len(rows):
        raise ConfigError(f"{p}: {len(rows) - Q.shape[0]} joint states do not have {n} joints")
    Q = Q.reshape(-1, n)
    keep = np.all(np.isfinite(Q), axis=1)
    return Q[keep]


def run_trocar(args: argparse.Namespace) -> int:
    """``lapctl calibrate trocar``: the least-squares trocar point of recorded pivots."""
    import datetime
    from pathlib import Path

    from lapctl.daemon.app import load
    from lapctl.exceptions import ConfigError
    from lapctl.kinematics.dh import DHArm
    from lapctl.kinematics.pivot import MIN_EIGENVALUE, calibrate_trocar
    from lapctl.kinematics.rcm import RcmModel, hand_eye

    if not args.joints:
        raise ConfigError("calibrate trocar needs --joints (a recording or a CSV of joint states)")
    cfg, path, _ = load(args.config)
    tr = cfg.robot.trocar
    axis = (0.0, 0.0, 1.0) if tr is None else tuple(tr.shaft_axis_in_camera)
    model = RcmModel.create(DHArm.from_config(cfg.robot), hand_eye(cfg), (0.0, 0.0, 0.0), axis)
    Q = read_joint_states(args.joints, cfg.robot.n_joints)
    est = calibrate_trocar(model, Q, args.min_eigenvalue or MIN_EIGENVALUE)
    p = est.p_trocar_in_base_m
    summary = (f"{est.lines} shaft lines: residual rms {est.residual_rms_m * 1e3:.3f} mm, "
               f"max {est.residual_max_m * 1e3:.3f} mm; spread {est.spread_deg:.1f} deg, "
               f"smallest eigenvalue {est.min_eigenvalue:.3g} (condition {est.condition:.3g}); "
               f"insertion {est.insertion_min_m * 1e3:.1f}-{est.insertion_max_m * 1e3:.1f} mm")
    print(f"trocar point in base: [{p[0]:.5f}, {p[1]:.5f}, {p[2]:.5f}] m")
    print(summary)
    stamp = datetime.datetime.now(datetime.UTC).strftime("%Y-%m-%d %H:%M UTC")
    text = (
        f"# lapctl calibrate trocar, {stamp}: {Path(args.joints).name} with {path}\n"
        f"# {summary}\n"
        "# Merge into the [robot.trocar] table of the config (the limits stay as they are).\n"
        "[robot.trocar]\n"
        f"p_in_base_m = [{p[0]:.6f}, {p[1]:.6f}, {p[2]:.6f}]\n"
    )
    Path(args.out).write_text(text, encoding="utf-8")
    print(f"{args.out}: written")
    if tr is not None and est.residual_max_m > tr.lateral_tolerance_m * 3:
        print(f"lapctl calibrate trocar: the largest line distance "
              f"{est.residual_max_m * 1e3:.2f} mm is beyond 3x the lateral tolerance "
              f"({tr.lateral_tolerance_m * 1e3:.2f} mm): check the hand-eye calibration",
              file=sys.stderr)
    return 0


def run_gp(args: argparse.Namespace) -> int:
    from hw_adapters.registry import load_adapter
    from lapctl.controller import Controller
    from lapctl.daemon.app import limit_blas_threads, load, setup_logging, stop_on_signals
    from lapctl.daemon.calibration import ExcitationController
    from lapctl.daemon.node import Daemon
    from lapctl.exceptions import ConfigError
    from lapctl.gp import input_names, read_offline_samples, save_offline_samples
    from lapctl.net.session import open_session

    setup_logging(args.log_level)
    limit_blas_threads()
    log = logging.getLogger("lapctl.calibrate")
    cfg, path, _ = load(args.config)
    if cfg.adapter is None:
        raise ConfigError(f"{path}: no [adapter] table")
    # The excitation moves the arm: its geometry and camera must have been measured.
    from lapctl.config.calibration import check_calibration

    problems: list[tuple[str, str]] = []
    warnings: list[str] = []
    check_calibration(cfg, problems, warnings)
    if problems:
        raise ConfigError(f"{path}: {len(problems)} problem(s)", problems)
    for w in warnings:
        log.warning("%s", w)
    if not 0.0 < args.amplitude <= 0.3:
        raise ConfigError("--amplitude must be in (0, 0.3]: a calibration is a small excitation")
    n_samples = args.samples or cfg.gp.offline_max
    names = input_names(cfg.gp.features, cfg.robot.n_joints)
    ad = cfg.adapter
    if ad.name == "sim":
        opts = dict(ad.options)
        opts["scenario"] = args.scenario
        cfg = cfg.model_copy(update={"adapter": ad.model_copy(update={"options": opts})})
    session = open_session(cfg.zenoh)
    try:
        adapter = load_adapter(ad.name, cfg, session)
        exc = ExcitationController(cfg, Controller(cfg), n_samples, amplitude_frac=args.amplitude)
        daemon = Daemon(cfg, session=session, adapter=adapter, controller=exc,
                        enable_on_start=True)
        exc.on_done = daemon.request_stop
        with stop_on_signals(daemon.request_stop):
            summary = daemon.run(args.timeout)
    finally:
        session.close()
    Z, Y = exc.samples()
    log.info("calibration ended (%s): %d samples, %d refused, %d faults", exc.stop_reason or
             "timeout", Z.shape[0], exc.counters["samples_rejected"], summary["faults"])
    if Z.shape[0] == 0:
        print(f"lapctl calibrate: no residual samples recorded ({exc.stop_reason or 'timeout'}); "
              "are the keypoints and joint states arriving?", file=sys.stderr)
        return 1
    save_offline_samples(args.out, Z, Y, names)
    read_offline_samples(args.out, names)  # what the daemon will do: fail here, not there
    print(f"{args.out}: {Z.shape[0]} samples (z: {', '.join(names)}); "
          f"mean |y| {float(abs(Y).mean()):.3g} 1/s; stop: {exc.stop_reason or 'timeout'}")
    if Z.shape[0] < n_samples:
        print(f"lapctl calibrate: only {Z.shape[0]} of {n_samples} samples", file=sys.stderr)
        return 1
    return 0
