"""Normal-estimation methods compared by ``nglo-rt bench normals``.

A method is a :class:`Method`: a display name plus a *target*, the
``"module:function"`` (or ``"/path/to/file.py:function"``) of a module-level
function ``f(points, threads, **params) -> normals`` that a spawned worker
process imports and calls. ``points`` is an (N,3) float64 array, ``threads``
the thread count the method may use, and the result any (N,3) array of
normals for every input point in input order (non-finite / zero rows count
as the worst error).

Before the first call a worker runs the method's optional *probe* (same
target syntax, called with ``**params``): it imports what the method needs
and raises :class:`MethodUnavailable` (or ``ImportError``) when the method
cannot run here, e.g. an optional peer that is not installed. A method whose
call raises ``NotImplementedError`` is also reported as unavailable.

Test and custom methods
    Any importable module-level function can be benchmarked: build
    ``Method("my method", "my_pkg.mod:my_fn", params={...})`` and pass it in
    ``extra_methods`` to :func:`nglo_rt.bench.runner.run_benchmark`, or use
    ``--extra-method "my method=path/to/file.py:my_fn"`` on the command line.
    The test suite uses this hook with functions in ``tests/`` that hang or raise.
"""

from __future__ import annotations

import importlib
import importlib.util
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np

__all__ = [
    "Method",
    "Family",
    "MethodUnavailable",
    "DEFAULT_PCA_KS",
    "DEFAULT_PEER_K",
    "DEFAULT_MST_K_ORIENTS",
    "DEFAULT_JET_K",
    "DEFAULT_MST_TIMEOUT",
    "default_methods",
    "default_families",
    "resolve_target",
    "select_methods",
]

#: Neighbourhood sizes of the nglo_rt PCA rows.
DEFAULT_PCA_KS: tuple[int, ...] = (16, 32, 64, 128)
#: Neighbourhood size of the peers' normal fitting (Open3D PCA, pcu, MeshLab).
DEFAULT_PEER_K = 32
#: Riemannian-graph sizes of the Open3D Hoppe-MST orientation rows.
DEFAULT_MST_K_ORIENTS: tuple[int, ...] = (8, 16, 32)
#: Neighbourhood size of CGAL's jet and PCA fitting and MST orientation (CGAL's documented example value).
DEFAULT_JET_K = 18
#: Per-cloud timeout (s) of the Open3D PCA+MST rows. Open3D builds its Euclidean MST from a 3-D
#: Delaunay tetrahedralisation, which degenerates on noise-free clouds with exactly planar,
#: cylindrical or conical parts (box, cylinder, cone, icosahedron, pipe, nut, ...): measured 30 s to
#: over 800 s per 100k-point cloud there, against 4-10 s elsewhere. 30 s is 3x the slowest regular
#: case and keeps a full run from spending hours on these clouds (they are recorded as timeouts).
DEFAULT_MST_TIMEOUT = 30.0


class MethodUnavailable(RuntimeError):
    """Raised by a probe (or a method) that cannot run in this environment."""


@dataclass(frozen=True)
class Method:
    """One benchmarked method.

    Attributes:
        name: display name (unique within a run).
        target: ``"module:function"`` or ``"file.py:function"`` of
            ``f(points, threads, **params)``.
        params: keyword arguments for the target (and the probe).
        probe: optional target ``g(**params)`` run once in the worker before
            the first call; raising :class:`MethodUnavailable` /
            ``ImportError`` marks the method not available.
        oriented: whether the method claims oriented normals.
        family: name of a :class:`Family` this method belongs to, if any.
        kind: ``"nglo_rt"``, ``"peer"`` or ``"custom"``.
        timeout: seconds per cloud for this method; None: the run's timeout.
    """

    name: str
    target: str
    params: dict[str, Any] = field(default_factory=dict)
    probe: str | None = None
    oriented: bool = True
    family: str | None = None
    kind: str = "custom"
    timeout: float | None = None


@dataclass(frozen=True)
class Family:
    """A set of variants of one method (e.g. PCA at several k) whose best
    member is reported and used as a ratio reference.

    The best member minimises ``best_by`` averaged per category then over
    categories, with clouds the member did not finish counted as the worst
    error (90 degrees unoriented, 180 oriented), so an unreliable variant
    cannot win by averaging fewer clouds.
    """

    name: str
    best_by: str  # "rmse_u", "rmse_o" or "rmse_o_flip"


# --------------------------------------------------------------------------- target resolution


