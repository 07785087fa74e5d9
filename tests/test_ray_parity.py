"""The ray-parity side check: inside-out patches of a closed cloud are turned round, the rest kept."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from nglo_rt import _core
from nglo_rt.ngl import NglSettings, ngl_normals
from synthetic_shapes import box as _box
from synthetic_shapes import torus as _torus

FAST = NglSettings(width=32, depth=2, steps=200, batch=512)


def _turn(points, normals, threads=2):
    return _core.turn_inward_patches(
        np.ascontiguousarray(points, np.float64), normals.astype(np.float32), num_threads=threads
    )


@pytest.mark.parametrize("make", [_torus, _box], ids=["torus", "box"])
def test_inside_out_patch_is_turned_round(make):
    rng = np.random.default_rng(3)
    pts, gt = make(30000, rng)
    wrong = gt.copy()
    cap = pts[:, 0] > 0.4  # a whole patch, as NGL gets thin parts wrong
    wrong[cap] *= -1
    fixed, turned = _turn(pts, wrong)
    assert turned == pytest.approx(cap.sum(), rel=0.02)
    assert ((fixed * gt).sum(1) > 0).mean() > 0.995


def test_thin_plate_with_both_sides_facing_one_way():
    # NGL's failure on a thin part: its field does not resolve the part, so both sides get the
    # same normal, joined round the rim into one patch. The plate (0.02 thick, ~1.5 point
    # spacings) is one occupied run in the grid; the points near each ray still show two walls.
    rng = np.random.default_rng(11)
    pts, gt = _box(60000, rng, half=(1.0, 0.6, 0.01))
    wrong = gt.copy()
    bottom = gt[:, 2] < -0.5
    wrong[bottom] *= -1
    fixed, turned = _turn(pts, wrong)
    assert ((fixed * gt).sum(1) > 0)[bottom].mean() > 0.95
    assert ((fixed * gt).sum(1) > 0)[~bottom].mean() > 0.995


def test_correct_and_fully_inverted_clouds():
    rng = np.random.default_rng(4)
    pts, gt = _torus(30000, rng)
    kept, turned = _turn(pts, gt)
    assert turned < 0.005 * len(pts)
    np.testing.assert_array_equal(kept[(kept * gt).sum(1) > 0], gt.astype(np.float32)[(kept * gt).sum(1) > 0])
    fixed, turned = _turn(pts, -gt)
    assert ((fixed * gt).sum(1) > 0).mean() > 0.995


def test_open_sheet_is_left_alone():
    # Rays from an open surface cross nothing either way: every one abstains.
    rng = np.random.default_rng(5)
    xy = rng.uniform(-1, 1, (20000, 2))
    pts = np.c_[xy, 0.1 * np.sin(3 * xy[:, 0])]
    normals = np.tile(np.float32([0, 0, 1]), (len(pts), 1))
    normals[xy[:, 0] > 0.3] *= -1
    out, turned = _turn(pts, normals)
    assert turned == 0
    np.testing.assert_array_equal(out, normals)


def test_wavy_sheet_with_density_gradient_is_left_alone():
    # An open sheet has no inside: nothing may turn, however sparse parts of it are.
    rng = np.random.default_rng(12)
    xy = rng.uniform(-1, 1, (200000, 2))
    xy = xy[rng.uniform(0, 1, len(xy)) < 0.05 + 0.95 * (xy[:, 0] + 1) / 2][:40000]  # 20:1 density
    pts = np.c_[xy, 0.25 * np.sin(4 * xy[:, 0]) * np.cos(3 * xy[:, 1])]
    normals = np.tile(np.float32([0, 0, 1]), (len(pts), 1))
    normals[xy[:, 1] > 0.4] *= -1
    out, turned = _turn(pts, normals)
    assert turned == 0
    np.testing.assert_array_equal(out, normals)


def test_cloud_noisier_than_its_spacing_is_left_alone():
    # Noise beyond the point spacing makes the occupied shell porous: no votes are trusted.
    rng = np.random.default_rng(8)
    pts, gt = _torus(30000, rng)
    noisy = pts + rng.normal(scale=0.15, size=pts.shape)  # spacing ~0.02
    wrong = gt.copy()
    wrong[pts[:, 0] > 0.4] *= -1
    out, turned = _turn(noisy, wrong)
    assert turned == 0
    np.testing.assert_array_equal(out, wrong.astype(np.float32))


def test_zero_normals_abstain():
    rng = np.random.default_rng(9)
    pts, gt = _torus(5000, rng)
    normals = gt.astype(np.float32)
    normals[::2] = 0.0  # no direction to cast along: those rays abstain, nothing hangs
    out, _ = _turn(pts, normals)
    np.testing.assert_array_equal(out[::2], 0.0)


def test_independent_of_threads_and_validated():
    rng = np.random.default_rng(6)
    pts, gt = _box(20000, rng)
    wrong = gt.copy()
    wrong[pts[:, 1] > 0.2] *= -1
    a, _ = _turn(pts, wrong, threads=1)
    b, _ = _turn(pts, wrong, threads=2)
    np.testing.assert_array_equal(a, b)
    with pytest.raises(ValueError, match="shape"):
        _core.turn_inward_patches(pts, gt[:-1].astype(np.float32), num_threads=1)
    with pytest.raises(ValueError, match="at least"):
        _core.turn_inward_patches(pts[:5], gt[:5].astype(np.float32), num_threads=1)


def test_ngl_reports_and_can_skip_the_check():
    rng = np.random.default_rng(7)
    pts, gt = _torus(8000, rng)
    n_on, rep_on = ngl_normals(pts, settings=FAST)
    n_off, rep_off = ngl_normals(pts, settings=dataclasses.replace(FAST, ray_parity=False))
    assert rep_off["parity_flipped"] == 0.0
    assert 0.0 <= rep_on["parity_flipped"] <= 1.0
    turned = (n_on * n_off).sum(1) < 0
    assert turned.mean() == pytest.approx(rep_on["parity_flipped"])
    assert ((n_on * gt).sum(1) > 0).mean() >= ((n_off * gt).sum(1) > 0).mean() - 1e-3
    assert NglSettings().ray_parity
