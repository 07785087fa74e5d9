"""Tests for the virtual scanner (nglo_rt.bench.virtual_scans) and the scan benchmark
(nglo_rt.bench.scans) on meshes built here with numpy: properties only, no golden numbers."""

import numpy as np
import pytest

pytest.importorskip("open3d", exc_type=ImportError)  # also when its system libraries are missing

from nglo_rt.bench import scans  # noqa: E402
from nglo_rt.bench import virtual_scans as vs  # noqa: E402
from nglo_rt.bench.methods import Method  # noqa: E402

RADIUS = 0.5


def icosphere(level: int = 3, radius: float = RADIUS):
    """A unit icosahedron subdivided ``level`` times, projected to the sphere, wound outward."""
    t = (1 + 5 ** 0.5) / 2
    v = np.array([[-1, t, 0], [1, t, 0], [-1, -t, 0], [1, -t, 0], [0, -1, t], [0, 1, t],
                  [0, -1, -t], [0, 1, -t], [t, 0, -1], [t, 0, 1], [-t, 0, -1], [-t, 0, 1]], float)
    f = np.array([[0, 11, 5], [0, 5, 1], [0, 1, 7], [0, 7, 10], [0, 10, 11], [1, 5, 9], [5, 11, 4],
                  [11, 10, 2], [10, 7, 6], [7, 1, 8], [3, 9, 4], [3, 4, 2], [3, 2, 6], [3, 6, 8],
                  [3, 8, 9], [4, 9, 5], [2, 4, 11], [6, 2, 10], [8, 6, 7], [9, 8, 1]])
    verts = list(v / np.linalg.norm(v, axis=1, keepdims=True))
    for _ in range(level):
        mid, out = {}, []

        def middle(a, b):
            key = (min(a, b), max(a, b))
            if key not in mid:
                m = verts[a] + verts[b]
                verts.append(m / np.linalg.norm(m))
                mid[key] = len(verts) - 1
            return mid[key]

        for a, b, c in f:
            ab, bc, ca = middle(a, b), middle(b, c), middle(c, a)
            out += [[a, ab, ca], [b, bc, ab], [c, ca, bc], [ab, bc, ca]]
        f = np.array(out)
    return np.array(verts) * radius, f


@pytest.fixture(scope="module")
def sphere():
    return vs.MeshScene(*icosphere())


def _view(mesh, sensor, **kw):
    kw.setdefault("fov_deg", 40.0)
    kw.setdefault("width", 96)
    kw.setdefault("height", 96)
    return vs.scan_view(mesh, sensor, target=(0, 0, 0), **kw)


def _on_surface(mesh, p):
    """Distance from each point to the plane of its nearest triangle (via Open3D)."""
    import open3d as o3d

    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(mesh.vertices.astype(np.float32)),
                        o3d.core.Tensor(mesh.faces.astype(np.uint32)))
    face = scene.compute_closest_points(o3d.core.Tensor(p.astype(np.float32)))["primitive_ids"].numpy()
    f = face.astype(np.int64)
    return np.abs(np.einsum("ij,ij->i", p - mesh.vertices[mesh.faces[f, 0]], mesh.face_normals[f]))


def test_single_view_hits_lie_on_the_surface_with_outward_unit_normals(sphere):
    sc = _view(sphere, (0.0, -2.0, 0.5), noise=vs.RangeNoise(0.0, 0.0))
    assert len(sc) > 1000
    assert sc.points.dtype == np.float64 and sc.points.shape == (len(sc), 3)
    assert sc.normals.shape == sc.sensors.shape == (len(sc), 3)
    assert np.allclose(sc.points, sc.clean)
    assert _on_surface(sphere, sc.points).max() < 1e-9
    assert np.allclose(np.linalg.norm(sc.normals, axis=1), 1.0)
    # The icosphere is centred at 0, so outward = along the position.
    assert (np.einsum("ij,ij->i", sc.normals, sc.points) > 0).all()
    # Every point faces its sensor, and the ranges are the sensor distances.
    assert (np.einsum("ij,ij->i", sc.normals, sc.sensors - sc.clean) > 0).all()
    assert np.allclose(np.linalg.norm(sc.sensors - sc.clean, axis=1), sc.ranges)


