"""What made a result: lapctl's version, the commit, the config's digest and the command line.

Every ``results.json``, ``results.md``, recording and bench JSON carries :func:`provenance`, so a
figure in a paper can be traced to the code and the configuration that produced it:

- ``lapctl_version``: the installed distribution's version (``importlib.metadata``), else the
  package's ``__version__``;
- ``commit``: ``git describe --always --dirty --tags`` of the checkout lapctl runs from, None
  when it is not a git checkout (an installed wheel);
- ``config_sha256``: SHA-256 of the validated configuration as JSON with sorted keys
  (:func:`config_digest`; the same file on another machine, with other absolute paths inside,
  gives another digest: it names the configuration as it ran);
- ``command``: the command line, ``lapctl`` and its arguments as typed (shell-quoted);
- ``python``, ``created_utc``.

Light: imports nothing beyond the standard library until asked.
"""

from __future__ import annotations

import functools
import sys
from pathlib import Path
from typing import Any


def version() -> str:
    """lapctl's version: the installed distribution's, else ``lapctl.__version__``."""
    import importlib.metadata

    try:
        return importlib.metadata.version("lapctl")
    except importlib.metadata.PackageNotFoundError:
        from lapctl import __version__

        return __version__


@functools.cache
def commit() -> str | None:
    """``git describe --always --dirty --tags`` of the checkout holding this package (None: not
    a git checkout, or git is not installed)."""
    import subprocess

    src = Path(__file__).resolve().parent.parent
    if not (src / ".git").exists():
        return None
    try:
        r = subprocess.run(["git", "-C", str(src), "describe", "--always", "--dirty", "--tags"],
                           capture_output=True, text=True, timeout=5.0)
    except (OSError, subprocess.SubprocessError):
        return None
    out = r.stdout.strip()
    return out if r.returncode == 0 and out else None


def config_digest(cfg: Any) -> str:
    """SHA-256 (hex) of a validated configuration (a pydantic model or a plain dict) as JSON
    with sorted keys."""
    import hashlib
    import json

    data = cfg.model_dump(mode="json") if hasattr(cfg, "model_dump") else cfg
    text = json.dumps(data, sort_keys=True, separators=(",", ":"), default=str)
    return hashlib.sha256(text.encode("utf-8")).hexdigest()


#: The arguments :func:`lapctl.cli.main` parsed (None: not called; then ``sys.argv``).
_ARGV: list[str] | None = None


def set_command(argv: list[str]) -> None:
    """Record the arguments of this ``lapctl`` invocation (``lapctl.cli.main`` calls it, so a
    command run in-process names its own arguments, not its host's)."""
    global _ARGV
    _ARGV = list(argv)


def command_line(argv: list[str] | None = None) -> str:
    """The command line as typed: ``lapctl`` and its arguments, shell-quoted."""
    import shlex

    if argv is None:
        argv = _ARGV if _ARGV is not None else sys.argv[1:]
    return shlex.join(["lapctl", *argv])


def provenance(cfg: Any = None, argv: list[str] | None = None) -> dict[str, Any]:
    """The provenance record (see the module docstring); ``config_sha256`` None without ``cfg``."""
    import datetime
    import platform

    return {
        "lapctl_version": version(),
        "commit": commit(),
        "config_sha256": None if cfg is None else config_digest(cfg),
        "command": command_line(argv),
        "python": platform.python_version(),
        "created_utc": datetime.datetime.now(datetime.UTC).strftime("%Y-%m-%dT%H:%M:%SZ"),
    }


def provenance_markdown(p: dict[str, Any]) -> str:
    """One Markdown line of a provenance record, for the foot of a report."""
    sha = p.get("config_sha256")
    commit = p.get("commit") or "unknown (not a git checkout)"
    digest = sha[:16] + "..." if sha else "-"
    return (f"lapctl {p['lapctl_version']}, commit {commit}, config sha256 {digest}, "
            f"{p.get('created_utc', '')}: `{p['command']}`")


def version_line() -> str:
    """``lapctl --version``: version, commit (or where lapctl is installed) and Python."""
    import platform

    c = commit()
    where = f"commit {c}" if c else f"installed in {Path(__file__).resolve().parent}"
    return f"lapctl {version()} ({where}; Python {platform.python_version()})"


__all__ = [
    "command_line",
    "commit",
    "config_digest",
    "provenance",
    "provenance_markdown",
    "set_command",
    "version",
    "version_line",
]
