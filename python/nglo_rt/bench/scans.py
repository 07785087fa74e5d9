"""``nglo-rt bench scans``: normals on range scans and aerial LiDAR, nglo_rt beside peers.

Clouds (:func:`build_clouds`), in five groups
    * ``virtual single``: single views of the benchmark meshes (split ``bench``), cast by
      :mod:`nglo_rt.bench.virtual_scans` from sensors 2 diagonals away (pinhole grid, range
      noise ``2e-4 + 1e-3 * range``, hits beyond 80 degrees of incidence dropped);
    * ``virtual merged``: six views around each mesh, each misregistered by a rotation of
      N(0, 0.1 degree) and a translation of N(0, 0.001) per axis (the mesh's bounding-box
      diagonal is 1);
    * ``open procedural``: smooth terrain and terrain with box buildings, 80 m square, scanned
      by a sensor flying three lines 120 m above the ground (fan of +-18 degrees, 0.5 m steps,
      noise 2 cm + 1e-4 x range);
    * ``real bunny``: the four Stanford bunny range images of the scan folder placed by their
      poses, the sensor 1 m along each scan's +z from its centre, truth the nearest
      ``bun_zipper.ply`` triangle's normal; also the four views merged; both randomly
      subsampled (seeded) to the sizes of :data:`FULL` / :data:`QUICK`;
    * ``real LiDAR``: ``simple.las`` (ground = class 2) and ``plane.laz`` (a flat patch: truth
      its least-squares plane, facing up), centred on a whole-metre offset; the files hold no
      trajectory, so the sensor is taken 1000 m above the cloud's centre.

Methods (:func:`scan_methods`): a target ``f(points, threads, sensors, **params)`` with
``sensors`` the (N, 3) per-point sensor positions, returning (N, 3) normals or
``(normals, info dict)``. Each method runs in its own worker process with a timeout, as in
``nglo-rt bench normals``.

Metrics (:func:`scan_metrics`): RMSE_U, RMSE_O as predicted and with the per-cloud best flip
(:func:`nglo_rt.bench.metrics.cloud_metrics`); ``true_side``: share of points with
``n_est . n_true > 0``; ``consistency``: share of points whose side (the sign of
``n_est . n_true``) agrees with the majority side of their 16 nearest neighbours (ties agree);
``up``: share of ground and roof points (aerial) with ``n_z > 0``, as predicted.
"""

from __future__ import annotations

import dataclasses
import json
import math
import multiprocessing as mp
import os
import sys
import time
import traceback
from pathlib import Path
from typing import Any, Iterable, Sequence

import numpy as np

from . import metrics as _metrics
from . import virtual_scans as vs
from .datasets import _mesh_files, default_mesh_dir, stable_seed
from .meshio import read_mesh
from .methods import Method, MethodUnavailable, resolve_target
from .runner import THREAD_ENV_VARS, _environ, _module_versions, _safe_name

__all__ = [
    "GROUPS", "ScanCloud", "default_scan_dir", "build_clouds", "scan_methods", "scan_metrics",
    "ScanResult", "run_scans", "markdown_report", "write_outputs",
]

GROUPS = ("virtual single", "virtual merged", "open procedural", "real bunny", "real LiDAR")
#: Noise of the virtual object scans (cloud units: the mesh's bounding-box diagonal is 1).
OBJECT_NOISE = vs.RangeNoise(a=2e-4, b=1e-3)
SENSOR_DISTANCE = 2.0
FOV_DEG = 32.0
MERGED_VIEWS = 6
REGISTRATION_ROT_DEG = 0.1
REGISTRATION_SHIFT = 1e-3
LIDAR_SENSOR_HEIGHT = 1000.0
WOOD_RETURNS = 4  # returns per pulse over the wood (a discrete-return scanner's usual few)
BUNNY_SENSOR_DISTANCE = 1.0  # metres along each scan's local +z from its centre
CONSISTENCY_K = 16
DEFAULT_TIMEOUT = 120.0
MST_TIMEOUT = 60.0
STARTUP_TIMEOUT = 120.0

#: Sizes of the full run and of ``--quick`` (points per virtual view / merged scan, views per
#: mesh, terrains of each kind, aerial step along the track in metres, points kept per real bunny
#: view and of the merged bunny, meshes; None: all bench meshes).
FULL = {"single_points": 15_000, "views_per_mesh": 2, "merged_points": 30_000, "terrains": 1,
        "aerial_spacing": 0.5, "bunny_view_points": 20_000, "bunny_merged_points": 40_000, "meshes": None}
QUICK = {"single_points": 8_000, "views_per_mesh": 1, "merged_points": 16_000, "terrains": 1,
         "aerial_spacing": 1.0, "bunny_view_points": 10_000, "bunny_merged_points": 16_000,
         "meshes": ("fertility", "cow-low-resolution", "torus")}


@dataclasses.dataclass(frozen=True, eq=False)
class ScanCloud:
    """One cloud of the scan benchmark.

    Attributes:
        name: unique display name.
        group: one of :data:`GROUPS`.
        kind: ``"single"``, ``"merged"`` or ``"aerial"``.
        points: (N, 3) float64.
        normals: (N, 3) float64 true unit normals, or None (no truth: only ``up`` is measured).
        sensors: (N, 3) float64 sensor position of each point.
        up_mask: (N,) bool points whose normal should face up (ground, roofs), or None.
    """

    name: str
    group: str
    kind: str
    points: np.ndarray
    normals: np.ndarray | None
    sensors: np.ndarray
    up_mask: np.ndarray | None = None

    @property
    def n_points(self) -> int:
        return int(self.points.shape[0])


