"""The table of faults: what each one sends or does, what the daemon must show, how it recovers.

One entry per fault class of issue 5 (docs/method.md section 7 and docs/wire.md). The same table drives the fault
suite (``tests/faults/test_inputs.py``, ``test_injected.py``), the soak (``scripts/soak.py``)
and the table in ``docs/reliability.md``. An entry's ``inject`` acts on a :class:`Rig` (the bench of the tests or
the soak's relay) and returns an :class:`Injected`: when the cause began and ended, and how much
the entry's counter must have grown.

Outcomes (docs/method.md section 7):

- ``drop``: the message is dropped and counted; the state does not change (no hold or fault
  *because of it*; a loaded machine may still hold for a late joint state now and then).
- ``hold``: zero velocity while the cause lasts, back to ``active`` by itself once it clears.
- ``fault``: zero velocity and a latched ``fault``; ``ctl reset`` + ``enable`` resume.

Entries with ``hooks`` need the injection launcher (``tests/faults/inject_child.py``): the daemon
has no switch to make its solver or its adapter fail, so the launcher wraps them.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Literal, Protocol

import msgpack

from lapctl.controller.types import Keypoint, KeypointFrame
from lapctl.wire import Keys
from lapctl.wire.encode import encode_keypoints
from lapctl.wire.limits import INT63_MAX

MS = 1_000_000
#: Spacing of injected messages [s]: more than one loop period, so that each lands in its own
#: tick (joint state, target, instruments and deadman are rings of one message).
GAP_S = 0.012
#: Key of the injection launcher's switch (relative to ``lapctl/<robot>``).
INJECT_KEY = "test/inject"


class Source(Protocol):
    """The robot driver and vision node (the bench's own node, or the soak's relay of the sim)."""

    pub_js: Any
    pub_kp: Any
    js_paused: bool
    kp_paused: bool
    rate_factor: int
    last_js_stamp_ns: int
    last_kp_stamp_ns: int
    sent: dict[str, int]
    #: Input keys (``joint_state``, ``instruments``, ...) that this node also publishes on: an
    #: injected message there can be overwritten unread (a ring of one message per tick).
    shared_keys: tuple[str, ...]

    def joint_state(self, stamp_ns: int, seq: int | None = None) -> bytes: ...

    def keypoints(self, stamp_ns: int, seq: int | None = None) -> bytes: ...

    def do(self, action: Callable[[Any, int], None]) -> Any: ...


class Rig(Protocol):
    """What an injection needs: raw publishing, the robot node, the process, the hook switch."""

    keys: Keys
    robot: Source

    def put(self, key: str, payload: bytes) -> None: ...

    def pause(self) -> None: ...

    def resume(self) -> None: ...

    def ctl_raw(self, payload: bytes, timeout_s: float = 3.0) -> Any: ...

    #: The daemon's router endpoint, for the attack clients.
    attack_endpoint: str


@dataclass
class Injected:
    """When the cause began (``t_cause_ns``) and ended (``t_clear_ns``), on the wall clock, and
    the least growth of the entry's counter it must produce."""

    t_cause_ns: int
    t_clear_ns: int
    expect_min: int


Outcome = Literal["drop", "hold", "fault"]


@dataclass(frozen=True)
class Fault:
    """One row of the fault table.

    ``counter``: dotted path into ``out/status`` (``*`` sums over the keys of that level).
    ``reasons``: the hold / fault reasons accepted (``outcome`` hold or fault).
    ``known_bug``: why the daemon does not (yet) do what docs/method.md section 7 asks for this row:
    the suite marks the row xfail (strict) and the soak leaves it out.
    ``zero_within_ms``: for the loss of a stream (``t_cause_ns`` = the stamp of its last
    message), every command of a cycle later than this after ``t_cause_ns``, until the stream
    resumes, must be zero. Without it (injected faults): the failing cycles command zero.
    """

    name: str
    injected: str
    outcome: Outcome
    counter: str
    inject: Callable[[Rig], Injected]
    reasons: tuple[str, ...] = ()
    zero_within_ms: float | None = None
    hooks: bool = False
    recovery: str = "none needed"
    known_bug: str = ""
    zero_text: str = ""
    #: Only meaningful while the controller solves QPs (not inactive in the comfort disk).
    needs_solving: bool = False

    @property
    def handling(self) -> str:
        """The row's 'how it is handled' text for the docs."""
        if self.outcome == "drop":
            return "dropped and counted, state unchanged"
        if self.zero_text:
            zero = self.zero_text
        elif self.zero_within_ms is not None:
            zero = f"zero velocity {self.zero_within_ms:.0f} ms after the last message"
        else:
            zero = "zero velocity in the failing cycles"
        return f"{zero}; {self.outcome} ({' / '.join(self.reasons)})"


