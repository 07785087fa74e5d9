"""The public API's static types: estimate's overloads by return_confidence / return_info, the
KDTree signatures, and the typing of the package (py.typed, stubs of the compiled core)."""

from __future__ import annotations

import importlib.util
import pathlib
import subprocess
import sys
import textwrap
import typing

import numpy as np
import pytest

import nglo_rt
from nglo_rt.orient import EstimateInfo

PACKAGE = pathlib.Path(nglo_rt.__file__).parent
needs_get_overloads = pytest.mark.skipif(sys.version_info < (3, 11),
                                         reason="typing.get_overloads is Python 3.11+")


def _overload_table(func) -> dict[tuple, object]:
    """{(return_confidence, return_info) annotation pair: return type} of func's overloads."""
    table = {}
    for ov in typing.get_overloads(func):
        hints = typing.get_type_hints(ov)
        table[(hints["return_confidence"], hints["return_info"])] = hints["return"]
    return table


F, T = typing.Literal[False], typing.Literal[True]
EXPECTED = {
    (F, F): np.ndarray,
    (T, F): tuple[np.ndarray, np.ndarray],
    (F, T): tuple[np.ndarray, EstimateInfo],
    (T, T): tuple[np.ndarray, np.ndarray, EstimateInfo],
}


def _same(a, b) -> bool:
    return a == b or (typing.get_origin(a) in (tuple, typing.Tuple)
                      and typing.get_origin(b) in (tuple, typing.Tuple)
                      and typing.get_args(a) == typing.get_args(b))


@needs_get_overloads
@pytest.mark.parametrize("func", [nglo_rt.estimate, nglo_rt.NormalEstimator.estimate],
                         ids=["estimate", "NormalEstimator.estimate"])
def test_estimate_overloads_cover_every_flag_combination(func):
    table = _overload_table(func)
    for key, ret in EXPECTED.items():
        assert key in table, f"no overload for {key}"
        assert _same(table[key], ret), (key, table[key])
    # plain bools (not known statically) fall back to the union of the four
    fallback = typing.get_args(table[(bool, bool)])
    assert len(fallback) == 4


@needs_get_overloads
def test_estimate_many_overloads_are_lists_of_estimate_results():
    table = _overload_table(nglo_rt.NormalEstimator.estimate_many)
    for key, ret in EXPECTED.items():
        assert typing.get_origin(table[key]) is list
        assert _same(typing.get_args(table[key])[0], ret), (key, table[key])


@needs_get_overloads
def test_overloads_have_the_implementations_parameters():
    import inspect

    for func in (nglo_rt.estimate, nglo_rt.NormalEstimator.estimate,
                 nglo_rt.NormalEstimator.estimate_many):
        names = list(inspect.signature(func).parameters)
        for ov in typing.get_overloads(func):
            assert list(inspect.signature(ov).parameters) == names


def test_kdtree_query_annotations():
    hints = typing.get_type_hints(nglo_rt.KDTree.query)
    assert hints["return"] == tuple[np.ndarray, np.ndarray]
    assert set(hints) >= {"x", "k", "num_threads"}
    assert typing.get_type_hints(nglo_rt.KDTree.query_self)["return"] == hints["return"]


def test_package_is_typed():
    assert (PACKAGE / "py.typed").is_file()
    stub = (PACKAGE / "_core.pyi").read_text()
    assert "class KnnIndex" in stub and "def query_self" in stub


MYPY_SNIPPET = textwrap.dedent("""
    import numpy as np
    from typing import assert_type
    import nglo_rt
    from nglo_rt.orient import EstimateInfo

    pts = np.zeros((600, 3))
    est = nglo_rt.NormalEstimator()
    assert_type(nglo_rt.estimate(pts), np.ndarray)
    assert_type(nglo_rt.estimate(pts, return_confidence=True), tuple[np.ndarray, np.ndarray])
    assert_type(nglo_rt.estimate(pts, return_info=True), tuple[np.ndarray, EstimateInfo])
    assert_type(est.estimate(pts, return_confidence=True, return_info=True),
                tuple[np.ndarray, np.ndarray, EstimateInfo])
    assert_type(est.estimate_many([pts], return_info=True), list[tuple[np.ndarray, EstimateInfo]])
    distances, indices = nglo_rt.KDTree(pts).query(pts, 4, num_threads=1)
    assert_type(distances, np.ndarray)
    assert_type(nglo_rt.knn(pts, 4), tuple[np.ndarray, np.ndarray])
""")


