"""Tests for the benchmark data: mesh readers, procedural shapes, clouds, PCPNet reader."""

import struct
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial import cKDTree

from nglo_rt.bench import datasets, meshio, shapes

PROCEDURAL = list(shapes.PROCEDURAL_SHAPES)


def _mesh_dir() -> Path:
    return datasets.default_mesh_dir()


def _bench_meshes() -> list[Path]:
    folder = _mesh_dir() / "bench"
    if not folder.is_dir():
        return []
    return sorted(p for p in folder.iterdir() if p.suffix.lower() in meshio.MESH_SUFFIXES)


def _need_meshes():
    if not (_mesh_dir() / "bench").is_dir():
        pytest.skip(f"benchmark meshes not found in {_mesh_dir()}")


def _pca_normals(points: np.ndarray, k: int) -> np.ndarray:
    _, idx = cKDTree(points).query(points, k)
    nb = points[idx] - points[idx].mean(axis=1, keepdims=True)
    _, vecs = np.linalg.eigh(np.einsum("nki,nkj->nij", nb, nb))
    return vecs[:, :, 0]


def _winding_numbers(queries, vertices, faces):
    """Generalised winding number of a triangle mesh at each query (solid angles)."""
    out = np.empty(len(queries))
    tri = vertices[faces]
    for i, q in enumerate(queries):
        a, b, c = (tri[:, k] - q for k in range(3))
        la, lb, lc = (np.linalg.norm(x, axis=1) for x in (a, b, c))
        det = np.einsum("ij,ij->i", a, np.cross(b, c))
        den = (la * lb * lc + np.einsum("ij,ij->i", a, b) * lc
               + np.einsum("ij,ij->i", b, c) * la + np.einsum("ij,ij->i", c, a) * lb)
        out[i] = np.sum(2 * np.arctan2(det, den)) / (4 * np.pi)
    return out


# --------------------------------------------------------------------------- procedural shapes


@pytest.mark.parametrize("name", PROCEDURAL)
def test_procedural_sample_is_exact_size_and_unit(name):
    shape = shapes.PROCEDURAL_SHAPES[name]
    for n in (0, 1, 7, 2000):
        pts, nrm = shape.sample(n, np.random.default_rng(0))
        assert pts.shape == (n, 3) and nrm.shape == (n, 3)
        assert pts.dtype == np.float64 and nrm.dtype == np.float64
        assert np.all(np.isfinite(pts)) and np.all(np.isfinite(nrm))
        np.testing.assert_allclose(np.linalg.norm(nrm, axis=1), 1.0, atol=1e-12)
    lo, hi = shape.bbox
    assert np.all(pts >= lo - 1e-9) and np.all(pts <= hi + 1e-9)


@pytest.mark.parametrize("name", PROCEDURAL)
def test_procedural_normals_match_implicit_gradient(name):
    shape = shapes.PROCEDURAL_SHAPES[name]
    pts, nrm = shape.sample(3000, np.random.default_rng(1))
    np.testing.assert_allclose(shape.implicit(pts), 0.0, atol=1e-9)
    h = 1e-6
    grad = np.stack([(shape.implicit(pts + h * e) - shape.implicit(pts - h * e)) / (2 * h)
                     for e in np.eye(3)], axis=1)
    grad /= np.linalg.norm(grad, axis=1, keepdims=True)
    # Only points within ~h of a sharp edge may disagree.
    assert np.mean(np.einsum("ij,ij->i", grad, nrm) > 0.9999) > 0.995


@pytest.mark.parametrize("name", [n for n in PROCEDURAL if shapes.PROCEDURAL_SHAPES[n].closed])
def test_closed_procedural_normals_point_outward(name):
    shape = shapes.PROCEDURAL_SHAPES[name]
    pts, nrm = shape.sample(3000, np.random.default_rng(2))
    eps = 1e-4
    assert np.mean(shape.implicit(pts + eps * nrm) > 0) > 0.995
    assert np.mean(shape.implicit(pts - eps * nrm) < 0) > 0.995