def test_grazing_hits_are_dropped(sphere):
    sensor = np.array([0.0, -2.0, 0.0])
    for limit in (60.0, 80.0):
        sc = _view(sphere, sensor, max_incidence_deg=limit, noise=vs.RangeNoise(0.0, 0.0))
        d = (sc.clean - sc.sensors) / sc.ranges[:, None]
        incidence = np.degrees(np.arccos(np.clip(-np.einsum("ij,ij->i", d, sc.normals), -1, 1)))
        assert incidence.max() <= limit + 1e-9
    counts = [len(_view(sphere, sensor, max_incidence_deg=x)) for x in (60.0, 80.0)]
    assert counts[0] < counts[1]


def test_noise_is_along_the_ray_and_grows_with_range(sphere):
    noise = vs.RangeNoise(a=1e-4, b=4e-3)
    near = _view(sphere, (0.0, -1.2, 0.0), noise=noise, width=128, height=128, fov_deg=60.0)
    far = _view(sphere, (0.0, -4.0, 0.0), noise=noise, width=128, height=128, fov_deg=20.0)
    for sc in (near, far):
        offset = sc.points - sc.clean
        ray = (sc.clean - sc.sensors) / sc.ranges[:, None]
        assert np.allclose(np.cross(offset, ray), 0.0, atol=1e-12)  # along the ray only
    spread = [np.std(np.einsum("ij,ij->i", sc.points - sc.clean, (sc.clean - sc.sensors)
                               / sc.ranges[:, None]) / noise.sigma(sc.ranges)) for sc in (near, far)]
    assert all(0.9 < s < 1.1 for s in spread)  # the offsets have the documented std
    assert np.std(np.linalg.norm(far.points - far.clean, axis=1)) > \
        2 * np.std(np.linalg.norm(near.points - near.clean, axis=1))


def test_deterministic_for_a_seed(sphere):
    a, b = _view(sphere, (1.0, -2.0, 0.3), seed=5), _view(sphere, (1.0, -2.0, 0.3), seed=5)
    c = _view(sphere, (1.0, -2.0, 0.3), seed=6)
    assert np.array_equal(a.points, b.points) and np.array_equal(a.normals, b.normals)
    assert not np.array_equal(a.points, c.points)
    s1 = vs.look_at_sensors(4, seed=3)
    assert np.array_equal(s1, vs.look_at_sensors(4, seed=3))
    m1, _ = vs.merged_scan(sphere, s1, width=48, height=48, seed=2)
    m2, _ = vs.merged_scan(sphere, s1, width=48, height=48, seed=2)
    assert np.array_equal(m1.points, m2.points)


def test_angular_grid_rays_are_unit_and_equally_spaced():
    d = vs.view_rays((0, 0, 0), (1, 0, 0), fov_deg=30.0, width=31, height=5, grid="angular")
    assert d.shape == (155, 3) and np.allclose(np.linalg.norm(d, axis=1), 1.0)
    row = d[2 * 31:3 * 31]  # the middle row: azimuth steps of 1 degree
    steps = np.degrees(np.arccos(np.clip(np.einsum("ij,ij->i", row[1:], row[:-1]), -1, 1)))
    assert np.allclose(steps, 1.0, atol=1e-6)


def test_merged_scan_carries_per_view_sensors(sphere):
    sensors = vs.look_at_sensors(5, ring=True, seed=1)
    sc, poses = vs.merged_scan(sphere, sensors, width=64, height=64, rotation_std_deg=0.5,
                               translation_std=0.01, seed=1)
    assert len(poses) == 5 and set(np.unique(sc.view)) == set(range(5))
    for v, (rot, shift) in enumerate(poses):
        assert np.allclose(rot @ rot.T, np.eye(3)) and np.isclose(np.linalg.det(rot), 1.0)
        mine = sc.view == v
        # The view's sensor moved with its points by that view's pose.
        assert np.allclose(sc.sensors[mine], sensors[v] @ rot.T + shift)
        # Rigidly: each point, seen from its moved sensor, lies on its original (rotated) ray.
        back = (sc.points[mine] - sc.sensors[mine]) @ rot
        assert np.allclose(np.cross(back, sc.clean[mine] - sensors[v]), 0.0, atol=1e-9)
    assert (np.einsum("ij,ij->i", sc.normals, sc.points) > 0).all()


