"""Procedural CAD-like test shapes with exact, analytic outward normals.

Every sampler has the signature ``sample(n, rng) -> (points, normals)`` with
``points`` ``(n, 3)`` float64 and ``normals`` ``(n, 3)`` float64 unit vectors,
and draws ``n`` i.i.d. points *uniformly by surface area*:

* surfaces made of several analytic pieces pick a piece with probability
  proportional to its exact area, then sample within the piece;
* pieces whose natural parametrisation is not area-preserving use an exact
  inverse CDF (disks, cones, frusta) or rejection sampling (torus, height
  field, star cap, box union).

Normals point out of the solid for closed shapes. For the open height-field
sheet they point to its ``+z`` side (the convention for an open surface).

:data:`PROCEDURAL_SHAPES` maps a name to a :class:`ProceduralShape` that
bundles the sampler with ``closed``, an exact bounding box, and an
``implicit`` function (negative inside, zero on the surface, gradient along
the outward normal; a signed distance where that is simple) used by tests.

:func:`sample_triangle_mesh` is the area-uniform sampler for triangle meshes
(normal = the triangle's face normal), shared with :mod:`nglo_rt.bench.datasets`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

__all__ = [
    "ProceduralShape",
    "PROCEDURAL_SHAPES",
    "sample_triangle_mesh",
    "sphere",
    "capped_cylinder",
    "cone",
    "donut",
    "icosahedron",
    "rounded_box",
    "box_union",
    "star_prism",
    "pipe",
    "wavy_sheet",
]

Sampler = Callable[[int, np.random.Generator], tuple[np.ndarray, np.ndarray]]
TWO_PI = 2.0 * np.pi


# --------------------------------------------------------------------------- helpers


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def _mixture(samplers: list[Sampler], areas: np.ndarray, n: int, rng: np.random.Generator):
    """Sample n i.i.d. points from pieces chosen with probability ~ area.

    Counts per piece are multinomial; the final shuffle makes the output
    order exchangeable, so any prefix is itself an area-uniform sample.
    """
    areas = np.asarray(areas, dtype=np.float64)
    counts = rng.multinomial(n, areas / areas.sum())
    pts, nrm = [np.zeros((0, 3))], [np.zeros((0, 3))]
    for sampler, c in zip(samplers, counts):
        if c:
            p, q = sampler(int(c), rng)
            pts.append(p)
            nrm.append(q)
    perm = rng.permutation(n)
    return np.concatenate(pts)[perm], np.concatenate(nrm)[perm]


def _rejection(propose: Callable[[int, np.random.Generator], tuple], n: int,
               rng: np.random.Generator, acceptance_guess: float = 0.5):
    """Keep calling ``propose(m, rng) -> (points, normals, accepted_mask)``
    until n proposals are accepted; the first n accepted are returned (i.i.d.)."""
    pts, nrm, have = [np.zeros((0, 3))], [np.zeros((0, 3))], 0
    while have < n:
        m = int((n - have) / acceptance_guess * 1.1) + 64
        p, q, ok = propose(m, rng)
        pts.append(p[ok])
        nrm.append(q[ok])
        have += int(ok.sum())
    return np.concatenate(pts)[:n], np.concatenate(nrm)[:n]


def _seg_dist_2d(q: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Distance from points q (M,2) to the segment a-b."""
    ab = b - a
    t = np.clip(((q - a) @ ab) / (ab @ ab), 0.0, 1.0)
    return np.linalg.norm(q - (a + t[:, None] * ab), axis=1)


def _point_in_polygon(q: np.ndarray, poly: np.ndarray) -> np.ndarray:
    """Even-odd rule: is each point of q (M,2) inside the closed polygon (K,2)?"""
    inside = np.zeros(len(q), dtype=bool)
    x, y = q[:, 0], q[:, 1]
    for a, b in zip(poly, np.roll(poly, -1, axis=0)):
        crosses = (a[1] > y) != (b[1] > y)
        with np.errstate(divide="ignore", invalid="ignore"):
            x_at = a[0] + (y - a[1]) * (b[0] - a[0]) / (b[1] - a[1])
        inside ^= crosses & (x < x_at)
    return inside


