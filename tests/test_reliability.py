"""Named regressions for resource limits, interrupts and numeric extremes (issue list 'reliability').

Each test reproduces a failure of an earlier build (an abort, a hang, a leak, a wrong or
misleading result) and checks the behaviour that replaced it.
"""

from __future__ import annotations

import ctypes
import importlib
import os
import signal
import subprocess
import sys
import textwrap
import threading
import time

import numpy as np
import pytest

import nglo_rt
from nglo_rt import _paths
from nglo_rt.gvo import MODELS_DIR, onnxruntime_library
from synthetic_shapes import torus
from c_api_structs import EstimateOptions as _Options

estimate_module = importlib.import_module("nglo_rt.estimate")  # the module, not the function


def _run_python(code: str, timeout: float = 180) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", textwrap.dedent(code)], capture_output=True,
                          text=True, timeout=timeout)


def _torus(n=1500, seed=0):
    return torus(n, np.random.default_rng(seed))


# --- threads ---------------------------------------------------------------------------------

def test_failed_thread_start_falls_back_to_fewer_threads():
    # 200 threads of 8 MB stacks cannot all start under a 1.5 GB address-space limit: the call
    # used to abort (std::terminate); now the threads that started do all the work.
    proc = _run_python("""
        import resource
        import numpy as np
        import nglo_rt
        pts = np.random.default_rng(0).random((256_000, 3))
        expected = nglo_rt.knn(pts, 4, num_threads=1)
        resource.setrlimit(resource.RLIMIT_AS, (1_500_000_000, 1_500_000_000))
        got = nglo_rt.knn(pts, 4, num_threads=200)
        assert all((a == b).all() for a, b in zip(got, expected))
        print("same")
    """)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == "same"


