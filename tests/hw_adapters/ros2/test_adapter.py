"""The ros2 adapter against the fake dVRK, both profiles, over real Zenoh on loopback.

The adapter runs on the router session (the daemon's); the fake on its own client session and
thread. Waits are bounded polls (they end as soon as the condition holds).
"""

from __future__ import annotations

import subprocess
import sys
import time

import numpy as np
import pytest

from hw_adapters.registry import adapter_class
from hw_adapters.ros2 import Ros2Adapter
from hw_adapters.ros2.cdr import JOINT_STATE, RosTypes
from hw_adapters.ros2.transport import STREAM_QOS, RosNode, TopicLayout
from lapctl.exceptions import AdapterError
from lapctl.wire.decode import decode_instruments, decode_joint_state
from lapctl.wire.limits import WireLimits
from tests.conftest import REPO_ROOT
from tests.hw_adapters.ros2.conftest import EVENTUALLY_S, Lab, ros2_cfg
from tests.integration.netutil import wait_until

pytestmark = pytest.mark.integration
MS = 1_000_000
JOINTS = ["yaw", "pitch", "insertion", "roll"]


def _up(lab: Lab, profile: str, **opts: object) -> tuple[Ros2Adapter, object]:
    cfg = ros2_cfg(profile, **opts)
    fake = lab.fake(cfg)
    a = lab.adapter(cfg)
    a.configure()
    a.activate()
    return a, fake


def test_registered_as_ros2() -> None:
    assert adapter_class("ros2") is Ros2Adapter
    assert Ros2Adapter.supplies == frozenset({"in/joint_state", "in/instruments"})


def test_activate_waits_out_the_homing_trap(lab: Lab, profile: str) -> None:
    a, fake = _up(lab, profile)
    snap = fake.snapshot()  # type: ignore[attr-defined]
    # The trap (ENCODERS_BIASED: ENABLED, homed, not busy) lasted 150 ms, half the settle time:
    # activate() returned only after the homing motion ran and ended.
    assert snap.arm_state == "HOMED", snap
    np.testing.assert_allclose(snap.q_setpoint, [0.0, 0.0, 0.12, 0.0], atol=1e-3)
    np.testing.assert_allclose(a.servo.q, snap.q_setpoint, atol=1e-3)
    assert a.health() == (True, "")
    # Re-activation of an arm that is ready needs no second homing.
    a.deactivate()
    t0 = time.monotonic()
    a.activate()
    assert time.monotonic() - t0 < 2.0
    assert fake.snapshot().arm_state == "HOMED"  # type: ignore[attr-defined]


def test_an_arm_homed_before_activation_is_not_homed_again(lab: Lab, profile: str) -> None:
    cfg = ros2_cfg(profile)
    fake = lab.fake(cfg)
    fake.command("home")  # type: ignore[attr-defined]  # the console homed it
    assert wait_until(lambda: fake.snapshot().arm_state == "HOMED", EVENTUALLY_S)  # type: ignore[attr-defined]
    a = lab.adapter(cfg)
    a.configure()
    a.activate()
    assert fake.homings == 1  # type: ignore[attr-defined]
    assert a.health() == (True, "")


def test_read_joint_state_by_name_and_tips_in_base(lab: Lab, profile: str) -> None:
    a, fake = _up(lab, profile)
    lim = WireLimits.from_config(a.cfg)
    assert wait_until(lambda: bool(a.read()), EVENTUALLY_S)
    fake.stop_running()  # type: ignore[attr-defined]
    fake._thread.join(5.0)  # type: ignore[attr-defined]
    while wait_until(lambda: bool(a.read()), 0.3):
        pass  # what was on the way
    fake._step(10_000, fake.t + 0.01)  # type: ignore[attr-defined]  # one more, here
    last: dict[str, bytes] = {}

    want_inst = {p.tool_id: p.p_base for p in fake.psms}  # type: ignore[attr-defined]

    def final() -> bool:
        # Under load a sample from before the last step can still arrive after the drain
        # above: read until the last step's samples are the newest on both channels.
        last.update(a.read())
        if not {"in/joint_state", "in/instruments"} <= set(last):
            return False
        q = decode_joint_state(last["in/joint_state"], lim).body.q_rad
        tips = decode_instruments(last["in/instruments"], lim).body.tips
        return bool(np.allclose(q, fake.q_m, atol=1e-12)) and set(tips) == set(want_inst) and all(  # type: ignore[attr-defined]
            np.allclose(tips[k], v, atol=1e-12) for k, v in want_inst.items())

    assert wait_until(final, EVENTUALLY_S), "the last step's joint state and tips never read"
    js = decode_joint_state(last["in/joint_state"], lim)
    np.testing.assert_allclose(js.body.q_rad, fake.q_m, atol=1e-12)  # type: ignore[attr-defined]
    inst = decode_instruments(last["in/instruments"], lim)
    want = {p.tool_id: p.p_base for p in fake.psms}  # type: ignore[attr-defined]
    assert set(inst.body.tips) == set(want) == {"tool1", "tool2"}
    for tool, p in want.items():
        np.testing.assert_allclose(inst.body.tips[tool], p, atol=1e-12)
    assert inst.stamp_ns == max(p.last_stamp_ns for p in fake.psms)  # type: ignore[attr-defined]