def read_counter(status: dict[str, Any], path: str) -> int:
    """The integer at dotted ``path`` in a status body; ``*`` sums over a level; missing: 0."""
    return _read(status, path.split("."))


def _read(node: Any, parts: list[str]) -> int:
    if not parts:
        return int(node) if isinstance(node, (int, float)) and not isinstance(node, bool) else 0
    head, rest = parts[0], parts[1:]
    if not isinstance(node, dict):
        return 0
    if head == "*":
        return sum(_read(v, rest) for v in node.values())
    return _read(node.get(head), rest) if head in node else 0


# --------------------------------------------------------------------------- payload helpers


def _pack(body: dict[str, Any], seq: int = 1, stamp_ns: int | None = None,
          envelope: bool = True) -> bytes:
    msg: dict[str, Any] = {}
    if envelope:
        msg = {"v": 1, "seq": seq, "stamp_ns": time.time_ns() if stamp_ns is None else stamp_ns}
    msg.update(body)
    return bytes(msgpack.packb(msg, use_bin_type=True))


def _kp_body(u: Any = 1000.0, v: Any = 512.0, depth: Any = 0.08, conf: Any = 1.0,
             pid: Any = "tool1") -> dict[str, Any]:
    return {"frame_stamp_ns": time.time_ns() - 5 * MS,
            "points": [{"id": pid, "u": u, "v": v, "depth_m": depth, "conf": conf}]}


_Q = [0.0, -1.5707963267948966, 1.5707963267948966, -1.5707963267948966, -1.5707963267948966,
      0.0]


def _js_body(q: Any = None, qd: Any = None) -> dict[str, Any]:
    return {"q": list(_Q) if q is None else q, "qd": [0.0] * 6 if qd is None else qd}


def _send(rig: Rig, items: list[tuple[str, bytes]]) -> Injected:
    """Publish ``(key name, payload)`` items, :data:`GAP_S` apart; joint-state items go out from
    the robot node's thread (between its own messages, so none is overwritten unread).

    Expects every item counted on keys nobody else publishes, and one joint-state item: the
    robot's next message can still land in the same tick as an injected one on a loaded
    machine. Items on the node's other shared keys are sent, not expected.
    """
    t0 = time.time_ns()
    js = [p for k, p in items if k == "joint_state"]
    other = [(k, p) for k, p in items if k != "joint_state"]
    done = None
    if js:
        def action(node: Any, now_ns: int) -> None:
            for p in js:
                node.pub_js.put(p)
                # Two ticks before the robot's next message: on a loaded CI machine a tick can
                # start more than one period late, and the ring of one would lose the item.
                time.sleep(2 * GAP_S)

        done = rig.robot.do(action)
    for k, p in other:
        rig.put(getattr(rig.keys, k), p)
        time.sleep(GAP_S)
    if done is not None:
        done.wait(5.0)
    shared = rig.robot.shared_keys
    return Injected(t0, time.time_ns(),
                    sum(1 for k, _ in other if k not in shared) + min(1, len(js)))


# --------------------------------------------------------------------------- the injections


def malformed(rig: Rig) -> Injected:
    good = _pack(_js_body())
    bad = [b"\xc1", b"", good[:-3], good + b"\x00", msgpack.packb([1, 2, 3]), b"\x92\x01",
           bytes(range(7, 47))]
    items = [("keypoints", p) for p in bad] + [
        ("target", b"\xc1"), ("instruments", good[:10]), ("deadman", b"\xff\xff"),
        ("joint_state", b"\x93"), ("joint_state", good[:-1])]
    return _send(rig, items)