def _box_sdf(p: np.ndarray, center: np.ndarray, half: np.ndarray) -> np.ndarray:
    """Exact signed distance to an axis-aligned box."""
    d = np.abs(p - center) - half
    outside = np.linalg.norm(np.maximum(d, 0.0), axis=1)
    return outside + np.minimum(d.max(axis=1), 0.0)


# --------------------------------------------------------------------------- meshes


def sample_triangle_mesh(vertices: np.ndarray, faces: np.ndarray, n: int,
                         rng: np.random.Generator, return_face_index: bool = False):
    """Area-uniform sample of a triangle mesh.

    Args:
        vertices: (V,3) float; faces: (F,3) int, counter-clockwise seen from
            outside (then the face normal points outward).
    Returns:
        points (n,3) float64, normals (n,3) float64 unit face normals, and,
        if ``return_face_index``, the (n,) int64 index of each point's face.
    """
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    a, b, c = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    cross = np.cross(b - a, c - a)
    dbl_area = np.linalg.norm(cross, axis=1)
    if not dbl_area.sum() > 0:
        raise ValueError("mesh has zero total area")
    fi = rng.choice(len(f), size=n, p=dbl_area / dbl_area.sum())
    u, w = rng.random(n), rng.random(n)
    # Fold the unit square onto the triangle u+w<=1 (keeps the density uniform).
    fold = u + w > 1.0
    u[fold], w[fold] = 1.0 - u[fold], 1.0 - w[fold]
    pts = a[fi] + u[:, None] * (b[fi] - a[fi]) + w[:, None] * (c[fi] - a[fi])
    # Zero-area faces have probability zero, so this never divides by zero.
    nrm = cross[fi] / dbl_area[fi, None]
    return (pts, nrm, fi.astype(np.int64)) if return_face_index else (pts, nrm)


# --------------------------------------------------------------------------- sphere


def sphere(n: int, rng: np.random.Generator, radius: float = 1.0):
    """Sphere of the given radius at the origin (isotropic Gaussian directions)."""
    d = _unit(rng.standard_normal((n, 3)))
    return radius * d, d


# --------------------------------------------------------------------------- solids of revolution


class _Revolved:
    """Closed solid made by revolving a polygon in the (rho, z) half-plane
    about the z axis. Profile vertices are listed counter-clockwise in the
    (rho, z) plane so the 2-D outward normal of edge (d_rho, d_z) is
    (d_z, -d_rho). Edges lying on the axis (rho = 0 at both ends) are not
    surface and are skipped."""

    def __init__(self, profile):
        self.profile = np.asarray(profile, dtype=np.float64)
        a = self.profile
        b = np.roll(a, -1, axis=0)
        keep = ~((a[:, 0] == 0.0) & (b[:, 0] == 0.0))
        self.a, self.b = a[keep], b[keep]
        length = np.linalg.norm(self.b - self.a, axis=1)
        # A band of slant length L between radii r1, r2 has area pi (r1 + r2) L.
        self.areas = np.pi * (self.a[:, 0] + self.b[:, 0]) * length
        d = (self.b - self.a) / length[:, None]
        self.n2 = np.stack([d[:, 1], -d[:, 0]], axis=1)

    def sample(self, n: int, rng: np.random.Generator):
        k = rng.choice(len(self.a), size=n, p=self.areas / self.areas.sum())
        r1, r2 = self.a[k, 0], self.b[k, 0]
        u = rng.random(n)
        # Inverse CDF of the density ~ r1 + (r2 - r1) s on s in [0, 1],
        # written in the cancellation-free form (s = sqrt(u) when r1 = 0).
        den = r1 + np.sqrt(r1 * r1 + (r2 * r2 - r1 * r1) * u)
        s = np.divide(u * (r1 + r2), den, out=np.zeros(n), where=den > 0)
        rz = self.a[k] + s[:, None] * (self.b[k] - self.a[k])
        theta = rng.uniform(0.0, TWO_PI, n)
        c, si = np.cos(theta), np.sin(theta)
        pts = np.stack([rz[:, 0] * c, rz[:, 0] * si, rz[:, 1]], axis=1)
        nr = self.n2[k]
        nrm = np.stack([nr[:, 0] * c, nr[:, 0] * si, nr[:, 1]], axis=1)
        return pts, nrm

    def implicit(self, p: np.ndarray) -> np.ndarray:
        """Exact signed distance (via the 2-D profile distance)."""
        q = np.stack([np.hypot(p[:, 0], p[:, 1]), p[:, 2]], axis=1)
        d = np.min([_seg_dist_2d(q, a, b) for a, b in zip(self.a, self.b)], axis=0)
        return np.where(_point_in_polygon(q, self.profile), -d, d)

    def bbox(self) -> np.ndarray:
        r = self.profile[:, 0].max()
        z = self.profile[:, 1]
        return np.array([[-r, -r, z.min()], [r, r, z.max()]])