# --------------------------------------------------------------------------- clouds


def default_scan_dir() -> Path:
    """``$NGLO_RT_SCANS`` if set, else ``../shared/data/scans`` from the cwd (like
    :func:`~nglo_rt.bench.datasets.default_mesh_dir`)."""
    env = os.environ.get("NGLO_RT_SCANS")
    return Path(env) if env else Path.cwd().parent / "shared" / "data" / "scans"


def _bench_mesh(path: Path) -> vs.MeshScene:
    """A bench mesh centred on its bounding box, diagonal 1, closed ones wound outward."""
    v, f = read_mesh(path)
    lo, hi = v.min(axis=0), v.max(axis=0)
    v = (v - (lo + hi) / 2) / float(np.linalg.norm(hi - lo))
    a, b, c = (v[f[:, k]] for k in range(3))
    if np.einsum("ij,ij->", a, np.cross(b, c)) < 0:
        f = f[:, ::-1]
    return vs.MeshScene(v, f)


def _resolution(mesh: vs.MeshScene, sensors: np.ndarray, n_points: int) -> int:
    """Grid width (= height) that gives about ``n_points`` hits per view on average over the
    sensors (V, 3), from 96 x 96 trial casts."""
    hits = [len(vs.scan_view(mesh, s, target=(0, 0, 0), fov_deg=FOV_DEG, width=96, height=96,
                             noise=vs.RangeNoise(0.0, 0.0))) for s in np.atleast_2d(sensors)]
    share = max(float(np.mean(hits)), 1.0) / 96 ** 2
    return int(np.clip(math.ceil(math.sqrt(n_points / share)), 32, 1400))


def _virtual_object_clouds(mesh_dir: Path, shapes: Sequence[str] | None, sizes: dict, seed: int,
                           notes: list[str]) -> list[ScanCloud]:
    files = _mesh_files(mesh_dir, "bench")
    wanted = list(shapes or sizes["meshes"] or files)
    missing = [s for s in wanted if s not in files]
    if missing:
        notes.append(f"meshes not found in {mesh_dir / 'bench'}: {', '.join(missing)}")
    out = []
    for shape in [s for s in wanted if s in files]:
        mesh = _bench_mesh(files[shape])
        sensors = vs.look_at_sensors(sizes["views_per_mesh"], distance=SENSOR_DISTANCE,
                                     seed=stable_seed(seed, shape, "single"))
        for v, s in enumerate(sensors):
            width = _resolution(mesh, s, sizes["single_points"])
            sc = vs.scan_view(mesh, s, target=(0, 0, 0), fov_deg=FOV_DEG, width=width, height=width,
                              noise=OBJECT_NOISE, seed=stable_seed(seed, shape, "single", v))
            out.append(ScanCloud(f"{shape}/view{v}", "virtual single", "single", sc.points,
                                 sc.normals, sc.sensors))
        ring = vs.look_at_sensors(MERGED_VIEWS, distance=SENSOR_DISTANCE, ring=True,
                                  elevation_deg=(-10.0, 45.0), seed=stable_seed(seed, shape, "merged"))
        width = _resolution(mesh, ring, sizes["merged_points"] // MERGED_VIEWS)
        sc, _ = vs.merged_scan(mesh, ring, target=(0, 0, 0), fov_deg=FOV_DEG, width=width, height=width,
                               noise=OBJECT_NOISE, rotation_std_deg=REGISTRATION_ROT_DEG,
                               translation_std=REGISTRATION_SHIFT, seed=stable_seed(seed, shape, "merged"))
        out.append(ScanCloud(f"{shape}/merged{MERGED_VIEWS}", "virtual merged", "merged", sc.points,
                             sc.normals, sc.sensors))
    return out


def _procedural_clouds(sizes: dict, seed: int) -> list[ScanCloud]:
    out = []
    for i in range(sizes["terrains"]):
        for kind in ("terrain", "city", "wood"):
            s = stable_seed(seed, kind, i)
            if kind == "terrain":
                v, f = vs.height_field(seed=s)
                mesh = vs.MeshScene(v, f, np.full(len(f), vs.GROUND))
            elif kind == "city":
                mesh = vs.MeshScene(*vs.terrain_with_buildings(seed=s))
            else:
                mesh = vs.MeshScene(*vs.wooded_terrain(seed=s))
            sc = vs.aerial_scan(mesh, vs.flight_lines(ground=float(mesh.vertices[:, 2].min())),
                                spacing=sizes["aerial_spacing"], returns=WOOD_RETURNS if kind == "wood" else 1,
                                seed=s)
            up = (sc.labels == vs.GROUND) | (sc.labels == vs.ROOF)
            # A leaf's normal is not the canopy's: the wood is measured by its ground facing up.
            normals = None if kind == "wood" else sc.normals
            out.append(ScanCloud(f"{kind}{i}/aerial", "open procedural", "aerial", sc.points, normals,
                                 sc.sensors, up))
    return out


def _quaternion_matrix(qx: float, qy: float, qz: float, qw: float) -> np.ndarray:
    q = np.array([qw, qx, qy, qz]) / np.linalg.norm([qw, qx, qy, qz])
    w, x, y, z = q
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def _range_image_points(path: Path) -> np.ndarray:
    """The x y z vertices of a Stanford ASCII range-image PLY (the range grid is not needed)."""
    with open(path) as fh:
        n, header = None, 0
        for line in fh:
            header += 1
            if line.startswith("element vertex"):
                n = int(line.split()[2])
            if line.strip() == "end_header":
                break
        if n is None:
            raise ValueError(f"{path}: no vertex element")
        return np.loadtxt(fh, max_rows=n, usecols=(0, 1, 2), dtype=np.float64).reshape(-1, 3)


def _bunny_clouds(folder: Path, sizes: dict, seed: int, quick: bool) -> list[ScanCloud]:
    import open3d as o3d

    v, f = read_mesh(folder / "bun_zipper.ply")
    truth = vs.MeshScene(v, f)
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(v.astype(np.float32)), o3d.core.Tensor(f.astype(np.uint32)))
    views = []
    for line in (folder / "bun.conf").read_text().splitlines():
        parts = line.split()
        if len(parts) != 9 or parts[0] != "bmesh":
            continue
        t, q = np.array(parts[2:5], float), [float(x) for x in parts[5:9]]
        rot = _quaternion_matrix(*q)
        local = _range_image_points(folder / parts[1])
        # README: the placement that overlaps bun_zipper is p = R(q)^T p_local + t.
        pts = local @ rot + t
        sensor = (local.mean(axis=0) + [0.0, 0.0, BUNNY_SENSOR_DISTANCE]) @ rot + t
        face = scene.compute_closest_points(o3d.core.Tensor(pts.astype(np.float32)))["primitive_ids"]
        normals = truth.face_normals[face.numpy().astype(np.int64)]
        views.append((Path(parts[1]).stem, pts, normals, np.broadcast_to(sensor, pts.shape).copy()))
    def subsample(name: str, arrays, n: int):
        """A seeded random subset of n points (all when fewer), in scan order."""
        rng = np.random.default_rng(stable_seed(seed, "bunny", name))
        idx = np.sort(rng.choice(len(arrays[0]), size=min(len(arrays[0]), n), replace=False))
        return [a[idx] for a in arrays]

    out = [ScanCloud(f"{name}/view", "real bunny", "single",
                     *subsample(name, (p, n, s), sizes["bunny_view_points"]))
           for name, p, n, s in (views[:1] if quick else views)]
    if views:
        merged = [np.concatenate([x[k] for x in views]) for k in (1, 2, 3)]
        out.append(ScanCloud(f"bunny/merged{len(views)}", "real bunny", "merged",
                             *subsample("merged", merged, sizes["bunny_merged_points"])))
    return out


