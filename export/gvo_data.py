"""Training examples for GVO from the training meshes (never the benchmark ones).

Closed clouds come from ``nglo_rt.bench.datasets.load_cloud(split="train")`` in all six
benchmark categories (same noise levels and density variations) at 100k and 20k points.

Scan clouds (``scans=True``, the default; :func:`scan_clouds`) come from the virtual scanner
``nglo_rt.bench.virtual_scans`` run on the same training meshes: per mesh three single views
from random sensor positions (noise along the ray from clean to high, :data:`SCAN_NOISE`) and
one merged six-view scan with registration error, plus a few procedural aerial scans of terrain
and of terrain with box buildings (seeds of their own, never the benchmark's). They bring what
uniform samples lack: noise along the sensor rays, scan-line density, occlusion edges and open
borders. Their exact normals are the hit triangles'.

For every cloud the candidates and features come from ``nglo_rt._core.scale_fits``, the code
inference runs, guided by NGL's normal directions (its multi-scale PCA axis; the guided fits
ignore the signs NGL's fit gives them).
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np

from nglo_rt import _core
from nglo_rt.bench import datasets

FEATURES_VERSION = "guided-fits-unsigned-jets-1"  # part of the cache key: bump when scale_fits changes
SCANS_VERSION = "virtual-scans-1"  # part of the cache key when scans=True: bump when the scans change

#: Categories of the scan clouds (the second field of their names).
SCAN_CATEGORIES = ("scan_single", "scan_merged", "scan_aerial")


@dataclasses.dataclass
class ScaleSet:
    axes: np.ndarray  # (P, C, 3) float32 unit candidate normals, cloud frame
    features: np.ndarray  # (P, C, F) float32, what the network reads
    normals: np.ndarray  # (P, 3) float32 true unit normals
    ngl_axes: np.ndarray  # (P, 3) float32 NGL's unoriented normal (multi-scale PCA, 16..128)
    cloud: np.ndarray  # (P,) int32 cloud number (into names)
    names: list[str]  # shape/category/size

    def __len__(self) -> int:
        return len(self.axes)

    def subset(self, mask: np.ndarray) -> "ScaleSet":
        return ScaleSet(self.axes[mask], self.features[mask], self.normals[mask],
                        self.ngl_axes[mask], self.cloud[mask], self.names)

    def errors(self) -> np.ndarray:
        """(P, C) unoriented angle (radians) of each candidate to the true normal."""
        cos = np.abs(np.einsum("psi,pi->ps", self.axes, self.normals))
        return np.arccos(np.clip(cos, 0.0, 1.0)).astype(np.float32)

    def ngl_errors(self) -> np.ndarray:
        """(P,) unoriented angle (radians) of NGL's own normal to the true one."""
        cos = np.abs(np.einsum("pi,pi->p", self.ngl_axes, self.normals))
        return np.arccos(np.clip(cos, 0.0, 1.0)).astype(np.float32)

    def category(self) -> np.ndarray:
        return np.array([n.split("/")[1] for n in self.names])[self.cloud]