_CYLINDER = _Revolved([(0.0, -1.0), (0.55, -1.0), (0.55, 1.0), (0.0, 1.0)])
_CONE = _Revolved([(0.0, -0.6), (0.9, -0.6), (0.0, 0.9)])
# Hollow column; the inner wall's profile edge runs downward, so its normal
# points toward the axis, i.e. into the hole.
_PIPE = _Revolved([(0.6, -0.7), (1.0, -0.7), (1.0, 0.7), (0.6, 0.7)])


def capped_cylinder(n: int, rng: np.random.Generator):
    """Cylinder of radius 0.55 along z in [-1, 1] with flat caps (sharp rims)."""
    return _CYLINDER.sample(n, rng)


def cone(n: int, rng: np.random.Generator):
    """Cone with base radius 0.9 at z = -0.6 (capped) and apex at z = 0.9."""
    return _CONE.sample(n, rng)


def pipe(n: int, rng: np.random.Generator):
    """Hollow tube: outer radius 1, inner radius 0.6, z in [-0.7, 0.7];
    outer wall, inner wall (normals into the hole) and two annular caps."""
    return _PIPE.sample(n, rng)


# --------------------------------------------------------------------------- torus

_TORUS_R, _TORUS_r = 1.0, 0.4


def donut(n: int, rng: np.random.Generator):
    """Ring torus about z (major radius 1, minor radius 0.4).

    The area element is r (R + r cos v) du dv, so the tube angle v is drawn
    by rejection with acceptance (R + r cos v) / (R + r).
    """
    R, r = _TORUS_R, _TORUS_r

    def propose(m, rng):
        u = rng.uniform(0.0, TWO_PI, m)
        v = rng.uniform(0.0, TWO_PI, m)
        ok = rng.random(m) * (R + r) < R + r * np.cos(v)
        nrm = np.stack([np.cos(v) * np.cos(u), np.cos(v) * np.sin(u), np.sin(v)], axis=1)
        pts = np.stack([R * np.cos(u), R * np.sin(u), np.zeros(m)], axis=1) + r * nrm
        return pts, nrm, ok

    return _rejection(propose, n, rng, acceptance_guess=R / (R + r))


def _donut_sdf(p: np.ndarray) -> np.ndarray:
    return np.hypot(np.hypot(p[:, 0], p[:, 1]) - _TORUS_R, p[:, 2]) - _TORUS_r


# --------------------------------------------------------------------------- icosahedron


def _make_icosahedron() -> tuple[np.ndarray, np.ndarray]:
    """Vertices (12,3) and outward-wound faces (20,3) of a regular icosahedron."""
    phi = (1.0 + np.sqrt(5.0)) / 2.0
    base = [(0.0, s1, s2 * phi) for s1 in (-1, 1) for s2 in (-1, 1)]
    verts = np.array([np.roll(v, k) for k in range(3) for v in base], dtype=np.float64)
    # Edges have length 2 in these coordinates; faces are the mutually adjacent triples.
    d = np.linalg.norm(verts[:, None] - verts[None], axis=2)
    adj = np.isclose(d, 2.0)
    faces = []
    for i in range(12):
        for j in range(i + 1, 12):
            for k in range(j + 1, 12):
                if adj[i, j] and adj[j, k] and adj[i, k]:
                    a, b, c = verts[i], verts[j], verts[k]
                    # Wind counter-clockwise seen from outside (convex, centred at 0).
                    faces.append((i, j, k) if np.cross(b - a, c - a) @ a > 0 else (i, k, j))
    verts /= np.linalg.norm(verts[0])  # circumradius 1
    return verts, np.array(faces, dtype=np.int64)


