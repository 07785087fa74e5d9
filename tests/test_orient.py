"""The side rules of estimate(): orient="auto" | "outward" | "up" | a direction, viewpoint=."""

from __future__ import annotations

import ctypes

import numpy as np
import pytest
from scipy.spatial import cKDTree

import nglo_rt
from nglo_rt import _paths
from synthetic_shapes import torus
from c_api_structs import EstimateOptions as _Options, EstimateInfo as _Info


def _cap(n, rng, *, radius=1.0, max_polar=np.radians(70), centre=(0.0, 0.0, 0.0)):
    """Points on a spherical cap around +z (an open single view of a ball) and outward normals."""
    z = rng.uniform(np.cos(max_polar), 1, n)  # uniform by area
    phi = rng.uniform(0, 2 * np.pi, n)
    s = np.sqrt(1 - z * z)
    normal = np.stack([s * np.cos(phi), s * np.sin(phi), z], 1)
    return radius * normal + centre, normal


def _terrain(n, rng):
    """A smooth height field over [0, 10]^2 with its upward normals."""
    xy = rng.uniform(0, 10, (n, 2))
    z = 0.6 * np.sin(0.7 * xy[:, 0]) * np.cos(0.5 * xy[:, 1])
    gx = 0.6 * 0.7 * np.cos(0.7 * xy[:, 0]) * np.cos(0.5 * xy[:, 1])
    gy = -0.6 * 0.5 * np.sin(0.7 * xy[:, 0]) * np.sin(0.5 * xy[:, 1])
    normal = np.stack([-gx, -gy, np.ones(n)], 1)
    return np.column_stack([xy, z]), normal / np.linalg.norm(normal, axis=1, keepdims=True)


def _side(est, truth):
    return np.sum(est * truth, axis=1) > 0


def test_viewpoint_faces_the_sensor():
    rng = np.random.default_rng(0)
    pts, truth = _cap(3000, rng)
    sensor = np.array([0.3, -0.2, 4.0])
    normals = nglo_rt.estimate(pts, viewpoint=sensor, refine=False, num_threads=2)
    assert _side(normals, truth).mean() >= 0.995
    facing = np.sum(normals * (sensor - pts), axis=1) > 0
    assert facing.mean() >= 0.995


def test_viewpoint_from_inside_turns_every_normal_inward():
    rng = np.random.default_rng(1)
    pts, truth = _cap(3000, rng)
    normals = nglo_rt.estimate(pts, viewpoint=(0, 0, 0), refine=False, num_threads=2)
    assert (~_side(normals, truth)).mean() >= 0.995


def test_per_point_viewpoints():
    # Two caps: one seen from outside, one from inside; no single position serves both.
    rng = np.random.default_rng(2)
    a, na = _cap(1500, rng, centre=(-3, 0, 0))
    b, nb = _cap(1500, rng, centre=(3, 0, 0))
    pts = np.vstack([a, b])
    sensors = np.vstack([np.tile([-3, 0, 5.0], (1500, 1)), np.tile([3, 0, 0.0], (1500, 1))])
    normals = nglo_rt.estimate(pts, viewpoint=sensors, refine=False, num_threads=2)
    assert _side(normals[:1500], na).mean() >= 0.995
    assert (~_side(normals[1500:], nb)).mean() >= 0.995


def test_orient_up_on_terrain():
    rng = np.random.default_rng(3)
    pts, truth = _terrain(4000, rng)
    normals, info = nglo_rt.estimate(pts, orient="up", refine=False, num_threads=2,
                                     return_info=True)
    assert info.side == "direction"
    assert np.all(normals[:, 2] > 0)


def test_orient_direction_is_rotation_equivariant():
    rng = np.random.default_rng(4)
    pts, truth = _terrain(4000, rng)
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    rot = q * np.sign(np.linalg.det(q))
    up = rot @ [0, 0, 1.0]
    normals = nglo_rt.estimate(pts @ rot.T, orient=up, refine=False, num_threads=2)
    assert np.all(normals @ up > 0)
    assert _side(normals, truth @ rot.T).mean() == 1.0