@pytest.mark.parametrize("name", PROCEDURAL)
def test_procedural_normals_agree_with_local_pca(name):
    # Independent of the implicit functions: the analytic normal must be
    # perpendicular to the locally fitted tangent plane away from edges.
    pts, nrm = shapes.PROCEDURAL_SHAPES[name].sample(8000, np.random.default_rng(3))
    est = _pca_normals(pts, 10)
    err = np.degrees(np.arccos(np.clip(np.abs(np.einsum("ij,ij->i", est, nrm)), 0, 1)))
    assert np.median(err) < 3.0


@pytest.mark.parametrize("name", PROCEDURAL)
def test_procedural_density_is_even_across_pieces(name):
    # Area-uniform points have the same number of neighbours within a small
    # ball everywhere (up to curvature and edge effects). Compare the mean
    # count between groups of points by dominant normal direction (which
    # separates pieces such as caps and walls) and by spatial octant.
    pts, nrm = shapes.PROCEDURAL_SHAPES[name].sample(20_000, np.random.default_rng(14))
    tree = cKDTree(pts)
    radius = np.median(tree.query(pts, 31)[0][:, -1])
    counts = tree.query_ball_point(pts, radius, return_length=True).astype(float)
    axis = np.argmax(np.abs(nrm), axis=1)
    by_normal = 2 * axis + (nrm[np.arange(len(nrm)), axis] > 0)
    by_octant = (pts > np.median(pts, axis=0)) @ np.array([1, 2, 4])
    for labels in (by_normal, by_octant):
        means = [counts[labels == g].mean() for g in np.unique(labels) if np.sum(labels == g) >= 200]
        assert max(means) / min(means) < 1.2


def test_wavy_sheet_is_open_and_faces_up():
    sheet = shapes.PROCEDURAL_SHAPES["wavy_sheet"]
    assert not sheet.closed
    _, nrm = sheet.sample(2000, np.random.default_rng(4))
    assert np.all(nrm[:, 2] > 0)
    assert all(s.closed for n, s in shapes.PROCEDURAL_SHAPES.items() if n != "wavy_sheet")


def test_sphere_is_area_uniform_archimedes():
    # Uniform on the sphere <=> z is uniform on [-1, 1].
    pts, _ = shapes.sphere(40_000, np.random.default_rng(5))
    counts, _ = np.histogram(pts[:, 2], bins=10, range=(-1, 1))
    assert np.all(np.abs(counts - 4000) < 5 * np.sqrt(4000))


def test_cylinder_is_area_uniform():
    r, h = 0.55, 2.0
    pts, nrm = shapes.capped_cylinder(40_000, np.random.default_rng(6))
    cap = np.abs(nrm[:, 2]) > 0.5
    expect = 2 * np.pi * r**2 / (2 * np.pi * r**2 + 2 * np.pi * r * h)
    assert abs(cap.mean() - expect) < 5 * np.sqrt(expect * (1 - expect) / len(pts))
    # Side: z uniform; caps: squared radius uniform (area ~ rho^2).
    side_z, _ = np.histogram(pts[~cap, 2], bins=8, range=(-1, 1))
    rho2, _ = np.histogram(np.sum(pts[cap, :2] ** 2, axis=1), bins=8, range=(0, r**2))
    for counts in (side_z, rho2):
        mean = counts.mean()
        assert np.all(np.abs(counts - mean) < 5 * np.sqrt(mean))
    np.testing.assert_allclose(np.hypot(pts[~cap, 0], pts[~cap, 1]), r)