_ICO_V, _ICO_F = _make_icosahedron()
_ICO_N = _unit(np.cross(_ICO_V[_ICO_F[:, 1]] - _ICO_V[_ICO_F[:, 0]],
                        _ICO_V[_ICO_F[:, 2]] - _ICO_V[_ICO_F[:, 0]]))
_ICO_D = np.einsum("ij,ij->i", _ICO_N, _ICO_V[_ICO_F[:, 0]])


def icosahedron(n: int, rng: np.random.Generator):
    """Regular icosahedron with circumradius 1 (20 flat faces, sharp edges)."""
    return sample_triangle_mesh(_ICO_V, _ICO_F, n, rng)


def _ico_implicit(p: np.ndarray) -> np.ndarray:
    # Max of the face-plane distances: zero on the surface, gradient = face normal.
    return (p @ _ICO_N.T - _ICO_D).max(axis=1)


# --------------------------------------------------------------------------- rounded box

_RB_HALF = np.array([1.0, 0.7, 0.45])
_RB_RADIUS = 0.2
_RB_CORE = _RB_HALF - _RB_RADIUS  # the rounded box is the core box offset by the radius


def rounded_box(n: int, rng: np.random.Generator):
    """Box with half extents (1, 0.7, 0.45) whose edges and corners are
    rounded with radius 0.2 (flat faces, quarter-cylinders, sphere octants:
    smooth G1 transitions everywhere)."""
    b, rho = _RB_CORE, _RB_RADIUS
    samplers, areas = [], []
    for axis in range(3):
        i, j = [k for k in range(3) if k != axis]

        def faces(m, rng, axis=axis, i=i, j=j):
            # Two opposite flat faces perpendicular to `axis`.
            side = rng.choice([-1.0, 1.0], size=m)
            p = np.empty((m, 3))
            p[:, i] = rng.uniform(-b[i], b[i], m)
            p[:, j] = rng.uniform(-b[j], b[j], m)
            p[:, axis] = side * (b[axis] + rho)
            nrm = np.zeros((m, 3))
            nrm[:, axis] = side
            return p, nrm

        def edges(m, rng, axis=axis, i=i, j=j):
            # The four quarter-cylinders parallel to `axis` form one full
            # cylinder once each quadrant of the angle is moved to its edge.
            t = rng.uniform(0.0, TWO_PI, m)
            d = np.zeros((m, 3))
            d[:, i], d[:, j] = np.cos(t), np.sin(t)
            p = np.sign(d) * b + rho * d
            p[:, axis] = rng.uniform(-b[axis], b[axis], m)
            return p, d

        samplers += [faces, edges]
        areas += [2 * (2 * b[i]) * (2 * b[j]), TWO_PI * rho * 2 * b[axis]]

    def corners(m, rng):
        # Likewise the eight octants form one full sphere.
        d = _unit(rng.standard_normal((m, 3)))
        return np.sign(d) * b + rho * d, d

    samplers.append(corners)
    areas.append(4 * np.pi * rho**2)
    return _mixture(samplers, np.array(areas), n, rng)


def _rounded_box_sdf(p: np.ndarray) -> np.ndarray:
    return _box_sdf(p, np.zeros(3), _RB_CORE) - _RB_RADIUS


# --------------------------------------------------------------------------- union of boxes

# (lo, hi) corners. No two boxes share a face plane, so the union boundary is
# sampled without double-counted coplanar overlaps.
_BOXES = np.array([
    [[-1.00, -0.35, -0.25], [1.00, 0.35, 0.25]],   # long bar along x
    [[-0.30, -0.90, -0.40], [0.30, 0.90, 0.15]],   # cross bar along y
    [[0.20, -0.60, -0.10], [0.80, 0.10, 0.70]],    # tower
    [[-0.85, -0.20, -0.55], [-0.45, 0.55, 0.05]],  # block hanging below
])