def wrong_types(rig: Rig) -> Injected:
    items = [
        ("keypoints", _pack(_kp_body(u="1000"))),
        ("keypoints", _pack(_kp_body(conf=True))),
        ("keypoints", _pack({"frame_stamp_ns": 1.5, "points": []})),
        ("keypoints", _pack({"frame_stamp_ns": time.time_ns(), "points": {"id": "tool1"}})),
        ("keypoints", _pack({"v": 1, "seq": 1.0, "stamp_ns": time.time_ns()}, envelope=False)),
        ("keypoints", _pack({"v": 1, "seq": 1, "stamp_ns": str(time.time_ns())},
                            envelope=False)),
        ("target", _pack({"id": 7, "phase": "work", "uv": [1.0, 2.0]})),
        ("deadman", _pack({"held": 1})),
        ("joint_state", _pack(_js_body(q=["0"] * 6))),
        ("joint_state", _pack(_js_body(qd=[True] * 6))),
    ]
    return _send(rig, items)


def missing_fields(rig: Rig) -> Injected:
    now = time.time_ns()
    items = [
        ("keypoints", _pack({"frame_stamp_ns": now})),
        ("keypoints", _pack({"points": []})),
        ("keypoints", _pack({"frame_stamp_ns": now, "points": [{"id": "tool1", "u": 1.0}]})),
        ("keypoints", _pack({"v": 1, "stamp_ns": now, **_kp_body()}, envelope=False)),
        ("keypoints", _pack({"v": 1, "seq": 3, **_kp_body()}, envelope=False)),
        ("target", _pack({"id": "L1", "uv": [1.0, 2.0]})),
        ("instruments", _pack({})),
        ("joint_state", _pack({"q": list(_Q)})),
    ]
    return _send(rig, items)


def nan_inf(rig: Rig) -> Injected:
    nan, inf = float("nan"), float("inf")
    items = [
        ("keypoints", _pack(_kp_body(u=nan))),
        ("keypoints", _pack(_kp_body(v=-inf))),
        ("keypoints", _pack(_kp_body(depth=inf))),
        ("keypoints", _pack(_kp_body(conf=nan))),
        ("target", _pack({"id": "L1", "phase": "work", "p": [0.1, nan, 0.3]})),
        ("instruments", _pack({"tips": [{"id": "tool1", "p": [inf, 0.0, 0.0]}]})),
        ("joint_state", _pack(_js_body(q=[*_Q[:5], nan]))),
        ("joint_state", _pack(_js_body(qd=[inf, 0.0, 0.0, 0.0, 0.0, 0.0]))),
    ]
    return _send(rig, items)


def out_of_range(rig: Rig) -> Injected:
    items = [
        ("keypoints", _pack({**_kp_body(), "frame_stamp_ns": 2**63})),
        ("keypoints", _pack(_kp_body(pid="t" * 65))),
        ("keypoints", _pack(_kp_body(conf=2.0))),
        ("keypoints", _pack({"v": 1, "seq": -1, "stamp_ns": time.time_ns(), **_kp_body()},
                            envelope=False)),
        ("target", _pack({"id": "L1", "phase": "warp", "uv": [1.0, 2.0]})),
        ("instruments", _pack({"tips": [{"id": "tool1", "p": [1.0e4, 0.0, 0.0]}]})),
        ("joint_state", _pack(_js_body(q=[100.0, *_Q[1:]]))),
        ("joint_state", _pack(_js_body(qd=[1.0e6, 0.0, 0.0, 0.0, 0.0, 0.0]))),
    ]
    return _send(rig, items)


def points_outside(rig: Rig) -> Injected:
    """Frames judged point by point (issue 13): in three of the robot node's own frames (its seq),
    tool1 far outside the image or the depth range beside a valid tool2; the bad point is dropped
    and counted, the frame kept."""

    def action(node: Any, now_ns: int) -> None:
        for bad in ((1.0e9, 512.0, None), (640.0, -1.0e6, None), (640.0, 512.0, 5.0)):
            t = time.time_ns()
            fr = KeypointFrame(t - 5 * MS, (Keypoint("tool1", *bad, 1.0),
                                            Keypoint("tool2", 640.0, 512.0, None, 1.0)))
            seq = node.kp_seq
            node.kp_seq += 1
            node.pub_kp.put(encode_keypoints(fr, seq=seq, stamp_ns=t))
            time.sleep(GAP_S)

    t = _stream_action(rig, action)
    t.expect_min = 3
    return t


