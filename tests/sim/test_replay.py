"""EndoVis and CSV replay loaders, on the real EndoVis data and on written CSV files."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from lapctl.camera import PinholeCamera
from lapctl.config import LapctlConfig
from lapctl.exceptions import ConfigError
from lapctl.resources import configs_dir
from lapctl.sim.plant import SimPlant
from lapctl.sim.replay import (
    csv_path,
    endovis_labels_file,
    endovis_path,
    endovis_to_camera_px,
    load_endovis_track,
    load_tip_csv,
)
from lapctl.sim.scenario import (
    ENDOVIS_ENV,
    CsvInstrument,
    EndoVisInstrument,
    load_scenario,
    load_scenario_config,
)
from tests.sim.helpers import make_scenario
from tools.endovis_to_csv import convert

# The EndoVis'15 tracks lapctl carries (packaged CSV form of the original labels).
ENDOVIS_DIR = configs_dir() / "scenarios" / "data" / "endovis15-pose"


def test_endovis_data_ships_with_licence() -> None:
    for n in (1, 2, 3, 4):
        assert (ENDOVIS_DIR / f"train{n}.csv").is_file()
    for n in (1, 2, 3, 4, 5, 6):  # the test sequences (issue 27's held-out scenarios)
        assert (ENDOVIS_DIR / f"test{n}.csv").is_file()
    assert "MIT License" in (ENDOVIS_DIR / "LICENSE").read_text()
    readme = (ENDOVIS_DIR / "README.md").read_text()
    assert "EndoVisPoseAnnotation" in readme and "Du et al." in readme


def test_endovis_reads_the_real_labels() -> None:
    f = endovis_labels_file(ENDOVIS_DIR, 1)
    assert f == ENDOVIS_DIR / "train1.csv"
    tr = load_endovis_track(f, "tool1", "HeadPoint")
    # train1: 210 labelled frames, every fifth frame from 60.
    assert len(tr.frames) == 210
    assert tr.frames[0] == 60
    assert set(np.diff(tr.frames).tolist()) == {5}
    assert tr.s_px[:, 0].min() == pytest.approx(341.0)
    assert tr.s_px[:, 0].max() == pytest.approx(520.0)
    both = load_endovis_track(f, "tool1", "clasper_mean")
    assert len(both.frames) == 210
    assert not np.allclose(both.s_px, tr.s_px)


def test_endovis_repeated_frame_is_averaged() -> None:
    # train2 labels one frame twice for tool1: 241 HeadPoint records on 240 frames.
    tr = load_endovis_track(endovis_labels_file(ENDOVIS_DIR, 2), "tool1", "HeadPoint")
    assert len(tr.frames) == 240
    assert np.all(np.diff(tr.frames) > 0)


def test_endovis_pixel_mapping(cfg: LapctlConfig) -> None:
    cam = PinholeCamera.from_config(cfg.camera)
    spec = EndoVisInstrument(kind="endovis", id="tool1")
    s = endovis_to_camera_px(np.array([[360.0, 288.0], [720.0, 576.0], [0.0, 0.0]]), spec, cam)
    np.testing.assert_allclose(s, [[640, 512], [1280, 1024], [0, 0]])


def test_endovis_path_back_projected(cfg: LapctlConfig) -> None:
    cam = PinholeCamera.from_config(cfg.camera)
    spec = EndoVisInstrument(
        kind="endovis", id="tool1", data_path=ENDOVIS_DIR, sequence=1, working_depth_m=0.06
    )
    path = endovis_path(spec, cam)
    tr = load_endovis_track(endovis_labels_file(ENDOVIS_DIR, 1), "tool1")
    assert path.end_s == pytest.approx((tr.frames[-1] - tr.frames[0]) / 25.0)
    # At the k-th labelled frame the tip projects to the mapped label, at the working depth.
    for k in (0, 17, 100):
        p = path.position((tr.frames[k] - tr.frames[0]) / 25.0)
        assert p[2] == pytest.approx(0.06)
        s = cam.project(p)
        np.testing.assert_allclose(s, endovis_to_camera_px(tr.s_px[k], spec, cam), atol=1e-9)
    fast = endovis_path(spec.model_copy(update={"time_scale": 2.0}), cam)
    assert fast.end_s == pytest.approx(path.end_s / 2)


def test_missing_endovis_data_is_a_clear_error(cfg: LapctlConfig, tmp_path: Path) -> None:
    spec = {"kind": "endovis", "id": "tool1", "data_path": str(tmp_path / "nowhere")}
    scn = make_scenario(instruments=[spec])
    with pytest.raises(ConfigError, match=f"EndoVis data not found at .*nowhere.*{ENDOVIS_ENV}"):
        SimPlant(cfg, scn, seed=0)
    (tmp_path / "empty").mkdir()
    with pytest.raises(ConfigError, match=r"sequence 1 not found .*train1\.csv.*train1_labels\.json"):
        endovis_labels_file(tmp_path / "empty", 1)


def _entry(frame: int, anns: list[tuple[str, str, float, float]]) -> dict[str, object]:
    return {"filename": f"/x/img_{frame:06d}_raw.png", "class": "image",
            "annotations": [{"class": c, "id": t, "x": x, "y": y} for t, c, x, y in anns]}


def test_endovis_json_and_packaged_csv_agree(tmp_path: Path) -> None:
    """The original JSON form and the CSV written by tools/endovis_to_csv.py give one track:
    unlabelled frames skipped, a point labelled twice in a record keeps the last label, a frame
    recorded twice is averaged, the other tool and non-finite labels are ignored."""
    entries = [
        _entry(1, []),
        _entry(5, [("tool1", "HeadPoint", 1.0, 2.0), ("tool1", "HeadPoint", 3.0, 4.0),
                   ("tool2", "HeadPoint", 9.0, 9.0),
                   ("tool1", "LeftClasperPoint", 0.0, 0.0),
                   ("tool1", "RightClasperPoint", 2.0, 4.0)]),
        _entry(10, [("tool1", "HeadPoint", 0.1 + 0.2, 7.25)]),
        _entry(10, [("tool1", "HeadPoint", 1.0, 1.25)]),
        _entry(15, [("tool1", "HeadPoint", float("nan"), 1.0),
                    ("tool1", "LeftClasperPoint", 1.0, 1.0),
                    ("tool1", "RightClasperPoint", 3.0, 3.0)]),
        _entry(20, [("tool1", "HeadPoint", 5.0, 6.0)]),
    ]
    src = tmp_path / "train_labels" / "train7_labels.json"
    src.parent.mkdir()
    src.write_text(json.dumps(entries))
    dst = tmp_path / "train7.csv"
    assert convert(src, dst) == 10
    a = load_endovis_track(endovis_labels_file(tmp_path / "train_labels", 7), "tool1")
    b = load_endovis_track(endovis_labels_file(tmp_path, 7), "tool1")
    assert b.source == dst
    np.testing.assert_array_equal(a.frames, [5, 10, 20])
    np.testing.assert_array_equal(a.s_px, [[3.0, 4.0], [0.5 * (0.1 + 0.2 + 1.0), 4.25], [5.0, 6.0]])
    np.testing.assert_array_equal(b.frames, a.frames)
    np.testing.assert_array_equal(b.s_px, a.s_px)
    ca = load_endovis_track(src, "tool1", "clasper_mean")
    cb = load_endovis_track(dst, "tool1", "clasper_mean")
    np.testing.assert_array_equal(ca.frames, [5, 15])
    np.testing.assert_array_equal(cb.s_px, ca.s_px)


def test_endovis_bad_csv(tmp_path: Path) -> None:
    f = tmp_path / "train1.csv"
    f.write_text("a,b,c\n")
    with pytest.raises(ConfigError, match="expected the columns frame,tool,point"):
        load_endovis_track(f, "tool1")
    f.write_text("frame,tool,point,x_px,y_px,occluded\n5,tool1,HeadPoint,abc,1,0\n")
    with pytest.raises(ConfigError, match="line 2: not a label row"):
        load_endovis_track(f, "tool1")


def test_endovis_bad_json(tmp_path: Path) -> None:
    f = tmp_path / "train1_labels.json"
    f.write_text("{not json")
    with pytest.raises(ConfigError, match="not valid JSON"):
        load_endovis_track(f, "tool1")
    f.write_text('[{"filename": "img_000001_raw.png", "annotations": []}]')
    with pytest.raises(ConfigError, match="0 labelled HeadPoint frames"):
        load_endovis_track(f, "tool1")


def test_endovis_scenario_runs(cfg: LapctlConfig) -> None:
    scn = load_scenario("endovis-replay")
    plant = SimPlant(load_scenario_config(scn), scn, seed=0, nominal=True)
    assert plant.duration_s > 30.0
    o = plant.observe()
    assert o.keypoints is not None and [p.id for p in o.keypoints.points] == ["tool1"]


CSV = """# comment line
t_s,tool,x_m,y_m,z_m
0.0,a,0.0,0.0,0.0
1.0,a,1.0,0.0,0.0
0.5,b,0.0,1.0,0.0
2.0,a,1.0,2.0,0.0
1.5,b,0.0,2.0,0.0
"""


def test_csv_loader(tmp_path: Path) -> None:
    f = tmp_path / "tips.csv"
    f.write_text(CSV)
    data = load_tip_csv(f)
    assert sorted(data) == ["a", "b"]
    np.testing.assert_allclose(data["a"][0], [0.0, 1.0, 2.0])
    path = csv_path(CsvInstrument(kind="csv", id="x", path=f, tool="a"))
    np.testing.assert_allclose(path.position(1.5), [1.0, 1.0, 0.0])
    assert path.end_s == 2.0
    # Times are sim times: tool b holds its first sample until t = 0.5.
    pb = csv_path(CsvInstrument(kind="csv", id="b", path=f))
    np.testing.assert_allclose(pb.position(0.2), [0.0, 1.0, 0.0])
    np.testing.assert_allclose(pb.position(1.0), [0.0, 1.5, 0.0])


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("t_s,tool,x_m,y_m\n0,a,0,0\n", r"missing column\(s\) \['z_m'\]"),
        ("t_s,tool,x_m,y_m,z_m\n0,a,0,zero,0\n", "data row 2: not a number"),
        ("t_s,tool,x_m,y_m,z_m\n0,a,0,nan,0\n", "data row 2: non-finite"),
        ("t_s,tool,x_m,y_m,z_m\n0,a,0,0,0\n0,a,1,0,0\n", "repeated sample times"),
        ("t_s,tool,x_m,y_m,z_m\n", "no data rows"),
    ],
)
def test_csv_errors(tmp_path: Path, text: str, match: str) -> None:
    f = tmp_path / "bad.csv"
    f.write_text(text)
    with pytest.raises(ConfigError, match=match):
        load_tip_csv(f)


def test_csv_unknown_tool_and_missing_file(tmp_path: Path) -> None:
    f = tmp_path / "tips.csv"
    f.write_text(CSV)
    with pytest.raises(ConfigError, match=r"no rows for tool 'c' \(tools: \['a', 'b'\]\)"):
        csv_path(CsvInstrument(kind="csv", id="c", path=f))
    with pytest.raises(ConfigError, match="cannot read tip CSV"):
        load_tip_csv(tmp_path / "none.csv")


def test_csv_replay_scenario_base_frame(cfg: LapctlConfig) -> None:
    scn = load_scenario("csv-replay")
    c = load_scenario_config(scn)
    nom = SimPlant(c, scn, seed=0, nominal=True)
    assert nom.duration_s == pytest.approx(16.0)
    o = nom.observe()
    # The example's tool1 starts on the optical axis at 80 mm in the nominal start view.
    assert o.true_s_px == pytest.approx((640.0, 512.0), abs=0.05)
    assert o.true_depth_m == pytest.approx(0.08, abs=1e-4)
    # With DH error the view anchor places the scene so the true camera sees the same.
    dist = SimPlant(c, scn, seed=0).observe()
    assert dist.true_s_px == pytest.approx(o.true_s_px, abs=1e-6)
    absolute = SimPlant(c, scn.model_copy(update={"anchor": "absolute"}), seed=0).observe()
    assert absolute.tips_in_base_m["tool1"] == pytest.approx(o.tips_in_base_m["tool1"], abs=1e-9)
