"""Start-up of the commands people type most: ``lapctl --help``, ``ctl`` and ``status``.

Each is run as a fresh process (``python -m lapctl ...``), ``runs`` times, interleaved with
``python -c pass`` (the interpreter alone) so that the machine's load affects both alike. ``ctl``
and ``status`` are pointed at a loopback port nobody listens on: they load the config, import
what they need, try to connect and exit 2 at once, so their time is everything before the first
network exchange. The figures: median and p99 wall time [ms] of each, and the ratio of each
median to ``python -c pass``'s (issue 26: the three start in under 0.5 s).
"""

from __future__ import annotations

import socket
import subprocess
import sys
import time
from collections.abc import Callable
from typing import Any

import numpy as np

#: The target (issue 26): each command started and exited within this [s].
TARGET_S = 0.5


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def commands(port: int) -> dict[str, list[str]]:
    """The measured command lines (``python`` first: the baseline)."""
    ep = f"tcp/127.0.0.1:{port}"
    lapctl = [sys.executable, "-m", "lapctl"]
    return {
        "python_c_pass": [sys.executable, "-c", "pass"],
        "help": [*lapctl, "--help"],
        "ctl": [*lapctl, "ctl", "enable", "--connect", ep, "--timeout", "0.5"],
        "status": [*lapctl, "status", "--once", "--connect", ep, "--timeout", "0.5"],
    }


def _time_once(argv: list[str]) -> tuple[float, float, int]:
    """Wall time [s], CPU time of the child (user + system) [s] and its exit code."""
    import os

    t0 = time.perf_counter()
    p = subprocess.Popen(argv, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    _, status, ru = os.wait4(p.pid, 0)
    wall = time.perf_counter() - t0
    p.returncode = os.waitstatus_to_exitcode(status)
    return wall, ru.ru_utime + ru.ru_stime, p.returncode


def measure_startup(runs: int = 20,
                    progress: Callable[[int], None] | None = None) -> dict[str, Any]:
    """``{name: {p50_ms, p99_ms, ratio_p50, cpu_p50_ms, exit}}`` per command (wall time, its
    median over ``python -c pass``'s, the child's CPU time: user + system, which the machine's
    load changes less than the wall time), ``python_c_pass`` included, and whether each lapctl
    command's p99 is within :data:`TARGET_S`."""
    cmds = commands(_free_port())
    samples: dict[str, list[float]] = {k: [] for k in cmds}
    cpu: dict[str, list[float]] = {k: [] for k in cmds}
    codes: dict[str, set[int]] = {k: set() for k in cmds}
    for _ in range(runs):
        for name, argv in cmds.items():
            dt, c, rc = _time_once(argv)
            samples[name].append(dt)
            cpu[name].append(c)
            codes[name].add(rc)
        if progress is not None:
            progress(1)
    base = float(np.median(samples["python_c_pass"]))
    out: dict[str, Any] = {"runs": runs, "target_s": TARGET_S,
                           "method": "fresh process each run, interleaved with python -c pass; "
                                     "ctl/status against a closed loopback port (exit 2 at "
                                     "the first connection attempt)"}
    for name, v in samples.items():
        a = np.asarray(v) * 1e3
        p50, p99 = (float(x) for x in np.percentile(a, (50.0, 99.0)))
        row: dict[str, Any] = {"p50_ms": round(p50, 1), "p99_ms": round(p99, 1),
                               "ratio_p50": round(p50 / (base * 1e3), 2) if base > 0 else None,
                               "cpu_p50_ms": round(float(np.median(cpu[name])) * 1e3, 1),
                               "exit": sorted(codes[name])}
        if name != "python_c_pass":
            row["met"] = bool(p99 <= TARGET_S * 1e3)
        out[name] = row
    return out


def startup_text(s: dict[str, Any]) -> str:
    """A few lines for people."""
    lines = [f"start-up, {s['runs']} runs each (wall median / p99 [ms], median over python -c "
             "pass, CPU median [ms]):"]
    for name in ("python_c_pass", "help", "ctl", "status"):
        r = s[name]
        tail = "" if name == "python_c_pass" else (
            f"   {'within' if r['met'] else 'OVER'} {s['target_s'] * 1e3:.0f} ms at p99")
        lines.append(f"  {name:14s} {r['p50_ms']:7.1f} {r['p99_ms']:7.1f}   x{r['ratio_p50']:<6}"
                     f" cpu {r['cpu_p50_ms']:6.1f}" + tail)
    return "\n".join(lines)


__all__ = ["TARGET_S", "commands", "measure_startup", "startup_text"]
