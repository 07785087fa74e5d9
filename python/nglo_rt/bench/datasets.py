"""Benchmark point clouds following the PCPNet protocol.

Every benchmark shape (a mesh file or a procedural shape from
:mod:`shapes`) is turned into one cloud per category in :data:`CATEGORIES`.
All clouds have exactly ``n_points`` points, the exact unit outward normal
of the clean surface at every point (mesh: the face normal of the sampled
triangle; procedural: the analytic normal), and a fixed, seeded subset
``eval_idx`` of ``n_eval`` sorted indices on which metrics are computed.

Coordinates
    The clean surface is translated and uniformly scaled so that its exact
    bounding box (mesh vertices / analytic box) is centred at the origin with
    diagonal 1. Normals are unchanged by this.

Categories
    ``no_noise``
        Area-uniform sample of the surface.
    ``noise_low`` / ``noise_med`` / ``noise_high``
        The *same* points as ``no_noise`` plus isotropic Gaussian noise with
        standard deviation 0.12 %, 0.6 % and 1.2 % of the bounding-box
        diagonal of the clean cloud. Ground-truth normals stay the clean ones.
    ``density_stripe``
        Let ``d`` be a seeded random unit direction, ``t = p . d`` and
        ``P = diag / 8`` the stripe period (``diag`` = 1, the normalised
        surface bounding-box diagonal). With a seeded offset ``t0`` in
        ``[0, P)``, a point is in a dense band when
        ``((t - t0) / P) mod 1 < 0.5``. Area-uniform candidates are kept with
        probability 1 in the bands and 0.1 outside, so bands are 10x denser
        and equally wide as the gaps between them.
    ``density_gradient``
        With a seeded random unit direction ``d``, let ``s`` in ``[0, 1]`` be
        the position of ``p . d`` between the smallest and largest projection
        of the bounding-box corners onto ``d``. Candidates are kept with
        probability ``1 - 0.95 s``: from 1 on one side of the box to 0.05 on
        the other (a 20:1 density ratio end to end).

    Density categories are noise-free; candidates are drawn until exactly
    ``n_points`` are accepted.

Determinism
    Random streams come from :func:`stable_seed` (SHA-256 of the seed, shape
    and purpose), never from Python's ``hash``. ``no_noise`` and the noise
    categories share one surface sample and one ``eval_idx`` (as in PCPNet,
    where noisy clouds are perturbed copies of the clean cloud); each density
    category has its own streams.

Caching
    :func:`load_cloud` stores each cloud as ``.npz`` under ``cache_dir``. The
    key includes :data:`GENERATOR_VERSION` (bump it whenever generation
    changes) and a content hash of the mesh file, and files are written
    atomically (temporary file + rename).
"""

from __future__ import annotations

import functools
import hashlib
import json
import os
import re
import tempfile
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Iterable, Iterator

import numpy as np

from .meshio import MESH_SUFFIXES, read_mesh
from .shapes import PROCEDURAL_SHAPES, sample_triangle_mesh

__all__ = [
    "CATEGORIES",
    "NOISE_FRACTION",
    "GENERATOR_VERSION",
    "Cloud",
    "default_mesh_dir",
    "default_cache_dir",
    "list_shapes",
    "load_cloud",
    "keep_probability",
    "iter_clouds",
    "read_pcpnet",
    "pcpnet_category",
    "stable_seed",
]

#: Bump when anything that changes generated clouds changes (invalidates caches).
GENERATOR_VERSION = "bench-v1"

CATEGORIES: tuple[str, ...] = (
    "no_noise", "noise_low", "noise_med", "noise_high", "density_stripe", "density_gradient",
)

#: Gaussian noise std as a fraction of the clean cloud's bounding-box diagonal.
NOISE_FRACTION: dict[str, float] = {
    "no_noise": 0.0, "noise_low": 0.0012, "noise_med": 0.006, "noise_high": 0.012,
}