def test_torus_and_pipe_piece_shares_match_areas():
    R, r = 1.0, 0.4
    pts, _ = shapes.donut(40_000, np.random.default_rng(7))
    outer = np.hypot(pts[:, 0], pts[:, 1]) > R
    expect = (np.pi * R + 2 * r) / (2 * np.pi * R)  # area share of the outer half-tube
    assert abs(outer.mean() - expect) < 5 * np.sqrt(expect * (1 - expect) / len(pts))

    pts, nrm = shapes.pipe(40_000, np.random.default_rng(8))
    rho = np.hypot(pts[:, 0], pts[:, 1])
    inner = (np.abs(rho - 0.6) < 1e-9) & (np.abs(nrm[:, 2]) < 0.5)
    areas = {"outer": 2 * np.pi * 1.0 * 1.4, "inner": 2 * np.pi * 0.6 * 1.4,
             "caps": 2 * np.pi * (1.0 - 0.36)}
    expect = areas["inner"] / sum(areas.values())
    assert abs(inner.mean() - expect) < 5 * np.sqrt(expect * (1 - expect) / len(pts))
    # The inner wall's normals point into the hole (toward the axis).
    radial = pts[inner, :2] / rho[inner, None]
    np.testing.assert_allclose(np.einsum("ij,ij->i", nrm[inner, :2], radial), -1.0, atol=1e-12)


def test_wavy_sheet_density_follows_true_area():
    # Compare per-cell point shares on a 4x4 grid over (x, y) with a midpoint
    # quadrature of the area element sqrt(1 + |grad f|^2), the height f taken
    # from the implicit function (z - f) by central differences.
    sheet = shapes.PROCEDURAL_SHAPES["wavy_sheet"]
    m, h = 400, 1e-6
    g = (np.arange(m) + 0.5) / m * 2 - 1
    x, y = (a.ravel() for a in np.meshgrid(g, g, indexing="ij"))

    def height(x, y):
        return -sheet.implicit(np.stack([x, y, np.zeros_like(x)], axis=1))

    fx = (height(x + h, y) - height(x - h, y)) / (2 * h)
    fy = (height(x, y + h) - height(x, y - h)) / (2 * h)
    dA = np.sqrt(1 + fx**2 + fy**2)

    def cell(px, py):
        return 4 * np.minimum(((px + 1) * 2).astype(int), 3) + np.minimum(((py + 1) * 2).astype(int), 3)

    expect = np.bincount(cell(x, y), weights=dA, minlength=16) / dA.sum()
    assert expect.max() / expect.min() > 1.05  # the test has power to see non-uniformity
    n = 60_000
    pts, _ = sheet.sample(n, np.random.default_rng(9))
    observed = np.bincount(cell(pts[:, 0], pts[:, 1]), minlength=16) / n
    sigma = np.sqrt(expect * (1 - expect) / n)
    assert np.all(np.abs(observed - expect) < 4.5 * sigma)


def test_box_union_has_no_points_inside_any_box():
    pts, _ = shapes.box_union(5000, np.random.default_rng(10))
    boxes = shapes._BOXES
    strictly = ((pts[:, None] > boxes[None, :, 0] + 1e-12)
                & (pts[:, None] < boxes[None, :, 1] - 1e-12)).all(axis=2)
    assert not strictly.any()


def test_procedural_sampling_is_fast_enough():
    import time

    for name, shape in shapes.PROCEDURAL_SHAPES.items():
        t = time.perf_counter()
        shape.sample(100_000, np.random.default_rng(0))
        assert time.perf_counter() - t < 1.5, name


# --------------------------------------------------------------------------- mesh sampling


def test_triangle_mesh_sampler_geometry_and_area_weights():
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [3, 0, 1], [3, 2, 1], [3, 0, 4]], float)
    f = np.array([[0, 1, 2], [3, 4, 5]])  # areas 0.5 and 3
    pts, nrm, fi = shapes.sample_triangle_mesh(v, f, 20_000, np.random.default_rng(11),
                                               return_face_index=True)
    share = np.mean(fi == 1)
    assert abs(share - 3 / 3.5) < 5 * np.sqrt(share * (1 - share) / len(fi))
    np.testing.assert_allclose(np.linalg.norm(nrm, axis=1), 1.0)
    tri = v[f[fi]]
    for e in (tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]):
        np.testing.assert_allclose(np.einsum("ij,ij->i", nrm, e), 0.0, atol=1e-12)
    # Points lie in their triangle: barycentric coordinates in [0, 1].
    d = pts - tri[:, 0]
    e1, e2 = tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
    A = np.stack([e1, e2], axis=2)
    uv = np.linalg.lstsq(A[0], d[0], rcond=None)[0]
    assert np.all(uv >= -1e-9) and uv.sum() <= 1 + 1e-9
    uv_all = np.einsum("nij,nj->ni", np.linalg.pinv(A), d)
    assert np.all(uv_all >= -1e-9) and np.all(uv_all.sum(axis=1) <= 1 + 1e-9)
    np.testing.assert_allclose(np.einsum("nij,nj->ni", A, uv_all), d, atol=1e-12)