def box_union(n: int, rng: np.random.Generator):
    """Outer boundary of the union of four overlapping axis-aligned boxes.

    Proposals are area-uniform over all 24 box faces; those strictly inside
    another box are rejected, which leaves the union's boundary (with convex
    and concave sharp edges) uniformly covered.
    """
    lo, hi = _BOXES[:, 0], _BOXES[:, 1]
    ext = hi - lo
    face_box = np.repeat(np.arange(len(_BOXES)), 6)
    face_axis = np.tile(np.repeat(np.arange(3), 2), len(_BOXES))
    face_side = np.tile([0, 1, 0, 1, 0, 1], len(_BOXES))  # 0: lo face, 1: hi face
    face_area = np.prod(ext[face_box], axis=1) / ext[face_box, face_axis]
    p_face = face_area / face_area.sum()

    def propose(m, rng):
        f = rng.choice(len(face_box), size=m, p=p_face)
        bi, ax, side = face_box[f], face_axis[f], face_side[f]
        pts = lo[bi] + rng.random((m, 3)) * ext[bi]
        rows = np.arange(m)
        pts[rows, ax] = np.where(side == 1, hi[bi, ax], lo[bi, ax])
        nrm = np.zeros((m, 3))
        nrm[rows, ax] = np.where(side == 1, 1.0, -1.0)
        # A face point lies exactly on its own box's boundary, so the strict
        # test only fires for the other boxes.
        strictly_in = ((pts[:, None, :] > lo[None]) & (pts[:, None, :] < hi[None])).all(axis=2)
        return pts, nrm, ~strictly_in.any(axis=1)

    return _rejection(propose, n, rng, acceptance_guess=0.6)


def _box_union_implicit(p: np.ndarray) -> np.ndarray:
    centers, halves = _BOXES.mean(axis=1), (_BOXES[:, 1] - _BOXES[:, 0]) / 2
    return np.min([_box_sdf(p, c, h) for c, h in zip(centers, halves)], axis=0)


# --------------------------------------------------------------------------- star prism