STRIPE_PERIOD = 1.0 / 8.0      # in units of the (normalised, = 1) bbox diagonal
STRIPE_DENSE_FRACTION = 0.5    # share of each period that is a dense band
STRIPE_SPARSE_ACCEPT = 0.1     # keep probability outside the bands
GRADIENT_MIN_ACCEPT = 0.05     # keep probability at the sparse end of the gradient


@dataclass(frozen=True, eq=False)
class Cloud:
    """One benchmark point cloud.

    Attributes:
        name: ``"<shape>/<category>"``.
        shape: shape name (mesh stem, procedural name or PCPNet base name).
        category: one of :data:`CATEGORIES`.
        points: (N,3) float64 positions (possibly noisy).
        normals: (N,3) float64 exact unit outward normals of the clean surface.
        eval_idx: (n_eval,) int64 sorted indices of the points to evaluate.
        closed: whether the surface bounds a solid (outward is well defined).
    """

    name: str
    shape: str
    category: str
    points: np.ndarray
    normals: np.ndarray
    eval_idx: np.ndarray
    closed: bool

    @property
    def n_points(self) -> int:
        return int(self.points.shape[0])


# --------------------------------------------------------------------------- locations


def default_mesh_dir() -> Path:
    """``$NGLO_RT_MESHES`` if set, else ``../shared/data/meshes`` from the cwd.

    Benchmark meshes live in its ``bench/`` subfolder, training meshes in
    ``train/`` (never used by the benchmark).
    """
    env = os.environ.get("NGLO_RT_MESHES")
    return Path(env) if env else Path.cwd().parent / "shared" / "data" / "meshes"


def default_cache_dir() -> Path:
    """``$NGLO_RT_CACHE`` if set, else ``~/.cache/nglo_rt/bench``."""
    env = os.environ.get("NGLO_RT_CACHE")
    return Path(env) if env else Path.home() / ".cache" / "nglo_rt" / "bench"


def _mesh_files(mesh_dir: Path, split: str) -> dict[str, Path]:
    """stem -> path of every mesh file in ``mesh_dir/split`` (first suffix wins)."""
    folder = Path(mesh_dir) / split
    if not folder.is_dir():
        return {}
    found: dict[str, Path] = {}
    for path in sorted(folder.iterdir()):
        suffix = path.suffix.lower()
        if path.is_file() and suffix in MESH_SUFFIXES:
            prev = found.get(path.stem)
            if prev is None or MESH_SUFFIXES.index(suffix) < MESH_SUFFIXES.index(prev.suffix.lower()):
                found[path.stem] = path
    return found


def list_shapes(*, mesh_dir: str | os.PathLike | None = None, split: str = "bench") -> list[str]:
    """Mesh stems in ``<mesh_dir>/<split>/`` (sorted), then, for ``split="bench"``,
    every procedural shape. A missing folder contributes no meshes."""
    meshes = _mesh_files(Path(mesh_dir) if mesh_dir is not None else default_mesh_dir(), split)
    names = []
    for stem in meshes:
        if stem in PROCEDURAL_SHAPES:
            # Procedural shapes take precedence in load_cloud, so the mesh is unreachable.
            warnings.warn(f"mesh {meshes[stem]} is shadowed by the procedural shape {stem!r}")
            continue
        names.append(stem)
    if split == "bench":
        names += list(PROCEDURAL_SHAPES)
    return names


# --------------------------------------------------------------------------- seeding


def stable_seed(*parts: object) -> int:
    """A 63-bit seed from the SHA-256 of the parts' ``str`` (stable across runs)."""
    text = "\x1f".join(str(p) for p in parts)
    return int.from_bytes(hashlib.sha256(text.encode("utf-8")).digest()[:8], "little") >> 1


def _rng(*parts: object) -> np.random.Generator:
    return np.random.default_rng(stable_seed(*parts))