def test_servo_jp_integrates_the_velocity(lab: Lab, profile: str) -> None:
    a, fake = _up(lab, profile)
    q0 = fake.snapshot().q_setpoint.copy()  # type: ignore[attr-defined]
    qd = np.array([0.2, -0.1, 0.01, 0.3])
    t0 = time.time_ns()
    while time.time_ns() - t0 < 500 * MS:
        a.read()
        a.write(qd, time.time_ns() + 50 * MS)
        time.sleep(0.01)
    a.stop()
    dt = (time.time_ns() - t0) * 1e-9
    assert wait_until(lambda: np.allclose(fake.snapshot().q_setpoint, a.servo.q, atol=1e-9),
                      EVENTUALLY_S)
    moved = fake.snapshot().q_setpoint - q0  # type: ignore[attr-defined]
    # Integrated within each command's validity: qd * elapsed, less the writes' gaps.
    assert np.all(np.abs(moved) <= np.abs(qd) * dt + 1e-9)
    assert np.all(np.abs(moved) >= np.abs(qd) * 0.35)
    assert a.counters["servo_clamped"] == 0
    assert fake.snapshot().accepted > 20  # type: ignore[attr-defined]


def test_wrong_joint_order_is_refused_with_both_lists(lab: Lab, profile: str) -> None:
    arm_order = ["pitch", "yaw", "insertion", "roll"]
    fake = lab.fake(ros2_cfg(profile, joints=arm_order))
    a = lab.adapter(ros2_cfg(profile))
    with pytest.raises(AdapterError) as e:
        a.configure()
        a.activate()
    msg = str(e.value)
    assert str(arm_order) in msg and str(JOINTS) in msg and "another order" in msg
    assert fake.snapshot().accepted == 0  # type: ignore[attr-defined]
    assert fake.snapshot().arm_state == "DISABLED"  # type: ignore[attr-defined]


def test_other_joint_names_are_refused(lab: Lab) -> None:
    old = ["outer_yaw", "outer_pitch", "outer_insertion", "outer_roll"]
    lab.fake(ros2_cfg("bridge", joints=old))
    a = lab.adapter(ros2_cfg("bridge"))
    with pytest.raises(AdapterError, match="are not the configured") as e:
        a.configure()
    assert str(old) in str(e.value)


def test_config_problems_name_their_toml_path() -> None:
    def problems(**o: object) -> list[str]:
        return [p for p, _ in Ros2Adapter.check_config(ros2_cfg("bridge", **o))]

    assert problems() == []
    assert problems(joints=["yaw", "pitch"]) == ["adapter.options.joints"]
    assert "adapter.options.tracking_tolerance" in problems(tracking_tolerance=[0.6])
    assert problems(topics={"servo_jp": "servo jp"}) == ["adapter.options.topics.servo_jp"]
    assert problems(arm="/ECM") == ["adapter.options.arm"]
    assert [p for p, _ in Ros2Adapter.check_config(ros2_cfg("dds"))] == ["adapter.options.profile"]
    assert problems(measured_js_timeout_s=0.005) == ["adapter.options.measured_js_timeout_s"]
    assert problems(arm_qd_max_rad_s=[0.1, 0.1, 0.01, 0.1])[0] == "robot.qd_max_rad_s[0]"
    psm = {"id": "tool9", "arm": "PSM1", "registration_xyz_m": [0, 0, 0],
           "registration_rpy_rad": [0, 0, 0]}
    assert problems(psms=[psm]) == ["adapter.options.psms[0].id"]
    cfg = ros2_cfg("bridge")
    assert cfg.adapter is not None
    opts = {k: v for k, v in cfg.adapter.options.items() if k != "measured_js_timeout_s"}
    bare = cfg.model_copy(update={"adapter": cfg.adapter.model_copy(update={"options": opts})})
    assert [p for p, _ in Ros2Adapter.check_config(bare)] == [
        "adapter.options.measured_js_timeout_s"]
    with pytest.raises(AdapterError, match=r"adapter\.options\.measured_js_timeout_s"):
        Ros2Adapter(bare)