def test_auto_faces_closed_shapes_outward():
    pts, truth = torus(3000, np.random.default_rng(5))
    normals, info = nglo_rt.estimate(pts, refine=False, num_threads=2, return_info=True)
    assert info.side == "outward" and info.closed
    assert _side(normals, truth).mean() >= 0.99
    np.testing.assert_array_equal(normals, nglo_rt.estimate(pts, orient="outward", refine=False,
                                                            num_threads=2))


def test_auto_checks_a_flat_closed_shape():
    # A torus flattened 4x: terrain-like, and the ~128 neighbours that measure the noise reach
    # both of its sides, so they spread more than a point spacing off one plane. Its surface
    # noise (16 nearest) is ~0, so the ray check runs; unchecked, it had been taken for an open
    # terrain-like cloud and faced up (the bottom inside-out, ~50 % on the true side).
    pts, truth = torus(6000, np.random.default_rng(5))
    scale = np.array([1.0, 1.0, 0.25])
    pts, truth = pts * scale, truth / scale
    normals, info = nglo_rt.estimate(pts, refine=False, num_threads=2, return_info=True)
    assert info.vertical_share >= 0.5  # terrain-like
    assert info.parity_checked and not info.scattered
    assert info.side == "outward" and info.closed
    assert _side(normals, truth).mean() >= 0.95


def test_auto_faces_terrain_up():
    rng = np.random.default_rng(6)
    pts, truth = _terrain(4000, rng)
    for refine in (False, True):
        normals, info = nglo_rt.estimate(pts, refine=refine, num_threads=2, return_info=True)
        assert info.side == "up" and not info.closed
        assert (normals[:, 2] > 0).mean() >= 0.99


def _wood(rng, crowns, per_crown=300, size=40.0, under=0.3):
    """Aerial LiDAR of a wood, roughly: gentle ground (4 points per m^2, 30 % of it kept under the
    crowns) and crowns 3 m wide, 8-12 m up, as volumes of scattered returns, cut by the tile's
    square. Returns the points and how many of the first are ground."""
    xy = rng.uniform(0, size, (int(4 * size * size), 2))
    centres = rng.uniform(-2, size + 2, (crowns, 2))
    gap = np.min(np.linalg.norm(xy[:, None] - centres[None], axis=2), axis=1) > 3
    xy = xy[gap | (rng.random(len(xy)) < under)]
    ground = np.column_stack([xy, 0.8 * np.sin(0.15 * xy[:, 0]) * np.cos(0.1 * xy[:, 1])])
    crowns_ = []
    for c in centres:
        u = rng.normal(size=(per_crown, 3))
        u *= rng.uniform(0, 1, (per_crown, 1)) ** (1 / 3) / np.linalg.norm(u, axis=1, keepdims=True)
        p = np.column_stack([c + 3 * u[:, :2], 10 + 2 * u[:, 2]])
        crowns_.append(p[(p[:, :2] >= 0).all(1) & (p[:, :2] <= size).all(1)])
    return np.concatenate([ground, *crowns_]), len(ground)


@pytest.mark.parametrize("crowns, per_crown, size, checked, scattered", [
    (135, 100, 60.0, True, False), (90, 300, 40.0, False, True), (130, 150, 40.0, True, True)])
