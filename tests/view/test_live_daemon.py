"""A real ``lapctl run`` (embedded default, sim adapter) with the view on a free loopback port and
the recorder on: a WebSocket client sees the channels with their schemas and receives them at the
configured rate; the recorder's MCAP opens with mcap's reader and holds the same channels."""

from __future__ import annotations

import json
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

from lapctl.recorder import RecordingInfo, read_recordings, recording_files
from lapctl.view import TOPICS, channel_specs
from lapctl.view.client import ViewClient
from lapctl.view.scene import TOPIC_ANNOTATIONS, TOPIC_LOG, TOPIC_PLOTS
from tests.view.helpers import decoder

pytestmark = pytest.mark.integration
SIM = Path(__file__).resolve().parents[2] / "configs" / "sim.toml"
RATE = 20.0


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def wait_port(port: int, proc: subprocess.Popen[str], timeout_s: float = 60.0) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise AssertionError(f"lapctl run ended early: {proc.stderr.read() if proc.stderr else ''}")
        with socket.socket() as s:
            if s.connect_ex(("127.0.0.1", port)) == 0:
                return
        time.sleep(0.1)
    raise AssertionError("view server did not come up")


def test_live_view_of_a_real_daemon_and_its_recording(tmp_path: Path) -> None:
    port = free_port()
    cfg = tmp_path / "v.toml"
    cfg.write_text(
        f'extends = "{SIM}"\n[zenoh]\nlisten = ["tcp/127.0.0.1:{free_port()}"]\n'
        f'[view]\nenabled = true\nlisten = "127.0.0.1:{port}"\nrate_hz = {RATE}\n'
        '[recorder]\nenabled = true\ndirectory = "recordings"\n', encoding="utf-8")
    summary_path = tmp_path / "summary.json"
    proc = subprocess.Popen(
        [sys.executable, "-m", "lapctl", "run", "--config", str(cfg), "--duration", "9",
         "--quiet", "--summary-json", str(summary_path)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        wait_port(port, proc)
        client = ViewClient(f"ws://127.0.0.1:{port}").start()
        time.sleep(5.0)
        rx = client.stop()
        _out, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 0, err[-3000:]
    assert client.error is None, client.error
    assert f"ds.url=ws%3A%2F%2F127.0.0.1%3A{port}" in err  # the URL to open, logged at start
    summary = json.loads(summary_path.read_text())

    # Read-only server; every view channel advertised with its schema.
    assert rx.server_info["capabilities"] == []
    adv = {c["topic"]: c for c in rx.channels.values()}
    specs = {s.topic: s for s in channel_specs()}
    assert set(TOPICS) <= set(adv)
    for topic, spec in specs.items():
        a = adv[topic]
        assert a["encoding"] == spec.message_encoding and a["schemaName"] == spec.schema_name
        assert a["schemaEncoding"] == spec.schema_encoding
    assert adv[TOPIC_ANNOTATIONS]["schemaName"] == "foxglove.ImageAnnotations"
    assert adv[TOPIC_LOG]["schemaName"] == "foxglove.Log"

    # At the configured rate: the log times are 1/rate apart on the loop's 10 ms grid, and the
    # count over the client's window matches (the daemon may lose cycles under load: >= 60%).
    msgs = rx.messages[TOPIC_PLOTS]
    stamps = np.array([t for _, t, _ in msgs], dtype=np.int64)
    gaps = np.diff(stamps) * 1e-9
    assert np.median(gaps) == pytest.approx(1 / RATE, abs=0.011)
    span = (msgs[-1][0] - msgs[0][0])
    assert 0.6 * RATE <= (len(msgs) - 1) / span <= 1.1 * RATE
    assert len(rx.messages[TOPIC_ANNOTATIONS]) == pytest.approx(len(msgs), abs=3)
    plots = [json.loads(p) for _, _, p in msgs]
    assert {p["state"] for p in plots} >= {"active"}
    assert all(p["qd_max_rad_s"] == plots[0]["qd_max_rad_s"] for p in plots)
    assert max(p["qd_ratio_max"] for p in plots) <= 1.0 + 1e-9  # the safety filter's limits
    ann_cls = decoder("foxglove.ImageAnnotations", specs[TOPIC_ANNOTATIONS].schema_data)
    ann = ann_cls.FromString(rx.messages[TOPIC_ANNOTATIONS][-1][2])
    assert len(ann.circles) >= 3 and any(p.type == 3 for p in ann.points)
    v = summary["view"]
    assert v["errors"] == 0 and v["snapshots"] >= 0.6 * RATE * 8

    # The recorder's files hold the view channels (mcap's own reader), and lapctl's reader
    # still reads its JSON channels without counting the protobuf ones as undecodable.
    files = recording_files([tmp_path / "recordings"])
    assert files
    counts: dict[str, int] = {}
    for f in files:
        with open(f, "rb") as fh:
            reader = make_reader(fh)
            s = reader.get_summary()
            assert s is not None
            for ch in s.channels.values():
                sch = s.schemas[ch.schema_id]
                if ch.topic in specs:
                    assert (sch.name, sch.encoding, ch.message_encoding) == (
                        specs[ch.topic].schema_name, specs[ch.topic].schema_encoding,
                        specs[ch.topic].message_encoding)
            for _, ch, _m in reader.iter_messages(topics=list(TOPICS)):
                counts[ch.topic] = counts.get(ch.topic, 0) + 1
    assert set(counts) == set(TOPICS)
    assert counts[TOPIC_PLOTS] == pytest.approx(v["snapshots"], abs=2)
    assert counts[TOPIC_LOG] >= 2  # "view started", idle -> active
    infos: list[RecordingInfo] = []
    per: dict[str, int] = {}
    for ch, _, _ in read_recordings(files, infos):
        per[ch] = per.get(ch, 0) + 1
    assert all(i.undecodable == 0 for i in infos)
    assert per[TOPIC_PLOTS] == counts[TOPIC_PLOTS] and TOPIC_ANNOTATIONS not in per
    assert per["cycle"] > 300