def test_aerial_scan_of_buildings_labels_and_normals():
    v, f, lab = vs.terrain_with_buildings(size=40.0, cells=60, buildings=3, seed=4)
    mesh = vs.MeshScene(v, f, lab)
    lines = vs.flight_lines(size=40.0, lines=2, altitude=60.0, ground=float(v[:, 2].min()))
    sc = vs.aerial_scan(mesh, lines, spacing=1.0, fan=40, seed=0)
    assert {vs.GROUND, vs.ROOF} <= set(np.unique(sc.labels))
    up = (sc.labels == vs.GROUND) | (sc.labels == vs.ROOF)
    assert (sc.normals[up, 2] > 0).all()
    assert np.allclose(sc.normals[sc.labels == vs.ROOF], [0, 0, 1])
    walls = sc.labels == vs.WALL
    assert np.allclose(sc.normals[walls, 2], 0.0)
    assert (np.einsum("ij,ij->i", sc.normals, sc.sensors - sc.clean) > 0).all()
    assert set(np.unique(sc.view)) == {0, 1}
    assert np.allclose(sc.sensors[:, 2], lines[0, 0, 2])


def _ground_and_leaf(z_leaf: float = 5.0):
    """A flat 20 m ground square at z = 0 and one 4 m upward-facing square 'leaf' above its
    middle, each two triangles wound counter-clockwise seen from above."""
    v = np.array([[0, 0, 0], [20, 0, 0], [20, 20, 0], [0, 20, 0],
                  [8, 8, z_leaf], [12, 8, z_leaf], [12, 12, z_leaf], [8, 12, z_leaf]], float)
    f = np.array([[0, 1, 2], [0, 2, 3], [4, 5, 6], [4, 6, 7]])
    return vs.MeshScene(v, f, np.array([vs.GROUND, vs.GROUND, vs.LEAF, vs.LEAF]))


def test_aerial_returns_go_on_through_what_they_hit():
    mesh = _ground_and_leaf()
    lines = vs.flight_lines(size=20.0, lines=1, altitude=30.0)
    clean = dict(noise=vs.RangeNoise(0.0, 0.0), spacing=1.0, fan=21)
    one = vs.aerial_scan(mesh, lines, **clean)
    many = vs.aerial_scan(mesh, lines, returns=3, **clean)
    leaf = one.labels == vs.LEAF
    assert leaf.any() and (~leaf).any()
    # The pulses that met the leaf also return from the ground below it; nothing else changes.
    assert len(many) == len(one) + leaf.sum()
    firsts = {tuple(p) for p in one.clean}
    first = np.array([tuple(p) in firsts for p in many.clean])
    assert first.sum() == len(one) and np.allclose(many.clean[first], one.clean)
    second = ~first
    assert (many.labels[second] == vs.GROUND).all()
    assert (many.labels[np.flatnonzero(second) - 1] == vs.LEAF).all()  # right after its first
    # Each return's range is measured from the pulse's sensor, farther than the return before.
    assert np.allclose(many.ranges, np.linalg.norm(many.clean - many.sensors, axis=1))
    assert (many.ranges[second] > many.ranges[np.flatnonzero(second) - 1]).all()
    # Within the scanner's dead zone behind a hit there is no second return.
    close = vs.aerial_scan(_ground_and_leaf(z_leaf=1.0), lines, returns=3, return_gap=1.5, **clean)
    assert len(close) == len(one)


def test_wooded_terrain_leaves_face_up_and_the_ground_is_reached():
    v, f, lab = vs.wooded_terrain(size=30.0, cells=40, trees=12, seed=2)
    again = vs.wooded_terrain(size=30.0, cells=40, trees=12, seed=2)
    assert all(np.array_equal(a, b) for a, b in zip((v, f, lab), again))
    mesh = vs.MeshScene(v, f, lab)
    n = mesh.face_normals
    assert set(np.unique(lab)) == {vs.GROUND, vs.LEAF}
    assert (n[lab == vs.GROUND, 2] > 0).all()
    assert (n[lab == vs.LEAF, 2] >= np.cos(np.radians(80)) - 1e-9).all()
    lines = vs.flight_lines(size=30.0, lines=2, altitude=60.0, ground=float(v[:, 2].min()))
    sc = vs.aerial_scan(mesh, lines, spacing=0.5, fan=60, returns=4, seed=0)
    under = sc.labels == vs.GROUND
    assert 0.1 < under.mean() < 0.9  # the pulses reach the ground between and through the crowns
    assert (np.einsum("ij,ij->i", sc.normals, sc.sensors - sc.clean) > 0).all()


