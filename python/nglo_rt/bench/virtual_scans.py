"""A virtual range scanner: ray casting of triangle meshes from sensor positions.

Used by ``nglo-rt bench scans`` and by anything that wants scan-like clouds with exact normals
(e.g. training data). Needs Open3D (``open3d.t.geometry.RaycastingScene``); it is a
benchmark / development dependency, never imported by the runtime package.

Scanner model
    A sensor at position ``s`` casts a grid of rays (:func:`view_rays`: a pinhole grid, equal
    steps on an image plane, or an angular grid, equal steps in azimuth and elevation). Open3D
    finds the first triangle each ray hits (float32); the hit point is then recomputed in
    float64 as the intersection of the ray with that triangle's plane, so clean points lie on
    the mesh to float64 precision. Each hit carries the triangle's unit normal from its winding
    (meshes are outward-wound, so this is the outward normal), its sensor position and its
    range ``r = |p - s|``. Hits are dropped when

    * the ray meets the back of the triangle (only possible on open meshes or from inside):
      every kept point's true normal faces its sensor, ``n . (s - p) > 0``;
    * the incidence angle (between the ray and the normal) exceeds ``max_incidence_deg``
      (real scanners lose grazing returns; default 80 degrees).

Noise model (:class:`RangeNoise`)
    Each kept point moves along its ray by a Gaussian offset of standard deviation
    ``sigma = a + b * r`` (range noise growing with distance); the true normal stays that of the
    clean surface point.

Merged scans (:func:`merged_scan`)
    Several views, each moved by a small rigid registration error (a rotation about a random
    axis through the target and a translation, both Gaussian), then concatenated. The error is
    applied to the view's points and its sensor together (a wrong pose estimate); the true
    normals stay those of the true surface.

Open surfaces (:func:`height_field`, :func:`terrain_with_buildings`, :func:`aerial_scan`)
    Smooth terrain as a fine triangulated height field, optionally with box buildings (roof +
    four walls reaching below the ground), or with trees (:func:`wooded_terrain`: crowns of
    small leaves the pulses pass between), scanned by a sensor flying parallel lines high
    above and sweeping a fan of near-nadir rays across the track (airborne LiDAR), with up to a
    few returns per pulse. Ground and roof normals face up, walls outward; every point has a
    label (:data:`GROUND`, :data:`ROOF`, :data:`WALL`, :data:`LEAF`).

Everything is deterministic for a given seed. Points are float64 ``(N, 3)``, normals float64
unit ``(N, 3)``, sensors float64 ``(N, 3)``.
"""

from __future__ import annotations

import dataclasses
from typing import Sequence

import numpy as np

__all__ = [
    "GROUND", "ROOF", "WALL", "LEAF", "NO_LABEL",
    "RangeNoise", "Scan", "MeshScene",
    "view_rays", "look_at_sensors", "scan_view", "merged_scan",
    "height_field", "terrain_with_buildings", "wooded_terrain", "flight_lines", "aerial_scan",
]

#: Per-point / per-triangle labels of the procedural surfaces (``-1``: none).
NO_LABEL, GROUND, ROOF, WALL, LEAF = -1, 0, 1, 2, 3


@dataclasses.dataclass(frozen=True)
class RangeNoise:
    """Noise along the ray, std ``sigma = a + b * range`` (cloud units; ``b`` per unit range)."""

    a: float = 2e-4
    b: float = 1e-3

    def sigma(self, ranges: np.ndarray) -> np.ndarray:
        """(N,) float64 standard deviations for (N,) ranges."""
        return self.a + self.b * np.asarray(ranges, np.float64)