def test_icosahedron_is_outward_and_closed():
    v, f = shapes._ICO_V, shapes._ICO_F
    assert f.shape == (20, 3)
    w = _winding_numbers(np.array([[0.0, 0, 0], [2.0, 0, 0]]), v, f)
    np.testing.assert_allclose(w, [1.0, 0.0], atol=1e-9)


@pytest.mark.parametrize(
    "path",
    _bench_meshes() or [pytest.param(None, marks=pytest.mark.skip(reason="benchmark meshes not found"))],
    ids=lambda p: getattr(p, "name", "none"),
)
def test_bench_mesh_loads_and_normals_point_outward(path):
    vertices, faces = meshio.read_mesh(path)
    assert vertices.dtype == np.float64 and vertices.shape[1] == 3
    assert faces.dtype == np.int64 and faces.shape[1] == 3
    assert faces.min() >= 0 and faces.max() < len(vertices)
    pts, nrm, fi = shapes.sample_triangle_mesh(vertices, faces, 40, np.random.default_rng(12),
                                               return_face_index=True)
    tri = vertices[faces[fi]]
    for e in (tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 1]):
        cos = np.einsum("ij,ij->i", nrm, e) / np.linalg.norm(e, axis=1)
        np.testing.assert_allclose(cos, 0.0, atol=1e-9)
    # Stepping along the normal leaves the solid; stepping against it enters.
    eps = 1e-4 * np.linalg.norm(vertices.max(axis=0) - vertices.min(axis=0))
    outside = _winding_numbers(pts + eps * nrm, vertices, faces)
    inside = _winding_numbers(pts - eps * nrm, vertices, faces)
    assert np.mean(outside < 0.5) >= 0.95
    assert np.mean(inside > 0.5) >= 0.95


def test_every_bench_mesh_gives_a_cloud(tmp_path):
    _need_meshes()
    meshes = _bench_meshes()
    assert len(meshes) >= 10
    for path in meshes:
        cloud = datasets.load_cloud(path.stem, "no_noise", n_points=500, n_eval=100,
                                    cache_dir=tmp_path)
        assert cloud.points.shape == (500, 3)
        np.testing.assert_allclose(np.linalg.norm(cloud.normals, axis=1), 1.0, atol=1e-12)
        assert cloud.closed
        # Normalised frame: bbox centred, diagonal 1.
        assert np.linalg.norm(np.ptp(cloud.points, axis=0)) <= 1.0 + 1e-9


# --------------------------------------------------------------------------- mesh readers


def _tetra():
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], float)
    f = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])
    return v, f


def test_obj_reader_handles_slashes_quads_and_negative_indices(tmp_path):
    p = tmp_path / "m.obj"
    p.write_text(
        "# comment\nmtllib x.mtl\nv 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0 1.0\n"
        "vt 0 0\nvn 0 0 1\ng grp\ns 1\nf 1/1/1 2/1/1 3/1/1 4/1/1\nf -4//1 -2//1 -1//1\n"
    )
    v, f = meshio.read_mesh(p)
    assert v.shape == (4, 3)
    np.testing.assert_array_equal(f, [[0, 1, 2], [0, 2, 3], [0, 2, 3]])