def test_auto_faces_the_ground_of_a_wood_up(crowns, per_crown, size, checked, scattered):
    # 135 thin crowns over 60 m: the ray check finds an inside (the crowns are a lid over the
    # ground) that the open sky between them overrules; 90 over 40 m: too noisy for the ray
    # check, and terrain-like; 130: an inside under crowns that hide most of the sky, not
    # trusted as most points are scattered returns. NGL's outward side turns the ground to face
    # down in all three.
    pts, ground = _wood(np.random.default_rng(crowns), crowns, per_crown, size)
    # Tiled: two tiles, decided on a sample of three quarters of the points.
    for tile_points in (0, max(10_000, 3 * len(pts) // 4)):
        normals, info = nglo_rt.estimate(pts, refine=False, num_threads=2, return_info=True,
                                         tile_points=tile_points)
        assert info.side == "up" and not info.closed and info.parity_checked == checked
        assert info.scattered == scattered
        assert info.tiles == (1 if tile_points == 0 else 2)
        assert (normals[:ground, 2] > 0).mean() >= 0.99
        outward = nglo_rt.estimate(pts, orient="outward", refine=False, num_threads=2,
                                   tile_points=tile_points)
        assert (outward[:ground, 2] > 0).mean() <= 0.05  # what the outward side does to it


def _scene_from_within(n, rng, *, ceiling_less_room, size=None):
    """A street 20 m wide between two 15 m facades (or a 12 x 9 m room 3 m high without its
    ceiling), as a scanner inside sees it: the points and their normals, facing into the space."""
    size = size or ((12.0, 9.0, 3.0) if ceiling_less_room else (40.0, 20.0, 15.0))
    w, d, h = size
    # (area, fixed axis, its value, normal): the floor, then the walls
    planes = [(w * d, 2, 0.0, (0, 0, 1)), (w * h, 1, 0.0, (0, 1, 0)), (w * h, 1, d, (0, -1, 0))]
    if ceiling_less_room:
        planes += [(d * h, 0, 0.0, (1, 0, 0)), (d * h, 0, w, (-1, 0, 0))]
    area = np.array([p[0] for p in planes])
    counts = rng.multinomial(n, area / area.sum())
    pts, normals = [], []
    for (_, axis, value, normal), m in zip(planes, counts):
        p = rng.uniform(0, 1, (m, 3)) * size
        p[:, axis] = value
        pts.append(p)
        normals.append(np.tile(np.asarray(normal, float), (m, 1)))
    pts = np.concatenate(pts)
    return pts + rng.normal(0, 0.005, pts.shape), np.concatenate(normals)


@pytest.mark.parametrize("room", [False, True])
def test_auto_faces_a_scene_seen_from_within_inward(room):
    # The rays from each facade cross the other, so the check finds an inside (the space
    # between them), open to the sky; the outward side faces every normal away from it.
    pts, truth = _scene_from_within(30_000, np.random.default_rng(11), ceiling_less_room=room)
    for tile_points in (0, 20_000):
        normals, info = nglo_rt.estimate(pts, refine=False, num_threads=2, return_info=True,
                                         tile_points=tile_points)
        assert info.side == "inward" and not info.closed and info.rays_decided >= 0.5
        assert info.tiles == (1 if tile_points == 0 else 2)
        assert _side(normals, truth).mean() >= 0.99
        outward = nglo_rt.estimate(pts, orient="outward", refine=False, num_threads=2,
                                   tile_points=tile_points)
        assert _side(outward, truth).mean() <= 0.01


def test_auto_keeps_a_roofless_building_on_its_ground_outward():
    # The walls of a 20 x 15 x 10 m building without its roof on a 30 x 30 m patch of ground:
    # closed to the ray check and open to the sky like a room without its ceiling, but its
    # ground lies outside the walls, so it is not a scene seen from within: the walls face out.
    rng = np.random.default_rng(12)
    pts, truth = _scene_from_within(40_000, rng, ceiling_less_room=True, size=(20.0, 15.0, 10.0))
    walls = truth[:, 2] == 0
    pts = pts[walls]  # the room's walls, and ground around them instead of its floor
    xy = rng.uniform(-5, 25, (40_000, 2))
    xy = xy[~((xy[:, 0] > 0) & (xy[:, 0] < 20) & (xy[:, 1] > 0) & (xy[:, 1] < 15))][:15_000]
    ground = np.column_stack([xy, rng.normal(0, 0.005, len(xy))])
    normals, info = nglo_rt.estimate(np.vstack([pts, ground]), refine=False, num_threads=2,
                                     return_info=True)
    assert info.side == "outward" and info.closed
    assert _side(normals[:len(pts)], -truth[walls]).mean() >= 0.99  # facing out of the box


@pytest.mark.parametrize("seed", [7, 8])
def test_auto_faces_an_open_view_to_its_bulge(seed):
    rng = np.random.default_rng(seed)
    pts, truth = _cap(4000, rng, max_polar=np.radians(80))
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    rot = q * np.sign(np.linalg.det(q))  # not terrain-like: any direction
    pts, truth = pts @ rot.T * 7 + [3, -1, 2], truth @ rot.T
    normals, info = nglo_rt.estimate(pts, refine=False, num_threads=2, return_info=True)
    # a cap is one view of a ball (side "view", which the bulge rule turned to face the viewer);
    # one facing near +z may look like terrain
    assert info.side in ("view", "up")
    assert _side(normals, truth).mean() >= 0.99


def test_auto_open_view_with_a_detached_concave_part():
    # A single view of a ball and, apart from it, a small concave dish facing the same sensor
    # (like the inside of an ear cut off by occlusion): both must face the sensor's side.
    rng = np.random.default_rng(9)
    ball, nball = _cap(4000, rng, max_polar=np.radians(75))
    cap, _ = _cap(500, rng, radius=0.5, max_polar=np.radians(50))
    dish = -cap + [2.2, 0, 0.2]  # point-reflected cap: a bowl opening towards +z, beside the ball
    normals = nglo_rt.estimate(np.vstack([ball, dish]), refine=False, num_threads=2)
    assert _side(normals[:4000], nball).mean() >= 0.99
    assert (normals[4000:, 2] > 0).mean() >= 0.95  # the bowl's inside, seen from above, faces up


def test_open_sheet_is_consistent_with_its_neighbours():
    rng = np.random.default_rng(10)
    pts, truth = _cap(5000, rng, max_polar=np.radians(85))
    pts = pts + rng.normal(scale=0.004, size=pts.shape)
    normals = nglo_rt.estimate(pts, refine=False, num_threads=2)
    side = np.where(_side(normals, truth), 1, -1)
    _, nb = cKDTree(pts).query(pts, 17)
    agree = side == np.sign(np.median(side[nb[:, 1:]], axis=1) + 0.5)
    assert agree.mean() >= 0.99


def test_side_rules_are_deterministic_across_threads():
    rng = np.random.default_rng(11)
    pts, _ = _cap(3000, rng)
    for kw in ({}, {"orient": "up"}, {"viewpoint": (0, 0, 3)}):
        one = nglo_rt.estimate(pts, refine=False, num_threads=1, **kw)
        np.testing.assert_array_equal(one, nglo_rt.estimate(pts, refine=False, num_threads=3, **kw))


@pytest.mark.parametrize("kwargs, match", [
    ({"viewpoint": (1, 2)}, "viewpoint"),
    ({"viewpoint": np.zeros((7, 3))}, "one per point"),
    ({"viewpoint": (0, np.nan, 1)}, "non-finite"),
    ({"viewpoint": (0, 0, 1), "orient": "up"}, "either viewpoint or orient"),
    ({"orient": (0, 0, 0)}, "not all zero"),
    ({"orient": (0, np.inf, 1)}, "finite"),
    ({"orient": "sideways"}, "orient must be"),
    ({"orient": (1, 2)}, "3 finite numbers"),
])
def test_bad_orientation_options_are_clear_errors(kwargs, match):
    pts, _ = _cap(600, np.random.default_rng(0))
    with pytest.raises(ValueError, match=match):
        nglo_rt.estimate(pts, refine=False, **kwargs)


def test_c_api_side_rules_equal_python():
    from nglo_rt.gvo import MODELS_DIR, onnxruntime_library

    lib = ctypes.CDLL(str(_paths.library_dir() / "libnglo_rt.so"))
    lib.nglo_last_error.restype = ctypes.c_char_p
    est = ctypes.c_void_p()
    assert lib.nglo_estimator_create(str(MODELS_DIR).encode(), str(onnxruntime_library()).encode(),
                                     2, ctypes.byref(est)) == 0, lib.nglo_last_error()
    try:
        rng = np.random.default_rng(12)
        pts, _ = _cap(1200, rng)
        sensor = np.array([[0.0, 0.5, 3.0]])
        for orient, extra, py_kw in [(0, None, {}), (2, (0, 0, -1.0), {"orient": (0, 0, -1.0)}),
                                     (3, sensor, {"viewpoint": sensor[0]})]:
            opts = _Options()
            lib.nglo_estimate_options_init_sized(ctypes.byref(opts), ctypes.sizeof(opts))
            opts.orient, opts.seed = orient, 5
            if orient == 2:
                opts.direction[:] = extra
            if orient == 3:
                opts.viewpoints, opts.viewpoint_count = extra.ctypes.data, 1
            out = np.zeros((len(pts), 3), np.float32)
            info = _Info()
            status = lib.nglo_estimate_ex(est, pts.ctypes.data_as(ctypes.c_void_p),
                                          ctypes.c_size_t(len(pts)), ctypes.byref(opts),
                                          out.ctypes.data_as(ctypes.c_void_p), None,
                                          ctypes.byref(info))
            assert status == 0, lib.nglo_last_error()
            expected, py_info = nglo_rt.estimate(pts, seed=5, num_threads=2, return_info=True,
                                                 **py_kw)
            np.testing.assert_array_equal(out, expected)
            assert info.side.decode() == py_info.side
        opts = _Options()
        lib.nglo_estimate_options_init_sized(ctypes.byref(opts), ctypes.sizeof(opts))
        opts.orient = 7
        status = lib.nglo_estimate_ex(est, pts.ctypes.data_as(ctypes.c_void_p),
                                      ctypes.c_size_t(len(pts)), ctypes.byref(opts),
                                      out.ctypes.data_as(ctypes.c_void_p), None, None)
        assert status == 1 and b"orient" in lib.nglo_last_error()
    finally:
        lib.nglo_estimator_destroy(est)


def _grazing_votes(points, sensors, normals, band=0.2, voters=16):
    """Cosines to the sensors, and for the normals within `band` of grazing the weighted votes of
    their nearest neighbours (for, total), as the viewpoint rule defines them."""
    t = sensors - points
    cos = np.sum(normals * t, axis=1) / np.linalg.norm(t, axis=1)
    grazing = np.abs(cos) < band
    near = cKDTree(points).query(points[grazing], k=voters + 1)[1][:, 1:]
    clear = np.where(np.abs(cos) >= band, np.abs(cos) - band, 0.0)
    agree = np.einsum("mkd,md->mk", normals[near].astype(np.float64), normals[grazing]) ** 3
    return cos, grazing, np.sum(clear[near] * agree, 1), np.sum(clear[near] * np.abs(agree), 1)


@pytest.mark.parametrize("tile_points", [0, 10_000])  # whole, and in tiles (each with its margin)
def test_viewpoint_grazing_normals_take_their_clear_neighbours_side(tile_points):
    # A single view of a bench mesh with its parts seen edge-on (arms, ears): normals facing the
    # sensor clearly keep facing it, and none near grazing is left against a 70 % majority of
    # its clearly seen neighbours (its own few degrees of error should not decide its side).
    pytest.importorskip("open3d", exc_type=ImportError)  # also when its system libraries are missing
    from nglo_rt.bench import datasets, scans

    if not list((datasets.default_mesh_dir() / "bench").glob("stuffedtoy.*")):
        pytest.skip("benchmark meshes not found")
    clouds, _ = scans.build_clouds(groups=["virtual single"], shapes=["stuffedtoy"])
    for cloud in clouds:
        normals, info = nglo_rt.estimate(cloud.points, viewpoint=cloud.sensors, num_threads=2,
                                         tile_points=tile_points, return_info=True)
        assert (info.tiles > 1) == (tile_points > 0)
        cos, grazing, vote, total = _grazing_votes(cloud.points, cloud.sensors, normals)
        assert grazing.any()
        assert np.all(cos[~grazing] > 0)
        against = (total > 0) & (vote < (1 - 2 * 0.7) * total)
        assert not against.any(), f"{cloud.name}: {against.sum()} grazing normals against their neighbours"