# --------------------------------------------------------------------------- sources


@dataclass(frozen=True)
class _Source:
    """A surface to sample: area-uniform sampler, exact bbox (2,3), closedness,
    and a fingerprint that changes when the underlying data changes."""

    sample: Callable[[int, np.random.Generator], tuple[np.ndarray, np.ndarray]]
    bbox: np.ndarray
    closed: bool
    fingerprint: str


def _file_digest(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()[:16]


@functools.lru_cache(maxsize=16)
def _mesh_source(path_str: str, mtime_ns: int, size: int) -> _Source:
    path = Path(path_str)
    vertices, faces = read_mesh(path)
    # Watertight iff every directed edge has exactly one opposite twin.
    nv = len(vertices)
    e = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    fwd, rev = e[:, 0] * nv + e[:, 1], e[:, 1] * nv + e[:, 0]
    closed = len(np.unique(fwd)) == len(fwd) and bool(np.isin(fwd, rev).all())
    if closed:
        a, b, c = (vertices[faces[:, k]] for k in range(3))
        if np.einsum("ij,ij->", a, np.cross(b, c)) < 0:
            # Inward-wound closed mesh: flip it so face normals point outward.
            faces = faces[:, ::-1].copy()
    bbox = np.stack([vertices.min(axis=0), vertices.max(axis=0)])

    def sample(n: int, rng: np.random.Generator):
        return sample_triangle_mesh(vertices, faces, n, rng)

    return _Source(sample, bbox, closed, f"mesh:{_file_digest(path)}")


def _source(shape: str, mesh_dir: Path, split: str) -> _Source:
    if shape in PROCEDURAL_SHAPES:
        proc = PROCEDURAL_SHAPES[shape]
        return _Source(proc.sample, proc.bbox, proc.closed, f"procedural:{shape}")
    path = _mesh_files(mesh_dir, split).get(shape)
    if path is None:
        raise ValueError(
            f"unknown shape {shape!r}: not a procedural shape and no mesh file "
            f"{shape}{{{','.join(MESH_SUFFIXES)}}} in {Path(mesh_dir) / split}"
        )
    st = path.stat()
    return _mesh_source(str(path.resolve()), st.st_mtime_ns, st.st_size)


# --------------------------------------------------------------------------- generation


def _normaliser(bbox: np.ndarray):
    """Map the bbox centre to 0 and its diagonal to length 1."""
    centre = bbox.mean(axis=0)
    scale = 1.0 / float(np.linalg.norm(bbox[1] - bbox[0]))
    return lambda p: (p - centre) * scale


def _acceptance(category: str, bbox01: np.ndarray, rng: np.random.Generator):
    """Keep-probability function p(points) for a density category (normalised frame)."""
    d = rng.standard_normal(3)
    d /= np.linalg.norm(d)
    if category == "density_stripe":
        t0 = rng.uniform(0.0, STRIPE_PERIOD)

        def accept(p):
            phase = np.mod((p @ d - t0) / STRIPE_PERIOD, 1.0)
            return np.where(phase < STRIPE_DENSE_FRACTION, 1.0, STRIPE_SPARSE_ACCEPT)

        return accept
    corners = np.array([[bbox01[i, 0], bbox01[j, 1], bbox01[k, 2]]
                        for i in (0, 1) for j in (0, 1) for k in (0, 1)])
    proj = corners @ d
    t_min, t_max = proj.min(), proj.max()

    def accept(p):
        s = np.clip((p @ d - t_min) / (t_max - t_min), 0.0, 1.0)
        return 1.0 - (1.0 - GRADIENT_MIN_ACCEPT) * s

    return accept


def _thinned_sample(src: _Source, norm, accept, n: int, rng: np.random.Generator):
    """Draw area-uniform candidates, keep each with probability accept(p),
    until exactly n are kept (candidates are i.i.d., so the first n kept are)."""
    pts, nrm, have, rate = [], [], 0, 0.5
    while have < n:
        m = int((n - have) / rate * 1.15) + 256
        p, q = src.sample(m, rng)
        p = norm(p)
        keep = rng.random(m) < accept(p)
        k = int(keep.sum())
        rate = max(k / m, 0.01)
        pts.append(p[keep])
        nrm.append(q[keep])
        have += k
    return np.concatenate(pts)[:n], np.concatenate(nrm)[:n]


def _generate(src: _Source, shape: str, category: str, n_points: int, n_eval: int, seed: int):
    norm = _normaliser(src.bbox)
    if category in NOISE_FRACTION:
        points, normals = src.sample(n_points, _rng(seed, shape, "surface"))
        points = norm(points)
        diag = float(np.linalg.norm(points.max(axis=0) - points.min(axis=0)))
        sigma = NOISE_FRACTION[category] * diag
        if sigma > 0:
            noise_rng = _rng(seed, shape, category, "noise")
            points = points + noise_rng.normal(0.0, sigma, size=points.shape)
        eval_rng = _rng(seed, shape, "surface", "eval")
    else:
        accept = _acceptance(category, norm(src.bbox), _rng(seed, shape, category, "density"))
        points, normals = _thinned_sample(src, norm, accept, n_points, _rng(seed, shape, category))
        eval_rng = _rng(seed, shape, category, "eval")
    normals = normals / np.linalg.norm(normals, axis=1, keepdims=True)
    m = min(n_eval, n_points)
    eval_idx = np.sort(eval_rng.choice(n_points, size=m, replace=False)).astype(np.int64)
    return np.ascontiguousarray(points, np.float64), np.ascontiguousarray(normals, np.float64), eval_idx


# --------------------------------------------------------------------------- cache


def _cache_path(cache_dir: Path, shape: str, category: str, key: str) -> Path:
    digest = hashlib.sha256(key.encode("utf-8")).hexdigest()[:20]
    safe = re.sub(r"[^A-Za-z0-9_.-]", "_", shape)
    return cache_dir / f"{safe}__{category}__{digest}.npz"


def _read_cache(path: Path, key: str, n_points: int):
    try:
        with np.load(path, allow_pickle=False) as z:
            if str(z["key"]) != key:
                return None
            out = z["points"], z["normals"], z["eval_idx"], bool(z["closed"])
    except (OSError, ValueError, KeyError, EOFError):
        return None  # missing, partial or foreign file: regenerate
    if out[0].shape != (n_points, 3) or out[1].shape != (n_points, 3):
        return None
    return out


def _write_cache(path: Path, key: str, points, normals, eval_idx, closed: bool) -> None:
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=".tmp-", suffix=".npz")
    except OSError as exc:
        warnings.warn(f"cannot write cloud cache in {path.parent}: {exc}")
        return
    try:
        with os.fdopen(fd, "wb") as fh:
            np.savez(fh, key=np.array(key), points=points, normals=normals,
                     eval_idx=eval_idx, closed=np.array(closed))
        # Atomic on POSIX: readers see either no file or a complete one.
        os.replace(tmp, path)
    except OSError as exc:
        warnings.warn(f"cannot write cloud cache {path}: {exc}")
        try:
            os.unlink(tmp)
        except OSError:
            pass