@dataclasses.dataclass(frozen=True, eq=False)
class Scan:
    """Points of one or several views.

    Attributes:
        points: (N, 3) float64 measured positions (clean hit + noise along the ray).
        normals: (N, 3) float64 exact unit normals of the hit triangles (outward).
        sensors: (N, 3) float64 position of the sensor that measured each point.
        view: (N,) int32 index of the view (or flight line) of each point.
        ranges: (N,) float64 clean sensor-to-hit distance.
        labels: (N,) int8 :data:`GROUND` / :data:`ROOF` / :data:`WALL`, or :data:`NO_LABEL`.
        clean: (N, 3) float64 hit positions before noise (and before registration error).
    """

    points: np.ndarray
    normals: np.ndarray
    sensors: np.ndarray
    view: np.ndarray
    ranges: np.ndarray
    labels: np.ndarray
    clean: np.ndarray

    def __len__(self) -> int:
        return int(self.points.shape[0])

    @staticmethod
    def concatenate(scans: Sequence["Scan"]) -> "Scan":
        """One scan holding the points of ``scans`` in order."""
        fields = [f.name for f in dataclasses.fields(Scan)]
        return Scan(**{f: np.concatenate([getattr(s, f) for s in scans]) for f in fields})

    def subset(self, idx: np.ndarray) -> "Scan":
        """The points ``idx`` (indices or a boolean mask)."""
        return Scan(**{f.name: getattr(self, f.name)[idx] for f in dataclasses.fields(Scan)})


