"""The path family's error is the normal distance to the path (issue #22), not y − y_ref(x):
checked against a point placed at a known normal offset, and against brute force."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given
from hypothesis import strategies as st

from firmware_py.simulation import path_normal_distance_m


def _path(x, a, b):
    k = 2.0 * math.pi / a
    return b * np.cos(k * x) - b, -b * k * np.sin(k * x)


@given(a=st.floats(3.0, 6.0), b=st.floats(0.0, 0.3), x0=st.floats(-2.0, 14.0),
       frac=st.floats(-0.95, 0.95))
def test_a_point_at_a_known_normal_offset(a, b, x0, frac):
    """A point d along the path's normal at q is d from the path, while |d| is inside the
    radius of curvature at q (there q is its nearest point), and the sign is the side."""
    k = 2.0 * math.pi / a
    y0, slope = _path(x0, a, b)
    curv = -b * k * k * math.cos(k * x0) / (1 + slope * slope) ** 1.5       # signed κ
    radius = math.inf if abs(curv) < 1e-9 else 1.0 / abs(float(curv))
    d = frac * min(0.6, radius)
    if curv > 0.0 and d > 0.0 or curv < 0.0 and d < 0.0:
        # on the concave side, a point beyond the least radius of the whole path could be
        # nearer another stretch of it: keep inside the path's least radius
        d = math.copysign(min(abs(d), 0.95 / (b * k * k) if b > 0 else 0.6), d)
    n = np.array([-slope, 1.0]) / math.hypot(slope, 1.0)
    px, py = np.array([x0, y0]) + d * n
    assert math.isclose(path_normal_distance_m(px, py, a, b), d, abs_tol=1e-9)


@given(a=st.floats(3.0, 6.0), b=st.floats(0.0, 0.3), px=st.floats(0.0, 12.0),
       dy=st.floats(-0.6, 0.6))
def test_the_distance_is_the_nearest_point_by_brute_force(a, b, px, dy):
    y_ref = _path(px, a, b)[0]
    py = y_ref + dy
    xs = np.linspace(px - 0.7, px + 0.7, 140001)
    ys = _path(xs, a, b)[0]
    nearest = float(np.min(np.hypot(xs - px, ys - py)))
    got = path_normal_distance_m(px, py, a, b)
    assert math.isclose(abs(got), nearest, abs_tol=2e-6)
    assert got == 0.0 or math.copysign(1.0, got) == math.copysign(1.0, dy)
    assert abs(got) <= abs(dy) + 1e-12             # never more than y − y_ref(x)


@given(a=st.floats(3.0, 6.0), b=st.floats(0.1, 0.3), px=st.floats(0.0, 12.0),
       dy=st.sampled_from([-1.5, -1.0, 1.0, 1.5]))
def test_far_off_the_path_too(a, b, px, dy):
    """Beyond the least radius of curvature (a run gone far off) the nearest point may be
    on another stretch of the path: still the true distance."""
    py = _path(px, a, b)[0] + dy
    xs = np.linspace(px - 1.6, px + 1.6, 320001)
    nearest = float(np.min(np.hypot(xs - px, _path(xs, a, b)[0] - py)))
    assert math.isclose(abs(path_normal_distance_m(px, py, a, b)), nearest, abs_tol=1e-5)


def test_a_straight_path_is_y():
    assert path_normal_distance_m(2.0, 0.05, 4.0, 0.0) == 0.05
