"""Run normal-estimation methods side by side on the benchmark clouds.

Isolation
    Every method runs in its own worker process (``multiprocessing`` "spawn"
    context), started with ``OMP_NUM_THREADS`` and the other thread-count
    variables in :data:`THREAD_ENV_VARS` set to the run's thread count before
    the interpreter starts, so peers never see more threads than ours. The
    worker stays alive across clouds; the parent sends it one cloud at a time
    and waits at most ``timeout`` seconds for the answer. A worker that does
    not answer in time is killed (SIGKILL) and the cloud recorded as
    ``timeout``; one that dies is recorded as ``crashed``; an exception in the
    method is recorded as ``error`` (wrong output shape too). A killed or dead
    worker is started afresh for the next cloud. Worker stdout/stderr go to
    ``<out>/logs/<method>.log``.

What is measured (in the worker, around the method call alone)
    ``seconds``: ``time.perf_counter`` wall time of ``f(points, threads)``
    including turning its result into a numpy array (not the transfer of the
    cloud to or from the worker). ``seconds_per_100k`` scales it linearly to
    100 000 points. ``peak_mem_mb``: peak resident-set growth during the call,
    ``VmHWM`` after the call minus ``VmRSS`` before it, with the high-water
    mark reset just before the call by writing ``5`` to
    ``/proc/self/clear_refs`` (Linux >= 4.0), and free heap memory handed back
    to the OS first (``gc.collect()`` + glibc ``malloc_trim(0)``) so pages an
    earlier call freed but kept resident do not hide this call's use (memory
    kept by other allocators, e.g. a method's own pools, can still be
    under-counted after its first call). The input cloud is already in
    the worker, so it is not counted; the returned normals are. Where the
    reset is not possible the worker falls back to ``ru_maxrss`` after the
    call minus ``VmRSS`` before (an upper bound only when this call set the
    process's peak), and records ``mem_method`` accordingly.

Metrics
    Methods estimate normals at every point of each cloud; the parent scores
    the prediction on the cloud's ``eval_idx`` with
    :func:`nglo_rt.bench.metrics.cloud_metrics`.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import multiprocessing as mp
import os
import sys
import time
import traceback
from pathlib import Path
from typing import Any, Iterator, Sequence

import numpy as np

from . import metrics as _metrics
from .datasets import CATEGORIES, list_shapes, load_cloud
from .methods import Method, MethodUnavailable, default_families, default_methods, resolve_target

__all__ = [
    "THREAD_ENV_VARS",
    "DEFAULT_TIMEOUT",
    "STARTUP_TIMEOUT",
    "QUICK_SHAPES",
    "QUICK_CATEGORIES",
    "QUICK_POINTS",
    "BenchResult",
    "run_benchmark",
]

#: Thread-count variables set in every worker before it starts.
THREAD_ENV_VARS = (
    "OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMEXPR_NUM_THREADS",
    "VECLIB_MAXIMUM_THREADS", "BLIS_NUM_THREADS", "TBB_NUM_THREADS", "NGLO_RT_NUM_THREADS",
)
#: Seconds a method may take on one cloud.
DEFAULT_TIMEOUT = 120.0
#: Seconds a worker may take to start, import its method and run its probe.
STARTUP_TIMEOUT = 120.0

#: ``--quick``: five shapes (meshes replaced by procedural ones when absent), two categories, 20k points.
QUICK_SHAPES = ("cow-low-resolution", "fertility", "sphere", "box_union", "wavy_sheet")
QUICK_FALLBACK_SHAPES = ("donut", "star_prism")
QUICK_CATEGORIES = ("no_noise", "noise_med")
QUICK_POINTS = 20_000
#: ``--reduced``: eight shapes (four meshes, four procedural) x three categories at the full 100k
#: points, 33 minutes on 2 shared cores (the full protocol takes about 2 hours, over half of it
#: Open3D's MST rows and their timeouts).
REDUCED_SHAPES = ("cow-low-resolution", "fertility", "hand_closed", "nut",
                  "sphere", "rounded_box", "star_prism", "wavy_sheet")
REDUCED_FALLBACK_SHAPES = ("donut", "cone", "pipe", "icosahedron")
REDUCED_CATEGORIES = ("no_noise", "noise_med", "density_gradient")

_PGP_KEYS = ("pgp_u", "pgp_o", "pgp_o_flip")


# =========================================================================== worker side


def _read_status_kb(*fields: str) -> dict[str, int]:
    out: dict[str, int] = {}
    try:
        with open("/proc/self/status") as fh:
            for line in fh:
                key, _, value = line.partition(":")
                if key in fields:
                    out[key] = int(value.split()[0])
    except OSError:
        pass
    return out


def _reset_peak() -> bool:
    try:
        with open("/proc/self/clear_refs", "w") as fh:
            fh.write("5")
        return True
    except OSError:
        return False


def _release_free_memory() -> None:
    """Give freed heap memory back to the OS, so the next call's RSS growth is
    not hidden by pages an earlier call left on glibc's free lists."""
    import gc

    gc.collect()
    try:
        import ctypes

        ctypes.CDLL("libc.so.6").malloc_trim(0)
    except (OSError, AttributeError):
        pass