class MeshScene:
    """A triangle mesh ready for ray casting.

    Args:
        vertices: (V, 3) float positions.
        faces: (F, 3) int vertex indices, wound counter-clockwise seen from outside.
        face_labels: optional (F,) int labels copied to the points that hit each face.
    """

    def __init__(self, vertices: np.ndarray, faces: np.ndarray, face_labels: np.ndarray | None = None):
        import open3d as o3d

        self.vertices = np.ascontiguousarray(vertices, np.float64)
        self.faces = np.ascontiguousarray(faces, np.int64)
        a, b, c = (self.vertices[self.faces[:, k]] for k in range(3))
        cross = np.cross(b - a, c - a)
        length = np.linalg.norm(cross, axis=1)
        self.face_normals = cross / np.where(length > 0, length, 1.0)[:, None]
        self.face_labels = (np.full(len(self.faces), NO_LABEL, np.int8) if face_labels is None
                            else np.asarray(face_labels, np.int8))
        self._scene = o3d.t.geometry.RaycastingScene()
        self._scene.add_triangles(o3d.core.Tensor(self.vertices.astype(np.float32)),
                                  o3d.core.Tensor(self.faces.astype(np.uint32)))
        self.bbox = np.stack([self.vertices.min(axis=0), self.vertices.max(axis=0)])

    def cast(self, origins: np.ndarray, directions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """First hits of rays ``origins + t * directions`` (both (M, 3), directions unit).

        Returns:
            (t (M,) float64, inf where nothing is hit; face (M,) int64, -1 where nothing is
            hit). ``t`` is recomputed in float64 against the hit triangle's plane.
        """
        import open3d as o3d

        o = np.asarray(origins, np.float64)
        d = np.asarray(directions, np.float64)
        rays = np.concatenate([o, d], axis=1).astype(np.float32)
        ans = self._scene.cast_rays(o3d.core.Tensor(rays))
        t32 = ans["t_hit"].numpy()
        face = ans["primitive_ids"].numpy().astype(np.int64)
        hit = np.isfinite(t32)
        face[~hit] = -1
        t = np.full(len(o), np.inf)
        f = face[hit]
        n = self.face_normals[f]
        denom = np.einsum("ij,ij->i", d[hit], n)
        num = np.einsum("ij,ij->i", self.vertices[self.faces[f, 0]] - o[hit], n)
        with np.errstate(divide="ignore", invalid="ignore"):
            t_exact = num / denom
        # Keep Open3D's float32 t where the plane is (numerically) parallel to the ray.
        t[hit] = np.where(np.isfinite(t_exact) & (np.abs(denom) > 1e-9), t_exact, t32[hit])
        return t, face


def _frame(forward: np.ndarray, up: Sequence[float]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Orthonormal (right, true_up, forward) for a look direction; ``up`` need not be exact."""
    f = forward / np.linalg.norm(forward)
    u = np.asarray(up, np.float64)
    if abs(np.dot(u, f)) > 0.999 * np.linalg.norm(u):  # looking along up: pick another
        u = np.array([1.0, 0.0, 0.0]) if abs(f[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    r = np.cross(f, u)
    r /= np.linalg.norm(r)
    return r, np.cross(r, f), f


def view_rays(sensor: Sequence[float], target: Sequence[float], *, fov_deg: float = 40.0,
              width: int = 256, height: int = 256, grid: str = "pinhole",
              up: Sequence[float] = (0.0, 0.0, 1.0)) -> np.ndarray:
    """Unit ray directions (height * width, 3) float64 of a sensor looking at ``target``.

    ``fov_deg`` is the full field of view across the width (the height gets the same step).
    ``grid="pinhole"``: equal steps on an image plane; ``"angular"``: equal steps in azimuth
    and elevation (a scanning laser's grid). Rows run top to bottom, columns left to right.
    """
    s, tg = np.asarray(sensor, np.float64), np.asarray(target, np.float64)
    r, u, f = _frame(tg - s, up)
    half = np.radians(fov_deg) / 2.0
    step = 2.0 * half / max(width - 1, 1)
    cols = (np.arange(width) - (width - 1) / 2.0) * step
    rows = ((height - 1) / 2.0 - np.arange(height)) * step
    a, e = np.meshgrid(cols, rows)  # angles (angular grid) or tangents' angles (pinhole)
    if grid == "pinhole":
        # The pinhole plane at distance 1 spans tan(half) at the edge of the width.
        scale = np.tan(half) / half if half > 0 else 1.0
        x, y = a * scale, e * scale
        d = f[None] + x.reshape(-1, 1) * r[None] + y.reshape(-1, 1) * u[None]
    elif grid == "angular":
        az, el = a.reshape(-1, 1), e.reshape(-1, 1)
        d = np.cos(el) * (np.cos(az) * f[None] + np.sin(az) * r[None]) + np.sin(el) * u[None]
    else:
        raise ValueError(f"grid must be 'pinhole' or 'angular', got {grid!r}")
    return d / np.linalg.norm(d, axis=1, keepdims=True)


def look_at_sensors(n: int, *, centre: Sequence[float] = (0.0, 0.0, 0.0), distance: float = 2.0,
                    elevation_deg: tuple[float, float] = (-15.0, 50.0), ring: bool = False,
                    seed: int = 0) -> np.ndarray:
    """``n`` sensor positions (n, 3) float64 at ``distance`` from ``centre``.

    ``ring=False``: random azimuths; ``ring=True``: evenly spaced azimuths (random start), as
    the views of a turntable or a walk around the object. Elevations are uniform in
    ``elevation_deg`` (degrees above the xy plane).
    """
    rng = np.random.default_rng(seed)
    if ring:
        az = rng.uniform(0, 2 * np.pi) + 2 * np.pi * np.arange(n) / n
    else:
        az = rng.uniform(0, 2 * np.pi, n)
    el = np.radians(rng.uniform(elevation_deg[0], elevation_deg[1], n))
    dirs = np.stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)], axis=1)
    return np.asarray(centre, np.float64)[None] + distance * dirs


def _hits(mesh: MeshScene, origins: np.ndarray, dirs: np.ndarray, noise: RangeNoise,
          max_incidence_deg: float, rng: np.random.Generator, view: np.ndarray) -> Scan:
    """Cast, drop misses, back-facing and grazing hits, add range noise."""
    t, face = mesh.cast(origins, dirs)
    n = mesh.face_normals[np.maximum(face, 0)]
    cos_inc = -np.einsum("ij,ij->i", dirs, n)
    keep = (face >= 0) & np.isfinite(t) & (t > 0) & (cos_inc >= np.cos(np.radians(max_incidence_deg)))
    o, d, t, face, n = origins[keep], dirs[keep], t[keep], face[keep], n[keep]
    clean = o + t[:, None] * d
    offset = rng.standard_normal(len(t)) * noise.sigma(t)
    return Scan(points=clean + offset[:, None] * d, normals=n.copy(), sensors=o.copy(),
                view=np.asarray(view, np.int32)[keep], ranges=t, labels=mesh.face_labels[face],
                clean=clean)


def scan_view(mesh: MeshScene, sensor: Sequence[float], *, target: Sequence[float] | None = None,
              fov_deg: float = 40.0, width: int = 256, height: int = 256, grid: str = "pinhole",
              noise: RangeNoise = RangeNoise(), max_incidence_deg: float = 80.0, seed: int = 0,
              view: int = 0) -> Scan:
    """One range image of ``mesh`` from ``sensor`` (3,) looking at ``target`` (default: the
    mesh's bounding-box centre): the rays of :func:`view_rays`, hits as in the module notes.

    Returns a :class:`Scan` whose ``view`` is ``view`` for every point.
    """
    s = np.asarray(sensor, np.float64)
    tg = mesh.bbox.mean(axis=0) if target is None else np.asarray(target, np.float64)
    dirs = view_rays(s, tg, fov_deg=fov_deg, width=width, height=height, grid=grid)
    origins = np.broadcast_to(s, dirs.shape).copy()
    rng = np.random.default_rng([seed, view])
    return _hits(mesh, origins, dirs, noise, max_incidence_deg, rng, np.full(len(dirs), view))


def _small_rotation(rng: np.random.Generator, std_deg: float) -> np.ndarray:
    """Rotation matrix about a random axis by a Gaussian angle (Rodrigues)."""
    axis = rng.standard_normal(3)
    axis /= np.linalg.norm(axis)
    angle = np.radians(rng.normal(0.0, std_deg))
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(angle) * k + (1 - np.cos(angle)) * (k @ k)


def merged_scan(mesh: MeshScene, sensors: np.ndarray, *, target: Sequence[float] | None = None,
                rotation_std_deg: float = 0.1, translation_std: float = 1e-3, seed: int = 0,
                **view_options) -> tuple[Scan, list[tuple[np.ndarray, np.ndarray]]]:
    """Views from each of ``sensors`` (V, 3), each misregistered, concatenated.

    View ``v`` (points and sensor) is moved by ``p -> R_v (p - c) + c + t_v`` with ``c`` the
    target, ``R_v`` a rotation by ``N(0, rotation_std_deg)`` degrees about a random axis and
    ``t_v ~ N(0, translation_std^2 I)``; ``normals`` and ``clean`` stay those of the true
    surface. ``view_options`` go to :func:`scan_view` (fov_deg, width, height, noise, ...).

    Returns:
        (the merged :class:`Scan` with ``view`` = v, the list of the V (R_v (3,3), t_v (3,))).
    """
    tg = mesh.bbox.mean(axis=0) if target is None else np.asarray(target, np.float64)
    rng = np.random.default_rng([seed, 7919])
    views, poses = [], []
    for v, s in enumerate(np.asarray(sensors, np.float64)):
        sc = scan_view(mesh, s, target=tg, seed=seed, view=v, **view_options)
        rot, shift = _small_rotation(rng, rotation_std_deg), rng.normal(0.0, translation_std, 3)
        move = lambda p: (p - tg) @ rot.T + tg + shift  # noqa: E731
        views.append(dataclasses.replace(sc, points=move(sc.points), sensors=move(sc.sensors)))
        poses.append((rot, shift))
    return Scan.concatenate(views), poses


# --------------------------------------------------------------------------- open surfaces


def height_field(*, size: float = 80.0, cells: int = 200, relief: float = 6.0, hills: int = 12,
                 seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Smooth terrain over ``[0, size]^2``: a sum of ``hills`` random Gaussian bumps and dips
    scaled to a height range of ``relief``, triangulated on a (cells+1)^2 grid.

    Returns:
        (vertices (V, 3) float64, faces (F, 3) int64), faces wound so normals face up (+z).
    """
    rng = np.random.default_rng([seed, 101])
    g = np.linspace(0.0, size, cells + 1)
    x, y = np.meshgrid(g, g, indexing="ij")
    z = np.zeros_like(x)
    for _ in range(hills):
        cx, cy = rng.uniform(-0.1 * size, 1.1 * size, 2)
        w = rng.uniform(0.08, 0.3) * size
        z += rng.uniform(-1.0, 1.0) * np.exp(-((x - cx) ** 2 + (y - cy) ** 2) / (2 * w * w))
    z = (z - z.min()) / max(np.ptp(z), 1e-12) * relief
    vertices = np.stack([x.ravel(), y.ravel(), z.ravel()], axis=1)
    i, j = np.meshgrid(np.arange(cells), np.arange(cells), indexing="ij")
    v00 = (i * (cells + 1) + j).ravel()
    v10, v01, v11 = v00 + cells + 1, v00 + 1, v00 + cells + 2
    # (x, y) grid with x = first index: (v00, v10, v11) runs counter-clockwise seen from +z.
    faces = np.concatenate([np.stack([v00, v10, v11], 1), np.stack([v00, v11, v01], 1)])
    return vertices, faces.astype(np.int64)


def _terrain_height(vertices: np.ndarray, cells: int, size: float, xy: np.ndarray) -> np.ndarray:
    """Bilinear height of a :func:`height_field` grid at (M, 2) positions."""
    zg = vertices[:, 2].reshape(cells + 1, cells + 1)
    u = np.clip(xy / size * cells, 0, cells - 1e-9)
    i, j = u[:, 0].astype(int), u[:, 1].astype(int)
    fx, fy = u[:, 0] - i, u[:, 1] - j
    return ((1 - fx) * (1 - fy) * zg[i, j] + fx * (1 - fy) * zg[i + 1, j]
            + (1 - fx) * fy * zg[i, j + 1] + fx * fy * zg[i + 1, j + 1])


def terrain_with_buildings(*, size: float = 80.0, cells: int = 200, relief: float = 2.5,
                           buildings: int = 10, seed: int = 0
                           ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Gentle terrain (:func:`height_field`) with ``buildings`` non-overlapping boxes: random
    footprints of 6-16 m, yaw and 4-14 m height above the highest ground under them. Each box is
    a flat roof and four walls reaching 1 m below the lowest ground under it (no floor: it is
    never seen).

    Returns:
        (vertices (V, 3) float64, faces (F, 3) int64, face labels (F,) int8 of :data:`GROUND`,
        :data:`ROOF`, :data:`WALL`); ground and roofs face up, walls outward.
    """
    verts, faces = height_field(size=size, cells=cells, relief=relief, hills=8, seed=seed)
    labels = [np.full(len(faces), GROUND, np.int8)]
    all_v, all_f, n_v = [verts], [faces], len(verts)
    rng = np.random.default_rng([seed, 202])
    placed: list[tuple[np.ndarray, float]] = []
    tries = 0
    while len(placed) < buildings and tries < 200 * buildings:
        tries += 1
        half = rng.uniform(3.0, 8.0, 2)
        centre = rng.uniform(0.15 * size, 0.85 * size, 2)
        radius = float(np.linalg.norm(half))
        if any(np.linalg.norm(centre - c) < radius + r + 2.0 for c, r in placed):
            continue
        placed.append((centre, radius))
        yaw = rng.uniform(0, np.pi / 2)
        rot = np.array([[np.cos(yaw), -np.sin(yaw)], [np.sin(yaw), np.cos(yaw)]])
        corners = centre + (np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]]) * half) @ rot.T  # CCW
        fine = centre + (np.stack(np.meshgrid(np.linspace(-1, 1, 9), np.linspace(-1, 1, 9)), -1)
                         .reshape(-1, 2) * half) @ rot.T
        ground = _terrain_height(verts, cells, size, fine)
        z_low, z_roof = ground.min() - 1.0, ground.max() + rng.uniform(4.0, 14.0)
        bv = np.concatenate([np.c_[corners, np.full(4, z_low)], np.c_[corners, np.full(4, z_roof)]])
        roof = [[4, 5, 6], [4, 6, 7]]
        walls = []
        for a in range(4):  # bottom a, b and top a+4, b+4, CCW seen from outside
            b = (a + 1) % 4
            walls += [[a, b, b + 4], [a, b + 4, a + 4]]
        all_v.append(bv)
        all_f.append(np.array(roof + walls, np.int64) + n_v)
        labels.append(np.array([ROOF] * 2 + [WALL] * 8, np.int8))
        n_v += len(bv)
    return np.concatenate(all_v), np.concatenate(all_f), np.concatenate(labels)


def wooded_terrain(*, size: float = 80.0, cells: int = 200, relief: float = 4.0, trees: int = 200,
                   leaf_size: float = 0.5, leaves_per_m3: float = 10.0, seed: int = 0
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Terrain (:func:`height_field`) under ``trees`` crowns, as aerial LiDAR sees a wood: each
    crown an ellipsoid (radius 2-5 m, 0.6 of it tall, its centre 8-20 m above the ground) filled
    with random leaves, small triangles (about ``leaf_size`` across) facing up at any tilt up to
    80 degrees, so that a pulse may pass between them and return from leaves further down or
    from the ground. Crowns may reach over the square's edges (a tile cut from a larger wood).

    Returns:
        (vertices (V, 3) float64, faces (F, 3) int64, face labels (F,) int8 of :data:`GROUND`
        and :data:`LEAF`); the ground faces up.
    """
    verts, faces = height_field(size=size, cells=cells, relief=relief, hills=10, seed=seed)
    rng = np.random.default_rng([seed, 404])
    centres = rng.uniform(-0.05 * size, 1.05 * size, (trees, 2))
    radius = rng.uniform(2.0, 5.0, trees)
    lift = rng.uniform(8.0, 20.0, trees)
    ground = _terrain_height(verts, cells, size, np.clip(centres, 0, size))
    leaf_v, leaf_f = [], []
    n_v = len(verts)
    for c, r, h, g in zip(centres, radius, lift, ground):
        count = int(leaves_per_m3 * 4.0 / 3.0 * np.pi * r ** 3 * 0.6)
        u = rng.standard_normal((count, 3))
        u *= (rng.uniform(0, 1, (count, 1)) ** (1 / 3)) / np.linalg.norm(u, axis=1, keepdims=True)
        at = np.c_[c[0] + r * u[:, 0], c[1] + r * u[:, 1], g + h + 0.6 * r * u[:, 2]]
        # A leaf: an equilateral triangle about its centre, its normal tilted from +z by up to
        # 80 degrees, wound counter-clockwise seen from its upper side.
        tilt = np.radians(rng.uniform(0, 80, count))
        az = rng.uniform(0, 2 * np.pi, count)
        nrm = np.c_[np.sin(tilt) * np.cos(az), np.sin(tilt) * np.sin(az), np.cos(tilt)]
        e1 = np.cross(nrm, [1.0, 0.0, 0.0])
        e1 /= np.linalg.norm(e1, axis=1, keepdims=True)
        e2 = np.cross(nrm, e1)
        spin = rng.uniform(0, 2 * np.pi, count)[:, None]
        a = np.cos(spin) * e1 + np.sin(spin) * e2
        b = np.cross(nrm, a)
        corners = [at + leaf_size / np.sqrt(3) * (np.cos(k) * a + np.sin(k) * b)
                   for k in (0.0, 2 * np.pi / 3, 4 * np.pi / 3)]
        leaf_v.append(np.stack(corners, axis=1).reshape(-1, 3))
        leaf_f.append(n_v + np.arange(3 * count).reshape(-1, 3))
        n_v += 3 * count
    labels = np.concatenate([np.full(len(faces), GROUND, np.int8),
                             np.full(sum(len(f) for f in leaf_f), LEAF, np.int8)])
    return (np.concatenate([verts, *leaf_v]), np.concatenate([faces, *leaf_f]).astype(np.int64),
            labels)


def flight_lines(*, size: float = 80.0, lines: int = 3, altitude: float = 120.0, margin: float = 5.0,
                 ground: float = 0.0) -> np.ndarray:
    """Parallel flight lines along +y over ``[0, size]^2``: (lines, 2, 3) float64 start and
    end points at height ``ground + altitude``, evenly spread across x."""
    xs = (np.arange(lines) + 0.5) * size / lines
    z = ground + altitude
    return np.array([[[x, -margin, z], [x, size + margin, z]] for x in xs], np.float64)


def aerial_scan(mesh: MeshScene, lines: np.ndarray, *, spacing: float = 0.5, fan: int = 100,
                half_angle_deg: float = 18.0, noise: RangeNoise = RangeNoise(0.02, 1e-4),
                max_incidence_deg: float = 85.0, returns: int = 1, return_gap: float = 1.5,
                seed: int = 0) -> Scan:
    """Airborne LiDAR over ``mesh``: along each line of ``lines`` (L, 2, 3) the sensor fires,
    every ``spacing`` units along the track, a fan of ``fan`` rays across the track from
    ``-half_angle_deg`` to ``+half_angle_deg`` off nadir. Each point's sensor is the position it
    was fired from; ``view`` is the line index. Noise defaults: 2 cm + 1e-4 x range (metres).
    ``returns`` > 1: a pulse that hits goes on from ``return_gap`` beyond the hit (a discrete-
    return scanner's dead zone) for up to that many returns in all (through foliage); the
    returns of one pulse follow its first.
    """
    rng = np.random.default_rng([seed, 303])
    ang = np.radians(np.linspace(-half_angle_deg, half_angle_deg, fan))
    origins, dirs, view = [], [], []
    for li, (a, b) in enumerate(np.asarray(lines, np.float64)):
        track = b - a
        length = float(np.linalg.norm(track))
        along = track / length
        across = np.cross(along, [0.0, 0.0, 1.0])
        across /= np.linalg.norm(across)
        pos = a[None] + np.arange(0.0, length + 1e-9, spacing)[:, None] * along[None]
        d = np.cos(ang)[:, None] * np.array([0.0, 0.0, -1.0]) + np.sin(ang)[:, None] * across
        origins.append(np.repeat(pos, fan, axis=0))
        dirs.append(np.tile(d, (len(pos), 1)))
        view.append(np.full(len(pos) * fan, li))
    o, d, v = np.concatenate(origins), np.concatenate(dirs), np.concatenate(view)
    if returns <= 1:  # first returns as every other scan casts them (their clouds' bits kept)
        return _hits(mesh, o, d, noise, max_incidence_deg, rng, v)
    pulses, nth, clean, faces = [], [], [], []
    start, pulse = o, np.arange(len(o))
    for r in range(returns):
        t, face = mesh.cast(start, d[pulse])
        hit = (face >= 0) & np.isfinite(t) & (t > 0)
        at = start[hit] + t[hit, None] * d[pulse[hit]]
        n = mesh.face_normals[face[hit]]
        seen = -np.einsum("ij,ij->i", d[pulse[hit]], n) >= np.cos(np.radians(max_incidence_deg))
        pulses.append(pulse[hit][seen])
        nth.append(np.full(int(seen.sum()), r))
        clean.append(at[seen])
        faces.append(face[hit][seen])
        start, pulse = at + return_gap * d[pulse[hit]], pulse[hit]
        if len(pulse) == 0:
            break
    pulse, nth = np.concatenate(pulses), np.concatenate(nth)
    order = np.lexsort((nth, pulse))  # by pulse, then return
    pulse, clean, face = pulse[order], np.concatenate(clean)[order], np.concatenate(faces)[order]
    ranges = np.linalg.norm(clean - o[pulse], axis=1)
    offset = rng.standard_normal(len(pulse)) * noise.sigma(ranges)
    return Scan(points=clean + offset[:, None] * d[pulse], normals=mesh.face_normals[face].copy(),
                sensors=o[pulse].copy(), view=v[pulse].astype(np.int32), ranges=ranges,
                labels=mesh.face_labels[face], clean=clean)