class _RoundedPolygon:
    """A counter-clockwise polygon whose corners may be rounded by circular
    fillets tangent to both adjacent edges (radius 0 keeps a sharp corner).

    The outline is stored as straight segments and circular arcs; arcs at
    convex corners bulge outward (centre inside), at concave corners inward.
    """

    def __init__(self, corners: np.ndarray, radii: np.ndarray):
        self.corners = np.asarray(corners, dtype=np.float64)
        k = len(self.corners)
        prev = np.roll(self.corners, 1, axis=0)
        nxt = np.roll(self.corners, -1, axis=0)
        t_in, t_out = self.corners.copy(), self.corners.copy()
        self.arcs = []  # (corner index, centre, radius, start angle, signed sweep)
        for i in range(k):
            rho = float(radii[i])
            if rho <= 0:
                continue
            v = self.corners[i]
            u, w = _unit(prev[i] - v), _unit(nxt[i] - v)
            theta = np.arccos(np.clip(u @ w, -1.0, 1.0))  # angle between the edges
            t = rho / np.tan(theta / 2)
            if t >= 0.5 * min(np.linalg.norm(prev[i] - v), np.linalg.norm(nxt[i] - v)):
                raise ValueError("fillet radius too large for the adjacent edges")
            t_in[i], t_out[i] = v + t * u, v + t * w
            centre = v + rho / np.sin(theta / 2) * _unit(u + w)
            e1, e2 = v - prev[i], nxt[i] - v
            turn = e1[0] * e2[1] - e1[1] * e2[0]  # > 0: convex (left turn)
            sweep = (np.pi - theta) * (1.0 if turn > 0 else -1.0)
            a0 = np.arctan2(*(t_in[i] - centre)[::-1])
            self.arcs.append((i, centre, rho, a0, sweep))
        self.t_in, self.t_out = t_in, t_out
        # Straight pieces run from one corner's exit tangent point to the next's entry.
        self.seg_a, self.seg_b = t_out, np.roll(t_in, -1, axis=0)
        seg_len = np.linalg.norm(self.seg_b - self.seg_a, axis=1)
        d = (self.seg_b - self.seg_a) / seg_len[:, None]
        self.seg_n = np.stack([d[:, 1], -d[:, 0]], axis=1)
        arc_len = np.array([rho * abs(sw) for _, _, rho, _, sw in self.arcs])
        self.piece_len = np.concatenate([seg_len, arc_len])
        self.area = self._area()
        dense = self.outline(4000)
        self.lo, self.hi = dense.min(axis=0), dense.max(axis=0)

    def _area(self) -> float:
        """Exact enclosed area by Green's theorem over segments and arcs."""
        a, b = self.seg_a, self.seg_b
        total = 0.5 * np.sum(a[:, 0] * b[:, 1] - b[:, 0] * a[:, 1])
        for _, c, rho, a0, sw in self.arcs:
            a1 = a0 + sw
            total += 0.5 * (c[0] * rho * (np.sin(a1) - np.sin(a0))
                            - c[1] * rho * (np.cos(a1) - np.cos(a0)) + rho * rho * sw)
        return float(total)

    def outline(self, per_arc: int) -> np.ndarray:
        """Dense points on the outline (for the bounding box)."""
        pts = [self.seg_a, self.seg_b]
        for _, c, rho, a0, sw in self.arcs:
            ang = a0 + sw * np.linspace(0.0, 1.0, per_arc)
            pts.append(c + rho * np.stack([np.cos(ang), np.sin(ang)], axis=1))
        return np.concatenate(pts)

    def sample_boundary(self, m: int, rng: np.random.Generator):
        """Arc-length-uniform points on the outline with 2-D outward normals."""
        piece = rng.choice(len(self.piece_len), size=m, p=self.piece_len / self.piece_len.sum())
        s = rng.random(m)
        pts, nrm = np.empty((m, 2)), np.empty((m, 2))
        nseg = len(self.seg_a)
        on_seg = piece < nseg
        k = piece[on_seg]
        pts[on_seg] = self.seg_a[k] + s[on_seg, None] * (self.seg_b[k] - self.seg_a[k])
        nrm[on_seg] = self.seg_n[k]
        for j, (_, c, rho, a0, sw) in enumerate(self.arcs):
            sel = piece == nseg + j
            ang = a0 + sw * s[sel]
            radial = np.stack([np.cos(ang), np.sin(ang)], axis=1)
            pts[sel] = c + rho * radial
            nrm[sel] = np.sign(sw) * radial  # concave fillet: normal toward its centre
        return pts, nrm

    def contains(self, q: np.ndarray) -> np.ndarray:
        """Inside test: the sharp polygon, corrected in each fillet's corner
        region (triangle corner/tangent/tangent minus the fillet disk)."""
        inside = _point_in_polygon(q, self.corners)
        for i, c, rho, _, sw in self.arcs:
            tri = np.array([self.corners[i], self.t_in[i], self.t_out[i]])
            corner = _point_in_polygon(q, tri) & (np.linalg.norm(q - c, axis=1) > rho)
            inside = inside & ~corner if sw > 0 else inside | corner
        return inside

    def sdf(self, q: np.ndarray) -> np.ndarray:
        """Exact 2-D signed distance to the outline."""
        d = [_seg_dist_2d(q, a, b) for a, b in zip(self.seg_a, self.seg_b)]
        for i, c, rho, a0, sw in self.arcs:
            rel = q - c
            ang = np.arctan2(rel[:, 1], rel[:, 0])
            # Angle travelled from the arc's start in its own sweep direction.
            along = np.mod((ang - a0) * np.sign(sw), TWO_PI)
            on_arc = along <= abs(sw)
            ends = np.minimum(np.linalg.norm(q - self.t_in[i], axis=1),
                              np.linalg.norm(q - self.t_out[i], axis=1))
            d.append(np.where(on_arc, np.abs(np.linalg.norm(rel, axis=1) - rho), ends))
        dist = np.min(d, axis=0)
        return np.where(self.contains(q), -dist, dist)