def _lidar_clouds(folder: Path) -> list[ScanCloud]:
    import laspy

    out = []
    for name in ("simple.las", "plane.laz"):
        path = folder / name
        if not path.is_file():
            continue
        las = laspy.read(path)
        pts = np.stack([np.asarray(las.x), np.asarray(las.y), np.asarray(las.z)], axis=1).astype(np.float64)
        # Centred (exactly, on a whole-metre offset): Open3D's PCA sums raw coordinates and loses
        # the shape at 1e6 m offsets (plane.laz RMSE_U 82 degrees uncentred, 28 centred).
        pts -= np.round(pts.mean(axis=0))
        sensor = pts.mean(axis=0) + [0.0, 0.0, LIDAR_SENSOR_HEIGHT]
        sensors = np.broadcast_to(sensor, pts.shape).copy()
        if name == "plane.laz":  # a flat patch: truth = its least-squares plane, facing up
            _, _, vt = np.linalg.svd(pts - pts.mean(axis=0), full_matrices=False)
            n = vt[2] * np.sign(vt[2][2])
            out.append(ScanCloud(Path(name).stem, "real LiDAR", "aerial", pts,
                                 np.broadcast_to(n, pts.shape).copy(), sensors, np.ones(len(pts), bool)))
        else:  # no truth; ground (ASPRS class 2) should face up
            ground = np.asarray(las.classification) == 2
            out.append(ScanCloud(Path(name).stem, "real LiDAR", "aerial", pts, None, sensors, ground))
    return out


def build_clouds(*, quick: bool = False, shapes: Sequence[str] | None = None,
                 groups: Sequence[str] | None = None, mesh_dir: str | os.PathLike | None = None,
                 scan_dir: str | os.PathLike | None = None, seed: int = 0
                 ) -> tuple[list[ScanCloud], list[str]]:
    """Every cloud of the run and notes on what was skipped.

    Args:
        quick: the small subset (:data:`QUICK`: three meshes, one view each, one terrain of
            each kind, one bunny view and the merged bunny, smaller clouds); else :data:`FULL`.
        shapes: bench mesh stems (default: all of them, or the quick three).
        groups: some of :data:`GROUPS` (default all).
        mesh_dir: default :func:`~nglo_rt.bench.datasets.default_mesh_dir` (split ``bench``).
        scan_dir: default :func:`default_scan_dir`; absent: the real clouds are skipped.
        seed: every virtual cloud is a deterministic function of it.
    """
    sizes = QUICK if quick else FULL
    groups = list(groups or GROUPS)
    unknown = set(groups) - set(GROUPS)
    if unknown:
        raise ValueError(f"unknown groups {sorted(unknown)}; expected some of {GROUPS}")
    notes: list[str] = []
    clouds: list[ScanCloud] = []
    if {"virtual single", "virtual merged"} & set(groups):
        objs = _virtual_object_clouds(Path(mesh_dir) if mesh_dir else default_mesh_dir(), shapes, sizes,
                                      seed, notes)
        clouds += [c for c in objs if c.group in groups]
    if "open procedural" in groups:
        clouds += _procedural_clouds(sizes, seed)
    folder = Path(scan_dir) if scan_dir else default_scan_dir()
    if "real bunny" in groups:
        if (folder / "stanford_bunny" / "bun.conf").is_file():
            clouds += _bunny_clouds(folder / "stanford_bunny", sizes, seed, quick)
        else:
            notes.append(f"real bunny scans skipped: no {folder / 'stanford_bunny' / 'bun.conf'}")
    if "real LiDAR" in groups:
        lidar = _lidar_clouds(folder / "lidar") if (folder / "lidar").is_dir() else []
        if not lidar:
            notes.append(f"real LiDAR skipped: no LAS/LAZ files in {folder / 'lidar'}")
        clouds += lidar
    return clouds, notes