def test_height_field_faces_up():
    v, f = vs.height_field(size=10.0, cells=20, seed=1)
    n = vs.MeshScene(v, f).face_normals
    assert (n[:, 2] > 0).all()


# --------------------------------------------------------------------------- the benchmark


def _upward(points, threads, sensors):
    """A fast test method: every normal +z."""
    return np.tile([0.0, 0.0, 1.0], (len(points), 1))


def _facing(points, threads, sensors):
    """A fast test method: the direction to the sensor."""
    d = sensors - points
    return d / np.linalg.norm(d, axis=1, keepdims=True)


def test_runner_makes_table_rows(sphere, tmp_path):
    sc = _view(sphere, (0.0, -2.0, 0.4))
    merged, _ = vs.merged_scan(sphere, vs.look_at_sensors(3, ring=True, seed=0), width=40, height=40)
    clouds = [scans.ScanCloud("ball/view", "virtual single", "single", sc.points, sc.normals, sc.sensors),
              scans.ScanCloud("ball/merged", "virtual merged", "merged", merged.points, merged.normals,
                              merged.sensors),
              scans.ScanCloud("flat/nolabel", "real LiDAR", "aerial", sc.points, None, sc.sensors,
                              np.ones(len(sc), bool))]
    here = __file__
    methods = [Method("fake up", f"{here}:_upward"), Method("fake facing", f"{here}:_facing"),
               Method("fake missing", "no_such_module_xyz:f")]
    result = scans.run_scans(clouds, methods, threads=1, timeout=30, log_dir=tmp_path / "logs", quiet=True)
    ok = [r for r in result.records if r["status"] == "ok"]
    assert len(ok) == 2 * len(clouds)
    facing = {r["cloud"]: r for r in ok if r["method"] == "fake facing"}
    # Facing the sensor is always on the true side of a scan, hence fully consistent.
    assert facing["ball/view"]["true_side"] == 1.0 and facing["ball/view"]["consistency"] == 1.0
    assert np.isnan(facing["flat/nolabel"]["rmse_u"])
    up = {r["cloud"]: r for r in ok if r["method"] == "fake up"}
    assert up["flat/nolabel"]["up"] == 1.0
    assert up["ball/view"]["rmse_o"] >= up["ball/view"]["rmse_o_flip"] >= up["ball/view"]["rmse_u"]
    missing = next(m for m in result.methods if m["name"] == "fake missing")
    assert missing["available"] is False
    md = scans.markdown_report(result)
    for g in ("virtual single", "virtual merged", "real LiDAR"):
        assert f"## {g}" in md
    assert "| fake facing | " in md and "fake missing" in md
    paths = scans.write_outputs(result, tmp_path / "out")
    assert paths["table"].read_text() == md


def test_scan_metrics_flip_and_consistency(sphere):
    sc = _view(sphere, (0.0, -2.0, 0.0), noise=vs.RangeNoise(0.0, 0.0))
    cloud = scans.ScanCloud("c", "virtual single", "single", sc.points, sc.normals, sc.sensors)
    nb = scans._neighbours(sc.points)
    flipped = scans.scan_metrics(-sc.normals, cloud, nb)
    assert flipped["true_side"] == 0.0 and flipped["consistency"] == 1.0
    assert flipped["rmse_o"] > 179.0 and flipped["rmse_o_flip"] < 1e-3
    rng = np.random.default_rng(0)
    few = rng.random(len(sc)) < 0.05  # isolated flips: each disagrees with its neighbours
    m = scans.scan_metrics(sc.normals * np.where(few, -1.0, 1.0)[:, None], cloud, nb)
    assert m["true_side"] == pytest.approx(1 - few.mean())
    assert 0.9 < m["consistency"] < 0.99
    seam = scans.scan_metrics(sc.normals * np.where(sc.points[:, 0] > 0, 1.0, -1.0)[:, None], cloud, nb)
    assert 0.3 < seam["true_side"] < 0.7 and seam["consistency"] > m["consistency"]  # one clean seam