def build_scale_set(*, per_cloud: int, sizes: tuple[int, ...] = (100_000, 20_000), seed: int = 0,
                    shapes: list[str] | None = None, mesh_dir: str | None = None, threads: int = 2,
                    scans: bool = True, log=print) -> ScaleSet:
    """``per_cloud`` random points of every training shape x category at the first size,
    proportionally fewer from smaller clouds; with ``scans`` also the virtual scans of every
    shape (:func:`scan_clouds`) and the procedural aerial scans (:func:`terrain_clouds`),
    :data:`SCAN_ROWS` x as many points per cloud point. The closed clouds' points are the same
    with or without scans (the scans draw from generators of their own)."""
    shapes = shapes or datasets.list_shapes(mesh_dir=mesh_dir, split="train")
    rng = np.random.default_rng(seed)
    out = {k: [] for k in FIELDS}
    names: list[str] = []

    def add(name: str, points: np.ndarray, normals: np.ndarray, rows: np.ndarray) -> None:
        add_examples(out, points, rows, normals, threads)
        out["cloud"].append(np.full(len(rows), len(names), np.int32))
        names.append(name)

    for shape in shapes:
        for category in datasets.CATEGORIES:
            for size in sizes:
                cloud = datasets.load_cloud(shape, category, n_points=size, n_eval=0, seed=seed,
                                            mesh_dir=mesh_dir, split="train")
                take = min(cloud.n_points, max(1, per_cloud * size // sizes[0]))
                rows = np.sort(rng.choice(cloud.n_points, size=take, replace=False)).astype(np.int64)
                add(f"{shape}/{category}/{size}", cloud.points, cloud.normals, rows)
        if scans:
            for name, points, normals in scan_clouds(shape, mesh_dir=mesh_dir, seed=seed):
                add(name, points, normals, scan_rows(len(points), per_cloud, seed, name))
        log(f"  examples: {shape} done ({len(names)} clouds)")
    if scans:
        for name, points, normals in terrain_clouds(seed=seed):
            add(name, points, normals, scan_rows(len(points), per_cloud, seed, name))
        log(f"  examples: terrains done ({len(names)} clouds)")
    return ScaleSet(*(np.concatenate(out[k]) for k in FIELDS), names)


# --------------------------------------------------------------------------- smooth shapes

#: Smooth closed shapes: random ellipsoids (axes 0.35-1 of the longest) with exact normals,
#: area-uniform samples, Gaussian noise log-uniform from SMOOTH_NOISE[0] to SMOOTH_NOISE[1] of the
#: bounding-box diagonal (none on a quarter of them). The training meshes are mostly detailed
#: and sharp-edged; without these the network did not learn to trust the largest fits where a
#: noisy surface is smooth at their scale.
SMOOTH_SHAPES = 24
SMOOTH_NOISE = (2e-4, 1e-2)
SMOOTH_ROWS = 2.0  # example points per cloud point, relative to the closed clouds (as scans)
SMOOTH_VERSION = "smooth-ellipsoids-2"  # part of the smooth examples' cache key


def ellipsoid(n: int, axes: np.ndarray, rng: np.random.Generator):
    """``n`` area-uniform points on the ellipsoid with semi-axes ``axes`` and their outward unit
    normals: points of the unit sphere mapped by the axes, each kept with probability
    proportional to the area the map gives it (|(u0 / a0, u1 / a1, u2 / a2)| a0 a1 a2)."""
    pts, out = [], 0
    limit = 1.0 / axes.min()
    while out < n:
        u = rng.normal(size=(2 * n, 3))
        u /= np.linalg.norm(u, axis=1, keepdims=True)
        keep = rng.uniform(0, limit, len(u)) < np.linalg.norm(u / axes, axis=1)
        pts.append(u[keep] * axes)
        out += int(keep.sum())
    p = np.concatenate(pts)[:n]
    normals = p / axes ** 2
    return p, normals / np.linalg.norm(normals, axis=1, keepdims=True)


def smooth_set(*, per_cloud: int, seed: int = 0, sizes: tuple[int, ...] = (100_000, 20_000),
               threads: int = 2, log=print) -> ScaleSet:
    """The examples of :func:`smooth_clouds`: SMOOTH_ROWS x per_cloud points per 100k points."""
    out = {k: [] for k in FIELDS}
    names: list[str] = []
    for name, points, normals in smooth_clouds(seed=seed, sizes=sizes):
        take = max(1, int(round(SMOOTH_ROWS * per_cloud * len(points) / 100_000)))
        rng = np.random.default_rng(datasets.stable_seed(seed, "gvo-smooth-rows", name))
        rows = np.sort(rng.choice(len(points), size=take, replace=False)).astype(np.int64)
        add_examples(out, points, rows, normals, threads)
        out["cloud"].append(np.full(len(rows), len(names), np.int32))
        names.append(name)
    log(f"  examples: smooth shapes done ({len(names)} clouds)")
    return ScaleSet(*(np.concatenate(out[k]) for k in FIELDS), names)


def joined(a: ScaleSet, b: ScaleSet) -> ScaleSet:
    """The examples of a, then those of b (b's cloud numbers after a's)."""
    fields = [np.concatenate([getattr(a, k), getattr(b, k) + (len(a.names) if k == "cloud" else 0)])
              for k in FIELDS]
    return ScaleSet(*fields, list(a.names) + list(b.names))


def smooth_clouds(*, seed: int = 0, sizes: tuple[int, ...] = (100_000, 20_000)):
    """Yields (name, points, normals) of every smooth shape at every size, in the frame of
    ``load_cloud`` (bounding-box centre at 0, diagonal 1), noise added to the points only."""
    rng = np.random.default_rng(datasets.stable_seed(seed, "gvo-smooth-shapes"))
    for i in range(SMOOTH_SHAPES):
        axes = np.array([1.0, *rng.uniform(0.35, 1.0, 2)])
        noisy = i % 4 != 0
        level = np.exp(rng.uniform(*np.log(SMOOTH_NOISE))) if noisy else 0.0
        for size in sizes:
            p, normals = ellipsoid(size, axes, rng)
            diag = 2.0 * np.linalg.norm(axes)
            p = p / diag
            if noisy:
                p = p + rng.normal(scale=level, size=p.shape)
            yield f"ellipsoid{i}/smooth/{size}", p, normals


# --------------------------------------------------------------------------- scan clouds

#: Noise along the ray (a, b): sigma = a + b * range, in cloud units (the mesh's bounding-box
#: diagonal is 1, sensors 1.5-3 diagonals away): about 0.03 %, 0.12 %, 0.25 % and 0.7 % of the
#: diagonal at the mean range. "med" is the scan benchmark's object noise, "clean" a good laser.
SCAN_NOISE = {"clean": (2e-5, 1e-4), "low": (1e-4, 5e-4), "med": (2e-4, 1e-3), "high": (5e-4, 3e-3)}
#: The single views of every mesh: (noise level, ray grid, grazing cut-off in degrees).
SINGLE_VIEWS = (("clean", "pinhole", 80.0), ("med", "angular", 85.0), ("high", "pinhole", 75.0))
SINGLE_POINTS = 20_000  # about, per single view
MERGED_VIEWS = 6  # views of the merged scan, a ring around the mesh
MERGED_POINTS = 40_000  # about, per merged scan
MERGED_NOISE = "low"
REGISTRATION = (0.1, 1e-3)  # per view: rotation std (degrees), translation std per axis
SENSOR_DISTANCE = (1.5, 3.0)  # sensor distance from the mesh centre, uniform (diagonals)
FOV_DEG = 32.0
#: Procedural aerial scans (metres, 80 m squares, three flight lines 120 m up): TERRAINS smooth
#: terrains and as many with box buildings; terrain I has the range noise AERIAL_NOISE[I % 3].
TERRAINS = 3
AERIAL_NOISE = ((0.01, 5e-5), (0.02, 1e-4), (0.05, 2e-4))
AERIAL_SPACING = 0.5
#: Example points per scan point, relative to the closed clouds (per_cloud per 100k points).
SCAN_ROWS = 2.0
MIN_SCAN_POINTS = 600  # a view (nearly) missing the mesh gives no cloud


def scan_rows(n_points: int, per_cloud: int, seed: int, name: str) -> np.ndarray:
    """The sorted example rows of a scan cloud of ``n_points`` (seeded by its name)."""
    take = min(n_points, max(1, int(round(SCAN_ROWS * per_cloud * n_points / 100_000))))
    rng = np.random.default_rng(datasets.stable_seed(seed, "gvo-scan-rows", name))
    return np.sort(rng.choice(n_points, size=take, replace=False)).astype(np.int64)


def normalised_mesh(vertices: np.ndarray, faces: np.ndarray):
    """A ``virtual_scans.MeshScene`` of the mesh centred on its bounding box with diagonal 1
    (the frame of ``load_cloud``), wound outward when its signed volume says it is inward."""
    from nglo_rt.bench import virtual_scans as vs

    v = np.asarray(vertices, np.float64)
    f = np.asarray(faces, np.int64)
    lo, hi = v.min(axis=0), v.max(axis=0)
    v = (v - (lo + hi) / 2) / float(np.linalg.norm(hi - lo))
    a, b, c = (v[f[:, k]] for k in range(3))
    if np.einsum("ij,ij->", a, np.cross(b, c)) < 0:
        f = f[:, ::-1]
    return vs.MeshScene(v, np.ascontiguousarray(f))


def _grid_width(mesh, sensors: np.ndarray, n_points: int, grid: str, max_incidence: float) -> int:
    """Grid width (= height) giving about ``n_points`` hits per view, from 96 x 96 trial casts."""
    from nglo_rt.bench import virtual_scans as vs

    hits = [len(vs.scan_view(mesh, s, target=(0, 0, 0), fov_deg=FOV_DEG, width=96, height=96, grid=grid,
                             noise=vs.RangeNoise(0.0, 0.0), max_incidence_deg=max_incidence))
            for s in np.atleast_2d(sensors)]
    share = max(float(np.mean(hits)), 1.0) / 96 ** 2
    return int(np.clip(np.ceil(np.sqrt(n_points / share)), 32, 1400))


def mesh_scans(mesh, tag: str, *, seed: int = 0, single_points: int = SINGLE_POINTS,
               merged_points: int = MERGED_POINTS) -> list[tuple[str, np.ndarray, np.ndarray]]:
    """(name, points (N, 3) float64, exact normals (N, 3) float64) of the scans of a normalised
    mesh (:func:`normalised_mesh`): the :data:`SINGLE_VIEWS`, each from a random sensor
    position, and a :data:`MERGED_VIEWS`-view scan from a ring of sensors, each view
    misregistered by :data:`REGISTRATION`. Names ``TAG/scan_single/viewV-NOISE`` and
    ``TAG/scan_merged/mergedV-NOISE``. Deterministic for a given tag and seed."""
    from nglo_rt.bench import virtual_scans as vs

    out = []
    rng = np.random.default_rng(datasets.stable_seed(seed, "gvo-train-scan", tag))
    for v, (level, grid, max_inc) in enumerate(SINGLE_VIEWS):
        sensor = vs.look_at_sensors(1, distance=float(rng.uniform(*SENSOR_DISTANCE)),
                                    elevation_deg=(-30.0, 70.0), seed=int(rng.integers(2 ** 31)))[0]
        width = _grid_width(mesh, sensor, single_points, grid, max_inc)
        sc = vs.scan_view(mesh, sensor, target=(0, 0, 0), fov_deg=FOV_DEG, width=width, height=width,
                          grid=grid, noise=vs.RangeNoise(*SCAN_NOISE[level]), max_incidence_deg=max_inc,
                          seed=int(rng.integers(2 ** 31)), view=v)
        if len(sc) >= MIN_SCAN_POINTS:
            out.append((f"{tag}/scan_single/view{v}-{level}", sc.points, sc.normals))
    ring = vs.look_at_sensors(MERGED_VIEWS, distance=float(rng.uniform(*SENSOR_DISTANCE)), ring=True,
                              elevation_deg=(-10.0, 45.0), seed=int(rng.integers(2 ** 31)))
    width = _grid_width(mesh, ring, merged_points // MERGED_VIEWS, "pinhole", 80.0)
    sc, _ = vs.merged_scan(mesh, ring, target=(0, 0, 0), fov_deg=FOV_DEG, width=width, height=width,
                           noise=vs.RangeNoise(*SCAN_NOISE[MERGED_NOISE]),
                           rotation_std_deg=REGISTRATION[0], translation_std=REGISTRATION[1],
                           seed=int(rng.integers(2 ** 31)))
    if len(sc) >= MIN_SCAN_POINTS:
        out.append((f"{tag}/scan_merged/merged{MERGED_VIEWS}-{MERGED_NOISE}", sc.points, sc.normals))
    return out


def scan_clouds(shape: str, *, mesh_dir: str | None = None, seed: int = 0
                ) -> list[tuple[str, np.ndarray, np.ndarray]]:
    """:func:`mesh_scans` of the training mesh ``shape`` (split "train" only, never "bench")."""
    from nglo_rt.bench.meshio import read_mesh

    files = datasets._mesh_files(Path(mesh_dir) if mesh_dir else datasets.default_mesh_dir(), "train")
    if shape not in files:
        raise ValueError(f"no training mesh {shape!r}")
    return mesh_scans(normalised_mesh(*read_mesh(files[shape])), shape, seed=seed)


def terrain_clouds(*, seed: int = 0, terrains: int = TERRAINS, spacing: float = AERIAL_SPACING
                   ) -> list[tuple[str, np.ndarray, np.ndarray]]:
    """Aerial scans of ``terrains`` smooth terrains (``terrainI``) and as many terrains with box
    buildings (``cityI``), category ``scan_aerial``, on seeds of their own (not the scan
    benchmark's terrains)."""
    from nglo_rt.bench import virtual_scans as vs

    out = []
    for i in range(terrains):
        for kind in ("terrain", "city"):
            s = datasets.stable_seed(seed, "gvo-train-aerial", kind, i)
            if kind == "terrain":
                v, f = vs.height_field(relief=3.0 + 3.0 * (i % 3), seed=s)
                mesh = vs.MeshScene(v, f, np.full(len(f), vs.GROUND))
            else:
                mesh = vs.MeshScene(*vs.terrain_with_buildings(seed=s))
            level = AERIAL_NOISE[i % len(AERIAL_NOISE)]
            sc = vs.aerial_scan(mesh, vs.flight_lines(ground=float(mesh.vertices[:, 2].min())),
                                spacing=spacing, noise=vs.RangeNoise(*level), seed=s)
            out.append((f"{kind}{i}/scan_aerial/noise{level[0]:g}", sc.points, sc.normals))
    return out


FIELDS = ("axes", "features", "normals", "ngl_axes", "cloud")
NGL_SCALES = [16, 32, 64, 128]  # NGL's multi-scale PCA (cpp/src/ngl.cpp)


def add_examples(out: dict, points: np.ndarray, rows: np.ndarray, normals: np.ndarray,
                 threads: int) -> None:
    """Appends the candidates, features, true normals and NGL's axis of ``rows`` of the cloud
    ``points`` to ``out``. The guides are NGL's normal directions, its multi-scale PCA axis,
    exactly what inference feeds (the guided fits ignore signs, so no NGL fit is needed)."""
    index = _core.KnnIndex(np.ascontiguousarray(points, dtype=np.float64))
    guides = _core.multiscale_pca_normals(index, NGL_SCALES, threads)
    axes, features = _core.scale_fits(index, rows, guides, threads)
    out["axes"].append(axes)
    out["features"].append(features)
    out["normals"].append(normals[rows].astype(np.float32))
    out["ngl_axes"].append(guides[rows])


def cached(path: Path, key: str, build) -> ScaleSet:
    """The examples in the .npz cache at ``path`` when it holds ``key``, else ``build()``'s,
    written there (atomically) with the key."""
    if path.exists():
        z = np.load(path, allow_pickle=False)
        if str(z["key"]) == key:
            return ScaleSet(*(z[k] for k in FIELDS), list(z["names"]))
    ss = build()
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp.npz")
    np.savez(tmp, **{k: getattr(ss, k) for k in FIELDS}, names=np.array(ss.names), key=np.array(key))
    tmp.replace(path)
    return ss


def cached_smooth_set(path: Path, **kw) -> ScaleSet:
    """``smooth_set`` through a cache keyed by the arguments, FEATURES_VERSION and SMOOTH_VERSION."""
    key = repr(sorted((k, v) for k, v in kw.items() if k != "log")) + FEATURES_VERSION + SMOOTH_VERSION
    return cached(path, key, lambda: smooth_set(**kw))


def cached_scale_set(path: Path, **kw) -> ScaleSet:
    """``build_scale_set`` through a cache keyed by the arguments, FEATURES_VERSION and, with
    scans (the default), SCANS_VERSION."""
    key = repr(sorted((k, v) for k, v in kw.items() if k != "log")) + FEATURES_VERSION
    if kw.get("scans", True):
        key += SCANS_VERSION
    return cached(path, key, lambda: build_scale_set(**kw))