# --------------------------------------------------------------------------- methods


def m_nglo(points: np.ndarray, threads: int, sensors: np.ndarray, *, refine: bool, viewpoint: bool):
    """``nglo_rt.estimate`` with ``orient="auto"`` or ``viewpoint=sensors``; info: the side rule."""
    import nglo_rt

    normals, info = nglo_rt.estimate(points, viewpoint=sensors if viewpoint else None, refine=refine,
                                     num_threads=threads, seed=0, return_info=True)
    return normals, {"side": info.side, "closed": bool(info.closed)}


def m_o3d_camera(points: np.ndarray, threads: int, sensors: np.ndarray, *, k: int) -> np.ndarray:
    """Open3D PCA, then ``orient_normals_towards_camera_location(sensor)`` when the cloud has one
    sensor; with several, each normal is flipped to face its own sensor (that call, per view)."""
    from .methods import _o3d_cloud

    pc = _o3d_cloud(points, k)
    unique = np.unique(sensors, axis=0)
    if len(unique) == 1:
        pc.orient_normals_towards_camera_location(unique[0].astype(np.float64))
        return np.asarray(pc.normals)
    n = np.asarray(pc.normals)
    return n * np.where(np.einsum("ij,ij->i", n, sensors - points) < 0, -1.0, 1.0)[:, None]


def m_peer(points: np.ndarray, threads: int, sensors: np.ndarray, *, fn: str, **params) -> np.ndarray:
    """A sensor-free method of :mod:`nglo_rt.bench.methods` (``fn`` its function name)."""
    from . import methods

    return getattr(methods, fn)(points, threads, **params)


def probe_nglo(**_: Any) -> None:
    import nglo_rt

    if "viewpoint" not in nglo_rt.estimate.__code__.co_varnames:
        raise MethodUnavailable("nglo_rt.estimate has no viewpoint option in this build")


#: Method families whose best member is a reference of the summary (best by the metric).
FAMILIES = {
    "Open3D PCA+camera": "rmse_o",
    "PCA+MST": "rmse_o_flip",
    "classical fit": "rmse_u",
}


def scan_methods(*, camera_ks: Sequence[int] = (16, 32, 64), mst_ks: Sequence[int] = (16, 32),
                 cgal_ks: Sequence[int] = (18, 32), mst_k_orient: int = 16, cgal_k_orient: int = 18,
                 mst_timeout: float | None = MST_TIMEOUT) -> list[Method]:
    """nglo_rt (auto and viewpoint, with and without GVO) and the peers at a few k.

    ``Method.family`` holds a ``|``-separated list of :data:`FAMILIES` the method belongs to.
    """
    t = f"{__name__}:"
    out = [Method(f"nglo_rt {'full' if r else 'NGL'} {'viewpoint' if vp else 'auto'}", t + "m_nglo",
                  {"refine": r, "viewpoint": vp}, probe=t + "probe_nglo", kind="nglo_rt")
           for vp in (False, True) for r in (True, False)]
    out += [Method(f"Open3D PCA k={k}+camera", t + "m_o3d_camera", {"k": int(k)},
                   probe="nglo_rt.bench.methods:probe_open3d", kind="peer",
                   family="Open3D PCA+camera|classical fit") for k in camera_ks]
    out += [Method(f"Open3D PCA k={k}+MST k={mst_k_orient}", t + "m_peer",
                   {"fn": "o3d_pca_mst", "k": int(k), "k_orient": int(mst_k_orient)},
                   probe="nglo_rt.bench.methods:probe_open3d", kind="peer", family="PCA+MST",
                   timeout=mst_timeout) for k in mst_ks]
    for fit in ("pca", "jet"):
        out += [Method(f"CGAL {fit if fit == 'jet' else 'PCA'} k={k}+MST k={cgal_k_orient}", t + "m_peer",
                       {"fn": f"cgal_{fit}_mst", "k": int(k), "k_orient": int(cgal_k_orient)},
                       probe="nglo_rt.bench.methods:probe_cgal", kind="peer",
                       family=("PCA+MST|" if fit == "pca" else "") + "classical fit") for k in cgal_ks]
        # The fit alone: CGAL's MST drops the points it cannot reach (occlusion islands of a
        # scan), which would count against the fit's unoriented accuracy.
        out += [Method(f"CGAL {fit if fit == 'jet' else 'PCA'} k={k} fit only", t + "m_cgal_fit",
                       {"fit": fit, "k": int(k)}, probe="nglo_rt.bench.methods:probe_cgal", kind="peer",
                       family="classical fit", oriented=False)
                for k in cgal_ks]
    return out


def m_cgal_fit(points: np.ndarray, threads: int, sensors: np.ndarray, *, fit: str, k: int) -> np.ndarray:
    """CGAL ``pca_estimate_normals`` / ``jet_estimate_normals`` alone (unoriented)."""
    from .methods import _cgal_fit_mst

    return _cgal_fit_mst(points, fit, k, None)