def huge_arrays(rig: Rig) -> Injected:
    many = [{"id": f"p{i}", "u": 1.0, "v": 1.0, "depth_m": None, "conf": 1.0} for i in range(65)]
    items = [
        ("keypoints", _pack({"frame_stamp_ns": time.time_ns(), "points": many})),
        ("keypoints", _pack({"frame_stamp_ns": time.time_ns(), "points": [0] * 1000})),
        ("keypoints", _pack(_kp_body(pid="x" * 10_000))),
        ("keypoints", b"\xdd\xff\xff\xff\xff"),           # an array header of 2^32 - 1 entries
    ]
    # Over the sessions' transport cap (lapctl.net.session.MAX_MESSAGE_BYTES, issue 11): dropped
    # by the daemon's Zenoh transport before any buffer grows for them, so no counter sees
    # them; sent anyway, to show that nothing else happens.
    oversized = [
        ("keypoints", _pack({"pad": b"\x00" * 2_000_000})),  # a 2 MB message
        ("target", _pack({"id": "L1", "phase": "work", "uv": [1.0] * 100_000})),
        ("joint_state", _pack(_js_body(q=[0.0] * 200_000))),
    ]
    inj = _send(rig, items)
    for k, p in oversized:
        rig.put(getattr(rig.keys, k), p)
        time.sleep(GAP_S)
    inj.t_clear_ns = time.time_ns()
    return inj


def wrong_joint_count(rig: Rig) -> Injected:
    items = [
        ("joint_state", _pack(_js_body(q=_Q[:5]))),
        ("joint_state", _pack(_js_body(q=[*_Q, 0.0]))),
        ("joint_state", _pack(_js_body(qd=[0.0] * 12))),
        ("joint_state", _pack(_js_body(q=[]))),
        ("instruments", _pack({"tips": [{"id": "tool1", "p": [0.1, 0.2]}]})),
        ("target", _pack({"id": "L1", "phase": "work", "uv": [1.0, 2.0, 3.0]})),
    ]
    return _send(rig, items)


def _stream_action(rig: Rig, action: Callable[[Any, int], None]) -> Injected:
    t0 = time.time_ns()
    rig.robot.do(action).wait(5.0)
    return Injected(t0, time.time_ns(), 0)


def out_of_order(rig: Rig) -> Injected:
    """A message overtaken by the next one (network reordering), on both streams, 3 times."""

    def action(node: Any, now_ns: int) -> None:
        for _ in range(3):
            t = time.time_ns()
            kp_old, js_old = node.keypoints(t), node.joint_state(t)
            kp_new, js_new = node.keypoints(t + 1000), node.joint_state(t + 1000)
            node.pub_kp.put(kp_new)
            node.pub_js.put(js_new)
            time.sleep(GAP_S)
            node.pub_kp.put(kp_old)
            node.pub_js.put(js_old)
            time.sleep(GAP_S)

    t = _stream_action(rig, action)
    t.expect_min = 3 + 1
    return t


def duplicates(rig: Rig) -> Injected:
    """The same message (same ``seq`` and ``stamp_ns``) twice, on both streams, 3 times."""

    def action(node: Any, now_ns: int) -> None:
        for _ in range(3):
            t = time.time_ns()
            kp, js = node.keypoints(t), node.joint_state(t)
            node.pub_kp.put(kp)
            node.pub_js.put(js)
            time.sleep(GAP_S)
            node.pub_kp.put(kp)
            node.pub_js.put(js)
            time.sleep(GAP_S)

    t = _stream_action(rig, action)
    t.expect_min = 3 + 1
    return t


def stale_stamps(rig: Rig) -> Injected:
    """Valid content stamped long ago (a delayed link): 0.2 s and 1 s old, and epoch 0."""

    def action(node: Any, now_ns: int) -> None:
        for age_ns in (200 * MS, 1000 * MS, time.time_ns() - 1):
            t = time.time_ns() - age_ns
            node.pub_kp.put(node.keypoints(t))
            node.pub_js.put(node.joint_state(t))
            time.sleep(GAP_S)

    t = _stream_action(rig, action)
    t.expect_min = 3 + 1
    return t


