"""Every check ``lapctl run`` makes before it moves anything, as one function (issue 11).

``lapctl config check`` and ``lapctl run`` both call :func:`preflight`, so a config that passes
the check does not fail at start for a reason the check could have seen: the adapter (known,
its options, the robot's limits within the arm's), the simulator's scenario, the GP offline
samples, the Zenoh links (TLS files, the private key's permissions, plain TCP off loopback) and
the recorder's directory. Nothing here creates a file or opens a session.
"""

from __future__ import annotations

import logging
import os
from dataclasses import dataclass, field
from pathlib import Path

from lapctl.config.models import STRATEGIES, LapctlConfig
from lapctl.exceptions import ConfigError, LapctlError


@dataclass(frozen=True)
class Preflight:
    """The outcome of :func:`preflight`: problems (``(toml_path, message)``) and warnings."""

    problems: list[tuple[str, str]] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return not self.problems

    def raise_if_failed(self, source: str) -> None:
        """:class:`ConfigError` listing every problem, if any."""
        if self.problems:
            raise ConfigError(f"{source}: {len(self.problems)} problem(s)", self.problems)


def _quiet_logger() -> logging.Logger:
    lg = logging.getLogger("lapctl.preflight.collect")
    lg.propagate = False
    if not lg.handlers:
        lg.addHandler(logging.NullHandler())
    return lg


def _writable_dir_problem(directory: Path) -> str | None:
    """Why ``directory`` could not be used for writing (None: it could), creating nothing."""
    d = directory.resolve()
    probe = d
    while not probe.exists():
        if probe.parent == probe:
            return f"{d}: no existing parent directory"
        probe = probe.parent
    if not probe.is_dir():
        return f"{probe} is not a directory"
    if not os.access(probe, os.W_OK | os.X_OK):
        return f"{probe} is not writable by this user" + ("" if probe == d else
                                                           f" (needed to create {d})")
    return None


def preflight(cfg: LapctlConfig, *, strategy: str | None = None,
              require_adapter: bool = True) -> Preflight:
    """Every problem ``lapctl run`` would meet with ``cfg`` before its first cycle."""
    problems: list[tuple[str, str]] = []
    warnings: list[str] = []

    # The adapter: known, options valid, robot limits within the arm's, its own static checks.
    if cfg.adapter is None:
        if require_adapter:
            problems.append(("adapter", "no [adapter] table: name the hardware adapter to drive"))
    else:
        from hw_adapters.registry import adapter_class

        try:
            cls = adapter_class(cfg.adapter.name)
        except LapctlError as e:
            problems.append(("adapter.name", str(e)))
        else:
            problems.extend(cls.check_config(cfg))  # type: ignore[attr-defined]

    from lapctl.config.calibration import check_calibration  # issue 26: no placeholders
    check_calibration(cfg, problems, warnings)

    if strategy is not None and strategy not in STRATEGIES:
        problems.append(("--strategy", f"{strategy!r} is not one of {', '.join(STRATEGIES)}"))

    # The GP offline samples the controller loads at start.
    if cfg.gp.offline_samples_path is not None:
        from lapctl.gp import input_names, read_offline_samples

        try:
            read_offline_samples(cfg.gp.offline_samples_path,
                                 input_names(cfg.gp.features, cfg.robot.n_joints))
        except Exception as e:
            problems.append(("gp.offline_samples_path", f"{type(e).__name__}: {e}"))

    # The Zenoh links of the daemon's session (as open_session checks them).
    from lapctl.net.session import check_link_security

    try:
        # A router is the daemon (its certificate must be the controller's); a client config
        # is a console or another node with its own role.
        role = "controller" if cfg.zenoh.mode == "router" else None
        sec = check_link_security(cfg.zenoh, role=role, logger=_quiet_logger())
        warnings.extend(sec.warnings)
    except ConfigError as e:
        problems.extend(e.problems or [("zenoh", str(e))])

    if cfg.recorder.enabled:
        why = _writable_dir_problem(cfg.recorder.directory)
        if why is not None:
            problems.append(("recorder.directory", why))
    return Preflight(problems, warnings)


__all__ = ["Preflight", "preflight"]