# --------------------------------------------------------------------------- public API


def load_cloud(
    shape: str,
    category: str,
    *,
    n_points: int = 100_000,
    n_eval: int = 5000,
    seed: int = 0,
    mesh_dir: str | os.PathLike | None = None,
    cache_dir: str | os.PathLike | None = None,
    split: str = "bench",
    use_cache: bool = True,
) -> Cloud:
    """Build (or read from the cache) one benchmark cloud.

    Args:
        shape: procedural shape name or mesh stem in ``<mesh_dir>/<split>/``.
        category: one of :data:`CATEGORIES`.
        n_points: exact number of points N.
        n_eval: size of ``eval_idx`` (all points when N is smaller).
        seed: base seed; the result is a deterministic function of the arguments.
        mesh_dir: defaults to :func:`default_mesh_dir`.
        cache_dir: defaults to :func:`default_cache_dir`.
        split: mesh subfolder (``"bench"`` or ``"train"``).
        use_cache: read and write the on-disk cache.
    """
    if category not in CATEGORIES:
        raise ValueError(f"unknown category {category!r}; expected one of {CATEGORIES}")
    if n_points < 1 or n_eval < 0:
        raise ValueError("n_points must be >= 1 and n_eval >= 0")
    mesh_dir = Path(mesh_dir) if mesh_dir is not None else default_mesh_dir()
    src = _source(shape, mesh_dir, split)
    key = json.dumps({
        "version": GENERATOR_VERSION, "shape": shape, "category": category,
        "n_points": int(n_points), "n_eval": int(n_eval), "seed": int(seed),
        "source": src.fingerprint,
        # Generator methods may change their streams between numpy releases.
        "numpy": np.__version__,
    }, sort_keys=True)
    path = None
    if use_cache:
        cdir = Path(cache_dir) if cache_dir is not None else default_cache_dir()
        path = _cache_path(cdir, shape, category, key)
        hit = _read_cache(path, key, n_points)
        if hit is not None:
            points, normals, eval_idx, closed = hit
            return Cloud(f"{shape}/{category}", shape, category, points, normals, eval_idx, closed)
    points, normals, eval_idx = _generate(src, shape, category, n_points, n_eval, seed)
    if path is not None:
        _write_cache(path, key, points, normals, eval_idx, src.closed)
    return Cloud(f"{shape}/{category}", shape, category, points, normals, eval_idx, src.closed)


