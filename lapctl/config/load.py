"""Load a TOML file into :class:`LapctlConfig`, failing fast with the TOML path of each problem."""

from __future__ import annotations

import tomllib
from pathlib import Path
from typing import Any

from pydantic import ValidationError

from lapctl.config.models import LapctlConfig
from lapctl.exceptions import ConfigError
from lapctl.resources import PACKAGE_PREFIX, resolve_ref

_MAX_EXTENDS_DEPTH = 8


def _merge(base: dict[str, Any], over: dict[str, Any]) -> dict[str, Any]:
    """Deep-merge ``over`` into a copy of ``base``; tables merge, everything else replaces."""
    out = dict(base)
    for key, value in over.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = _merge(out[key], value)
        else:
            out[key] = value
    return out


def read_toml(path: str | Path, _chain: tuple[str, ...] = ()) -> dict[str, Any]:
    """Read a TOML file as a dict, resolving an optional top-level ``extends = "other.toml"``.

    ``extends`` is relative to the file that names it, or ``"lapctl:<name>"`` for a file lapctl
    carries (``"lapctl:default.toml"``); the extending file's keys win. An error in a file reached
    through ``extends`` names the whole chain. Relative paths in the result stay as written
    (resolved against the top file by the caller).
    """
    path = Path(path)
    chain = (*_chain, str(path))
    via = "" if not _chain else " (reached through extends: " + " -> ".join(chain) + ")"
    try:
        raw = path.read_bytes()
    except OSError as e:
        hint = ""
        if _chain:
            hint = ("; a relative extends is relative to the file that names it; "
                    'extends = "lapctl:default.toml" names the packaged default')
        raise ConfigError(f"cannot read config file {path}: {e.strerror}{via}{hint}") from e
    try:
        data = tomllib.loads(raw.decode("utf-8"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as e:
        raise ConfigError(f"{path}: not valid TOML: {e}{via}") from e
    parent = data.pop("extends", None)
    if parent is None:
        return data
    if not isinstance(parent, str):
        raise ConfigError(f"{path}: invalid{via}", [("extends", "must be a file path string")])
    if len(chain) > _MAX_EXTENDS_DEPTH:
        raise ConfigError(f"{path}: 'extends' nests deeper than {_MAX_EXTENDS_DEPTH} files{via}")
    try:
        parent_path = resolve_ref(parent, path.parent)
    except ConfigError as e:
        raise ConfigError(f"{path}: extends = {parent!r}: {e}{via}") from e
    if str(parent_path) in chain or str(parent_path.resolve()) in {
            str(Path(c).resolve()) for c in chain}:
        raise ConfigError(f"{path}: 'extends' loops: {' -> '.join((*chain, str(parent_path)))}")
    base = read_toml(parent_path, chain)
    return _merge(base, data)


def format_loc(loc: tuple[int | str, ...]) -> str:
    """TOML-style path of a pydantic error location: ``robot.qd_max_rad_s[2]``."""
    out = ""
    for part in loc:
        if isinstance(part, int):
            out += f"[{part}]"
        else:
            out += ("." if out else "") + str(part)
    return out or "<root>"


def validation_problems(err: ValidationError) -> list[tuple[str, str]]:
    """One ``(toml_path, message)`` per pydantic error."""
    problems = []
    for e in err.errors(include_url=False):
        loc = tuple(p for p in e["loc"] if not (isinstance(p, str) and p.startswith("function-")))
        msg = e["msg"]
        if e["type"] == "extra_forbidden":
            msg = "unknown key (typo?)"
        elif e["type"] == "missing":
            msg = "required key is missing (safety limits have no defaults)"
        problems.append((format_loc(loc), msg))
    return problems


def config_from_dict(data: dict[str, Any], source: str = "<dict>") -> LapctlConfig:
    """Validate a dict as a :class:`LapctlConfig`; raise :class:`ConfigError` listing every problem."""
    try:
        return LapctlConfig.model_validate(data)
    except ValidationError as e:
        problems = validation_problems(e)
        raise ConfigError(f"{source}: {len(problems)} problem(s)", problems) from e


def load_config(path: str | Path) -> LapctlConfig:
    """Load and validate a lapctl TOML file. Relative paths inside are resolved against it.

    ``"lapctl:<name>"`` names a config lapctl carries (``lapctl:sim.toml``,
    ``lapctl:robots/ur5e-scope.toml``: :mod:`lapctl.resources`).
    """
    path = resolve_ref(path, None) if str(path).startswith(PACKAGE_PREFIX) else Path(path)
    data = read_toml(path)
    cfg = config_from_dict(data, str(path))
    return resolve_paths(cfg, path.parent)


def resolve_paths(cfg: LapctlConfig, base_dir: Path) -> LapctlConfig:
    """Make the file paths in ``cfg`` absolute, relative to ``base_dir``."""

    def fix(p: Path | None) -> Path | None:
        if p is None or p.is_absolute():
            return p
        return (base_dir / p).resolve()

    updates: dict[str, Any] = {}
    if cfg.gp.offline_samples_path is not None:
        updates["gp"] = cfg.gp.model_copy(
            update={"offline_samples_path": fix(cfg.gp.offline_samples_path)}
        )
    if cfg.zenoh.tls is not None:
        tls = cfg.zenoh.tls
        updates["zenoh"] = cfg.zenoh.model_copy(
            update={
                "tls": tls.model_copy(
                    update={
                        "ca_path": fix(tls.ca_path),
                        "cert_path": fix(tls.cert_path),
                        "key_path": fix(tls.key_path),
                    }
                )
            }
        )
    updates["recorder"] = cfg.recorder.model_copy(
        update={"directory": fix(cfg.recorder.directory)}
    )
    return cfg.model_copy(update=updates)
