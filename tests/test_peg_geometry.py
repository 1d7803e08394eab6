"""Geometry of the chamfered hole: signed distance, outline, attrs."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from koopcli.systems.peg import PegGeometry, chamfer_outline, signed_distance

GEO = PegGeometry()
R_MIN = min(GEO.radius_a, GEO.radius_c)
FINE = chamfer_outline(GEO, n_arc=400)


def _left_surface_points() -> np.ndarray:
    """Points on the left block's surface, stopping 2 mm above the hole bottom."""
    left = FINE["left"]
    wall_end = np.array([[-GEO.half_hole, -GEO.hole_depth + 2e-3]])
    return np.vstack([left[:-1], wall_end])


LEFT = _left_surface_points()


def _point_on_left(u: float) -> tuple[np.ndarray, int]:
    """A point a fraction ``u`` of the way along the left surface polyline, its segment."""
    seg = np.linalg.norm(np.diff(LEFT, axis=0), axis=1)
    s = u * seg.sum()
    i = min(int(np.searchsorted(np.cumsum(seg), s)), len(seg) - 1)
    frac = (s - (np.cumsum(seg)[i] - seg[i])) / seg[i]
    return LEFT[i] + frac * (LEFT[i + 1] - LEFT[i]), i


def test_outline_vertices_lie_on_the_surface():
    for key in ("left", "right", "bottom", "surface"):
        sd, _, _ = signed_distance(GEO, FINE[key])
        assert np.max(np.abs(sd)) < 1e-12, key


def test_outline_shapes_and_symmetry():
    out = chamfer_outline(GEO)
    for key, line in out.items():
        assert line.ndim == 2 and line.shape[1] == 2, key
        assert line.dtype == np.float64
    np.testing.assert_array_equal(out["right"], out["left"] * [-1.0, 1.0])
    # The sharp points A and C: the chamfer runs at the stated angle from the horizontal.
    a = GEO.half_hole
    drop = GEO.chamfer_depth / GEO.chamfer_width
    assert math.isclose(math.degrees(math.atan(drop)), 50.0)
    assert out["left"][-1].tolist() == [-a, -GEO.hole_depth]


@settings(max_examples=200, deadline=None)
@given(u=st.floats(0.0, 1.0), s=st.floats(-0.4, 0.4))
def test_offset_along_the_normal_is_the_signed_distance(u, s):
    p0, _ = _point_on_left(u)
    # Project onto the surface (the polyline cuts the roundings' arcs by ~1e-10 m).
    sd0, n, _ = signed_distance(GEO, p0)
    p = p0 - sd0 * n
    q = p + s * R_MIN * n
    sd, n2, _ = signed_distance(GEO, q)
    assert sd == pytest.approx(s * R_MIN, abs=1e-12)
    np.testing.assert_allclose(n2, n, atol=1e-9)


@settings(max_examples=200, deadline=None)
@given(
    x=st.floats(-0.04, 0.04),
    y=st.floats(-0.05, 0.03),
    dx=st.floats(-1e-4, 1e-4),
    dy=st.floats(-1e-4, 1e-4),
)
def test_signed_distance_is_mirror_symmetric_and_1_lipschitz(x, y, dx, dy):
    assume(abs(x) > 1e-9)  # on the axis both blocks tie and either normal is right
    pts = np.array([[x, y], [-x, y], [x + dx, y + dy]])
    sd, n, f = signed_distance(GEO, pts)
    assert sd[0] == sd[1]
    assert f[0] == f[1]
    assert n[0, 0] == -n[1, 0] and n[0, 1] == n[1, 1]
    assert abs(sd[2] - sd[0]) <= math.hypot(dx, dy) * (1 + 1e-9) + 1e-15
    assert np.linalg.norm(n[0]) == pytest.approx(1.0)


@settings(max_examples=100, deadline=None)
@given(x=st.floats(-0.04, 0.04), y=st.floats(-0.045, 0.02))
def test_normal_is_the_gradient_near_the_surface(x, y):
    p = np.array([x, y])
    sd, n, _ = signed_distance(GEO, p)
    if abs(sd) > 0.5 * R_MIN:
        return  # deep inside, the distance has ridges; contact never goes there
    h = 1e-8
    grad = [
        (signed_distance(GEO, p + h * e)[0] - signed_distance(GEO, p - h * e)[0]) / (2 * h)
        for e in np.eye(2)
    ]
    # Where a ridge or the concave bottom corners pass within h, skip.
    if abs(np.linalg.norm(grad) - 1.0) < 1e-4:
        np.testing.assert_allclose(grad, n, atol=1e-4)


def test_feature_codes():
    a, yc = GEO.half_hole, -GEO.chamfer_depth
    mid_chamfer = np.array([-(a + 0.5 * GEO.chamfer_width), 0.5 * yc])
    pts = np.array(
        [
            [-0.03, 0.001],  # above the top surface
            mid_chamfer
            + 1e-4 * np.array([math.sin(GEO.chamfer_angle), math.cos(GEO.chamfer_angle)]),
            [-a + 1e-4, -0.02],  # in the hole, next to the left wall
            [0.0, -GEO.hole_depth + 1e-4],  # just above the bottom
        ]
    )
    _, _, f = signed_distance(GEO, pts)
    assert f.tolist() == [1, 3, 5, 6]


def test_min_two_point_depth():
    w, c = GEO.peg_width, GEO.clearance
    assert GEO.min_two_point_depth == pytest.approx(math.sqrt((w + c) ** 2 - w**2))
    assert GEO.min_two_point_depth == pytest.approx(6.403e-3, abs=1e-6)


def test_attrs_without_side_fade_take_the_default():
    """Data written before ``side_fade`` existed still rebuild (with today's default)."""
    attrs = GEO.to_attrs()
    assert attrs["side_fade"] == 2e-4
    del attrs["side_fade"]
    assert PegGeometry.from_attrs(attrs) == GEO


@pytest.mark.parametrize(
    "kwargs", [{"radius_a": -1e-4}, {"radius_c": 0.0}, {"side_fade": 0.0}, {"side_fade": -1.0}]
)
def test_bad_radii_and_fade_are_refused(kwargs):
    with pytest.raises(ValueError, match=next(iter(kwargs))):
        PegGeometry(**kwargs)
    PegGeometry(radius_a=0.0)  # a sharp A is allowed


def test_attrs_are_plain_json_and_round_trip():
    attrs = GEO.to_attrs()
    text = json.dumps(attrs)
    back = PegGeometry.from_attrs(json.loads(text))
    assert back == GEO
    for v in attrs.values():
        assert type(v) in (float, str, list)