def _make_star() -> _RoundedPolygon:
    tips, r_out, r_in = 6, 1.0, 0.5
    ang = np.pi / 2 + np.arange(2 * tips) * np.pi / tips
    rad = np.where(np.arange(2 * tips) % 2 == 0, r_out, r_in)
    corners = np.stack([rad * np.cos(ang), rad * np.sin(ang)], axis=1)
    # Tips alternate sharp / rounded (0.12); inner corners alternate rounded (0.1) / sharp.
    radii = np.zeros(2 * tips)
    radii[2::4] = 0.12
    radii[1::4] = 0.10
    return _RoundedPolygon(corners, radii)


_STAR = _make_star()
_STAR_HALF_H = 0.3


def star_prism(n: int, rng: np.random.Generator):
    """Six-pointed star extruded along z in [-0.3, 0.3] with flat caps.

    Tips alternate sharp and rounded (fillet radius 0.12); inner (concave)
    corners alternate rounded (0.1) and sharp; the cap rims are sharp. So the
    shape has convex and concave sharp edges and smooth G1 blends.
    """
    h = _STAR_HALF_H
    star = _STAR

    def wall(m, rng):
        q, n2 = star.sample_boundary(m, rng)
        z = rng.uniform(-h, h, m)
        return np.column_stack([q, z]), np.column_stack([n2, np.zeros(m)])

    def caps(m, rng):
        def propose(k, rng):
            q = star.lo + rng.random((k, 2)) * (star.hi - star.lo)
            side = rng.choice([-1.0, 1.0], size=k)
            pts = np.column_stack([q, side * h])
            nrm = np.column_stack([np.zeros((k, 2)), side])
            return pts, nrm, star.contains(q)

        box_area = np.prod(star.hi - star.lo)
        return _rejection(propose, m, rng, acceptance_guess=star.area / box_area)

    wall_area = star.piece_len.sum() * 2 * h
    return _mixture([wall, caps], np.array([wall_area, 2 * star.area]), n, rng)


def _star_sdf(p: np.ndarray) -> np.ndarray:
    # Exact extrusion of the 2-D signed distance.
    w = np.stack([_STAR.sdf(p[:, :2]), np.abs(p[:, 2]) - _STAR_HALF_H], axis=1)
    return np.minimum(w.max(axis=1), 0.0) + np.linalg.norm(np.maximum(w, 0.0), axis=1)


# --------------------------------------------------------------------------- open wavy sheet

_SHEET_A, _SHEET_B = 0.18, 0.08


def _sheet_height(x, y):
    return _SHEET_A * np.sin(2.5 * x) * np.cos(2.0 * y) + _SHEET_B * np.sin(4.0 * x + 3.0 * y)


def _sheet_grad(x, y):
    wave = np.cos(4.0 * x + 3.0 * y)
    fx = 2.5 * _SHEET_A * np.cos(2.5 * x) * np.cos(2.0 * y) + 4.0 * _SHEET_B * wave
    fy = -2.0 * _SHEET_A * np.sin(2.5 * x) * np.sin(2.0 * y) + 3.0 * _SHEET_B * wave
    return fx, fy


# Upper bound of the area element sqrt(1 + fx^2 + fy^2) from the triangle inequality.
_SHEET_JMAX = np.sqrt(
    1.0 + (2.5 * _SHEET_A + 4.0 * _SHEET_B) ** 2 + (2.0 * _SHEET_A + 3.0 * _SHEET_B) ** 2
)


def wavy_sheet(n: int, rng: np.random.Generator):
    """Open height field z = f(x, y) over [-1, 1]^2 (a surface with boundary).

    (x, y) is drawn uniformly and accepted with probability
    sqrt(1 + |grad f|^2) / J_max, which makes the points area-uniform.
    Normals point to the +z side: (-f_x, -f_y, 1) normalised.
    """

    def propose(m, rng):
        x, y = rng.uniform(-1.0, 1.0, m), rng.uniform(-1.0, 1.0, m)
        fx, fy = _sheet_grad(x, y)
        jac = np.sqrt(1.0 + fx * fx + fy * fy)
        ok = rng.random(m) * _SHEET_JMAX < jac
        pts = np.stack([x, y, _sheet_height(x, y)], axis=1)
        nrm = np.stack([-fx, -fy, np.ones(m)], axis=1) / jac[:, None]
        return pts, nrm, ok

    return _rejection(propose, n, rng, acceptance_guess=0.7)