#: module imported by a method -> its distribution name (for versions in the report).
_DISTRIBUTIONS = {"nglo_rt": "nglo_rt", "numpy": "numpy", "open3d": "open3d", "CGAL": "cgal",
                  "point_cloud_utils": "point-cloud-utils", "pymeshlab": "pymeshlab"}


def _module_versions() -> dict[str, str]:
    from importlib import metadata

    out = {}
    for module, dist in _DISTRIBUTIONS.items():
        if module in sys.modules:
            try:
                out[dist] = metadata.version(dist)
            except metadata.PackageNotFoundError:
                out[dist] = str(getattr(sys.modules[module], "__version__", "?"))
    return out


def _worker_main(conn, target: str, params: dict, probe: str | None, threads: int,
                 log_path: str | None) -> None:
    """Entry point of a worker process (module level, so "spawn" can import it)."""
    if log_path:
        fd = os.open(log_path, os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o644)
        os.dup2(fd, 1)
        os.dup2(fd, 2)
        os.close(fd)
        sys.stdout = os.fdopen(1, "w", buffering=1, closefd=False)
        sys.stderr = os.fdopen(2, "w", buffering=1, closefd=False)
    import faulthandler

    faulthandler.enable()
    for var in THREAD_ENV_VARS:  # normally inherited already; harmless repeat
        os.environ[var] = str(threads)
    print(f"--- worker pid {os.getpid()} for {target} {params}", flush=True)
    try:
        fn = resolve_target(target)
        if probe:
            resolve_target(probe)(**params)
    except (MethodUnavailable, ImportError, NotImplementedError, OSError) as exc:
        conn.send(("unavailable", f"{type(exc).__name__}: {exc}"))
        return
    except BaseException as exc:  # noqa: BLE001 - report anything
        conn.send(("unavailable", f"probe failed: {type(exc).__name__}: {exc}"))
        return
    conn.send(("ready", _module_versions()))
    while True:
        try:
            msg = conn.recv()
        except EOFError:
            return
        if msg[0] != "run":
            return
        points = msg[1]
        _release_free_memory()
        rss0 = _read_status_kb("VmRSS").get("VmRSS")
        reset = _reset_peak()
        t0 = time.perf_counter()
        try:
            normals = np.asarray(fn(points, threads, **params))
            seconds = time.perf_counter() - t0
        except NotImplementedError as exc:
            conn.send(("unavailable", f"NotImplementedError: {exc}"))
            return
        except BaseException as exc:  # noqa: BLE001
            traceback.print_exc()
            conn.send(("error", f"{type(exc).__name__}: {exc}"))
            continue
        if reset:
            peak = _read_status_kb("VmHWM").get("VmHWM")
            mem_method = "VmHWM-reset"
        else:
            import resource

            peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
            mem_method = "ru_maxrss"
        mem = (peak - rss0) / 1024.0 if (peak is not None and rss0 is not None) else None
        if normals.shape != points.shape:
            conn.send(("error", f"bad output shape {normals.shape}, expected {points.shape}"))
            continue
        conn.send(("ok", normals, seconds, mem, mem_method))


@contextlib.contextmanager
def _environ(values: dict[str, str]) -> Iterator[None]:
    old = {k: os.environ.get(k) for k in values}
    os.environ.update(values)
    try:
        yield
    finally:
        for k, v in old.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


# =========================================================================== parent side