def _families(method: Method | dict) -> list[str]:
    """The :data:`FAMILIES` a method belongs to (its ``family``, ``|``-separated)."""
    fam = method.family if isinstance(method, Method) else method["family"]
    return [f for f in (fam or "").split("|") if f in FAMILIES]


# --------------------------------------------------------------------------- metrics


def scan_metrics(pred: np.ndarray, cloud: ScanCloud, neighbours: np.ndarray | None) -> dict:
    """Per-cloud metrics (see the module notes); NaN where the cloud has no truth or no up mask.

    Args:
        pred: (N, 3) predicted normals (invalid rows count as the worst error / wrong side).
        cloud: the cloud (its ``normals`` and ``up_mask``).
        neighbours: (N, 16) int indices of each point's nearest other points, or None.
    """
    nan = float("nan")
    out = {"rmse_u": nan, "rmse_o": nan, "rmse_o_flip": nan, "true_side": nan, "consistency": nan, "up": nan}
    pred = np.asarray(pred, np.float64)
    length = np.linalg.norm(pred, axis=1)
    valid = np.isfinite(length) & (length > 0)
    if cloud.normals is not None:
        cm = _metrics.cloud_metrics(pred, cloud.normals)
        out.update(rmse_u=cm["rmse_u"], rmse_o=cm["rmse_o"], rmse_o_flip=cm["rmse_o_flip"])
        side = np.where(valid, np.einsum("ij,ij->i", np.nan_to_num(pred), cloud.normals) > 0, False)
        out["true_side"] = float(side.mean())
        if neighbours is not None:
            votes = np.where(side[neighbours], 1, -1).sum(axis=1)
            mine = np.where(side, 1, -1)
            out["consistency"] = float(np.mean((votes == 0) | (np.sign(votes) == mine)))
    if cloud.up_mask is not None and cloud.up_mask.any():
        out["up"] = float(np.mean(valid[cloud.up_mask] & (pred[cloud.up_mask, 2] > 0)))
    return out


def _neighbours(points: np.ndarray) -> np.ndarray:
    from scipy.spatial import cKDTree

    _, idx = cKDTree(points).query(points, k=CONSISTENCY_K + 1, workers=1)
    return idx[:, 1:]


# --------------------------------------------------------------------------- workers


def _worker_main(conn, target: str, params: dict, probe: str | None, threads: int,
                 log_path: str | None) -> None:
    """A worker process: import the method, then answer ("run", points, sensors) messages."""
    if log_path:
        fd = os.open(log_path, os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o644)
        os.dup2(fd, 1)
        os.dup2(fd, 2)
        os.close(fd)
        sys.stdout = os.fdopen(1, "w", buffering=1, closefd=False)
        sys.stderr = os.fdopen(2, "w", buffering=1, closefd=False)
    import faulthandler

    faulthandler.enable()
    try:
        fn = resolve_target(target)
        if probe:
            resolve_target(probe)(**params)
    except BaseException as exc:  # noqa: BLE001 - anything here means "cannot run"
        conn.send(("unavailable", f"{type(exc).__name__}: {exc}"))
        return
    conn.send(("ready", _module_versions()))
    while True:
        try:
            msg = conn.recv()
        except EOFError:
            return
        if msg[0] != "run":
            return
        points, sensors = msg[1], msg[2]
        t0 = time.perf_counter()
        try:
            res = fn(points, threads, sensors, **params)
            normals, info = res if isinstance(res, tuple) else (res, {})
            normals = np.asarray(normals, np.float64)
            seconds = time.perf_counter() - t0
        except BaseException as exc:  # noqa: BLE001
            traceback.print_exc()
            conn.send(("error", f"{type(exc).__name__}: {exc}"))
            continue
        if normals.shape != points.shape:
            conn.send(("error", f"bad output shape {normals.shape}, expected {points.shape}"))
            continue
        conn.send(("ok", normals, seconds, info))


class _Worker:
    """A live worker process for one method (killed on timeout, restarted for the next cloud)."""

    def __init__(self, method: Method, threads: int, log_path: Path | None):
        ctx = mp.get_context("spawn")
        self.conn, child = ctx.Pipe(duplex=True)
        self.proc = ctx.Process(target=_worker_main, daemon=True, name=f"nglo-scans-{method.name}",
                                args=(child, method.target, dict(method.params), method.probe, threads,
                                      str(log_path) if log_path else None))
        with _environ({v: str(threads) for v in THREAD_ENV_VARS}):
            self.proc.start()
        child.close()
        self.ready, self.versions, self.reason = False, {}, ""
        if not self.conn.poll(STARTUP_TIMEOUT):
            self.kill()
            self.reason = f"worker did not start within {STARTUP_TIMEOUT:g} s"
            return
        try:
            msg = self.conn.recv()
        except EOFError:
            self.kill()
            self.reason = f"worker died while starting (exit code {self.proc.exitcode})"
            return
        if msg[0] == "ready":
            self.ready, self.versions = True, msg[1]
        else:
            self.reason = msg[1]
            self.kill()

    def call(self, cloud: ScanCloud, timeout: float) -> dict:
        try:
            self.conn.send(("run", cloud.points, cloud.sensors))
        except OSError:
            self.kill()
            return {"status": "crashed", "error": f"worker gone (exit code {self.proc.exitcode})"}
        if not self.conn.poll(timeout):
            self.kill()
            return {"status": "timeout", "error": f"no answer within {timeout:g} s; worker killed"}
        try:
            msg = self.conn.recv()
        except (EOFError, OSError):
            self.kill()
            return {"status": "crashed", "error": f"worker died (exit code {self.proc.exitcode})"}
        if msg[0] == "ok":
            return {"status": "ok", "normals": msg[1], "seconds": float(msg[2]), "info": msg[3]}
        return {"status": "error", "error": msg[1]}

    @property
    def alive(self) -> bool:
        return self.proc.is_alive()

    def kill(self) -> None:
        if self.proc.is_alive():
            self.proc.kill()
        self.proc.join(10)
        self.conn.close()

    def close(self) -> None:
        if self.proc.is_alive():
            try:
                self.conn.send(("stop",))
            except OSError:
                pass
            self.proc.join(5)
        self.kill()