def keep_probability(
    shape: str,
    category: str,
    *,
    seed: int = 0,
    mesh_dir: str | os.PathLike | None = None,
    split: str = "bench",
):
    """The keep-probability field that :func:`load_cloud` used to thin
    ``shape``/``category`` (the same seeded direction and offset).

    Returns ``f(points (M,3) in cloud coordinates) -> (M,) float64`` in
    (0, 1]; identically 1 for the uniform-density categories. Density in the
    cloud is proportional to this field times the uniform surface density.
    """
    if category not in CATEGORIES:
        raise ValueError(f"unknown category {category!r}; expected one of {CATEGORIES}")
    if category in NOISE_FRACTION:
        return lambda p: np.ones(len(p))
    mesh_dir = Path(mesh_dir) if mesh_dir is not None else default_mesh_dir()
    src = _source(shape, mesh_dir, split)
    bbox01 = _normaliser(src.bbox)(src.bbox)
    return _acceptance(category, bbox01, _rng(seed, shape, category, "density"))


def iter_clouds(
    shapes: Iterable[str] | None = None,
    categories: Iterable[str] | None = None,
    **kw,
) -> Iterator[Cloud]:
    """Yield :func:`load_cloud` for every (shape, category) pair, shape-major.

    ``shapes`` defaults to :func:`list_shapes` (honouring ``mesh_dir`` and
    ``split`` in ``kw``), ``categories`` to :data:`CATEGORIES`; other keyword
    arguments go to :func:`load_cloud`.
    """
    if shapes is None:
        shapes = list_shapes(mesh_dir=kw.get("mesh_dir"), split=kw.get("split", "bench"))
    cats = tuple(CATEGORIES if categories is None else categories)
    for shape in shapes:
        for category in cats:
            yield load_cloud(shape, category, **kw)


# --------------------------------------------------------------------------- PCPNet

