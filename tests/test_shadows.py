"""Dark strips past a crest that falls away are hazards; level ground, gentle descents and low steps are not."""

from __future__ import annotations

import math

import numpy as np
import pytest
from tenext.data.synthetic import Sensor
from tenext.nav.shadows import shadow_hazards

SENSOR = Sensor(beams=64, columns=256)
EDGE_X = 8.0


def _terrain_scan(drop: float, slope_deg: float = 0.0) -> np.ndarray:
    """Sensor-frame returns over level ground that, for x >= EDGE_X, lies ``drop`` lower and descends at ``slope_deg``."""
    h = SENSOR.height
    el = np.radians(np.linspace(SENSOR.fov_up, SENSOR.fov_down, SENSOR.beams))
    az = np.linspace(-math.pi, math.pi, SENSOR.columns, endpoint=False)
    e, a = (v.ravel() for v in np.meshgrid(el, az, indexing="ij"))
    down = e < 0
    e, a = e[down], a[down]
    dx, dy, dz = np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.sin(e)
    t = -h / dz
    s = math.tan(math.radians(slope_deg))
    past = t * dx >= EDGE_X  # rays that pass over the edge land on the lower ground
    t_low = (-(h + drop) + s * EDGE_X) / (dz + s * dx)
    t = np.where(past, t_low, t)
    ok = (t > 0) & (t < 60.0)  # a ray shallower than the descent never lands
    return np.column_stack([t * dx, t * dy, t * dz])[ok].astype(np.float32)


def test_the_strip_past_a_drop_off_is_flagged_and_nothing_else() -> None:
    dark = shadow_hazards(_terrain_scan(drop=0.6), SENSOR)
    assert dark.shape[0] > 20
    # from the last return before the edge (within a ring spacing of it) to the strip's end past it
    assert np.all(dark[:, 0] > EDGE_X - 1.2) and np.all(dark[:, 0] < EDGE_X + 0.6 + 1e-9)
    ahead = dark[np.abs(dark[:, 1]) < 1.0]
    assert ahead[:, 0].min() < EDGE_X + 0.1 and ahead[:, 0].max() > EDGE_X + 0.3  # the strip right past the edge


@pytest.mark.parametrize(("drop", "slope"), [(0.0, 0.0), (0.15, 0.0), (0.0, 5.0)])
def test_level_ground_gentle_descents_and_low_steps_are_not_flagged_near_the_robot(drop: float, slope: float) -> None:
    """Far out (past 12 m) a 5-degree descent stretches the rings too; the robot looks again on its way."""
    dark = shadow_hazards(_terrain_scan(drop, slope), SENSOR)
    assert not np.any(np.hypot(dark[:, 0], dark[:, 1]) < 12.0)
    if slope == 0.0:
        assert dark.shape[0] == 0


def test_empty_scan_gives_no_hazards() -> None:
    assert shadow_hazards(np.zeros((0, 4), dtype=np.float32), SENSOR).shape == (0, 3)


def _returns_past_the_edge() -> np.ndarray:
    """Extra returns on the lower ground just past the drop-off, 0.1 m apart, where other beams could land."""
    gx, gy = np.meshgrid(np.arange(EDGE_X + 0.05, EDGE_X + 0.6, 0.1), np.arange(-0.5, 0.51, 0.1))
    return np.column_stack([gx.ravel(), gy.ravel(), np.full(gx.size, -SENSOR.height - 0.6)]).astype(np.float32)


def test_a_strip_point_another_return_landed_near_is_not_dark() -> None:
    """A strip is drawn along one column; where a neighbouring beam or column put a return, the ground was seen."""
    scan = _terrain_scan(drop=0.6)
    seen = _returns_past_the_edge()
    dark = shadow_hazards(np.vstack([scan, seen]), SENSOR, seen=0.15)
    near = np.min(np.hypot(dark[:, None, 0] - seen[None, :, 0], dark[:, None, 1] - seen[None, :, 1]), axis=1)
    assert np.all(near >= 0.15)
    assert np.sum(np.abs(dark[:, 1]) > 0.7) >= 12  # the rest of the edge stays dark (24 points without the extra returns)
    plain = shadow_hazards(scan, SENSOR)
    assert np.any(np.abs(plain[:, 1]) <= 0.5)  # without the extra returns that stretch was flagged


def test_by_default_other_returns_past_the_crest_leave_the_strip_dark() -> None:
    """The closed loop's default (`LoopParams.shadow_seen` = 0): on a slope falling away past a crest those
    returns are the slope's own, which a classifier may call traversable."""
    from tenext.nav.closed_loop import LoopParams

    scan = _terrain_scan(drop=0.6)
    dark = shadow_hazards(np.vstack([scan, _returns_past_the_edge()]), SENSOR, seen=LoopParams().shadow_seen)
    assert np.any(np.abs(dark[:, 1]) <= 0.5)  # the stretch those returns fall on stays flagged
