"""orient="auto" on single range views: an open cloud holding one layer of surface along its mean
normal is one view of a scene, and each of its normals faces the viewer (side "view")."""

from __future__ import annotations

import numpy as np
import pytest

import nglo_rt


def _ray_sphere(o, d, r):
    b = d @ o
    disc = b * b - (o @ o - r * r)
    t = -b - np.sqrt(np.maximum(disc, 0))
    return np.where((disc > 0) & (t > 0), t, np.inf)


def _ray_cylinder(o, d, base, axis, r, length):
    """First hit of each ray (o + t d) on the side of a finite cylinder (no end caps)."""
    w = o - base
    dp = d - np.outer(d @ axis, axis)
    wp = w - (w @ axis) * axis
    a, b, c = np.sum(dp * dp, 1), 2 * dp @ wp, wp @ wp - r * r
    disc = b * b - 4 * a * c
    t = (-b - np.sqrt(np.maximum(disc, 0))) / (2 * a)
    s = w @ axis + t * (d @ axis)
    return np.where((disc > 0) & (t > 0) & (s >= 0) & (s <= length), t, np.inf)


def _fingers():
    """Five thin cylinders (radius 0.06, length 0.9) growing out of a unit ball."""
    out = []
    for k in range(5):
        ang = 2 * np.pi * k / 5
        axis = np.array([np.cos(ang), np.sin(ang), 0.8])
        out.append((np.array([1.05 * np.cos(ang), 1.05 * np.sin(ang), 0.2]),
                    axis / np.linalg.norm(axis)))
    return out


def _range_view(sensor, res=170, half_width=0.38):
    """A pinhole range image of the ball with fingers: first hits, grazing ones (beyond 80 deg of
    incidence) dropped as scanners lose them; points and their true (outward) normals."""
    sensor = np.asarray(sensor, float)
    look = -sensor / np.linalg.norm(sensor)
    a = np.cross(look, [0.0, 1.0, 0.0])
    a /= np.linalg.norm(a)
    b = np.cross(a, look)
    g = np.linspace(-half_width, half_width, res)
    gx, gy = np.meshgrid(g, g)
    d = look + gx.reshape(-1, 1) * a + gy.reshape(-1, 1) * b
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    fingers = _fingers()
    t = np.stack([_ray_sphere(sensor, d, 1.0)]
                 + [_ray_cylinder(sensor, d, base, axis, 0.06, 0.9) for base, axis in fingers])
    first = np.argmin(t, axis=0)
    hit_t = t[first, np.arange(len(d))]
    hit = np.isfinite(hit_t)
    first, d, hit_t = first[hit], d[hit], hit_t[hit]
    p = sensor + hit_t[:, None] * d
    n = p.copy()
    for k, (base, axis) in enumerate(fingers):
        q = p - base
        n = np.where((first == k + 1)[:, None], q - (q @ axis)[:, None] * axis, n)
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    keep = np.sum(-d * n, axis=1) > np.cos(np.radians(80))
    return p[keep], n[keep]


@pytest.mark.parametrize("sensor", [(-2.0, -2.0, 3.0), (0.0, 3.0, 0.5)])
def test_single_view_faces_its_sensor(sensor):
    # NGL's field gets some fingers inside-out from (-2, -2, 3) (2 % of the points): the view
    # rule turns each normal facing away from the view direction.
    pts, truth = _range_view(sensor)
    normals, info = nglo_rt.estimate(pts, refine=False, num_threads=2, return_info=True)
    assert info.side == "view" and not info.closed
    facing = np.sum(normals * (np.asarray(sensor) - pts), axis=1) > 0
    assert facing.mean() >= 0.995
    assert (np.sum(normals * truth, axis=1) > 0).mean() >= 0.99


def test_refined_normals_keep_the_rule_decided_on_ngl_field():
    # Auto decides an open cloud's rule (sheet pass, bulge, view test) on NGL's field, whatever
    # GVO does to the directions; the refined normals then face the sensor point by point.
    sensor = (-2.0, -2.0, 3.0)
    pts, truth = _range_view(sensor)
    _, coarse = nglo_rt.estimate(pts, refine=False, num_threads=2, return_info=True)
    normals, info = nglo_rt.estimate(pts, num_threads=2, return_info=True)
    assert info.side == coarse.side == "view"
    assert info.sheet_turned == coarse.sheet_turned
    assert info.turned >= coarse.turned
    facing = np.sum(normals * (np.asarray(sensor) - pts), axis=1) > 0
    assert facing.mean() >= 0.995
    assert (np.sum(normals * truth, axis=1) > 0).mean() >= 0.99


def test_view_rule_is_rotation_and_scale_invariant():
    sensor = np.array([-2.0, -2.0, 3.0])
    pts, truth = _range_view(sensor, res=120)
    q, _ = np.linalg.qr(np.random.default_rng(3).normal(size=(3, 3)))
    rot = q * np.sign(np.linalg.det(q))
    moved, info = nglo_rt.estimate(pts @ rot.T * 250.0 + [1e3, -40, 7], refine=False,
                                   num_threads=2, return_info=True)
    assert info.side == "view"
    assert (np.sum(moved * (truth @ rot.T), axis=1) > 0).mean() >= 0.99


def _cap(n, rng, polar_from, polar_to):
    """Points on the unit sphere between two polar angles (radians) and their outward normals."""
    z = rng.uniform(np.cos(polar_to), np.cos(polar_from), n)
    phi = rng.uniform(0, 2 * np.pi, n)
    s = np.sqrt(1 - z * z)
    normal = np.stack([s * np.cos(phi), s * np.sin(phi), z], 1)
    return normal.copy(), normal


def test_two_layers_are_not_one_view():
    # The top of a ball and, under it, a smaller bottom cap (seen from below): the mean normal is
    # long (0.4) as in a single view, but along it the cloud holds two layers of surface, so no
    # single sensor saw it and no normal may be turned to face one.
    rng = np.random.default_rng(5)
    top, n_top = _cap(6000, rng, 0.0, np.radians(70))
    bottom, n_bottom = _cap(1200, rng, np.radians(150), np.pi)
    _, info = nglo_rt.estimate(np.vstack([top, bottom]), refine=False, num_threads=2,
                               return_info=True)
    assert info.side != "view"


def test_tiled_single_view_faces_its_sensor():
    # Cut into tiles, the view's layers are checked on the whole-cloud sample; the tiles' sides
    # agree first, then every normal facing away from the view direction turns.
    sensor = (-2.0, -2.0, 3.0)
    pts, truth = _range_view(sensor, res=220)
    normals, info = nglo_rt.estimate(pts, refine=False, num_threads=2, return_info=True,
                                     tile_points=10_000)
    assert info.tiles >= 2 and info.side == "view"
    facing = np.sum(normals * (np.asarray(sensor) - pts), axis=1) > 0
    assert facing.mean() >= 0.995