class _Worker:
    """A live worker process for one method."""

    def __init__(self, method: Method, threads: int, log_path: Path | None, startup_timeout: float):
        self.method = method
        ctx = mp.get_context("spawn")
        self.conn, child = ctx.Pipe(duplex=True)
        self.proc = ctx.Process(
            target=_worker_main,
            args=(child, method.target, dict(method.params), method.probe, threads,
                  str(log_path) if log_path else None),
            name=f"nglo-bench-{method.name}", daemon=True,
        )
        with _environ({v: str(threads) for v in THREAD_ENV_VARS}):
            self.proc.start()
        child.close()
        self.ready = False
        self.versions: dict[str, str] = {}
        self.reason = ""
        if not self.conn.poll(startup_timeout):
            self.kill()
            self.reason = f"worker did not start within {startup_timeout:g} s"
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

    def call(self, points: np.ndarray, timeout: float) -> dict[str, Any]:
        try:
            self.conn.send(("run", points))
        except (OSError, BrokenPipeError):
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
            _, normals, seconds, mem, mem_method = msg
            return {"status": "ok", "normals": normals, "seconds": float(seconds),
                    "peak_mem_mb": None if mem is None else float(mem), "mem_method": mem_method}
        if msg[0] == "unavailable":
            self.kill()
            return {"status": "unavailable", "error": msg[1]}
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


@dataclasses.dataclass
class BenchResult:
    """Everything a run produced.

    Attributes:
        config: the run's settings (JSON-able).
        methods: per method: name, target, params, kind, oriented, family,
            available, reason (why not available), versions.
        clouds: per cloud: name, shape, category, n_points, closed.
        records: one per (available method, cloud): method, shape, category,
            cloud, n_points, status (``ok``/``error``/``timeout``/``crashed``),
            error, seconds, seconds_per_100k, peak_mem_mb, mem_method, and for
            ``ok`` records the :func:`~nglo_rt.bench.metrics.cloud_metrics`
            values under ``metrics`` (PGP curves as lists).
        errors: (method, cloud name) -> {"oriented": (n_eval,) errors after
            the flip rule, "unoriented": (n_eval,)} float32, for pictures.
        families: family name -> :class:`~nglo_rt.bench.methods.Family`.
        cloud_failures: clouds that could not be loaded (name, error).
        wall_seconds: wall time of the whole run.
    """

    config: dict
    methods: list[dict]
    clouds: list[dict]
    records: list[dict]
    errors: dict
    families: dict
    cloud_failures: list[dict]
    wall_seconds: float = 0.0

    def method_names(self, *, available_only: bool = True) -> list[str]:
        return [m["name"] for m in self.methods if m["available"] or not available_only]

    def to_json(self) -> dict:
        return {
            "config": self.config,
            "methods": self.methods,
            "families": {k: dataclasses.asdict(v) for k, v in self.families.items()},
            "clouds": self.clouds,
            "cloud_failures": self.cloud_failures,
            "records": self.records,
            "wall_seconds": self.wall_seconds,
        }


def _jsonable_metrics(m: dict) -> dict:
    out = {}
    for k, v in m.items():
        if isinstance(v, np.ndarray):
            out[k] = [round(float(x), 6) for x in v]
        elif isinstance(v, (bool, np.bool_)):
            out[k] = bool(v)
        else:
            out[k] = float(v)
    return out


def _score(pred: np.ndarray, cloud) -> tuple[dict, dict]:
    """(cloud_metrics on eval_idx, per-eval-point float32 errors for the pictures:
    oriented after the flip rule, and unoriented)."""
    cm = _metrics.cloud_metrics(pred, cloud.normals, cloud.eval_idx)
    sub_pred, sub_gt = pred[cloud.eval_idx], cloud.normals[cloud.eval_idx]
    err_o = _metrics.angular_errors(sub_pred, sub_gt, oriented=True)
    if cm["flipped"]:
        length = np.linalg.norm(np.asarray(sub_pred, np.float64), axis=1)
        valid = np.isfinite(length) & (length > 0)
        err_o = np.where(valid, 180.0 - err_o, 180.0)  # invalid rows stay the worst
    err_u = _metrics.angular_errors(sub_pred, sub_gt, oriented=False)
    return cm, {"oriented": err_o.astype(np.float32), "unoriented": err_u.astype(np.float32)}


def _safe_name(name: str) -> str:
    return "".join(c if c.isalnum() or c in "-_." else "_" for c in name)


