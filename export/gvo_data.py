"""Training examples for GVO from the training meshes (never the benchmark ones).

Clouds come from ``nglo_rt.bench.datasets.load_cloud(split="train")`` in all six benchmark
categories (same noise levels and density variations) at 100k and 20k points; the candidates
and features from ``nglo_rt._core.scale_fits``, the code inference runs, guided by NGL's normal
directions (its multi-scale PCA axis; the guided fits ignore the signs NGL's fit gives them).
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np

from nglo_rt import _core
from nglo_rt.bench import datasets

FEATURES_VERSION = "guided-fits-unsigned-1"  # part of the cache key: bump when scale_fits changes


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
                    log=print) -> ScaleSet:
    """``per_cloud`` random points of every training shape x category at the first size,
    proportionally fewer from smaller clouds."""
    shapes = shapes or datasets.list_shapes(mesh_dir=mesh_dir, split="train")
    rng = np.random.default_rng(seed)
    out = {k: [] for k in FIELDS}
    names: list[str] = []
    for shape in shapes:
        for category in datasets.CATEGORIES:
            for size in sizes:
                cloud = datasets.load_cloud(shape, category, n_points=size, n_eval=0, seed=seed,
                                            mesh_dir=mesh_dir, split="train")
                take = min(cloud.n_points, max(1, per_cloud * size // sizes[0]))
                rows = np.sort(rng.choice(cloud.n_points, size=take, replace=False)).astype(np.int64)
                add_examples(out, cloud.points, rows, cloud.normals, threads)
                out["cloud"].append(np.full(take, len(names), np.int32))
                names.append(f"{shape}/{category}/{size}")
        log(f"  examples: {shape} done ({len(names)} clouds)")
    return ScaleSet(*(np.concatenate(out[k]) for k in FIELDS), names)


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


def cached_scale_set(path: Path, **kw) -> ScaleSet:
    """``build_scale_set`` through an .npz cache keyed by the arguments and FEATURES_VERSION."""
    key = repr(sorted((k, v) for k, v in kw.items() if k != "log")) + FEATURES_VERSION
    if path.exists():
        z = np.load(path, allow_pickle=False)
        if str(z["key"]) == key:
            return ScaleSet(*(z[k] for k in FIELDS), list(z["names"]))
    ss = build_scale_set(**kw)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp.npz")
    np.savez(tmp, **{k: getattr(ss, k) for k in FIELDS}, names=np.array(ss.names), key=np.array(key))
    tmp.replace(path)
    return ss
