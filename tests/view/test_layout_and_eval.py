"""The shipped Foxglove layout is what lapctl.view.layout builds and names only the view's
topics and fields; ``lapctl eval --record`` writes one MCAP per run holding the view channels."""

from __future__ import annotations

import itertools
import json
import re
from pathlib import Path

from mcap.reader import make_reader

from lapctl.cli import main
from lapctl.config import LapctlConfig
from lapctl.view import TOPICS
from lapctl.view.layout import layout_json
from lapctl.view.scene import PLOTS_SCHEMA, TOPIC_ANNOTATIONS, TOPIC_IMAGE, TOPIC_PLOTS
from tests.view.helpers import decoder

LAYOUT = Path(__file__).resolve().parents[2] / "deploy" / "foxglove-layout.json"


def panels(node: dict[str, object]) -> list[dict[str, object]]:
    if node.get("type") == "panel":
        return [node]
    out: list[dict[str, object]] = []
    for it in node.get("items", []):  # type: ignore[attr-defined]
        out += panels(it["content"])
    return out


def test_shipped_layout_is_the_built_one_and_uses_only_view_fields(cfg: LapctlConfig) -> None:
    text = LAYOUT.read_text(encoding="utf-8")
    assert text == layout_json(cfg.robot.n_joints), "regenerate: python -m lapctl.view.layout"
    lay = json.loads(text)
    ps = panels(lay["content"])
    kinds = sorted(str(p["panelType"]) for p in ps)
    assert kinds == ["Image", "Log", "Plot", "Plot", "Plot", "Plot", "StateTransitions"]
    img = next(p for p in ps if p["panelType"] == "Image")
    mode = img["config"]["imageMode"]  # type: ignore[index]
    assert mode["imageTopic"] == TOPIC_IMAGE and TOPIC_ANNOTATIONS in mode["annotations"]
    fields = set(PLOTS_SCHEMA["properties"])
    values = re.findall(r'"value": "([^"]+)"', text)
    assert len(values) >= 12
    for v in values:
        topic, _, path = v.partition(".")
        assert topic == TOPIC_PLOTS, v
        assert re.sub(r"\[\d+\]$", "", path) in fields, v
    joint_series = [v for v in values if "qd_ratio[" in v]
    assert len(joint_series) == cfg.robot.n_joints
    assert '"topicToRender": "/lapctl/log"' in text
    assert set(TOPICS) == {TOPIC_IMAGE, TOPIC_ANNOTATIONS, TOPIC_PLOTS, "/lapctl/log"}


def test_eval_record_writes_an_mcap_per_run_with_the_view_channels(tmp_path: Path) -> None:
    rc = main(["eval", "--scenario", "paper-sim", "--strategies", "visionsafe_enhanced",
               "--seeds", "1", "--duration", "3", "--out", str(tmp_path), "--no-plots",
               "--record"])
    assert rc == 0
    files = sorted((tmp_path / "recordings").glob("*.mcap"))
    assert [f.name for f in files] == ["visionsafe_enhanced-seed0-nominal.mcap",
                                       "visionsafe_enhanced-seed0.mcap"]
    with open(files[1], "rb") as fh:
        reader = make_reader(fh)
        s = reader.get_summary()
        assert s is not None and s.statistics is not None
        counts = {c.topic: s.statistics.channel_message_counts[c.id] for c in s.channels.values()}
        # The view's channels, and the tick's records a replay re-runs (issue 26).
        assert set(TOPICS) <= set(counts)
        tick = set(counts) - set(TOPICS)
        assert {"cycle", "out/joint_velocity", "in/joint_state", "ctl"} <= tick
        assert all(t in ("cycle", "out/joint_velocity", "ctl", "state", "recorder/stats")
                   or t.startswith("in/") for t in tick), tick
        assert counts["cycle"] == 300
        # 3 s of simulated time at 30 Hz of simulated time.
        assert counts[TOPIC_PLOTS] == 90 and counts[TOPIC_ANNOTATIONS] == 90
        anns = [(sch, m) for sch, _, m in reader.iter_messages(topics=[TOPIC_ANNOTATIONS])]
        plots = [json.loads(m.data) for _, _, m in reader.iter_messages(topics=[TOPIC_PLOTS])]
        logs = [(sch, m) for sch, _, m in reader.iter_messages(topics=["/lapctl/log"])]
    sch = anns[-1][0]
    ann = decoder(sch.name, sch.data).FromString(anns[-1][1].data)
    assert len(ann.circles) >= 3  # FoV, comfort, the instrument's uncertainty, ...
    stamps = [m.log_time for _, m in anns]
    # One snapshot per 33.3 ms of simulated time, on the loop's 10 ms grid.
    assert {b - a for a, b in itertools.pairwise(stamps)} == {30_000_000, 40_000_000}
    assert {p["strategy"] for p in plots} == {"visionsafe_enhanced"}
    assert any(p["status"] in ("ok", "inactive") for p in plots)
    # The shared tick's supervisor runs in eval: its state and transitions are in the view.
    assert "active" in {p["state"] for p in plots}
    texts = [decoder(sch.name, sch.data).FromString(m.data).message for sch, m in logs]
    assert texts[0].startswith("eval run visionsafe_enhanced-seed0")
    assert any(t.startswith("idle -> active") for t in texts)


def test_eval_view_streams_a_run_live_in_real_time(tmp_path: Path) -> None:
    import subprocess
    import sys
    import time

    from lapctl.view.client import ViewClient

    proc = subprocess.Popen(
        [sys.executable, "-m", "lapctl", "eval", "--scenario", "paper-sim", "--strategies",
         "visionsafe_enhanced", "--seeds", "1", "--duration", "3", "--out", str(tmp_path),
         "--no-plots", "--view"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert proc.stderr is not None
        port = None
        t_end = time.monotonic() + 120
        while port is None and time.monotonic() < t_end:
            line = proc.stderr.readline()
            if not line and proc.poll() is not None:
                break
            m = re.search(r"ds\.url=ws%3A%2F%2F127\.0\.0\.1%3A(\d+)", line)
            if m:
                port = int(m.group(1))
        assert port is not None, "no live view link printed"
        client = ViewClient(f"ws://127.0.0.1:{port}").start()
        t0 = time.monotonic()
        proc.wait(timeout=120)
        wall = time.monotonic() - t0
        rx = client.stop()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 0
    # Two runs (disturbed and nominal) of 3 s each, paced to real time.
    assert wall >= 4.0
    plots = [json.loads(p) for _, _, p in rx.messages[TOPIC_PLOTS]]
    assert len(plots) >= 0.6 * 30 * 4.0
    assert {p["strategy"] for p in plots} == {"visionsafe_enhanced"}
    assert abs(len(rx.messages[TOPIC_ANNOTATIONS]) - len(plots)) <= 2  # subscribed one by one
    assert rx.server_info["capabilities"] == []


def test_the_layout_ships_in_the_package() -> None:
    # What an installed lapctl names in its log is the checked-in layout (the wheel's copy is
    # checked by .ci/smoke).
    from lapctl.resources import foxglove_layout, layout_hint

    assert foxglove_layout().read_bytes() == LAYOUT.read_bytes()
    assert layout_hint() == str(foxglove_layout())