def future_stamps(rig: Rig) -> Injected:
    """Valid content stamped in the future: 0.2 s, 10 s, and the largest stamp there is."""

    def action(node: Any, now_ns: int) -> None:
        for t in (time.time_ns() + 200 * MS, time.time_ns() + 10_000 * MS, INT63_MAX):
            node.pub_kp.put(node.keypoints(t))
            node.pub_js.put(node.joint_state(t))
            time.sleep(GAP_S)

    t = _stream_action(rig, action)
    t.expect_min = 3 + 1
    return t


FLOOD_S = 1.0


def flood(rig: Rig) -> Injected:
    """Both streams at 10 times their rate for 1 s (valid, fresh messages)."""
    t0 = time.time_ns()
    sent0 = rig.robot.sent["keypoints"]
    rig.robot.rate_factor = 10
    time.sleep(FLOOD_S)
    rig.robot.rate_factor = 1
    n = rig.robot.sent["keypoints"] - sent0
    # Every keypoint frame is read (a ring of 8 per tick); counted as received.
    return Injected(t0, time.time_ns(), int(0.8 * n))


def garbage_flood(rig: Rig) -> Injected:
    """Malformed messages at 1 kHz for 1 s on ``in/keypoints`` (10 times the joint-state rate)."""
    t0 = time.time_ns()
    key = rig.keys.keypoints
    n = 0
    end = time.monotonic() + FLOOD_S
    while time.monotonic() < end:
        rig.put(key, b"\xc1garbage")
        n += 1
        time.sleep(0.001)
    # A ring of 8 per 10 ms tick keeps up with 1 kHz; allow for a loaded machine.
    return Injected(t0, time.time_ns(), int(0.5 * n))


def keypoint_dropout(rig: Rig) -> Injected:
    """No keypoints for 0.4 s (the vision node stalls), then they resume."""
    rig.robot.kp_paused = True
    time.sleep(0.4)
    t_cause = rig.robot.last_kp_stamp_ns
    rig.robot.kp_paused = False
    return Injected(t_cause, time.time_ns(), 1)


def joint_state_gap(rig: Rig) -> Injected:
    """No joint state for 0.15 s (beyond joint_state_timeout_s, short of joint_state_fault_s)."""
    rig.robot.js_paused = True
    time.sleep(0.15)
    t_cause = rig.robot.last_js_stamp_ns
    rig.robot.js_paused = False
    return Injected(t_cause, time.time_ns(), 1)


def joint_state_loss(rig: Rig) -> Injected:
    """No joint state for 0.8 s (beyond joint_state_fault_s): the robot link is lost."""
    rig.robot.js_paused = True
    time.sleep(0.8)
    t_cause = rig.robot.last_js_stamp_ns
    rig.robot.js_paused = False
    return Injected(t_cause, time.time_ns(), 1)


def process_frozen(rig: Rig) -> Injected:
    """The daemon process frozen (SIGSTOP) for 0.25 s: loop and stall watchdog together."""
    t0 = time.time_ns()
    rig.pause()
    time.sleep(0.25)
    rig.resume()
    # At least 20 deadlines of 10 ms were skipped when the loop woke up.
    return Injected(t0, time.time_ns(), 20)


def bad_ctl(rig: Rig) -> Injected:
    """``ctl`` queries that are garbage, name no known command, or have wrong types."""
    t0 = time.time_ns()
    payloads = [b"\xc1", _pack({"cmd": "launch"}), _pack({"cmd": 1}),
                _pack({"cmd": "set_strategy"}), _pack({"cmd": "set_strategy", "strategy": "x"})]
    for p in payloads:
        reply = rig.ctl_raw(p)
        if reply is None or reply.ok:
            raise AssertionError(f"ctl {p!r}: expected a refusal, got {reply}")
    return Injected(t0, time.time_ns(), len(payloads))


# --------------------------------------------------------------------------- attacks (issue 11)


def _attack(rig: Rig, *args: str) -> Any:
    """An attack client of tests/faults/attack.py as its own process, on the daemon's router."""
    import os
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parents[2]
    env = dict(os.environ)
    env["PYTHONPATH"] = str(root) + os.pathsep + env.get("PYTHONPATH", "")
    return subprocess.Popen(
        [sys.executable, "-m", "tests.faults.attack", args[0], rig.attack_endpoint,
         rig.keys.root, *args[1:]], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
        env=env, cwd=str(root))


