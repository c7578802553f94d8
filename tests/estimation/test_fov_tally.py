"""The FoV self-report counts a tick as in view only on a fresh measurement (issue 13)."""

from __future__ import annotations

import numpy as np

from lapctl.controller import CycleOutput, CycleStatus
from lapctl.estimation.fov_tally import FovTally, classify, tick_classes

C = (640.0, 512.0)
R = 420.0


def out(s: tuple[float, float] | None, fresh: bool, **tips: tuple[tuple[float, float], bool]) -> CycleOutput:
    return CycleOutput(
        qd=np.zeros(6), status=CycleStatus.OK, s_px=s, vp_fresh=fresh,
        tips_px={k: v[0] for k, v in tips.items()}, tips_fresh={k: v[1] for k, v in tips.items()},
    )


def test_classify() -> None:
    assert classify((640.0, 512.0), True, C, R) == "fresh_inside"
    assert classify((640.0 + 421.0, 512.0), True, C, R) == "fresh_outside"
    assert classify((640.0 + 419.0, 512.0), False, C, R) == "predicted_inside"
    assert classify((0.0, 0.0), False, C, R) == "predicted_outside"
    assert classify(None, True, C, R) == "lost"
    assert classify((float("nan"), 0.0), True, C, R) == "lost"


def test_predicted_ticks_are_not_counted_as_in_view() -> None:
    """10 ticks: 6 fresh inside, 3 predicted inside (tool2 out of the image), 1 without tool2."""
    t = FovTally()
    for _ in range(6):
        t.add(tick_classes(out((700.0, 500.0), True, tool1=((600.0, 500.0), True),
                               tool2=((800.0, 500.0), True)), C, R, ("tool1", "tool2")))
    for _ in range(3):
        t.add(tick_classes(out((700.0, 500.0), False, tool1=((600.0, 500.0), True),
                               tool2=((1000.0, 500.0), False)), C, R, ("tool1", "tool2")))
    t.add(tick_classes(out((600.0, 500.0), True, tool1=((600.0, 500.0), True)), C, R,
                       ("tool1", "tool2")))
    s = t.summary()
    assert s["tool1"]["fovsr_fresh"] == 1.0
    assert s["tool2"]["fovsr_fresh"] == 0.6
    assert s["tool2"]["predicted_inside_share"] == 0.3 and s["tool2"]["lost"] == 1
    assert s["vp"]["fovsr_fresh"] == 0.7 and s["vp"]["predicted_inside"] == 3
    assert s["vp"]["ticks"] == 10 and s["vp"]["fresh_share"] == 0.7
    # The old estimate, "inside by any estimate", would have said 1.0 for tool2 and the vp.
    assert FovTally().summary() == {}