def test_config_check_command_reports_the_path(tmp_path: object) -> None:
    from pathlib import Path

    p = Path(str(tmp_path)) / "bad.toml"
    p.write_text(f'extends = "{REPO_ROOT / "configs" / "dvrk-ros2.toml"}"\n'
                 '[adapter.options]\njoints = ["yaw", "pitch", "roll"]\n', encoding="utf-8")
    r = subprocess.run([sys.executable, "-m", "lapctl", "config", "check", str(p)],
                       capture_output=True, text=True, timeout=120, cwd=str(REPO_ROOT))
    assert r.returncode != 0
    assert "adapter.options.joints" in r.stdout + r.stderr


def test_malformed_cdr_is_counted_and_never_moves_the_arm(lab: Lab, profile: str) -> None:
    a, fake = _up(lab, profile)
    cfg = a.cfg
    types = RosTypes("jazzy")
    node = RosNode(lab.client(), TopicLayout(profile, types), "vandal")  # type: ignore[arg-type]
    bad = node.publisher("/ECM/measured_js", JOINT_STATE, STREAM_QOS)
    bad_psm = node.publisher("/PSM1/measured_cp", "geometry_msgs/msg/PoseStamped", STREAM_QOS)
    q_sp0 = fake.snapshot().q_setpoint.copy()  # type: ignore[attr-defined]
    k = 0

    def flood() -> bool:
        nonlocal k
        k += 1
        bad.put(b"\x00\x01\x00\x00" + bytes([k % 7]) * (k % 13), time.time_ns())
        bad_psm.put(b"\xff" * (k % 40), time.time_ns())
        a.read()
        assert a.health() == (True, "")
        return a.counters["cdr_invalid"] >= 60

    assert wait_until(flood, EVENTUALLY_S), a.counters
    for _ in range(20):
        a.read()
        a.write(np.zeros(cfg.robot.n_joints), time.time_ns() + 50 * MS)
        assert a.health() == (True, "")
    np.testing.assert_allclose(fake.snapshot().q_setpoint, q_sp0, atol=1e-12)  # type: ignore[attr-defined]
    node.close()


def test_rmw_samples_without_attachment_are_dropped_both_ways(lab: Lab) -> None:
    a, fake = _up(lab, "rmw_zenoh")
    types = RosTypes("jazzy")
    s = lab.client()
    lay = TopicLayout("rmw_zenoh", types)
    # Valid CDR with other joint names, no attachment: were it taken, the adapter would fault.
    wrong = types.joint_state(["a", "b", "c", "d"], [0.0] * 4, stamp_ns=time.time_ns())
    pub = s.declare_publisher(lay.key("/ECM/measured_js", JOINT_STATE))
    # A servo_jp far away, no attachment: the fake (as rmw_zenoh) must drop it.
    far = types.joint_state(JOINTS, [0.5, 0.5, 0.2, 0.5], stamp_ns=time.time_ns())
    cmd = s.declare_publisher(lay.key("/ECM/servo_jp", JOINT_STATE))
    before = fake.snapshot()  # type: ignore[attr-defined]
    for _ in range(20):
        pub.put(wrong)
        cmd.put(far)
    assert wait_until(lambda: a.read() is not None and a.counters["dropped_no_attachment"] >= 20,
                      EVENTUALLY_S)
    assert wait_until(lambda: fake.summary()["dropped_no_attachment"] >= 20, EVENTUALLY_S)  # type: ignore[attr-defined]
    assert a.health() == (True, "")
    after = fake.snapshot()  # type: ignore[attr-defined]
    assert after.accepted == before.accepted
    np.testing.assert_allclose(after.q_setpoint, before.q_setpoint, atol=1e-12)
    pub.undeclare()
    cmd.undeclare()


def test_fake_publishes_only_while_a_subscriber_is_matched(lab: Lab, profile: str) -> None:
    cfg = ros2_cfg(profile)
    fake = lab.fake(cfg)
    types = RosTypes("jazzy")
    # 30 steps of the fake's loop with nobody subscribed (an rmw_zenoh subscriber without its
    # MS token does not count either).
    s = lab.client()
    lay = TopicLayout(profile, types)
    silent = (s.declare_subscriber(lay.key("/ECM/measured_js", JOINT_STATE))
              if profile == "rmw_zenoh" else None)
    assert wait_until(lambda: fake.t > 0.3, EVENTUALLY_S)
    assert fake.published.get("measured_js", 0) == 0
    assert fake.published.get("operating_state", 0) >= 1   # latched: published regardless
    node = RosNode(s, lay, "listener")
    sub = node.subscriber("/ECM/measured_js", JOINT_STATE, STREAM_QOS)
    assert wait_until(lambda: bool(sub.drain()), EVENTUALLY_S)
    assert fake.published["measured_js"] > 0
    node.close()
    if silent is not None:
        silent.undeclare()