def _sheet_implicit(p: np.ndarray) -> np.ndarray:
    # Not a distance, but zero on the sheet with gradient along (-fx, -fy, 1).
    return p[:, 2] - _sheet_height(p[:, 0], p[:, 1])


def _sheet_bbox() -> np.ndarray:
    g = np.linspace(-1.0, 1.0, 1201)
    z = _sheet_height(*np.meshgrid(g, g))
    return np.array([[-1.0, -1.0, z.min()], [1.0, 1.0, z.max()]])


# --------------------------------------------------------------------------- registry


@dataclass(frozen=True)
class ProceduralShape:
    """A procedural surface.

    Attributes:
        name: registry key.
        sample: ``sample(n, rng) -> (points (n,3), normals (n,3))``, area-uniform.
        closed: True when the surface bounds a solid (normals point out of it).
        implicit: ``f(points (m,3)) -> (m,)``; < 0 inside, 0 on the surface,
            gradient along the outward normal on the surface.
        bbox: (2,3) float64 exact bounding box (min row, max row) of the surface.
        description: one line for reports.
    """

    name: str
    sample: Sampler
    closed: bool
    implicit: Callable[[np.ndarray], np.ndarray]
    bbox: np.ndarray
    description: str


def _bbox(lo, hi) -> np.ndarray:
    return np.array([lo, hi], dtype=np.float64)


def _registry() -> dict[str, ProceduralShape]:
    ico_lo, ico_hi = _ICO_V.min(axis=0), _ICO_V.max(axis=0)
    tr = _TORUS_R + _TORUS_r
    star_bb = _bbox([*_STAR.lo, -_STAR_HALF_H], [*_STAR.hi, _STAR_HALF_H])
    entries = [
        ("sphere", sphere, True, lambda p: np.linalg.norm(p, axis=1) - 1.0,
         _bbox([-1, -1, -1], [1, 1, 1]), "unit sphere"),
        ("capped_cylinder", capped_cylinder, True, _CYLINDER.implicit, _CYLINDER.bbox(),
         "cylinder with flat caps (sharp circular rims)"),
        ("cone", cone, True, _CONE.implicit, _CONE.bbox(), "capped cone (apex + sharp rim)"),
        ("donut", donut, True, _donut_sdf, _bbox([-tr, -tr, -_TORUS_r], [tr, tr, _TORUS_r]),
         "ring torus (smooth, genus 1)"),
        ("icosahedron", icosahedron, True, _ico_implicit, _bbox(ico_lo, ico_hi),
         "regular icosahedron (flat faces, sharp edges)"),
        ("rounded_box", rounded_box, True, _rounded_box_sdf, _bbox(-_RB_HALF, _RB_HALF),
         "box with rounded edges and corners"),
        ("box_union", box_union, True, _box_union_implicit,
         _bbox(_BOXES[:, 0].min(axis=0), _BOXES[:, 1].max(axis=0)),
         "union of four overlapping boxes (convex + concave sharp edges)"),
        ("star_prism", star_prism, True, _star_sdf, star_bb,
         "extruded six-pointed star mixing sharp and filleted corners"),
        ("pipe", pipe, True, _PIPE.implicit, _PIPE.bbox(),
         "hollow tube with annular caps (inner wall faces the hole)"),
        ("wavy_sheet", wavy_sheet, False, _sheet_implicit, _sheet_bbox(),
         "open height-field sheet with boundary; normals toward +z"),
    ]
    return {e[0]: ProceduralShape(*e) for e in entries}


#: name -> ProceduralShape for every procedural benchmark shape.
PROCEDURAL_SHAPES: dict[str, ProceduralShape] = _registry()
