"""Process-level pieces shared by the CLI commands: default config, sessions, signals, logging."""

from __future__ import annotations

import logging
import re
import signal
import sys
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from types import FrameType
from typing import TYPE_CHECKING, Any

from lapctl.exceptions import LapctlError
from lapctl.resources import PACKAGE_PREFIX, packaged_file, resolve_ref

if TYPE_CHECKING:  # numpy and pydantic load when a config is read, not at import (lapctl ctl)
    import numpy as np

    from lapctl.config.models import LapctlConfig


def default_config_path() -> Path:
    """The embedded default config: the packaged ``configs/sim.toml`` (:mod:`lapctl.resources`)."""
    return packaged_file("sim.toml")


def load(path: str | Path | None) -> tuple[LapctlConfig, Path, bool]:
    """``(config, its path, is_default)`` for ``--config`` (None: the embedded default;
    ``lapctl:<name>`` a packaged config, e.g. ``lapctl:sim-node.toml``)."""
    from lapctl.config.load import load_config

    if path is None:
        p = default_config_path()
        return load_config(p), p, True
    if str(path).startswith(PACKAGE_PREFIX):
        p = resolve_ref(str(path), None)
        return load_config(p), p, False
    return load_config(path), Path(path), False


_RUST_SOURCE = re.compile(r"\s+at\s+\S+\.rs:\d+\.?\s*$")


def zenoh_error_text(e: BaseException) -> str:
    """A Zenoh error's message without the library's source location (``at /.../x.rs:447.``)."""
    return _RUST_SOURCE.sub("", str(e)).strip() or type(e).__name__


def connect_hint(cfg: LapctlConfig) -> str:
    """How to point a client command at another daemon."""
    return ("point elsewhere with --connect ENDPOINT (e.g. tcp/192.168.1.10:7447), or --config "
            "FILE with the daemon's own config (its [zenoh] listen and [robot] name; "
            f"now robot {cfg.robot.name!r})")


def client_endpoints(cfg: LapctlConfig, connect: list[str] | None) -> list[str]:
    """Where a client (``ctl``, ``status``, ``sim``) connects: ``--connect`` or the router's
    listen endpoints (with 0.0.0.0 made loopback)."""
    if connect:
        return list(connect)
    if cfg.zenoh.mode == "client" and cfg.zenoh.connect:
        return list(cfg.zenoh.connect)
    return [ep.replace("0.0.0.0", "127.0.0.1") for ep in cfg.zenoh.listen] + list(
        cfg.zenoh.connect)


def open_client(cfg: LapctlConfig, connect: list[str] | None) -> Any:
    """A client Zenoh session to the daemon's router; :class:`LapctlError` if it cannot open."""
    from lapctl.net.session import open_session

    eps = client_endpoints(cfg, connect)
    try:
        return open_session(cfg.zenoh, mode="client", listen=[], connect=eps)
    except LapctlError:
        raise  # a config problem (e.g. TLS), already said for people
    except Exception as e:
        raise LapctlError(
            f"no lapctl daemon reachable at {', '.join(eps)} ({zenoh_error_text(e)}): start one "
            f"(lapctl run), or {connect_hint(cfg)}") from e


def load_gp_offline(cfg: LapctlConfig) -> tuple[np.ndarray, np.ndarray] | None:
    """The GP offline samples named by ``gp.offline_samples_path`` (None when unset)."""
    from lapctl.gp import load_offline_for

    return load_offline_for(cfg)


@contextmanager
def stop_on_signals(stop: Callable[[], None]) -> Iterator[None]:
    """Call ``stop()`` on SIGTERM and SIGINT while inside; restore the handlers afterwards."""

    def handler(signum: int, frame: FrameType | None) -> None:
        stop()

    old = {s: signal.signal(s, handler) for s in (signal.SIGTERM, signal.SIGINT)}
    try:
        yield
    finally:
        for s, h in old.items():
            signal.signal(s, h)


def setup_logging(level: str = "INFO") -> None:
    """Plain log lines on stderr (systemd adds its own timestamps)."""
    logging.basicConfig(
        level=getattr(logging, level.upper(), logging.INFO),
        format="%(asctime)s %(levelname)s %(name)s: %(message)s",
        stream=sys.stderr,
    )


def limit_blas_threads() -> None:
    """One BLAS thread in this process: a 6-joint QP gains nothing from threads, and OpenBLAS
    threads spinning on 2 shared cores made the controller cycle about 70x slower
    (docs/performance.md, "BLAS threads"). Works after numpy is imported (threadpoolctl)."""
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:  # pragma: no cover - a declared dependency
        logging.getLogger("lapctl").warning("threadpoolctl missing: BLAS may use threads")
        return
    threadpool_limits(limits=1, user_api="blas")