def test_commands_ignored_unless_enabled_and_homed(lab: Lab, profile: str) -> None:
    fake = lab.fake(ros2_cfg(profile))
    types = RosTypes("jazzy")
    node = RosNode(lab.client(), TopicLayout(profile, types), "console")
    pub = node.publisher("/ECM/servo_jp", JOINT_STATE, STREAM_QOS)
    warn = node.subscriber("/ECM/warning", "std_msgs/msg/String", STREAM_QOS)
    q0 = fake.snapshot().q_setpoint.copy()
    texts: list[str] = []

    def ignored() -> bool:
        pub.put(types.joint_state(JOINTS, [0.3, 0.0, 0.1, 0.0], stamp_ns=time.time_ns()),
                time.time_ns())
        texts.extend(types.decode_string(w) for w in warn.drain())
        return fake.snapshot().ignored > 5 and bool(texts)

    assert wait_until(ignored, EVENTUALLY_S)
    assert "servo_jp, arm not ready" in texts[0]
    snap = fake.snapshot()
    assert snap.accepted == 0 and snap.arm_state == "DISABLED"
    np.testing.assert_allclose(snap.q_setpoint, q0)
    node.close()


def test_robot_error_faults(lab: Lab, profile: str) -> None:
    a, fake = _up(lab, profile)
    fake.inject_error("ECM: PID tracking error (injected)")  # type: ignore[attr-defined]
    assert wait_until(lambda: not a.health()[0], EVENTUALLY_S)
    _, why = a.health()
    assert "robot error: ECM: PID tracking error (injected)" in why
    with pytest.raises(AdapterError, match="command refused"):
        a.write(np.array([0.1, 0.0, 0.0, 0.0]), time.time_ns() + 50 * MS)
    # Reset: a re-activation re-enables and re-homes the arm.
    a.deactivate()
    a.activate()
    assert a.health() == (True, "")
    assert fake.snapshot().arm_state == "HOMED"  # type: ignore[attr-defined]


def test_operating_state_leaving_enabled_faults(lab: Lab, profile: str) -> None:
    a, fake = _up(lab, profile)
    fake.command("disable")  # type: ignore[attr-defined]
    assert wait_until(lambda: not a.health()[0], EVENTUALLY_S)
    assert "operating_state left ENABLED: DISABLED" in a.health()[1]


def test_stale_measured_js_faults_the_adapter(lab: Lab, profile: str) -> None:
    a, fake = _up(lab, profile, measured_js_timeout_s=0.3)
    fake.pause_measured(30.0)  # type: ignore[attr-defined]
    assert wait_until(lambda: not a.health()[0], EVENTUALLY_S)
    assert "measured_js stale" in a.health()[1]
    assert a.fault is not None   # latched while active


def test_estop_and_deactivate_hold(lab: Lab, profile: str) -> None:
    a, fake = _up(lab, profile)
    for _ in range(10):
        a.write(np.array([0.2, 0.0, 0.0, 0.0]), time.time_ns() + 50 * MS)
        time.sleep(0.01)
    t_estop = time.time_ns()
    a.estop()
    assert not a.active
    assert wait_until(lambda: fake.snapshot().holds >= 1, EVENTUALLY_S)  # type: ignore[attr-defined]
    # Sent after the estop: the zero command (where the integration stood, not beyond the
    # last target) and the hold; nothing moves after the hold.
    after = [s for s in fake.servo_log if s.stamp_ns > t_estop]  # type: ignore[attr-defined]
    before = [s for s in fake.servo_log if s.stamp_ns <= t_estop]  # type: ignore[attr-defined]
    assert len(after) <= 1
    if after:
        assert after[0].target[0] <= before[-1].target[0] + 1e-12
    assert fake.moves_after(fake.hold_log[0]) == 0  # type: ignore[attr-defined]
    with pytest.raises(AdapterError):
        a.write(np.array([0.2, 0.0, 0.0, 0.0]), time.time_ns() + 50 * MS)
    a.activate()
    a.deactivate()
    assert wait_until(lambda: fake.snapshot().holds >= 2, EVENTUALLY_S)  # type: ignore[attr-defined]


def test_no_arm_is_a_clear_error(lab: Lab) -> None:
    a = lab.adapter(ros2_cfg("rmw_zenoh", connect_timeout_s=0.3))
    with pytest.raises(AdapterError, match=r"no operating_state \(0/ECM/operating_state/"
                                           r"crtk_msgs::msg::dds_::OperatingState_/RIHS01_"):
        a.configure()
