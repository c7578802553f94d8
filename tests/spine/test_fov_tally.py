"""The FoV self-report counts a tick as in view only on a fresh measurement (issue 13)."""

from __future__ import annotations

import numpy as np

from lapctl.controller import CycleOutput, CycleStatus
from lapctl.spine.fov import FovTally, fov_class, judge_fov, tick_fov_classes
from lapctl.spine.report import summary_text

C = (640.0, 512.0)
R = 420.0


def out(s: tuple[float, float] | None, fresh: bool,
        **tips: tuple[tuple[float, float], bool]) -> CycleOutput:
    return CycleOutput(
        qd=np.zeros(6), status=CycleStatus.OK, s_px=s, vp_fresh=fresh,
        tips_px={k: v[0] for k, v in tips.items()}, tips_fresh={k: v[1] for k, v in tips.items()},
    )


def test_fov_class() -> None:
    assert fov_class((640.0, 512.0), True, C, R) == "fresh_inside"
    assert fov_class((640.0 + 420.0, 512.0), True, C, R) == "fresh_inside"  # margin 0: inside
    assert fov_class((640.0 + 421.0, 512.0), True, C, R) == "fresh_outside"
    assert fov_class((640.0 + 419.0, 512.0), False, C, R) == "predicted_inside"
    assert fov_class((0.0, 0.0), False, C, R) == "predicted_outside"
    assert fov_class(None, True, C, R) == "lost"
    assert fov_class((float("nan"), 0.0), True, C, R) == "lost"


def add(t: FovTally, o: CycleOutput | None, engaged: bool = True) -> None:
    j = None if o is None else judge_fov(o.s_px, o.h_px2, C, R)
    t.add(j, engaged, o)


def test_predicted_ticks_are_not_counted_as_in_view() -> None:
    """10 engaged ticks: 6 fresh inside, 3 with tool2 predicted (out of the image), 1 without
    tool2's track; plus 2 ticks without autonomy (not counted) and 1 without any output."""
    t = FovTally(("tool1", "tool2"), C, R)
    for _ in range(6):
        add(t, out((700.0, 500.0), True, tool1=((600.0, 500.0), True),
                   tool2=((800.0, 500.0), True)))
    for _ in range(3):
        add(t, out((700.0, 500.0), False, tool1=((600.0, 500.0), True),
                   tool2=((1000.0, 500.0), False)))
    add(t, out((600.0, 500.0), True, tool1=((600.0, 500.0), True)))
    add(t, out((600.0, 500.0), True), engaged=False)
    add(t, out((600.0, 500.0), True), engaged=False)
    add(t, None)
    s = t.points()
    assert s["tool1"]["fovsr_fresh"] == 10 / 11 and s["tool1"]["lost"] == 1
    assert s["tool2"]["fovsr_fresh"] == 6 / 11
    assert s["tool2"]["predicted_inside_share"] == 3 / 11 and s["tool2"]["lost"] == 2
    assert s["vp"]["fovsr_fresh"] == 7 / 11 and s["vp"]["predicted_inside"] == 3
    assert s["vp"]["ticks"] == 11 and s["vp"]["fresh_share"] == 7 / 11
    # The estimate-only rate counts every estimate as in view: 10 of 10.
    assert t.rate == 1.0
    assert FovTally().points() == {}


def test_tick_classes_names_every_tracked_tip() -> None:
    cls = tick_fov_classes(out((700.0, 500.0), False, tool1=((600.0, 500.0), True)), C, R,
                           ("tool1", "tool2"))
    assert cls == {"vp": "predicted_inside", "tool1": "fresh_inside", "tool2": "lost"}


def test_the_summary_shows_fresh_and_predicted_apart() -> None:
    t = FovTally(("tool2",), C, R)
    for fresh in (True, True, False, False):
        add(t, out((700.0, 500.0), fresh, tool2=((800.0, 500.0), fresh)))
    text = summary_text({"fovsr_estimated": t.rate, "fov_points": t.points()})
    assert "FoVSR        100.00% (estimated)" in text
    assert "vp         in view (fresh) 50.00%, inside but predicted 50.00%, lost 0 ticks" in text
    assert "tool2      in view (fresh) 50.00%" in text
