"""Contact labels and insertion metrics against geometry computed independently."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from matplotlib.path import Path

from koopcli.systems.peg import (
    Peg,
    PegConfig,
    PegGeometry,
    chamfer_outline,
    contact_labels,
    first_two_point_depth,
    is_inserted,
    penetration_depth,
    two_point_contact,
)
from koopcli.systems.peg.contact import rhs
from koopcli.systems.peg.jacobian import rhs_jacobian
from tests.peg_helpers import fd_jacobian

GEO = PegGeometry()
W, L = GEO.peg_width, GEO.peg_length
N_ARC = 300  # chords within 1e-9 m of the arcs, below EPS
# Fuzz for points within round-off of the surface, where either answer is right.
EPS = 1e-8


def _environment() -> tuple[Path, dict[str, np.ndarray]]:
    """The solid as a polygon (from the plotting outline) and its labelled vertices."""
    out = chamfer_outline(GEO, n_arc=N_ARC)
    left = out["left"].copy()
    left[0, 0] = -1.0  # the top surface runs far beyond the plotted stretch
    right = left * [-1.0, 1.0]
    poly = np.vstack([left, right[::-1], [[1.0, -1.0], [-1.0, -1.0]]])
    # Vertex ranges of "left": 0 far top, then arc A, then arc C, then the wall foot.
    parts = {
        "arc_c": np.vstack([left[1 + N_ARC : 1 + 2 * N_ARC], right[1 + N_ARC : 1 + 2 * N_ARC]]),
        "arc_a": np.vstack([left[1 : 1 + N_ARC], right[1 : 1 + N_ARC]]),
    }
    return Path(poly), parts


ENV, PARTS = _environment()
CHAMFER_ENDS = chamfer_outline(GEO, n_arc=N_ARC)["left"][[N_ARC, N_ARC + 1]]


def _corners(x: np.ndarray) -> np.ndarray:
    c, s = np.cos(x[2]), np.sin(x[2])
    body = np.array([[-W, -L], [W, -L], [W, L], [-W, L]]) / 2
    return x[:2] + body @ np.array([[c, s], [-s, c]])


def _inside_peg(x: np.ndarray, pts: np.ndarray, margin: float) -> np.ndarray:
    c, s = np.cos(x[2]), np.sin(x[2])
    d = pts - x[:2]
    bx = c * d[:, 0] + s * d[:, 1]
    by = -s * d[:, 0] + c * d[:, 1]
    return (np.abs(bx) < W / 2 - margin) & (np.abs(by) < L / 2 - margin)


def _on_chamfer_face(p: np.ndarray) -> bool:
    """Is the nearest surface point of ``p`` (mirrored to the left) on the straight chamfer?"""
    q = np.array([-abs(p[0]), p[1]])
    a, b = CHAMFER_ENDS
    u = np.dot(q - a, b - a) / np.dot(b - a, b - a)
    return 0.0 < u < 1.0 and np.linalg.norm(q - (a + u * (b - a))) < 1e-3


def _corners_in_env(corners: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Points (..., 2) inside the polygon grown and shrunk by round-off, (...) each.

    The sign of matplotlib's radius depends on the path's orientation: use both. One
    call for many points (the offset path is built once per call).
    """
    flat = corners.reshape(-1, 2)
    grown = ENV.contains_points(flat, radius=2 * EPS)
    shrunk = ENV.contains_points(flat, radius=-2 * EPS)
    return grown.reshape(corners.shape[:-1]), shrunk.reshape(corners.shape[:-1])


def _check_label(
    x: np.ndarray,
    label: int,
    pen: float,
    in_env: tuple[np.ndarray, np.ndarray] | None = None,
) -> None:
    """Check ``label`` against the polygon; ``pen`` is the state's penetration depth.

    ``in_env``: ``_corners_in_env(_corners(x))`` if already computed.
    """
    if 0.0 < pen < 10 * EPS:
        return  # grazing contact, below what the polygon test resolves
    corners = _corners(x)
    grown, shrunk = _corners_in_env(corners) if in_env is None else in_env
    in_hard = grown | shrunk
    in_soft = grown & shrunk
    if in_hard.any() != in_soft.any():
        return  # a corner within round-off of the surface
    corners_in = np.flatnonzero(in_soft)
    arc_c_in = _inside_peg(x, PARTS["arc_c"], EPS)
    edge_in = arc_c_in | _inside_peg(x, PARTS["arc_a"], EPS)
    if label == 0:
        assert corners_in.size == 0 and not edge_in.any()
    elif label == 1:
        assert corners_in.size == 1 and not edge_in.any()
        assert _on_chamfer_face(corners[corners_in[0]])
    elif label == 2:
        near_c = [
            np.min(np.linalg.norm(PARTS["arc_c"] - k, axis=1)) < 2 * GEO.radius_c for k in corners
        ]
        assert corners_in.size <= 1
        assert arc_c_in.any() or (corners_in.size == 1 and near_c[corners_in[0]])
    else:
        assert corners_in.size > 0 or edge_in.any()
        single_on_face = corners_in.size == 1 and not edge_in.any()
        assert not (single_on_face and _on_chamfer_face(corners[corners_in[0]]))