# --------------------------------------------------------------------------- the run


@dataclasses.dataclass
class ScanResult:
    """A run: ``config``, ``methods`` (name, target, params, kind, family, available, reason,
    versions), ``clouds`` (name, group, kind, n_points, has_truth, has_up), ``records`` (one per
    method and cloud: status, error, seconds, seconds_per_100k, the :func:`scan_metrics`
    values, info), ``notes`` (what was skipped) and ``wall_seconds``."""

    config: dict
    methods: list[dict]
    clouds: list[dict]
    records: list[dict]
    notes: list[str]
    wall_seconds: float = 0.0

    def to_json(self) -> dict:
        return dataclasses.asdict(self)


def run_scans(clouds: Sequence[ScanCloud], methods: Sequence[Method], *, threads: int = 2,
              timeout: float = DEFAULT_TIMEOUT, log_dir: str | os.PathLike | None = None,
              progress_path: str | os.PathLike | None = None, notes: Iterable[str] = (),
              quiet: bool = False) -> ScanResult:
    """Run every method on every cloud (one worker process per method, ``timeout`` seconds per
    method and cloud unless the method has its own) and score the results."""
    t_run = time.perf_counter()
    names = [m.name for m in methods]
    if len(set(names)) != len(names):
        raise ValueError(f"method names must be unique: {names}")
    if log_dir is not None:
        Path(log_dir).mkdir(parents=True, exist_ok=True)
    info = {m.name: {"name": m.name, "target": m.target, "params": dict(m.params), "kind": m.kind,
                     "family": m.family, "oriented": m.oriented, "available": None, "reason": "",
                     "versions": {}} for m in methods}
    workers: dict[str, _Worker] = {}
    records: list[dict] = []
    progress = None
    if progress_path is not None:
        Path(progress_path).parent.mkdir(parents=True, exist_ok=True)
        progress = open(progress_path, "w")
    try:
        for ci, cloud in enumerate(clouds, 1):
            nb = _neighbours(cloud.points) if cloud.normals is not None else None
            line = []
            for m in methods:
                if info[m.name]["available"] is False:
                    continue
                w = workers.get(m.name)
                if w is None or not w.alive:
                    w = _Worker(m, threads, Path(log_dir) / f"{_safe_name(m.name)}.log" if log_dir else None)
                    if w.ready:
                        workers[m.name] = w
                        info[m.name].update(available=True, versions=w.versions)
                    elif info[m.name]["available"] is None:
                        info[m.name].update(available=False, reason=w.reason)
                        if not quiet:
                            print(f"  {m.name}: not available ({w.reason})", file=sys.stderr, flush=True)
                        continue
                limit = timeout if m.timeout is None else float(m.timeout)
                res = (w.call(cloud, limit) if w.ready
                       else {"status": "crashed", "error": f"worker restart failed: {w.reason}"})
                rec = {"method": m.name, "cloud": cloud.name, "group": cloud.group,
                       "n_points": cloud.n_points,
                       "status": res["status"], "error": res.get("error"), "timeout_s": limit,
                       "seconds": None, "seconds_per_100k": None, "info": res.get("info") or {}}
                if res["status"] == "ok":
                    rec.update(seconds=res["seconds"], seconds_per_100k=res["seconds"] * 1e5 / cloud.n_points)
                    rec.update(scan_metrics(res["normals"], cloud, nb))
                    line.append(f"{m.name}: {rec['rmse_o']:.1f}/{100 * rec['true_side']:.1f}% "
                                f"{res['seconds']:.1f}s")
                else:
                    line.append(f"{m.name}: {res['status'].upper()}")
                records.append(rec)
                if progress is not None:
                    progress.write(json.dumps(rec) + "\n")
                    progress.flush()
            if not quiet:
                print(f"[{ci}/{len(clouds)}] {cloud.name} ({cloud.n_points} pts; RMSE_O/true side, time): "
                      + " | ".join(line), file=sys.stderr, flush=True)
    finally:
        for w in workers.values():
            w.close()
        if progress is not None:
            progress.close()
    for m in methods:
        if info[m.name]["available"] is None:
            info[m.name].update(available=False, reason="not run (no cloud)")
    config = {"threads": threads, "timeout": timeout,
              "method_timeouts": {m.name: m.timeout for m in methods if m.timeout is not None},
              "python": sys.version.split()[0], "cpu_count": os.cpu_count(),
              "time_measure": "perf_counter around the method call in its worker; s/100k scaled linearly"}
    cloud_info = [{"name": c.name, "group": c.group, "kind": c.kind, "n_points": c.n_points,
                   "has_truth": c.normals is not None, "has_up": c.up_mask is not None} for c in clouds]
    return ScanResult(config, [info[m.name] for m in methods], cloud_info, records, list(notes),
                      time.perf_counter() - t_run)