# PCPNet file-name suffixes. Its white-noise levels are written relative to
# its own scale: 1e-2, 5e-2 and 1e-1 are the 0.12 %, 0.6 % and 1.2 %
# bounding-box-diagonal levels. '_layers' must be tested before '_minmax'.
_PCPNET_SUFFIXES = (
    ("_noise_white_1.00e-02", "noise_low"),
    ("_noise_white_5.00e-02", "noise_med"),
    ("_noise_white_1.00e-01", "noise_high"),
    ("_ddist_minmax_layers", "density_stripe"),
    ("_ddist_minmax", "density_gradient"),
)


def pcpnet_category(name: str) -> tuple[str, str]:
    """Split a PCPNet cloud name into (base shape name, category).

    ``fandisk100k_noise_white_1.00e-02`` -> ``("fandisk100k", "noise_low")``;
    a name without a known suffix is ``no_noise``.
    """
    for suffix, category in _PCPNET_SUFFIXES:
        if name.endswith(suffix):
            return name[: -len(suffix)], category
    return name, "no_noise"


def _load_table(path: Path, dtype, columns: int | None) -> np.ndarray:
    if not path.is_file():
        raise ValueError(f"{path}: file not found")
    try:
        arr = np.loadtxt(path, dtype=dtype, ndmin=2 if columns else 1)
    except ValueError as exc:
        raise ValueError(f"{path}: cannot parse ({exc})") from None
    if columns and arr.shape[1] != columns:
        raise ValueError(f"{path}: expected {columns} columns, found {arr.shape[1]}")
    return arr


def read_pcpnet(
    folder: str | os.PathLike,
    list_file: str | os.PathLike,
    *,
    n_eval: int = 5000,
    seed: int = 0,
    closed: bool = True,
) -> list[Cloud]:
    """Read clouds listed in a PCPNet-format folder.

    Args:
        folder: holds ``NAME.xyz`` (N,3), ``NAME.normals`` (N,3) and optionally
            ``NAME.pidx`` (evaluation indices, one per line).
        list_file: e.g. ``testset_no_noise.txt``, one NAME per line (relative
            paths are taken inside ``folder``; blank lines and ``#`` comments
            are skipped).
        n_eval: without a ``.pidx`` file, ``eval_idx`` is a seeded random
            subset of ``min(n_eval, N)`` distinct indices (seed from
            :func:`stable_seed` of ``seed`` and NAME), sorted.
        closed: value for :attr:`Cloud.closed` (the format does not say).

    Points are kept in the file's coordinates; normals are normalised to unit length.
    """
    folder = Path(folder)
    lst = Path(list_file)
    if not lst.is_absolute():
        lst = folder / lst
    if not lst.is_file():
        raise ValueError(f"{lst}: list file not found")
    names = []
    for line in lst.read_text().splitlines():
        line = line.split("#", 1)[0].strip()
        if line:
            names.append(line[:-4] if line.endswith(".xyz") else line)
    clouds = []
    for name in names:
        points = _load_table(folder / f"{name}.xyz", np.float64, 3)
        normals = _load_table(folder / f"{name}.normals", np.float64, 3)
        if len(points) != len(normals):
            raise ValueError(f"{folder / name}: {len(points)} points but {len(normals)} normals")
        length = np.linalg.norm(normals, axis=1, keepdims=True)
        if not np.all(length > 0):
            raise ValueError(f"{folder / (name + '.normals')}: zero-length normals")
        pidx_path = folder / f"{name}.pidx"
        if pidx_path.is_file():
            eval_idx = _load_table(pidx_path, np.int64, None).reshape(-1)
            if len(eval_idx) and (eval_idx.min() < 0 or eval_idx.max() >= len(points)):
                raise ValueError(f"{pidx_path}: index out of range for {len(points)} points")
        else:
            m = min(n_eval, len(points))
            eval_idx = np.sort(_rng(seed, "pcpnet", name).choice(len(points), size=m, replace=False))
        base, category = pcpnet_category(name)
        clouds.append(Cloud(f"{base}/{category}", base, category, points, normals / length,
                            eval_idx.astype(np.int64), closed))
    return clouds