@pytest.fixture(scope="module")
def drops():
    cfg = PegConfig()
    peg = Peg(cfg)
    x0 = peg.sample_initial_states(12, np.random.default_rng(11))
    return peg.simulate(x0, cfg.time_grid())


def test_labels_agree_with_the_geometry(drops):
    labels = drops.per_sample["contact"]
    assert labels.dtype == np.int8
    counts = np.bincount(labels.ravel(), minlength=4)
    assert np.all(counts > 0), counts  # every label occurs in a dozen drops
    pen = penetration_depth(GEO, drops.x)
    # Every sample in contact; free-flight samples every 10th (they are many and alike).
    idx = np.vstack([np.argwhere(labels > 0), np.argwhere(labels == 0)[::10]])
    states = drops.x[idx[:, 0], idx[:, 1]]
    grown, shrunk = _corners_in_env(np.array([_corners(x) for x in states]))
    for n, (i, k) in enumerate(idx):
        _check_label(states[n], labels[i, k], pen[i, k], (grown[n], shrunk[n]))


def test_label_zero_means_no_penetration(drops):
    pen = penetration_depth(GEO, drops.x)
    labels = drops.per_sample["contact"]
    assert np.all((labels == 0) == (pen == 0.0))


def test_two_point_depth_respects_the_jamming_geometry(drops):
    depth = first_two_point_depth(GEO, drops.x)
    assert np.isfinite(depth).sum() >= 3
    flag, all_depths = two_point_contact(GEO, drops.x)
    pen = penetration_depth(GEO, drops.x)[flag].max()
    # Penetration can narrow the effective hole by up to twice the deepest overlap.
    bound = math.sqrt((W + GEO.clearance - 2 * pen) ** 2 - W**2)
    assert np.nanmin(all_depths) >= bound
    assert np.nanmin(depth) >= bound
    assert np.all(np.isnan(all_depths[~flag]))
    np.testing.assert_array_equal(drops.per_trajectory["insertion_depth"], depth)


def test_first_two_point_depth_picks_the_first_sample(drops):
    flag, all_depths = two_point_contact(GEO, drops.x)
    depth = first_two_point_depth(GEO, drops.x)
    for i in range(drops.x.shape[0]):
        if flag[i].any():
            assert depth[i] == all_depths[i, np.argmax(flag[i])]
        else:
            assert np.isnan(depth[i])


def test_inserted_means_both_bottom_corners_in_the_hole(drops):
    inserted = is_inserted(GEO, drops.x)
    np.testing.assert_array_equal(drops.per_trajectory["inserted"], inserted)
    for i, x in enumerate(drops.x[:, -1]):
        bottom = _corners(x)[:2]
        expect = bool(np.all(bottom[:, 1] < -GEO.chamfer_depth) and abs(x[0]) < GEO.half_hole)
        assert inserted[i] == expect


@settings(max_examples=100, deadline=None)
@given(
    which=st.floats(0.0, 1.0),
    dx=st.floats(-2e-4, 2e-4),
    dy=st.floats(-2e-4, 2e-4),
    dth=st.floats(-5e-3, 5e-3),
)
def test_labels_are_mirror_symmetric_and_match_the_polygon(drops, which, dx, dy, dth):
    # Perturbed states from near the contacts of the simulated drops.
    near = drops.x[drops.per_sample["contact"] > 0]
    state = near[min(int(which * len(near)), len(near) - 1)] + [dx, dy, dth, 0.0, 0.0, 0.0]
    mirrored = state * np.array([-1.0, 1.0, -1.0, -1.0, 1.0, -1.0])
    lab = contact_labels(GEO, state)
    assert lab == contact_labels(GEO, mirrored)
    pen = float(penetration_depth(GEO, state))
    if pen < 0.5 * GEO.radius_c:
        _check_label(state, int(lab), pen)


@pytest.mark.parametrize("model", ["kelvin_voigt", "hunt_crossley"])
def test_analytic_jacobian_matches_finite_differences(drops, model):
    peg = Peg(PegConfig(contact_model=model))
    g = peg.geometry.as_array()
    p = peg.physics.as_array(peg.geometry)
    labels = drops.per_sample["contact"]
    idx = np.argwhere(labels > 0)
    rng = np.random.default_rng(1)
    f, jac, f_ref = np.empty(6), np.empty((6, 6)), np.empty(6)
    for i, k in idx[rng.choice(len(idx), size=300, replace=False)]:
        y = drops.x[i, k]
        rhs_jacobian(g, p, y, f, jac)
        rhs(g, p, y, f_ref)
        np.testing.assert_allclose(f, f_ref, rtol=1e-12, atol=1e-9)
        fd = fd_jacobian(g, p, y)
        scale = np.abs(fd).max(axis=1, keepdims=True) + 1.0
        assert np.max(np.abs(jac - fd) / scale) < 1e-4, (i, k, labels[i, k])


def test_diverged_states_are_labelled_without_crashing():
    x = np.array([[np.nan, 0.0, 0.0, 0.0, 0.0, 0.0], [0.0, np.inf, 0.0, 0.0, 0.0, 0.0]])
    assert contact_labels(GEO, x).tolist() == [0, 0]
    assert np.isnan(penetration_depth(GEO, x)).all()
    assert not two_point_contact(GEO, x)[0].any()
    assert not is_inserted(GEO, x[:, None, :]).any()