def _log(msg: str, quiet: bool) -> None:
    if not quiet:
        print(msg, file=sys.stderr, flush=True)


def resolve_shapes(shapes: Sequence[str] | None, *, subset: str = "full", mesh_dir=None) -> list[str]:
    """The shapes of a run: the given ones, else those of ``subset`` (``"full"``: every
    benchmark shape; ``"quick"`` / ``"reduced"``: :data:`QUICK_SHAPES` / :data:`REDUCED_SHAPES`,
    with procedural stand-ins for meshes that are not there)."""
    if shapes:
        return list(shapes)
    available = list_shapes(mesh_dir=mesh_dir)
    if subset == "full":
        return available
    wanted, fallback = {"quick": (QUICK_SHAPES, QUICK_FALLBACK_SHAPES),
                        "reduced": (REDUCED_SHAPES, REDUCED_FALLBACK_SHAPES)}[subset]
    picked = [s for s in wanted if s in available]
    for s in fallback:
        if len(picked) >= len(wanted):
            break
        if s in available and s not in picked:
            picked.append(s)
    return picked


def run_benchmark(
    *,
    shapes: Sequence[str] | None = None,
    categories: Sequence[str] | None = None,
    methods: Sequence[Method] | None = None,
    extra_methods: Sequence[Method] = (),
    n_points: int = 100_000,
    n_eval: int = 5000,
    threads: int = 2,
    timeout: float = DEFAULT_TIMEOUT,
    startup_timeout: float = STARTUP_TIMEOUT,
    seed: int = 0,
    mesh_dir: str | os.PathLike | None = None,
    cache_dir: str | os.PathLike | None = None,
    log_dir: str | os.PathLike | None = None,
    families: dict | None = None,
    progress_path: str | os.PathLike | None = None,
    quiet: bool = False,
) -> BenchResult:
    """Run every method on every (shape, category) cloud.

    Args:
        shapes: shape names; default every benchmark shape (:func:`list_shapes`).
        categories: default :data:`~nglo_rt.bench.datasets.CATEGORIES`.
        methods: default :func:`~nglo_rt.bench.methods.default_methods`.
        extra_methods: appended to ``methods`` (the hook for custom/test methods).
        n_points, n_eval, seed, mesh_dir, cache_dir: cloud generation (see
            :func:`~nglo_rt.bench.datasets.load_cloud`).
        threads: thread count given to every method and its worker's thread variables.
        timeout: seconds per method and cloud before the worker is killed
            (a method's own ``timeout``, when set, replaces it).
        startup_timeout: seconds a worker may take to start and probe its method.
        log_dir: folder for worker logs (none: workers inherit stdout/stderr).
        families: default :func:`~nglo_rt.bench.methods.default_families`.
        progress_path: if given, every record is appended to this JSON-lines
            file as soon as it exists (partial results of a long run).
        quiet: no progress lines on stderr.
    """
    t_run = time.perf_counter()
    shapes = resolve_shapes(shapes, mesh_dir=mesh_dir)
    categories = list(CATEGORIES if categories is None else categories)
    for c in categories:
        if c not in CATEGORIES:
            raise ValueError(f"unknown category {c!r}; expected some of {CATEGORIES}")
    methods = list(default_methods() if methods is None else methods) + list(extra_methods)
    names = [m.name for m in methods]
    if len(set(names)) != len(names):
        raise ValueError(f"method names must be unique: {names}")
    families = dict(default_families() if families is None else families)
    if log_dir is not None:
        Path(log_dir).mkdir(parents=True, exist_ok=True)

    def log_path(m: Method) -> Path | None:
        return Path(log_dir) / f"{_safe_name(m.name)}.log" if log_dir is not None else None

    info = {m.name: {"name": m.name, "target": m.target, "params": dict(m.params), "kind": m.kind,
                     "oriented": m.oriented, "family": m.family, "available": None, "reason": "",
                     "versions": {}} for m in methods}
    workers: dict[str, _Worker] = {}
    records: list[dict] = []
    errors: dict = {}
    clouds: list[dict] = []
    cloud_failures: list[dict] = []
    pairs = [(s, c) for s in shapes for c in categories]
    progress = None
    if progress_path is not None:
        Path(progress_path).parent.mkdir(parents=True, exist_ok=True)
        progress = open(progress_path, "w")
    try:
        for ci, (shape, category) in enumerate(pairs, 1):
            try:
                cloud = load_cloud(shape, category, n_points=n_points, n_eval=n_eval, seed=seed,
                                   mesh_dir=mesh_dir, cache_dir=cache_dir)
            except Exception as exc:  # noqa: BLE001 - a broken mesh must not end the run
                cloud_failures.append({"name": f"{shape}/{category}",
                                       "error": f"{type(exc).__name__}: {exc}"})
                _log(f"[{ci}/{len(pairs)}] {shape}/{category}: cannot load: {exc}", quiet)
                continue
            clouds.append({"name": cloud.name, "shape": shape, "category": category,
                           "n_points": cloud.n_points, "closed": cloud.closed})
            line = []
            for m in methods:
                if info[m.name]["available"] is False:
                    continue
                limit = timeout if m.timeout is None else float(m.timeout)
                w = workers.get(m.name)
                if w is None or not w.alive:
                    w = _Worker(m, threads, log_path(m), startup_timeout)
                    if w.ready:
                        workers[m.name] = w
                        info[m.name].update(available=True, versions=w.versions)
                    elif info[m.name]["available"] is None:  # never started: not available here
                        info[m.name].update(available=False, reason=w.reason)
                        _log(f"  {m.name}: not available ({w.reason})", quiet)
                        continue
                res = (w.call(cloud.points, limit) if w.ready
                       else {"status": "crashed", "error": f"worker restart failed: {w.reason}"})
                if res["status"] == "unavailable":
                    info[m.name].update(available=False, reason=res["error"])
                    records[:] = [r for r in records if r["method"] != m.name]
                    for key in [k for k in errors if k[0] == m.name]:
                        del errors[key]
                    _log(f"  {m.name}: not available ({res['error']})", quiet)
                    continue
                rec = {"method": m.name, "shape": shape, "category": category, "cloud": cloud.name,
                       "n_points": cloud.n_points, "status": res["status"], "error": res.get("error"),
                       "timeout_s": limit, "seconds": None, "seconds_per_100k": None,
                       "peak_mem_mb": None, "mem_method": None, "metrics": None}
                if res["status"] == "ok":
                    cm, errors[(m.name, cloud.name)] = _score(res["normals"], cloud)
                    rec.update(seconds=res["seconds"], seconds_per_100k=res["seconds"] * 1e5 / cloud.n_points,
                               peak_mem_mb=res["peak_mem_mb"], mem_method=res["mem_method"],
                               metrics=_jsonable_metrics(cm))
                    line.append(f"{m.name}: {cm['rmse_u']:.1f}/{cm['rmse_o_flip']:.1f} {res['seconds']:.2f}s")
                else:
                    line.append(f"{m.name}: {res['status'].upper()}")
                records.append(rec)
                if progress is not None:
                    progress.write(json.dumps(rec) + "\n")
                    progress.flush()
            _log(f"[{ci}/{len(pairs)}] {cloud.name} (RMSE_U/RMSE_O flip, time): " + " | ".join(line), quiet)
    finally:
        for w in workers.values():
            w.close()
        if progress is not None:
            progress.close()
    for m in methods:
        if info[m.name]["available"] is None:  # never tried (no cloud loaded)
            info[m.name].update(available=False, reason="not run (no cloud)")
    config = {
        "shapes": shapes, "categories": categories, "n_points": n_points, "n_eval": n_eval,
        "threads": threads, "timeout": timeout, "seed": seed,
        "method_timeouts": {m.name: m.timeout for m in methods if m.timeout is not None},
        "mesh_dir": None if mesh_dir is None else str(mesh_dir),
        "cache_dir": None if cache_dir is None else str(cache_dir),
        "mem_measure": "peak RSS growth during the call (VmHWM after - VmRSS before, HWM reset)",
        "time_measure": "perf_counter around the method call in its worker; s/100k scaled linearly",
        "python": sys.version.split()[0], "cpu_count": os.cpu_count(),
    }
    return BenchResult(config=config, methods=[info[m.name] for m in methods], clouds=clouds,
                       records=records, errors=errors, families=families,
                       cloud_failures=cloud_failures, wall_seconds=time.perf_counter() - t_run)


def write_json(result: BenchResult, path: str | os.PathLike) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(json.dumps(result.to_json(), indent=1, allow_nan=True))
    os.replace(tmp, path)
    return path