def resolve_target(target: str) -> Callable[..., Any]:
    """Import ``"module:function"`` or ``"path/to/file.py:function"``."""
    module_name, sep, func_name = target.rpartition(":")
    if not sep or not module_name or not func_name:
        raise ValueError(f"method target must be 'module:function' or 'file.py:function', got {target!r}")
    if module_name.endswith(".py"):
        path = Path(module_name).resolve()
        key = "_nglo_rt_bench_ext_" + "".join(c if c.isalnum() else "_" for c in str(path))
        module = sys.modules.get(key)
        if module is None:
            spec = importlib.util.spec_from_file_location(key, path)
            if spec is None or spec.loader is None:
                raise ImportError(f"cannot load {path}")
            module = importlib.util.module_from_spec(spec)
            sys.modules[key] = module
            spec.loader.exec_module(module)
    else:
        module = importlib.import_module(module_name)
    try:
        return getattr(module, func_name)
    except AttributeError:
        raise ImportError(f"{module_name} has no attribute {func_name!r}") from None


# --------------------------------------------------------------------------- nglo_rt


def nglo_pca(points: np.ndarray, threads: int, *, k: int) -> np.ndarray:
    import nglo_rt

    return nglo_rt.pca_normals(points, k=k, num_threads=threads)


def probe_nglo_estimate(**_: Any) -> None:
    import nglo_rt

    if not hasattr(nglo_rt, "estimate"):
        raise MethodUnavailable("nglo_rt.estimate does not exist in this build")


def nglo_estimate(points: np.ndarray, threads: int, *, refine: bool) -> np.ndarray:
    import nglo_rt

    return nglo_rt.estimate(points, refine=refine, num_threads=threads, seed=0)


# --------------------------------------------------------------------------- Open3D


def _o3d():
    import open3d as o3d

    o3d.utility.set_verbosity_level(o3d.utility.VerbosityLevel.Error)
    return o3d


def probe_open3d(**_: Any) -> None:
    _o3d()


def _o3d_cloud(points: np.ndarray, k: int):
    o3d = _o3d()
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.ascontiguousarray(points, np.float64)))
    pc.estimate_normals(o3d.geometry.KDTreeSearchParamKNN(knn=int(k)))
    return pc


def o3d_pca(points: np.ndarray, threads: int, *, k: int) -> np.ndarray:
    """Open3D ``estimate_normals`` (PCA of the k nearest neighbours), unoriented."""
    return np.asarray(_o3d_cloud(points, k).normals)


def o3d_pca_mst(points: np.ndarray, threads: int, *, k: int, k_orient: int) -> np.ndarray:
    """Open3D PCA, then ``orient_normals_consistent_tangent_plane(k_orient)`` (Hoppe et al. MST)."""
    pc = _o3d_cloud(points, k)
    pc.orient_normals_consistent_tangent_plane(int(k_orient))
    return np.asarray(pc.normals)


# --------------------------------------------------------------------------- CGAL


def probe_cgal(**_: Any) -> None:
    from CGAL import CGAL_Point_set_processing_3 as psp  # noqa: F401
    from CGAL.CGAL_Kernel import Point_3  # noqa: F401
    from CGAL.CGAL_Point_set_3 import Point_set_3  # noqa: F401


def _cgal_fit_mst(points: np.ndarray, fit: str, k: int, k_orient: int | None) -> np.ndarray:
    """CGAL ``<fit>_estimate_normals(k)`` + ``mst_orient_normals(k_orient)`` (SWIG bindings);
    ``k_orient=None``: the fit alone (unoriented).

    An int property keeps each point's input index, so the result is in input
    order even if CGAL reorders or drops points; points without a normal at the
    end (dropped as unorientable: the MST orients only the points its k-NN graph
    connects to its seed) are returned as NaN (worst error).
    """
    from CGAL import CGAL_Point_set_processing_3 as psp
    from CGAL.CGAL_Kernel import Point_3
    from CGAL.CGAL_Point_set_3 import Point_set_3

    ps = Point_set_3()
    ps.add_normal_map()
    index = ps.add_int_map("nglo_rt_input_index")
    for i, (x, y, z) in enumerate(np.asarray(points, np.float64).tolist()):
        index.set(ps.insert(Point_3(x, y, z)), i)
    getattr(psp, f"{fit}_estimate_normals")(ps, int(k))
    if k_orient is not None:
        psp.mst_orient_normals(ps, int(k_orient))
    out = np.full((len(points), 3), np.nan)
    nmap = ps.normal_map()
    for h in ps.indices():
        n = nmap.get(h)
        out[index.get(h)] = (n.x(), n.y(), n.z())
    return out


def cgal_jet_mst(points: np.ndarray, threads: int, *, k: int, k_orient: int) -> np.ndarray:
    """CGAL ``jet_estimate_normals(k)`` + ``mst_orient_normals(k_orient)`` (see :func:`_cgal_fit_mst`)."""
    return _cgal_fit_mst(points, "jet", k, k_orient)


def cgal_pca_mst(points: np.ndarray, threads: int, *, k: int, k_orient: int) -> np.ndarray:
    """CGAL ``pca_estimate_normals(k)`` + ``mst_orient_normals(k_orient)`` (see :func:`_cgal_fit_mst`).

    ``mst_orient_normals`` seeds its propagation at the point with the largest z, turned to
    face +z, so on terrain the field faces up."""
    return _cgal_fit_mst(points, "pca", k, k_orient)