# --------------------------------------------------------------------------- report

_WORST = {"rmse_u": 90.0, "rmse_o": 180.0, "rmse_o_flip": 180.0, "true_side": 0.0, "consistency": 0.0,
          "up": 0.0}
_PERCENT = ("true_side", "consistency", "up")


def _values(result: ScanResult, method: str, key: str, clouds: Sequence[str]) -> dict[str, float]:
    """cloud -> value of ``key`` for the clouds of ``clouds`` the method finished (non-NaN)."""
    want = set(clouds)
    out = {}
    for r in result.records:
        if r["method"] == method and r["cloud"] in want and r["status"] == "ok":
            v = r.get(key)
            if v is not None and not (isinstance(v, float) and math.isnan(v)):
                out[r["cloud"]] = float(v)
    return out


def _mean(vals: Iterable[float]) -> float:
    vals = list(vals)
    return float(np.mean(vals)) if vals else math.nan


def _f(v: float, digits: int = 2, percent: bool = False) -> str:
    if v is None or math.isnan(v):
        return "—"
    return f"{100 * v:.{digits}f}" if percent else f"{v:.{digits}f}"


def _table(header: Sequence[str], rows: Iterable[Sequence[str]]) -> list[str]:
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    return lines + ["| " + " | ".join(str(c) for c in row) + " |" for row in rows]


def _scope_clouds(result: ScanResult, *, groups=None, kinds=None, key: str | None = None) -> list[str]:
    out = []
    for c in result.clouds:
        if groups and c["group"] not in groups or kinds and c["kind"] not in kinds:
            continue
        if key in ("rmse_u", "rmse_o", "rmse_o_flip", "true_side", "consistency") and not c["has_truth"]:
            continue
        if key == "up" and not c["has_up"]:
            continue
        out.append(c["name"])
    return out


def _fail_worst_mean(result: ScanResult, method: str, key: str, clouds: Sequence[str]) -> float:
    vals = _values(result, method, key, clouds)
    return _mean(vals.get(c, _WORST[key]) for c in clouds)


def _best(result: ScanResult, family: str, key: str, clouds: Sequence[str]) -> str | None:
    """The available member of ``family`` with the best fail=worst mean of ``key`` over ``clouds``."""
    members = [m["name"] for m in result.methods if m["available"] and family in _families(m)]
    scored = [(_fail_worst_mean(result, n, key, clouds), n) for n in members
              if _values(result, n, key, clouds)]
    if not scored:
        return None
    lower_better = key not in _PERCENT
    return (min if lower_better else max)(scored)[1]


def _ratio(result: ScanResult, a: str, b: str, key: str, clouds: Sequence[str]) -> tuple[float, int]:
    va, vb = _values(result, a, key, clouds), _values(result, b, key, clouds)
    common = sorted(set(va) & set(vb))
    if not common:
        return math.nan, 0
    den = _mean(vb[c] for c in common)
    return (_mean(va[c] for c in common) / den if den > 0 else math.nan), len(common)


def _group_table(result: ScanResult, group: str) -> list[str]:
    clouds = [c for c in result.clouds if c["group"] == group]
    names = [c["name"] for c in clouds]
    has_truth = any(c["has_truth"] for c in clouds)
    has_up = any(c["has_up"] for c in clouds)
    keys = (["rmse_u", "rmse_o", "rmse_o_flip", "true_side", "consistency"] if has_truth else []) + (
        ["up"] if has_up else [])
    head = {"rmse_u": "RMSE_U", "rmse_o": "RMSE_O", "rmse_o_flip": "RMSE_O flip", "true_side": "true side %",
            "consistency": "consistency %", "up": "up %"}
    rows = []
    for m in result.methods:
        if not m["available"]:
            continue
        recs = [r for r in result.records if r["method"] == m["name"] and r["cloud"] in set(names)]
        ok = [r for r in recs if r["status"] == "ok"]
        cells = [m["name"] + ("" if m.get("oriented", True) else " †")]
        for k in keys:
            if k != "rmse_u" and not m.get("oriented", True):
                cells.append("—")  # an unoriented fit: its signs are arbitrary
                continue
            cells.append(_f(_mean(_values(result, m["name"], k, names).values()), 2, k in _PERCENT))
        cells.append(_f(_mean(r["seconds_per_100k"] for r in ok), 2))
        cells.append(f"{len(ok)}/{len(names)}")
        rows.append(cells)
    total = sum(c["n_points"] for c in clouds)
    lines = ["", f"## {group}: {len(clouds)} clouds, {total // max(len(clouds), 1)} points on average", ""]
    lines += _table(["method"] + [head[k] for k in keys] + ["s/100k", "fin"], rows)
    return lines