def test_off_reader(tmp_path):
    p = tmp_path / "m.off"
    p.write_text("OFF\n# c\n4 2 0\n0 0 0\n1 0 0\n1 1 0\n0 1 0\n4 0 1 2 3 255 0 0\n3 0 2 3\n")
    v, f = meshio.read_mesh(p)
    np.testing.assert_array_equal(f, [[0, 1, 2], [0, 2, 3], [0, 2, 3]])
    assert v.shape == (4, 3)


def _ply_header(fmt, nv, nf, extra_vertex_props=True):
    head = f"ply\nformat {fmt} 1.0\ncomment test\nelement vertex {nv}\n"
    head += "property float x\nproperty float y\nproperty float z\n"
    if extra_vertex_props:
        head += "property double nx\nproperty uchar red\n"
    head += f"element face {nf}\nproperty list uchar int vertex_indices\nproperty uchar flags\n"
    head += "element edge 1\nproperty int vertex1\nproperty int vertex2\nend_header\n"
    return head


@pytest.mark.parametrize("mixed", [False, True])
@pytest.mark.parametrize("order", ["<", ">"])
def test_binary_ply_reader(tmp_path, order, mixed):
    v, f = _tetra()
    polys = [list(t) for t in f]
    if mixed:
        polys[0] = [0, 2, 1, 2]  # a (degenerate) quad forces the variable-length path
    fmt = "binary_little_endian" if order == "<" else "binary_big_endian"
    body = b"".join(struct.pack(order + "fffdB", *row, 0.5, 7) for row in v)
    for poly in polys:
        body += struct.pack(order + "B" + "i" * len(poly) + "B", len(poly), *poly, 1)
    body += struct.pack(order + "ii", 0, 1)
    p = tmp_path / "m.ply"
    p.write_bytes(_ply_header(fmt, 4, 4).encode() + body)
    rv, rf = meshio.read_mesh(p)
    np.testing.assert_allclose(rv, v)
    expect = f if not mixed else np.vstack([[0, 2, 1], [0, 1, 2], f[1:]])
    np.testing.assert_array_equal(rf, expect)


@pytest.mark.parametrize("mixed", [False, True])
def test_ascii_ply_reader(tmp_path, mixed):
    v, f = _tetra()
    lines = [" ".join(map(str, row)) + " 0.5 7" for row in v]
    polys = [list(t) for t in f]
    if mixed:
        polys[3] = [1, 2, 3, 3]
    lines += [f"{len(p)} " + " ".join(map(str, p)) + " 1" for p in polys]
    lines.append("0 1")
    p = tmp_path / "m.ply"
    p.write_text(_ply_header("ascii", 4, 4) + "\n".join(lines) + "\n")
    rv, rf = meshio.read_mesh(p)
    np.testing.assert_allclose(rv, v)
    expect = f if not mixed else np.vstack([f[:3], [[1, 2, 3], [1, 3, 3]]])
    np.testing.assert_array_equal(rf, expect)


@pytest.mark.parametrize(
    "name, content, problem",
    [
        ("bad.obj", "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 x\n", "bad face index"),
        ("range.obj", "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 9\n", "out of range"),
        ("short.obj", "v 0 0 0\nv 1 0 0\nf 1 2\n", "at least 3"),
        ("empty.obj", "# nothing\n", "no vertices"),
        ("trunc.off", "OFF\n4 2 0\n0 0 0\n1 0 0\n", "truncated"),
        ("nohead.off", "4 2 0\n0 0 0\n", "OFF header"),
        ("bad.ply", "ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nend_header\n1\n",
         "'face' element"),
        ("trunc.ply", "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\n"
         "property float z\nelement face 1\nproperty list uchar int vertex_indices\nend_header\n"
         "0 0 0\n1 0 0\n", "truncated"),
        ("mesh.stl", "solid x\n", "unsupported mesh format"),
    ],
)
def test_malformed_meshes_raise_clear_errors(tmp_path, name, content, problem):
    p = tmp_path / name
    p.write_text(content)
    with pytest.raises(ValueError) as info:
        meshio.read_mesh(p)
    assert str(p) in str(info.value)
    assert problem in str(info.value)