def _wait(procs: list[Any], timeout_s: float = 60.0) -> None:
    for p in procs:
        _, err = p.communicate(timeout=timeout_s)
        if p.returncode != 0:
            raise AssertionError(f"attack client failed: {err.decode()[-500:]}")


def ctl_flood(rig: Rig) -> Injected:
    """Garbage ctl queries from four processes for 2 s: 10,000/s offered (4 x 2500/s)."""
    t0 = time.time_ns()
    _wait([_attack(rig, "ctl-flood", "2500", "2") for _ in range(4)])
    return Injected(t0, time.time_ns(), 1)


def input_flood(rig: Rig) -> Injected:
    """Malformed messages on every input key at 5 kHz each for 2 s."""
    t0 = time.time_ns()
    _wait([_attack(rig, "input-flood", "5000", "2")])
    return Injected(t0, time.time_ns(), 1000)


def poisoned_frame(rig: Rig) -> Injected:
    """A keypoint frame with seq 1e9 captured at 2^63-1 ns, one captured now + 10 s."""
    now = time.time_ns()
    pt = {"id": "tool1", "u": 1000.0, "v": 512.0, "depth_m": 0.08, "conf": 1.0}
    items = [("keypoints", _pack({"frame_stamp_ns": INT63_MAX, "points": [pt]}, seq=10**9)),
             ("keypoints", _pack({"frame_stamp_ns": now + 10_000 * MS, "points": [pt]},
                                 seq=10**9 + 1))]
    return _send(rig, items)


def replayed_ctl(rig: Rig) -> Injected:
    """The bytes of a ``ctl`` request (``strategy``: read only) sent again at once."""
    t0 = time.time_ns()
    payload = _pack({"cmd": "strategy"}, seq=time.time_ns())
    first = rig.ctl_raw(payload)
    again = rig.ctl_raw(payload)
    if first is None or not first.ok or again is None or again.ok:
        raise AssertionError(f"replayed ctl: first {first}, again {again}")
    return Injected(t0, time.time_ns(), 1)


def big_payloads(rig: Rig) -> Injected:
    """Five sessions one after the other, each sending 10 x 1 MB on in/keypoints and an unused
    key: refused by the daemon's transport (no counter sees them); the loop runs on."""
    t0 = time.time_ns()
    _wait([_attack(rig, "big-sessions", "5", "10", "1000000")])
    return Injected(t0, time.time_ns(), 1)


def _hook(rig: Rig, **req: Any) -> None:
    rig.put(f"{rig.keys.root}/{INJECT_KEY}", bytes(msgpack.packb(req)))


def clear_hooks(rig: Rig) -> None:
    """Cancel what is left of an injection (read by the launcher within a cycle or two)."""
    _hook(rig, fault="clear")
    time.sleep(0.05)


def _hook_for(rig: Rig, seconds: float, **req: Any) -> Injected:
    t0 = time.time_ns()
    _hook(rig, **req)
    time.sleep(seconds)
    return Injected(t0, time.time_ns(), 1)


def solver_fail_brief(rig: Rig) -> Injected:
    """The QP solver reports failure for 3 solves in a row."""
    t = _hook_for(rig, 0.2, fault="solver_fail", count=3)
    t.expect_min = 3
    return t


def solver_fail_persistent(rig: Rig) -> Injected:
    """The QP solver fails 30 times in a row (more than solver_fail_limit)."""
    t = _hook_for(rig, 0.6, fault="solver_fail", count=30)
    t.expect_min = 10
    return t


def solver_nan_once(rig: Rig) -> Injected:
    """The solver claims success with a NaN solution, once (a solver bug)."""
    return _hook_for(rig, 0.2, fault="solver_nan", count=1)


def solver_nan(rig: Rig) -> Injected:
    """The solver claims success with a NaN solution, 30 solves in a row (a solver bug)."""
    t = _hook_for(rig, 0.6, fault="solver_nan", count=30)
    t.expect_min = 10
    return t


def loop_stall(rig: Rig) -> Injected:
    """One adapter write blocks for 0.2 s (the robot link hangs): the loop stalls."""
    t = _hook_for(rig, 0.4, fault="stall", ms=200)
    return t