def _summary(result: ScanResult) -> list[str]:
    ours = [m["name"] for m in result.methods if m["available"] and m["kind"] == "nglo_rt"]
    vp = [n for n in ours if n.endswith("viewpoint")]
    auto = [n for n in ours if n.endswith("auto")]
    rows = []
    single = _scope_clouds(result, kinds=("single",), key="rmse_o")
    ref = _best(result, "Open3D PCA+camera", "rmse_o", single)
    for n in vp:
        r, c = _ratio(result, n, ref, "rmse_o", single) if ref else (math.nan, 0)
        side = _values(result, n, "true_side", single)
        rows.append(["single views, with viewpoint", n, f"true side {_f(_mean(side.values()), 2, True)} % "
                     f"(min {_f(min(side.values(), default=math.nan), 2, True)} %)", ">= 99.5 %", ""])
        rows.append(["", n, f"RMSE_O / {ref}: {_f(r, 3)}", "<= 0.8", f"{c}/{len(single)}"])
    scans = _scope_clouds(result, kinds=("single", "merged"), key="rmse_o")
    ref = _best(result, "PCA+MST", "rmse_o_flip", scans)
    for n in auto:
        va = _values(result, n, "rmse_o", scans)
        vb = _values(result, ref, "rmse_o_flip", scans) if ref else {}
        common = sorted(set(va) & set(vb))
        r = _mean(va[c] for c in common) / _mean(vb[c] for c in common) if common else math.nan
        cons = _values(result, n, "consistency", scans)
        rows.append(["single + merged, no viewpoint", n, f"RMSE_O / {ref} flip: {_f(r, 3)}", "<= 0.6",
                     f"{len(common)}/{len(scans)}"])
        rows.append(["", n, f"side consistency {_f(_mean(cons.values()), 2, True)} % "
                     f"(min {_f(min(cons.values(), default=math.nan), 2, True)} %)", ">= 99 %", ""])
    truth = _scope_clouds(result, key="rmse_u")
    ref = _best(result, "classical fit", "rmse_u", truth)
    for n in ours:
        r, c = _ratio(result, n, ref, "rmse_u", truth) if ref else (math.nan, 0)
        rows.append(["all scans with truth", n, f"RMSE_U / {ref}: {_f(r, 3)}", "<= 0.9", f"{c}/{len(truth)}"])
    terrain = _scope_clouds(result, kinds=("aerial",), key="up")
    cgal_mst = [m["name"] for m in result.methods if m["available"] and m["name"].startswith("CGAL PCA")
                and "MST" in m["name"]]
    for n in (auto + cgal_mst) if terrain else []:
        up = _values(result, n, "up", terrain)
        rows.append(["terrain-like (aerial)", n, f"ground + roofs up {_f(_mean(up.values()), 2, True)} % "
                     f"(min {_f(min(up.values(), default=math.nan), 2, True)} %)",
                     ">= 99 %" if n in auto else "",
                     f"{len(up)}/{len(terrain)}"])
    lines = ["", "## Summary against the scan targets", "",
             "Ratios: method mean / reference mean over the clouds both finished; the reference is the "
             "family member with the best mean over the scope (unfinished clouds counted as the worst).", ""]
    return lines + _table(["scope", "method", "measured", "target", "clouds"], rows)


def _side_decisions(result: ScanResult) -> list[str]:
    rows = []
    for m in result.methods:
        if m["kind"] != "nglo_rt" or not m["available"] or not m["name"].endswith("auto"):
            continue
        for r in result.records:
            if r["method"] == m["name"] and r["status"] == "ok":
                rows.append([m["name"], r["cloud"], r["info"].get("side", "?"),
                             _f(r.get("true_side", math.nan), 1, True), _f(r.get("up", math.nan), 1, True)])
    if not rows:
        return []
    return ["", "## nglo_rt orient=\"auto\": side rule chosen per cloud", ""] + _table(
        ["method", "cloud", "side rule", "true side %", "up %"], rows)


def markdown_report(result: ScanResult) -> str:
    cfg = result.config
    n = len(result.clouds)
    own = ", ".join(f"{t:g} s for {k}" for k, t in cfg["method_timeouts"].items())
    lines = ["# nglo_rt scan benchmark", "",
             f"{n} clouds; {cfg['threads']} threads per method; timeout {cfg['timeout']:g} s per method and "
             f"cloud ({own or 'none own'}); "
             f"run wall time {result.wall_seconds / 60:.1f} min.", "",
             "Cells: mean over the clouds of the group the method finished. RMSE in degrees; RMSE_O as "
             "predicted; RMSE_O flip: each cloud's field negated when that is better; true side: "
             "n_est . n_true > 0; consistency: the side agrees with the majority of the 16 nearest "
             "neighbours; up: ground and roof points with n_z > 0; s/100k: seconds per 100k points. "
             "†: unoriented (the fit alone: RMSE_U only)."]
    for g in GROUPS:
        if any(c["group"] == g for c in result.clouds):
            lines += _group_table(result, g)
    lines += _summary(result)
    lines += _side_decisions(result)
    if result.notes:
        lines += ["", "## Notes", ""] + [f"- {t}" for t in result.notes]
    missing = [m for m in result.methods if not m["available"]]
    if missing:
        lines += ["", "## Not available", ""] + [f"- {m['name']}: {m['reason']}" for m in missing]
    failed = [r for r in result.records if r["status"] != "ok"]
    if failed:
        lines += ["", "## Failures", ""] + [f"- {r['method']} on {r['cloud']}: {r['status']} ({r['error']})"
                                            for r in failed]
    versions: dict = {}
    for m in result.methods:
        versions.update(m.get("versions") or {})
    if versions:
        lines += ["", "Versions: " + ", ".join(f"{k} {v}" for k, v in sorted(versions.items()))]
    return "\n".join(lines) + "\n"


def write_outputs(result: ScanResult, out_dir: str | os.PathLike) -> dict[str, Path]:
    """Write table.md and results.json to ``out_dir``; returns their paths."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    (out / "table.md").write_text(markdown_report(result))
    (out / "results.json").write_text(json.dumps(result.to_json(), indent=1, allow_nan=True))
    return {"table": out / "table.md", "results": out / "results.json"}
