"""The scan examples of GVO's training data (export/gvo_data.py) on a tiny analytic mesh."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("open3d", exc_type=ImportError)  # also when its system libraries are missing
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
gvo_data = pytest.importorskip("export.gvo_data")


def box_mesh(half=(0.4, 0.25, 0.15)):
    """An axis-aligned box, 12 triangles wound outward (exact normals: the axes)."""
    h = np.asarray(half, np.float64)
    v = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], np.float64) * h
    quads = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]
    f = []
    for a, b, c, d in quads:
        f += [(a, b, c), (a, c, d)]
    return v, np.array(f, np.int64)


@pytest.fixture(scope="module")
def scans():
    mesh = gvo_data.normalised_mesh(*box_mesh())
    return mesh, gvo_data.mesh_scans(mesh, "box", seed=3, single_points=3000, merged_points=6000)


def test_normalised_mesh_is_centred_with_unit_diagonal_and_outward():
    v, f = box_mesh()
    mesh = gvo_data.normalised_mesh(v + 5.0, f[:, ::-1])  # moved and wound inward
    assert np.allclose(mesh.bbox.mean(axis=0), 0.0)
    assert np.linalg.norm(mesh.bbox[1] - mesh.bbox[0]) == pytest.approx(1.0)
    centres = mesh.vertices[mesh.faces].mean(axis=1)
    assert np.all(np.einsum("ij,ij->i", mesh.face_normals, centres) > 0)  # outward again


def test_scans_have_the_documented_names_sizes_and_exact_normals(scans):
    mesh, clouds = scans
    names = [n for n, _, _ in clouds]
    views = [f"box/scan_single/view{v}-{level}" for v, (level, _, _) in enumerate(gvo_data.SINGLE_VIEWS)]
    assert names == views + [f"box/scan_merged/merged{gvo_data.MERGED_VIEWS}-{gvo_data.MERGED_NOISE}"]
    for name, points, normals in clouds:
        assert name.split("/")[1] in gvo_data.SCAN_CATEGORIES
        assert points.shape == normals.shape and points.dtype == np.float64
        target = 3000 if "single" in name else 6000
        assert 0.5 * target < len(points) < 2.0 * target, (name, len(points))
        assert np.allclose(np.linalg.norm(normals, axis=1), 1.0)
        # A box's normals are the axes; each point lies (up to range noise) on its face's plane.
        assert np.allclose(np.abs(normals).max(axis=1), 1.0)
        axis = np.abs(normals).argmax(axis=1)
        half = mesh.bbox[1]
        off = np.abs(np.abs(points[np.arange(len(points)), axis]) - half[axis])
        assert np.median(off) < 0.01, name


def test_noise_grows_from_the_clean_view_to_the_high_one(scans):
    mesh, clouds = scans
    spread = {}
    for name, points, normals in clouds:
        axis = np.abs(normals).argmax(axis=1)
        off = np.abs(points[np.arange(len(points)), axis]) - mesh.bbox[1][axis]
        spread[name.split("/")[2]] = float(np.std(off))
    assert spread["view0-clean"] < spread["view1-med"] < spread["view2-high"]


def test_scans_are_deterministic():
    mesh = gvo_data.normalised_mesh(*box_mesh())
    a = gvo_data.mesh_scans(mesh, "box", seed=3, single_points=1500, merged_points=3000)
    b = gvo_data.mesh_scans(mesh, "box", seed=3, single_points=1500, merged_points=3000)
    c = gvo_data.mesh_scans(mesh, "box", seed=4, single_points=1500, merged_points=3000)
    assert all(np.array_equal(x[1], y[1]) for x, y in zip(a, b))
    assert not np.array_equal(a[0][1], c[0][1])


def test_scan_rows_and_examples_from_a_scan_cloud(scans):
    from nglo_rt import _core

    _, clouds = scans
    name, points, normals = clouds[-1]
    rows = gvo_data.scan_rows(len(points), 1200, 0, name)
    assert len(rows) == round(gvo_data.SCAN_ROWS * 1200 * len(points) / 100_000)
    assert np.all(np.diff(rows) > 0) and rows[-1] < len(points)
    assert np.array_equal(rows, gvo_data.scan_rows(len(points), 1200, 0, name))
    out = {k: [] for k in gvo_data.FIELDS}
    gvo_data.add_examples(out, points, rows, normals, 1)
    axes, features = out["axes"][0], out["features"][0]
    assert axes.shape == (len(rows), _core.GVO_DEFAULTS["candidates"], 3)
    assert features.shape == (len(rows), _core.GVO_DEFAULTS["candidates"], _core.GVO_DEFAULTS["features"])
    assert np.all(np.isfinite(features))
    # On a box the best candidate is close to the true normal (light noise, flat faces).
    cos = np.abs(np.einsum("psi,pi->ps", axes, normals[rows].astype(np.float32))).max(axis=1)
    assert np.median(np.degrees(np.arccos(np.clip(cos, 0, 1)))) < 5.0


def test_terrain_clouds_use_their_own_seeds():
    clouds = gvo_data.terrain_clouds(seed=0, terrains=1, spacing=4.0)
    assert [n.split("/")[0] for n, _, _ in clouds] == ["terrain0", "city0"]
    for name, points, normals in clouds:
        assert name.split("/")[1] == "scan_aerial"
        assert len(points) > 1000
        assert np.mean(normals[:, 2] > 0.5) > 0.8  # mostly ground and roofs, facing up