def adapter_raise_brief(rig: Rig) -> Injected:
    """The adapter's write raises RuntimeError for 3 cycles."""
    t = _hook_for(rig, 0.2, fault="write_raise", count=3)
    t.expect_min = 3
    return t


def adapter_raise_persistent(rig: Rig) -> Injected:
    """The adapter's write raises RuntimeError for 30 cycles."""
    t = _hook_for(rig, 0.6, fault="write_raise", count=30)
    t.expect_min = 10
    return t


def adapter_raise_long_message(rig: Rig) -> Injected:
    """The adapter's write raises for 3 cycles with a 300-character message (a vendor SDK's)."""
    t = _hook_for(rig, 0.2, fault="write_raise", count=3,
                  msg="vendor SDK: " + "motion controller link error; " * 10)
    t.expect_min = 3
    return t


def adapter_unhealthy(rig: Rig) -> Injected:
    """The adapter reports itself unhealthy (its health check raises) for 0.3 s."""
    return _hook_for(rig, 0.3, fault="health_raise", ms=300)


_IN = "counters.inputs.*"
AUTO = "automatic"
RESET = "ctl reset + enable"

FAULTS: list[Fault] = [
    Fault("malformed_msgpack", "not msgpack, truncated, trailing bytes, not a map (5 keys)",
          "drop", f"{_IN}.rejected.malformed", malformed),
    Fault("wrong_types", "strings for numbers, bools for numbers, float seq, map for array",
          "drop", f"{_IN}.rejected.type", wrong_types),
    Fault("missing_fields", "no points / frame stamp / u / seq / stamp / phase / tips / qd",
          "drop", f"{_IN}.rejected.missing", missing_fields),
    Fault("nan_inf", "NaN and +-Inf in u, v, depth, conf, p, q, qd", "drop",
          f"{_IN}.rejected.non_finite", nan_inf),
    Fault("out_of_range", "frame stamp 2^63, a 65-character id, conf 2, seq -1, q 100 rad, "
          "qd 1e6 rad/s", "drop", f"{_IN}.rejected.range", out_of_range),
    Fault("point_outside", "one point of a frame at u = 1e9 px, v = -1e6 px or depth 5 m, the "
          "other valid", "drop", "counters.controller.points_dropped", points_outside),
    Fault("huge_arrays", "65 points, a 1000-entry array, a 10 kB id, a 2^32-entry array header "
          "(counted); 2 MB, 1.8 MB and 0.9 MB messages (dropped by the transport)", "drop", f"{_IN}.rejected.too_large", huge_arrays),
    Fault("wrong_joint_count", "q with 5, 7 or 0 entries, qd with 12, a 2-coordinate tip, a 3-entry uv", "drop",
          f"{_IN}.rejected.count", wrong_joint_count),
    Fault("out_of_order_seq", "a keypoint frame and a joint state overtaken by the next, 3x",
          "drop", f"{_IN}.out_of_order", out_of_order),
    Fault("duplicate_seq", "a keypoint frame and a joint state sent twice, 3x", "drop",
          f"{_IN}.duplicate", duplicates),
    Fault("stale_stamp", "valid messages stamped 0.2 s, 1 s and 50 years ago", "drop",
          f"{_IN}.stale", stale_stamps),
    Fault("future_stamp", "valid messages stamped 0.2 s, 10 s and 292 years ahead", "drop",
          f"{_IN}.future", future_stamps),
    Fault("flood_10x", "joint state at 1 kHz and keypoints at 333 Hz for 1 s", "drop",
          "counters.inputs.in/keypoints.received", flood),
    Fault("garbage_flood", "malformed keypoint messages at 1 kHz for 1 s", "drop",
          "counters.inputs.in/keypoints.rejected.malformed", garbage_flood),
    Fault("bad_ctl", "ctl queries: garbage, unknown cmd, wrong type, no / unknown strategy",
          "drop", "counters.ctl.refused", bad_ctl),
    Fault("ctl_flood", "garbage ctl queries from 4 processes at 10,000/s in all, for 2 s",
          "drop", "counters.ctl.busy", ctl_flood),
    Fault("input_flood", "malformed messages on every input key at 5 kHz each for 2 s", "drop",
          f"{_IN}.rejected.malformed", input_flood),
    Fault("poisoned_frame", "keypoint frames with seq 1e9 captured at 2^63-1 ns and now + 10 s",
          "drop", "counters.inputs.in/keypoints.rejected.future", poisoned_frame),
    Fault("replayed_ctl", "the bytes of a ctl request sent again at once", "drop",
          "counters.ctl.replayed", replayed_ctl),
    Fault("big_payloads", "5 sessions each sending 10 x 1 MB (dropped by the transport)", "drop",
          "counters.cycles", big_payloads),
    Fault("keypoint_dropout", "no keypoints for 0.4 s", "hold", "counters.holds",
          keypoint_dropout, ("keypoints_stale", "view_lost"), 150.0, recovery=AUTO),
    Fault("joint_state_gap", "no joint state for 0.15 s", "hold", "counters.holds",
          joint_state_gap, ("joint_state_stale",), 30.0, recovery=AUTO),
    Fault("joint_state_loss", "no joint state for 0.8 s", "fault", "counters.faults",
          joint_state_loss, ("joint_state_lost",), 30.0, recovery=RESET),
    Fault("process_frozen", "daemon SIGSTOPped for 0.25 s, then SIGCONT", "hold",
          "counters.skipped", process_frozen, ("joint_state_stale", "stall", "keypoints_stale"),
          recovery=AUTO, zero_text="no command while frozen (the robot halts at "
          "valid_until_ns, 50 ms), zero after"),
    Fault("solver_fail_brief", "QP solver fails 3 solves in a row", "hold",
          "counters.solve_failed", solver_fail_brief, ("solve_failed",), hooks=True,
          recovery=AUTO, needs_solving=True),
    Fault("solver_fail_persistent", "QP solver fails 30 solves in a row", "fault",
          "counters.solve_failed", solver_fail_persistent, ("solver_failures",),
          hooks=True, recovery=RESET, needs_solving=True),
    Fault("solver_nan_once", "solver claims success with a NaN solution, once", "hold",
          "counters.solve_failed", solver_nan_once, ("solve_failed",), hooks=True,
          recovery=AUTO, needs_solving=True),
    Fault("solver_nan", "solver claims success with a NaN solution, 30 solves", "fault",
          "counters.solve_failed", solver_nan, ("solver_failures",), hooks=True,
          recovery=RESET, needs_solving=True),
    Fault("loop_stall", "one adapter write blocks the loop for 0.2 s", "hold",
          # The first tick after the 0.2 s finds its inputs old (keypoints 150 ms timeout); the
          # supervisor names the stall before the input ages.
          "counters.stalls", loop_stall, ("stall",),
          hooks=True, recovery=AUTO),
    Fault("adapter_raise_brief", "adapter write raises RuntimeError for 3 cycles", "hold",
          "counters.cycle_errors", adapter_raise_brief, ("cycle_error",), hooks=True,
          recovery=AUTO),
    Fault("adapter_raise_persistent", "adapter write raises RuntimeError for 30 cycles",
          "fault", "counters.cycle_errors", adapter_raise_persistent, ("cycle_errors",),
          hooks=True, recovery=RESET),
    Fault("adapter_unhealthy", "adapter health check raises for 0.3 s", "fault",
          "counters.faults", adapter_unhealthy, ("adapter_fault",), hooks=True,
          recovery=RESET),
    # Last: while its bug stands, out/status stays unreadable for the rest of the daemon's run.
    Fault("adapter_raise_long_message", "adapter write raises for 3 cycles, 300-character "
          "message", "hold", "counters.cycle_errors", adapter_raise_long_message,
          ("cycle_error",), hooks=True, recovery=AUTO),
]
FAULTS_BY_NAME = {f.name: f for f in FAULTS}


def markdown_table() -> str:
    """The fault table as docs/reliability.md shows it (one row per entry)."""
    rows = ["| fault | injected | how | counter in `out/status` | handling | recovery |",
            "| --- | --- | --- | --- | --- | --- |"]
    for f in FAULTS:
        how = "injection switch" if f.hooks else ("SIGSTOP" if f.name == "process_frozen"
                                                  else "external node")
        handling = f.handling + (" **(known bug, xfail)**" if f.known_bug else "")
        rows.append(f"| `{f.name}` | {f.injected} | {how} | `{f.counter}` | {handling} | "
                    f"{f.recovery} |")
    return "\n".join(rows)