def test_truncated_binary_ply_raises(tmp_path):
    v, f = _tetra()
    body = b"".join(struct.pack("<fffdB", *row, 0.5, 7) for row in v)
    body += struct.pack("<Biii", 3, 0, 1, 2)[:-2]
    p = tmp_path / "t.ply"
    p.write_bytes(_ply_header("binary_little_endian", 4, 4).encode() + body)
    with pytest.raises(ValueError, match="truncated"):
        meshio.read_mesh(p)


# --------------------------------------------------------------------------- clouds


def test_list_shapes(tmp_path):
    assert datasets.list_shapes(mesh_dir=tmp_path / "missing") == PROCEDURAL
    assert datasets.list_shapes(mesh_dir=tmp_path / "missing", split="train") == []
    (tmp_path / "bench").mkdir()
    (tmp_path / "bench" / "thing.OBJ").write_text("v 0 0 0\n")
    (tmp_path / "bench" / "notes.md").write_text("x")
    assert datasets.list_shapes(mesh_dir=tmp_path) == ["thing"] + PROCEDURAL
    if (_mesh_dir() / "bench").is_dir():
        names = datasets.list_shapes()
        assert len(names) >= 15 and len(names) == len(set(names))
        assert set(PROCEDURAL) <= set(names)


@pytest.mark.parametrize("category", datasets.CATEGORIES)
def test_load_cloud_contract(tmp_path, category):
    cloud = datasets.load_cloud("star_prism", category, n_points=2000, n_eval=300,
                                cache_dir=tmp_path)
    assert cloud.name == f"star_prism/{category}"
    assert (cloud.shape, cloud.category, cloud.closed) == ("star_prism", category, True)
    assert cloud.points.shape == (2000, 3) and cloud.points.dtype == np.float64
    assert cloud.normals.shape == (2000, 3) and cloud.normals.dtype == np.float64
    np.testing.assert_allclose(np.linalg.norm(cloud.normals, axis=1), 1.0, atol=1e-12)
    assert cloud.eval_idx.dtype == np.int64 and cloud.eval_idx.shape == (300,)
    assert np.all(np.diff(cloud.eval_idx) > 0)
    assert cloud.eval_idx[0] >= 0 and cloud.eval_idx[-1] < 2000
    assert cloud.n_points == 2000


def test_eval_idx_covers_small_clouds(tmp_path):
    cloud = datasets.load_cloud("sphere", "no_noise", n_points=50, n_eval=5000, use_cache=False)
    np.testing.assert_array_equal(cloud.eval_idx, np.arange(50))


def test_noise_levels_and_shared_clean_points():
    kw = dict(n_points=4000, n_eval=100, use_cache=False)
    clean = datasets.load_cloud("sphere", "no_noise", **kw)
    radius = np.linalg.norm(clean.points, axis=1)
    np.testing.assert_allclose(radius, radius.mean(), atol=1e-12)
    diag = np.linalg.norm(np.ptp(clean.points, axis=0))
    for category, frac in [("noise_low", 0.0012), ("noise_med", 0.006), ("noise_high", 0.012)]:
        noisy = datasets.load_cloud("sphere", category, **kw)
        # Same underlying samples and the clean normals as ground truth.
        np.testing.assert_array_equal(noisy.normals, clean.normals)
        np.testing.assert_array_equal(noisy.eval_idx, clean.eval_idx)
        offset = noisy.points - clean.points
        assert np.std(offset) == pytest.approx(frac * diag, rel=0.05)
        assert abs(np.mean(offset)) < 5 * frac * diag / np.sqrt(offset.size)


