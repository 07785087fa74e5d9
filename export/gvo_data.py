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
    patches: np.ndarray  # (P, m, 3) float32, patch frame
    normals: np.ndarray  # (P, 3) float32, true unit normal in the patch frame
    cloud: np.ndarray  # (P,) int32 cloud number (into names)
    names: list[str]

    def __len__(self) -> int:
        return len(self.patches)

    def subset(self, mask: np.ndarray) -> "PatchSet":
        return PatchSet(self.patches[mask], self.normals[mask], self.cloud[mask], self.names)


def cloud_patches(points: np.ndarray, normals: np.ndarray, rows: np.ndarray, ranks: np.ndarray,
                  threads: int):
    """Patches of ``rows`` and their true normals in the patch frame."""
    index = _core.KnnIndex(np.ascontiguousarray(points, dtype=np.float64))
    sides = np.ascontiguousarray(normals, dtype=np.float32)
    patches, frames, _ = _core.build_patches(index, ranks, rows, sides, threads)
    local = np.einsum("pij,pj->pi", frames, normals[rows].astype(np.float32))
    local /= np.linalg.norm(local, axis=1, keepdims=True)
    return patches, local.astype(np.float32)


def build_patch_set(
    *,
    ranks: tuple[int, ...],
    per_cloud: int,
    n_points: int = 100_000,
    seed: int = 0,
    shapes: list[str] | None = None,
    mesh_dir: str | None = None,
    threads: int = 2,
    log=print,
) -> PatchSet:
    """``per_cloud`` random patches from every training shape x category cloud."""
    shapes = shapes or datasets.list_shapes(mesh_dir=mesh_dir, split="train")
    rng = np.random.default_rng(seed)
    out_p, out_n, out_c, names = [], [], [], []
    for shape in shapes:
        for category in datasets.CATEGORIES:
            cloud = datasets.load_cloud(shape, category, n_points=n_points, n_eval=0, seed=seed,
                                        mesh_dir=mesh_dir, split="train")
            rows = np.sort(rng.choice(cloud.n_points, size=min(per_cloud, cloud.n_points),
                                      replace=False)).astype(np.int64)
            p, n = cloud_patches(cloud.points, cloud.normals, rows, np.asarray(ranks, np.int64), threads)
            out_p.append(p)
            out_n.append(n)
            out_c.append(np.full(len(rows), len(names), np.int32))
            names.append(cloud.name)
        log(f"  patches: {shape} done ({len(names)} clouds)")
    return PatchSet(np.concatenate(out_p), np.concatenate(out_n), np.concatenate(out_c), names)


def cached_patch_set(path: Path, **kw) -> PatchSet:
    """``build_patch_set`` through an .npz cache keyed by the arguments."""
    key = repr(sorted((k, v) for k, v in kw.items() if k != "log"))
    if path.exists():
        z = np.load(path, allow_pickle=False)
        if str(z["key"]) == key:
            return PatchSet(z["patches"], z["normals"], z["cloud"], list(z["names"]))
    ps = build_patch_set(**kw)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp.npz")
    np.savez(tmp, patches=ps.patches, normals=ps.normals, cloud=ps.cloud,
             names=np.array(ps.names), key=np.array(key))
    tmp.replace(path)
    return ps
