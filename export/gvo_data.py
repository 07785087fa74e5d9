"""Training patches for GVO from the training meshes (never the benchmark ones).

Clouds come from ``nglo_rt.bench.datasets.load_cloud(split="train")`` in all six benchmark
categories (same noise levels and density variations); patches from ``nglo_rt._core.
build_patches``, the code inference uses, with the patch normal turned to the true normal's side.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np

from nglo_rt import _core
from nglo_rt.bench import datasets


@dataclasses.dataclass
class PatchSet:
    patches: np.ndarray  # (P, m, 3) float32, patch frame, common scale
    features: np.ndarray  # (P, m, 5) float32, what the encoder reads
    normals: np.ndarray  # (P, 3) float32, true unit normal in the patch frame
    cloud: np.ndarray  # (P,) int32 cloud number (into names)
    names: list[str]

    def __len__(self) -> int:
        return len(self.patches)

    def subset(self, mask: np.ndarray) -> "PatchSet":
        return PatchSet(self.patches[mask], self.features[mask], self.normals[mask],
                        self.cloud[mask], self.names)


def cloud_patches(points: np.ndarray, normals: np.ndarray, rows: np.ndarray, counts, factors,
                  threads: int):
    """Patches and features of ``rows`` and their true normals in the patch frame."""
    index = _core.KnnIndex(np.ascontiguousarray(points, dtype=np.float64))
    builder = _core.PatchBuilder(index, list(counts), list(factors))
    sides = np.ascontiguousarray(normals, dtype=np.float32)
    patches, features, frames = builder.build(rows, sides, threads)
    local = np.einsum("pij,pj->pi", frames, normals[rows].astype(np.float32))
    local /= np.linalg.norm(local, axis=1, keepdims=True)
    return patches, features, local.astype(np.float32)


def build_patch_set(
    *,
    counts: tuple[int, ...],
    factors: tuple[int, ...],
    per_cloud: int,
    sizes: tuple[int, ...] = (100_000, 20_000),
    seed: int = 0,
    shapes: list[str] | None = None,
    mesh_dir: str | None = None,
    threads: int = 2,
    log=print,
) -> PatchSet:
    """Random patches from every training shape x category x cloud size: ``per_cloud`` from the
    first size, proportionally fewer from smaller (sparser) ones."""
    shapes = shapes or datasets.list_shapes(mesh_dir=mesh_dir, split="train")
    rng = np.random.default_rng(seed)
    out_p, out_f, out_n, out_c, names = [], [], [], [], []
    for shape in shapes:
        for category in datasets.CATEGORIES:
            for size in sizes:
                cloud = datasets.load_cloud(shape, category, n_points=size, n_eval=0, seed=seed,
                                            mesh_dir=mesh_dir, split="train")
                take = max(1, per_cloud * size // sizes[0])
                rows = np.sort(rng.choice(cloud.n_points, size=min(take, cloud.n_points),
                                          replace=False)).astype(np.int64)
                p, f, n = cloud_patches(cloud.points, cloud.normals, rows, counts, factors, threads)
                out_p.append(p)
                out_f.append(f)
                out_n.append(n)
                out_c.append(np.full(len(rows), len(names), np.int32))
                names.append(f"{cloud.name}/{size}")
        log(f"  patches: {shape} done ({len(names)} clouds)")
    return PatchSet(np.concatenate(out_p), np.concatenate(out_f), np.concatenate(out_n),
                    np.concatenate(out_c), names)


def cached_patch_set(path: Path, **kw) -> PatchSet:
    """``build_patch_set`` through an .npz cache keyed by the arguments."""
    key = repr(sorted((k, v) for k, v in kw.items() if k != "log"))
    if path.exists():
        z = np.load(path, allow_pickle=False)
        if str(z["key"]) == key:
            return PatchSet(z["patches"], z["features"], z["normals"], z["cloud"], list(z["names"]))
    ps = build_patch_set(**kw)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp.npz")
    np.savez(tmp, patches=ps.patches, features=ps.features, normals=ps.normals, cloud=ps.cloud,
             names=np.array(ps.names), key=np.array(key))
    tmp.replace(path)
    return ps