def test_determinism_and_seed_dependence():
    kw = dict(n_points=1500, n_eval=200, use_cache=False)
    for category in ("noise_med", "density_stripe"):
        a = datasets.load_cloud("box_union", category, **kw)
        b = datasets.load_cloud("box_union", category, **kw)
        c = datasets.load_cloud("box_union", category, seed=1, **kw)
        for field in ("points", "normals", "eval_idx"):
            np.testing.assert_array_equal(getattr(a, field), getattr(b, field))
        assert not np.array_equal(a.points, c.points)
        assert not np.array_equal(a.eval_idx, c.eval_idx)
    assert datasets.stable_seed(0, "sphere", "no_noise") == datasets.stable_seed(0, "sphere", "no_noise")
    assert datasets.stable_seed(0, "sphere", "no_noise") != datasets.stable_seed(1, "sphere", "no_noise")


def test_cache_round_trip_and_invalidation(tmp_path, monkeypatch):
    kw = dict(n_points=1000, n_eval=100, cache_dir=tmp_path)
    first = datasets.load_cloud("donut", "noise_low", **kw)
    files = list(tmp_path.glob("*.npz"))
    assert len(files) == 1
    assert not list(tmp_path.glob(".tmp-*"))  # atomic write leaves no temp file

    def boom(*args, **kwargs):
        raise AssertionError("cache should have been used")

    monkeypatch.setattr(datasets, "_generate", boom)
    again = datasets.load_cloud("donut", "noise_low", **kw)
    for field in ("points", "normals", "eval_idx"):
        np.testing.assert_array_equal(getattr(first, field), getattr(again, field))
    assert again.closed and again.name == first.name
    monkeypatch.undo()

    # A new generator version is a new cache entry.
    monkeypatch.setattr(datasets, "GENERATOR_VERSION", "test-other-version")
    datasets.load_cloud("donut", "noise_low", **kw)
    assert len(list(tmp_path.glob("*.npz"))) == 2
    monkeypatch.undo()

    # A corrupt cache file is regenerated, not trusted.
    files[0].write_bytes(b"garbage")
    fixed = datasets.load_cloud("donut", "noise_low", **kw)
    np.testing.assert_array_equal(fixed.points, first.points)


def test_cache_dir_from_environment(tmp_path, monkeypatch):
    monkeypatch.setenv("NGLO_RT_CACHE", str(tmp_path / "env-cache"))
    datasets.load_cloud("cone", "no_noise", n_points=200, n_eval=10)
    assert len(list((tmp_path / "env-cache").glob("*.npz"))) == 1


def test_mesh_dir_from_environment(tmp_path, monkeypatch):
    monkeypatch.setenv("NGLO_RT_MESHES", str(tmp_path))
    assert datasets.default_mesh_dir() == tmp_path
    (tmp_path / "bench").mkdir()
    v, f = _tetra()
    (tmp_path / "bench" / "tet.off").write_text(
        "OFF\n4 4 0\n" + "".join(f"{a} {b} {c}\n" for a, b, c in v)
        + "".join(f"3 {a} {b} {c}\n" for a, b, c in f))
    assert "tet" in datasets.list_shapes()
    cloud = datasets.load_cloud("tet", "noise_high", n_points=300, n_eval=30, use_cache=False)
    assert cloud.closed and cloud.points.shape == (300, 3)
    with pytest.raises(ValueError, match="unknown shape"):
        datasets.load_cloud("nope", "no_noise", use_cache=False)
    with pytest.raises(ValueError, match="unknown category"):
        datasets.load_cloud("tet", "blurry", use_cache=False)


def _density_check(shape, category, n):
    """Observed vs. predicted point shares per keep-probability bin."""
    kw = dict(n_points=n, n_eval=10, use_cache=False)
    thinned = datasets.load_cloud(shape, category, **kw)
    uniform = datasets.load_cloud(shape, "no_noise", **kw)
    keep = datasets.keep_probability(shape, category)
    return keep(thinned.points), keep(uniform.points)


def test_density_stripe_ratio():
    p_thin, p_unif = _density_check("rounded_box", "density_stripe", 20_000)
    assert set(np.unique(p_unif)) == {datasets.STRIPE_SPARSE_ACCEPT, 1.0}
    dense_unif = np.mean(p_unif == 1.0)  # area share of the dense bands
    assert 0.3 < dense_unif < 0.7
    dense_thin = np.mean(p_thin == 1.0)
    # Density (points per unit area) in the bands vs. outside: about 10x.
    ratio = (dense_thin / dense_unif) / ((1 - dense_thin) / (1 - dense_unif))
    assert 8.0 < ratio < 12.5