def test_estimator_under_memory_limit_does_not_hang():
    # onnxruntime waited forever for a pool it could only partly create; it now gets at most
    # the hardware threads, and the core's own pool shrinks to what the system allows.
    proc = _run_python("""
        import resource
        import numpy as np
        import nglo_rt
        pts = np.random.default_rng(1).normal(size=(600, 3))
        pts /= np.linalg.norm(pts, axis=1, keepdims=True)
        expected = nglo_rt.NormalEstimator(num_threads=2).estimate(pts)
        resource.setrlimit(resource.RLIMIT_AS, (2_500_000_000, 2_500_000_000))
        got = nglo_rt.NormalEstimator(num_threads=200).estimate(pts)
        assert (got == expected).all()
        print("same")
    """, timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == "same"


@pytest.mark.parametrize("threads", [257, 1000, 2**31, 99999999999])
def test_too_many_threads_is_one_clear_error(threads):
    pts = np.random.default_rng(0).random((100, 3))
    for call in (lambda: nglo_rt.knn(pts, 4, num_threads=threads),
                 lambda: nglo_rt.estimate(pts, refine=False, num_threads=threads),
                 lambda: nglo_rt.NormalEstimator(num_threads=threads)):
        with pytest.raises(ValueError, match=r"num_threads must be \[1, 256\]") as err:
            call()
        assert "\n" not in str(err.value)


def test_cli_too_many_threads_is_one_line(tmp_path, capsys):
    from nglo_rt import cli

    src = tmp_path / "in.xyz"
    np.savetxt(src, np.random.default_rng(0).random((50, 3)))
    rc = cli.main(["estimate", str(src), "-o", str(tmp_path / "out.ply"), "--threads",
                   "99999999999", "--no-refine", "--quiet"])
    err = capsys.readouterr().err.strip()
    assert rc != 0
    assert err.startswith("nglo-rt: error:") and "num_threads" in err and "\n" not in err


def _thread_count() -> int:
    return len(os.listdir("/proc/self/task"))


def test_estimate_does_not_keep_an_estimator_per_seed():
    pts, _ = _torus(600)
    nglo_rt.estimate(pts, refine=False, seed=0, num_threads=2)
    before = _thread_count()
    for seed in range(1, 25):
        nglo_rt.estimate(pts, refine=False, seed=seed, num_threads=2)
    assert _thread_count() <= before
    assert len(estimate_module._cache) <= estimate_module._CACHE_SIZE


def test_estimate_cache_is_bounded_and_untouched_by_bad_input():
    pts, _ = _torus(600)
    for threads in range(1, 8):
        nglo_rt.estimate(pts, refine=False, num_threads=threads)
    assert len(estimate_module._cache) <= estimate_module._CACHE_SIZE
    keys = list(estimate_module._cache)
    with pytest.raises(ValueError):
        nglo_rt.estimate(np.full((600, 3), np.nan), refine=False, num_threads=9)
    assert list(estimate_module._cache) == keys


def test_seed_is_per_call_not_per_estimator():
    pts, _ = _torus(600)
    est = nglo_rt.NormalEstimator(num_threads=2, refine=False)
    a = est.estimate(pts, seed=3)
    b = nglo_rt.NormalEstimator(num_threads=2, refine=False, seed=3).estimate(pts)
    np.testing.assert_array_equal(a, b)


@pytest.mark.parametrize("value", ["no", 0, 1, None, "False"])
def test_refine_accepts_bools_only(value):
    pts, _ = _torus(600)
    with pytest.raises(TypeError, match="refine must be True or False"):
        nglo_rt.estimate(pts, refine=value)
    with pytest.raises(TypeError, match="refine must be True or False"):
        nglo_rt.NormalEstimator(refine=value)


# --- interrupts -------------------------------------------------------------------------------

def test_ctrl_c_stops_a_running_estimate_promptly():
    # SIGINT used to wait for the whole C++ stage (seconds at 100k points).
    proc = subprocess.Popen([sys.executable, "-c", textwrap.dedent("""
        import signal, sys, time
        import numpy as np
        import nglo_rt
        # Python leaves SIGINT alone when it starts ignored (a job started in the background
        # by a non-interactive shell); the test is about the estimate, so take it back.
        signal.signal(signal.SIGINT, signal.default_int_handler)
        rng = np.random.default_rng(0)
        pts = rng.normal(size=(100_000, 3))
        pts /= np.linalg.norm(pts, axis=1, keepdims=True)
        est = nglo_rt.NormalEstimator(num_threads=2)
        print("ready", flush=True)
        try:
            est.estimate(pts)
        except KeyboardInterrupt:
            print("interrupted", time.monotonic(), flush=True)
            sys.exit(3)
        print("finished", flush=True)
    """)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline().strip() == "ready"
        time.sleep(1.5)  # well inside the run (several seconds at 100k points)
        sent = time.monotonic()
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=60)
    finally:
        proc.kill()
    assert proc.returncode == 3, (out, err)
    word, when = out.split()
    assert word == "interrupted"
    assert float(when) - sent < 2.0  # the stage stopped, not the whole job (typ. < 0.1 s)


def _lib():
    lib = ctypes.CDLL(str(_paths.library_dir() / "libnglo_rt.so"))
    lib.nglo_last_error.restype = ctypes.c_char_p
    return lib


def _c_estimator(lib, threads=2):
    est = ctypes.c_void_p()
    status = lib.nglo_estimator_create(str(MODELS_DIR).encode(), str(onnxruntime_library()).encode(),
                                       threads, ctypes.byref(est))
    assert status == 0, lib.nglo_last_error()
    return est


def test_c_api_cancel_flag_stops_the_call():
    lib = _lib()
    est = _c_estimator(lib)
    try:
        rng = np.random.default_rng(0)
        pts = rng.normal(size=(100_000, 3))
        pts /= np.linalg.norm(pts, axis=1, keepdims=True)
        normals = np.zeros((len(pts), 3), np.float32)
        flag = ctypes.c_int(0)
        opts = _Options()
        lib.nglo_estimate_options_init_sized(ctypes.byref(opts), ctypes.sizeof(opts))
        assert opts.struct_size == ctypes.sizeof(_Options)
        opts.cancel = ctypes.pointer(flag)
        setter = threading.Timer(1.0, lambda: setattr(flag, "value", 1))
        setter.start()
        start = time.monotonic()
        status = lib.nglo_estimate_ex(est, pts.ctypes.data_as(ctypes.c_void_p), ctypes.c_size_t(len(pts)),
                                      ctypes.byref(opts), normals.ctypes.data_as(ctypes.c_void_p),
                                      None, None)
        elapsed = time.monotonic() - start
        setter.join()
        assert status == 4  # NGLO_CANCELLED
        assert lib.nglo_last_error() == b"cancelled"
        assert elapsed < 3.0  # a full run of 100k points takes several times longer
    finally:
        lib.nglo_estimator_destroy(est)


def test_c_api_missing_model_dir_is_invalid_argument(tmp_path):
    lib = _lib()
    est = ctypes.c_void_p()
    status = lib.nglo_estimator_create(str(tmp_path / "nowhere").encode(),
                                       str(onnxruntime_library()).encode(), 2, ctypes.byref(est))
    assert status == 1  # NGLO_INVALID_ARGUMENT
    assert b"gvo.onnx" in lib.nglo_last_error()
    assert not est.value


def test_c_api_too_many_threads_is_invalid_argument():
    lib = _lib()
    pts = np.random.default_rng(0).random((100, 3))
    idx = np.zeros((100, 4), np.int64)
    dist = np.zeros((100, 4), np.float32)
    status = lib.nglo_knn(pts.ctypes.data_as(ctypes.c_void_p), ctypes.c_size_t(100), None,
                          ctypes.c_size_t(100), ctypes.c_size_t(4), 100000,
                          idx.ctypes.data_as(ctypes.c_void_p), dist.ctypes.data_as(ctypes.c_void_p))
    assert status == 1
    assert b"num_threads" in lib.nglo_last_error()


# --- numeric extremes ------------------------------------------------------------------------

def _angles(a, b):
    return np.degrees(np.arccos(np.clip(np.sum(a * b, axis=1), -1, 1)))


@pytest.mark.parametrize("scale", [2.0**130, 2.0**-300, 2.0**300, 2.0**-1000])
def test_power_of_two_scales_give_the_same_normals(scale):
    pts, _ = _torus()
    expected = nglo_rt.estimate(pts, refine=False, num_threads=2)
    np.testing.assert_array_equal(nglo_rt.estimate(pts * scale, refine=False, num_threads=2),
                                  expected)


@pytest.mark.parametrize("scale", [1e39, 1e-90, 1e95, 1e-310, 1e300])
def test_extreme_scales_give_the_same_normals(scale):
    # 1e39 used to fail as "non-finite queries", 1e+-90 gave wrong normals, subnormal
    # coordinates raised std::bad_alloc.
    pts, _ = _torus()
    expected = nglo_rt.estimate(pts, refine=False, num_threads=2)
    got = nglo_rt.estimate(pts * scale, refine=False, num_threads=2)
    assert np.isfinite(got).all()
    np.testing.assert_allclose(np.linalg.norm(got, axis=1), 1, atol=1e-5)
    assert np.mean(_angles(got, expected) < 2) >= 0.99


def test_georeferenced_offset_gives_the_same_normals():
    pts, _ = _torus()
    expected = nglo_rt.estimate(pts, refine=False, num_threads=2)
    got = nglo_rt.estimate(pts * 25 + [4.5e6, 5.4e6, 310.0], refine=False, num_threads=2)
    assert np.mean(_angles(got, expected) < 2) >= 0.99


def test_flat_tiny_cloud_far_along_its_flat_axis():
    # x, y span 1e-300 while z is 1e10 for every point: scaling x, y up would overflow z.
    g = np.random.default_rng(0).random((600, 2))
    pts = np.column_stack([g * 1e-300, np.full(600, 1e10)])
    normals = nglo_rt.estimate(pts, refine=False, orient="up")
    assert np.all(normals[:, 2] > 0.99)


def test_extent_beyond_float64_is_a_clear_error():
    pts, _ = _torus(600)
    pts = pts * 1e308
    with pytest.raises(ValueError, match="float64 range"):
        nglo_rt.estimate(pts, refine=False)


def test_coincident_points_are_a_clear_error():
    with pytest.raises(ValueError, match="coincide"):
        nglo_rt.estimate(np.ones((600, 3)), refine=False)


def test_knn_refuses_extents_whose_squared_distances_overflow():
    # Found by the C API fuzzer: with squared distances of inf, rows came back partly unwritten
    # (uninitialised indices and distances) and NGLO_OK.
    with pytest.raises(ValueError, match="overflow float64"):
        nglo_rt.knn(np.array([[1e200, 0, 0], [0, 0, 0]]), 2)
    with pytest.raises(ValueError, match="overflow float64"):
        nglo_rt.knn(np.array([[0, 0, 0], [1, 0, 0], [2e200, 0, 0]]), 3,
                    queries=np.array([[1e200, 0, 0]]))
    dist, idx = nglo_rt.knn(np.array([[1e140, 0, 0], [0, 0, 0]]), 2)
    np.testing.assert_array_equal(idx, [[0, 1], [1, 0]])  # every row complete


def test_estimate_near_the_float64_limit():
    pts, _ = _torus()
    expected = nglo_rt.estimate(pts, refine=False, num_threads=2)
    got = nglo_rt.estimate(pts * 2.0**1000 + 1.5e308, refine=False, num_threads=2)
    assert np.mean(_angles(got, expected) < 2) >= 0.99