# --------------------------------------------------------------------------- point-cloud-utils, MeshLab


def probe_pcu(**_: Any) -> None:
    import point_cloud_utils  # noqa: F401


def pcu_pca(points: np.ndarray, threads: int, *, k: int) -> np.ndarray:
    """point-cloud-utils ``estimate_point_cloud_normals_knn`` (PCA plane fit), unoriented."""
    import point_cloud_utils as pcu

    idx, normals = pcu.estimate_point_cloud_normals_knn(
        np.ascontiguousarray(points, np.float64), int(k), num_threads=int(threads))
    out = np.full((len(points), 3), np.nan)
    out[np.asarray(idx).reshape(-1)] = normals
    return out


def probe_pymeshlab(**_: Any) -> None:
    import pymeshlab  # noqa: F401


def meshlab_normals(points: np.ndarray, threads: int, *, k: int) -> np.ndarray:
    """pymeshlab ``compute_normal_for_point_clouds(k)``: VCG PCA fit plus its
    neighbour-propagation orientation (MeshLab's "Compute normals for point sets")."""
    import pymeshlab

    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(vertex_matrix=np.ascontiguousarray(points, np.float64)))
    ms.compute_normal_for_point_clouds(k=int(k))
    return np.array(ms.current_mesh().vertex_normal_matrix())


# --------------------------------------------------------------------------- registry

_MOD = __name__


def _t(fn: str) -> str:
    return f"{_MOD}:{fn}"


NGLO_PCA_FAMILY = "nglo_rt PCA"
O3D_MST_FAMILY = "Open3D PCA+MST"


def default_families() -> dict[str, Family]:
    return {
        NGLO_PCA_FAMILY: Family(NGLO_PCA_FAMILY, best_by="rmse_u"),
        O3D_MST_FAMILY: Family(O3D_MST_FAMILY, best_by="rmse_o_flip"),
    }


def default_methods(
    *,
    pca_ks: Sequence[int] = DEFAULT_PCA_KS,
    peer_k: int = DEFAULT_PEER_K,
    mst_k_orients: Sequence[int] = DEFAULT_MST_K_ORIENTS,
    jet_k: int = DEFAULT_JET_K,
    mst_timeout: float | None = DEFAULT_MST_TIMEOUT,
) -> list[Method]:
    """Every built-in method, installed or not (workers find out which can run)."""
    methods = [
        Method(f"nglo_rt PCA k={k}", _t("nglo_pca"), {"k": int(k)}, oriented=False,
               family=NGLO_PCA_FAMILY, kind="nglo_rt")
        for k in pca_ks
    ]
    methods += [
        Method("nglo_rt NGL", _t("nglo_estimate"), {"refine": False}, probe=_t("probe_nglo_estimate"),
               kind="nglo_rt"),
        Method("nglo_rt full", _t("nglo_estimate"), {"refine": True}, probe=_t("probe_nglo_estimate"),
               kind="nglo_rt"),
        Method(f"Open3D PCA k={peer_k}", _t("o3d_pca"), {"k": int(peer_k)}, probe=_t("probe_open3d"),
               oriented=False, kind="peer"),
    ]
    methods += [
        Method(f"Open3D PCA k={peer_k}+MST k={ko}", _t("o3d_pca_mst"),
               {"k": int(peer_k), "k_orient": int(ko)},
               probe=_t("probe_open3d"), family=O3D_MST_FAMILY, kind="peer", timeout=mst_timeout)
        for ko in mst_k_orients
    ]
    methods += [
        Method(f"CGAL jet k={jet_k}+MST k={jet_k}", _t("cgal_jet_mst"),
               {"k": int(jet_k), "k_orient": int(jet_k)},
               probe=_t("probe_cgal"), kind="peer"),
        Method(f"CGAL PCA k={jet_k}+MST k={jet_k}", _t("cgal_pca_mst"),
               {"k": int(jet_k), "k_orient": int(jet_k)},
               probe=_t("probe_cgal"), kind="peer"),
        Method(f"MeshLab k={peer_k}", _t("meshlab_normals"), {"k": int(peer_k)}, probe=_t("probe_pymeshlab"),
               kind="peer"),
        Method(f"pcu PCA k={peer_k}", _t("pcu_pca"), {"k": int(peer_k)}, probe=_t("probe_pcu"),
               oriented=False, kind="peer"),
    ]
    return methods


def select_methods(methods: Sequence[Method], filters: Sequence[str] | None) -> list[Method]:
    """Methods whose name contains any of the (case-insensitive) substrings; all without filters."""
    if not filters:
        return list(methods)
    subs = [f.lower() for f in filters]
    return [m for m in methods if any(s in m.name.lower() for s in subs)]