def test_density_gradient_follows_definition():
    p_thin, p_unif = _density_check("sphere", "density_gradient", 20_000)
    assert p_unif.min() >= datasets.GRADIENT_MIN_ACCEPT - 1e-12 and p_unif.max() <= 1.0
    bins = np.linspace(0.0, 1.0, 6)
    area = np.histogram(p_unif, bins)[0] / len(p_unif)
    expect = np.histogram(p_unif, bins, weights=p_unif)[0]
    expect /= expect.sum()
    observed = np.histogram(p_thin, bins)[0] / len(p_thin)
    np.testing.assert_allclose(observed, expect, atol=0.02)
    # Densest bin is several times denser than the sparsest.
    assert (observed[-1] / area[-1]) / (observed[0] / area[0]) > 4.0


def test_iter_clouds(tmp_path):
    clouds = list(datasets.iter_clouds(["sphere", "pipe"], ["no_noise", "noise_high"],
                                       n_points=300, n_eval=20, cache_dir=tmp_path))
    assert [c.name for c in clouds] == ["sphere/no_noise", "sphere/noise_high",
                                        "pipe/no_noise", "pipe/noise_high"]


# --------------------------------------------------------------------------- PCPNet


def test_pcpnet_category_names():
    cases = {
        "fandisk100k": ("fandisk100k", "no_noise"),
        "fandisk100k_noise_white_1.00e-02": ("fandisk100k", "noise_low"),
        "fandisk100k_noise_white_5.00e-02": ("fandisk100k", "noise_med"),
        "fandisk100k_noise_white_1.00e-01": ("fandisk100k", "noise_high"),
        "fandisk100k_ddist_minmax": ("fandisk100k", "density_gradient"),
        "fandisk100k_ddist_minmax_layers": ("fandisk100k", "density_stripe"),
    }
    for name, expect in cases.items():
        assert datasets.pcpnet_category(name) == expect


def test_read_pcpnet(tmp_path):
    rng = np.random.default_rng(13)
    names = ["cube100k", "cube100k_noise_white_5.00e-02", "star_sharp100k_ddist_minmax_layers"]
    for i, name in enumerate(names):
        n = 60 + i
        np.savetxt(tmp_path / f"{name}.xyz", rng.standard_normal((n, 3)))
        np.savetxt(tmp_path / f"{name}.normals", 3.0 * rng.standard_normal((n, 3)))
    np.savetxt(tmp_path / f"{names[1]}.pidx", [3, 1, 40], fmt="%d")
    (tmp_path / "testset_x.txt").write_text("\n".join(names) + "\n\n")
    clouds = datasets.read_pcpnet(tmp_path, "testset_x.txt", n_eval=25)
    assert [c.name for c in clouds] == ["cube100k/no_noise", "cube100k/noise_med",
                                        "star_sharp100k/density_stripe"]
    for i, c in enumerate(clouds):
        assert c.points.shape == (60 + i, 3)
        np.testing.assert_allclose(np.linalg.norm(c.normals, axis=1), 1.0)
        assert c.eval_idx.dtype == np.int64
    np.testing.assert_array_equal(clouds[1].eval_idx, [3, 1, 40])  # from the .pidx file
    assert len(clouds[0].eval_idx) == 25 and np.all(np.diff(clouds[0].eval_idx) > 0)
    again = datasets.read_pcpnet(tmp_path, tmp_path / "testset_x.txt", n_eval=25)
    np.testing.assert_array_equal(again[0].eval_idx, clouds[0].eval_idx)
    (tmp_path / "bad.txt").write_text("missing_cloud\n")
    with pytest.raises(ValueError, match="missing_cloud.xyz"):
        datasets.read_pcpnet(tmp_path, "bad.txt")