@needs_get_overloads  # typing.assert_type is 3.11+ as well
@pytest.mark.skipif(importlib.util.find_spec("mypy") is None, reason="mypy not installed")
def test_mypy_sees_the_overloads(tmp_path):
    src = tmp_path / "use_api.py"
    src.write_text(MYPY_SNIPPET)
    proc = subprocess.run(
        [sys.executable, "-m", "mypy", "--no-incremental", "--follow-imports=silent",
         "--ignore-missing-imports", "--cache-dir", str(tmp_path / "cache"), str(src)],
        capture_output=True, text=True, timeout=600, cwd=tmp_path)
    assert proc.returncode == 0, proc.stdout + proc.stderr


SOURCE = pathlib.Path(__file__).resolve().parents[1] / "python"


@needs_get_overloads
@pytest.mark.skipif(importlib.util.find_spec("mypy") is None, reason="mypy not installed")
@pytest.mark.skipif(not (SOURCE / "nglo_rt" / "_core.pyi").is_file(), reason="no source tree")
def test_mypy_accepts_the_public_modules_with_their_stubs(tmp_path):
    # The overload implementations, and what they use of the compiled core's stubs (_core.pyi).
    files = [f"nglo_rt/{name}" for name in ("__init__.py", "estimate.py", "knn.py", "tiled.py")]
    proc = subprocess.run(
        [sys.executable, "-m", "mypy", "--no-incremental", "--follow-imports=silent",
         "--ignore-missing-imports", "--cache-dir", str(tmp_path / "cache"), *files],
        capture_output=True, text=True, timeout=600, cwd=SOURCE)
    assert proc.returncode == 0, proc.stdout + proc.stderr


def _sphere(n: int, seed: int) -> np.ndarray:
    p = np.random.default_rng(seed).normal(size=(n, 3))
    return p / np.linalg.norm(p, axis=1, keepdims=True)


def test_estimate_many_returns_what_estimate_returns_for_each_flag():
    est = nglo_rt.NormalEstimator(num_threads=2, seed=3)
    clouds = [_sphere(600, 1), _sphere(700, 2)]
    plain = est.estimate_many(clouds)
    assert [a.shape for a in plain] == [(600, 3), (700, 3)]
    with_conf = est.estimate_many(clouds, return_confidence=True)
    both = est.estimate_many(iter(clouds), return_confidence=True, return_info=True)
    for cloud, p, (n, c), (n2, c2, info) in zip(clouds, plain, with_conf, both):
        single_n, single_c = est.estimate(cloud, return_confidence=True)
        np.testing.assert_array_equal(n, single_n)
        np.testing.assert_array_equal(c, single_c)
        np.testing.assert_array_equal(p, n)
        np.testing.assert_array_equal(n2, n)
        np.testing.assert_array_equal(c2, c)
        assert c.shape == (len(cloud),) and c.dtype == np.float32
        assert isinstance(info, EstimateInfo)


def test_estimate_many_checks_its_options_before_the_first_cloud():
    est = nglo_rt.NormalEstimator(num_threads=1, refine=False)

    def clouds():
        raise AssertionError("a cloud was read before the options were checked")
        yield

    with pytest.raises(ValueError, match="return_confidence needs refine=True"):
        est.estimate_many(clouds(), return_confidence=True)
    with pytest.raises(TypeError, match="return_info must be True or False"):
        est.estimate_many(clouds(), return_info="yes")
    with pytest.raises(ValueError, match="tile_points"):
        est.estimate_many(clouds(), tile_points=5)
    with pytest.raises(TypeError):
        est.estimate_many([_sphere(100, 0)], refine=True)  # not an option of estimate either
