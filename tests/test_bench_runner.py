"""Tests for the normals benchmark runner (nglo_rt.bench.runner / report / methods).

One small real run (2 procedural shapes x 2 categories, 3000 points) with our
PCA and deliberately broken test methods from tests/bench_fake_methods.py,
whose functions the spawned workers load by file path. Properties only, no
golden numbers.
"""

import json
import math
import time
from pathlib import Path

import numpy as np
import pytest

from nglo_rt.bench import report, runner
from nglo_rt.bench.__main__ import main as bench_main
from nglo_rt.bench.methods import Family, Method, default_methods, resolve_target, select_methods

FAKES = Path(__file__).with_name("bench_fake_methods.py")
SHAPES = ["wavy_sheet", "sphere"]  # the flat one first: timeouts, then a restarted worker
CATS = ["no_noise", "noise_med"]
N = 3000
TIMEOUT = 1.5


def _fake(name, fn, **kw):
    return Method(name, f"{FAKES}:{fn}", **kw)


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("bench")
    methods = [m for m in default_methods(pca_ks=(8, 16)) if m.name.startswith("nglo_rt PCA")]
    extra = [
        _fake("fake hang", "hang_on_flat"),
        _fake("fake boom", "boom"),
        _fake("fake crash", "crash"),
        _fake("fake first fails", "fail_first", oriented=False),
        _fake("fake not implemented", "not_implemented"),
        _fake("fake wrong shape", "wrong_shape"),
        Method("fake missing module", "no_such_module_xyz:f"),
    ]
    t0 = time.perf_counter()
    result = runner.run_benchmark(
        shapes=SHAPES, categories=CATS, methods=methods, extra_methods=extra, n_points=N, n_eval=500,
        threads=1, timeout=TIMEOUT, cache_dir=tmp / "cache", log_dir=tmp / "out" / "logs", quiet=True,
    )
    wall = time.perf_counter() - t0
    paths = report.write_outputs(result, tmp / "out")
    return result, paths, wall


def _recs(result, method):
    return [r for r in result.records if r["method"] == method]


def test_run_does_not_hang(run):
    result, _, wall = run
    n_clouds = len(SHAPES) * len(CATS)
    assert len(result.clouds) == n_clouds
    # 2 timeouts plus worker restarts; far below what a hang would take.
    assert wall < n_clouds * TIMEOUT + 60


def test_our_pca_has_metrics_for_every_cloud(run):
    result, _, _ = run
    for name in ("nglo_rt PCA k=8", "nglo_rt PCA k=16"):
        recs = _recs(result, name)
        assert sorted(r["cloud"] for r in recs) == sorted(c["name"] for c in result.clouds)
        for r in recs:
            assert r["status"] == "ok", r
            m = r["metrics"]
            assert 0 <= m["rmse_u"] <= 90 and 0 <= m["rmse_o_flip"] <= m["rmse_o"] + 1e-9 <= 180 + 1e-9
            assert len(m["pgp_o"]) == 91
            assert r["seconds"] > 0 and r["seconds_per_100k"] == pytest.approx(r["seconds"] * 1e5 / N)
            assert r["peak_mem_mb"] is not None and r["peak_mem_mb"] > -1
        # The clean sphere is easy for PCA.
        sphere = next(r for r in recs if r["cloud"] == "sphere/no_noise")
        assert sphere["metrics"]["rmse_u"] < 10


def test_timeouts_are_recorded_and_the_worker_restarted(run):
    result, _, _ = run
    recs = _recs(result, "fake hang")
    assert len(recs) == len(result.clouds)
    for r in recs:
        if r["shape"] == "wavy_sheet":
            assert r["status"] == "timeout" and r["metrics"] is None and "killed" in r["error"]
        else:  # a fresh worker after the kills
            assert r["status"] == "ok" and r["metrics"] is not None


def test_failures_and_crashes_are_recorded(run):
    result, _, _ = run
    n = len(result.clouds)
    boom = _recs(result, "fake boom")
    assert len(boom) == n and all(r["status"] == "error" and "deliberate failure" in r["error"] for r in boom)
    crash = _recs(result, "fake crash")
    assert len(crash) == n and all(r["status"] == "crashed" for r in crash)
    wrong = _recs(result, "fake wrong shape")
    assert len(wrong) == n and all(r["status"] == "error" and "shape" in r["error"] for r in wrong)
    first = _recs(result, "fake first fails")
    assert [r["status"] for r in first] == ["error"] + ["ok"] * (n - 1)


def test_unavailable_methods_are_reported_not_run(run):
    result, _, _ = run
    info = {m["name"]: m for m in result.methods}
    for name in ("fake not implemented", "fake missing module"):
        assert info[name]["available"] is False and info[name]["reason"]
        assert not _recs(result, name)
    assert info["nglo_rt PCA k=8"]["available"] is True
    assert "nglo_rt" in info["nglo_rt PCA k=8"]["versions"]


def test_ratios_count_only_common_clouds(run):
    result, _, _ = run
    n = len(result.clouds)
    rows = {r["method"]: r for r in report.ratio_rows(result, "nglo_rt PCA k=16")}
    assert rows["nglo_rt PCA k=8"]["n_common"] == n
    assert rows["fake first fails"]["n_common"] == n - 1
    assert rows["fake hang"]["n_common"] == n // 2  # the sphere clouds
    assert rows["fake boom"]["n_common"] == 0 and math.isnan(rows["fake boom"]["rmse_u"])
    # The ratio is that of the averages over the common clouds only.
    first_ok = {r["cloud"] for r in _recs(result, "fake first fails") if r["status"] == "ok"}
    cat = {c["name"]: c["category"] for c in result.clouds}

    def avg(method):
        vals = {r["cloud"]: r["metrics"]["rmse_u"] for r in _recs(result, method) if r["cloud"] in first_ok}
        return report.category_means(vals, cat, CATS)["average"]

    expected = avg("fake first fails") / avg("nglo_rt PCA k=16")
    assert rows["fake first fails"]["rmse_u"] == pytest.approx(expected)


def test_family_best_and_fail_worst(run):
    result, _, _ = run
    best = report.family_best(result, "nglo_rt PCA")
    assert best in ("nglo_rt PCA k=8", "nglo_rt PCA k=16")
    s = report.method_summary(result, "fake first fails")
    assert s["n_ok"] == len(result.clouds) - 1
    # One cloud counted as 90 degrees can only raise the average.
    assert s["rmse_u"]["fail_worst"] > s["rmse_u"]["average"] - 1e-9
    hang = report.method_summary(result, "fake hang")
    assert hang["status"]["timeout"] == len(result.clouds) // 2
    assert hang["rmse_o"]["fail_worst"] > hang["rmse_o"]["average"]
    boom = report.method_summary(result, "fake boom")
    assert boom["n_ok"] == 0 and boom["rmse_o"]["fail_worst"] == pytest.approx(180.0)


def test_json_and_markdown_are_written(run):
    result, paths, _ = run
    data = json.loads(Path(paths["results"]).read_text())
    assert len(data["records"]) == len(result.records)
    statuses = {(r["method"], r["status"]) for r in data["records"]}
    assert ("fake hang", "timeout") in statuses and ("nglo_rt PCA k=8", "ok") in statuses
    md = Path(paths["table"]).read_text()
    for text in ("RMSE_O as predicted", "RMSE_O with the flip rule", "RMSE_U", "Time", "Peak memory",
                 "Ratios vs nglo_rt PCA", "fake hang", "Not available", "fake not implemented",
                 "best k per category", f"{len(result.clouds) - 1}/{len(result.clouds)}"):
        assert text in md, text
    # Every table row has as many cells as its header.
    for block in md.split("\n\n"):
        rows = [ln for ln in block.splitlines() if ln.startswith("|")]
        if rows:
            assert len({ln.count("|") for ln in rows}) == 1, block


def test_pngs_are_written(run):
    pytest.importorskip("matplotlib")
    _, paths, _ = run
    for key in ("pgp", "pgp_u", "errors"):
        assert key in paths, key
        assert Path(paths[key]).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_cli_quick_subset_writes_outputs(tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("NGLO_RT_CACHE", str(tmp_path / "cache"))
    out = tmp_path / "o"
    rc = bench_main(["normals", "--shapes", "cone", "--categories", "no_noise", "--points", "2000",
                     "--eval-points", "300", "--methods", "PCA k=16", "--threads", "1", "--quiet",
                     "--out", str(out)])
    assert rc == 0
    printed = capsys.readouterr().out
    assert "| nglo_rt PCA k=16" in printed and "| Open3D" not in printed
    assert (out / "table.md").read_text() in printed
    data = json.loads((out / "results.json").read_text())
    assert [r["status"] for r in data["records"]] == ["ok"]


def test_method_helpers():
    assert resolve_target("math:sqrt")(4.0) == 2.0
    with pytest.raises(ValueError):
        resolve_target("no_colon")
    names = [m.name for m in select_methods(default_methods(), ["open3d pca k=32+mst"])]
    assert names and all("MST" in n for n in names)
    assert select_methods(default_methods(), None) == default_methods()
    assert {m.family for m in default_methods()} >= {"nglo_rt PCA", "Open3D PCA+MST"}


def test_report_on_a_synthetic_result():
    """Family choice and fail=worst without running anything."""
    clouds = [{"name": f"s{i}/no_noise", "shape": f"s{i}", "category": "no_noise", "n_points": 100,
               "closed": True} for i in range(4)]

    def rec(method, cloud, value, ok=True):
        m = {"rmse_u": value, "rmse_o": value, "rmse_o_flip": value, "flipped": False,
             "pgp_u": [0.5] * 91, "pgp_o": [0.5] * 91, "pgp_o_flip": [0.5] * 91}
        return {"method": method, "cloud": cloud["name"], "shape": cloud["shape"], "category": "no_noise",
                "n_points": 100, "status": "ok" if ok else "timeout", "error": None if ok else "t",
                "seconds": 1.0, "seconds_per_100k": 1000.0, "peak_mem_mb": 1.0, "mem_method": "x",
                "metrics": m if ok else None}

    # "fast" is best on what it finishes but times out on half: fail=worst must prefer "steady".
    records = [rec("fast", c, 5.0, ok=i < 2) for i, c in enumerate(clouds)]
    records += [rec("steady", c, 20.0) for c in clouds]
    methods = [{"name": n, "target": "x:y", "params": {}, "kind": "peer", "oriented": True, "family": "F",
                "available": True, "reason": "", "versions": {}} for n in ("fast", "steady")]
    res = runner.BenchResult(config={"n_points": 100, "n_eval": 100, "threads": 1, "timeout": 1.0, "seed": 0},
                             methods=methods, clouds=clouds, records=records, errors={},
                             families={"F": Family("F", "rmse_o_flip")}, cloud_failures=[])
    assert report.method_summary(res, "fast")["rmse_o"]["average"] == pytest.approx(5.0)
    fast = report.method_summary(res, "fast")["rmse_o"]
    assert fast["fail_worst"] == pytest.approx((5 + 5 + 180 + 180) / 4)
    assert report.family_best(res, "F") == "steady"
    row = report.ratio_rows(res, "steady")[0]
    assert row["n_common"] == 2 and row["rmse_o"] == pytest.approx(0.25)
    curve = report.pgp_curves(res)["fast"]
    np.testing.assert_allclose(curve, 0.25)  # two clouds at 50 %, two unfinished at 0 %
    assert "2/4" in report.markdown_report(res, ratio_refs=("family:F",))


def test_profile_table_rows_and_totals():
    # One row per stage, the total and the call's wall time, in seconds. On a small cloud the
    # stages run in turn, so they fit within the total and no overlap line is printed.
    from nglo_rt.bench import profile

    table = profile.profile_table(sizes=[700], threads=2, repeats=0)
    rows = {line.split(" | ")[0].strip("| "): float(line.split(" | ")[1].strip(" |"))
            for line in table.splitlines() if line.startswith("| ") and not line.startswith("| stage")}
    assert set(rows) == {label for _, label in profile.STAGES} | {"total (C++)",
                                                                  "wall time of estimate()"}
    assert all(v >= 0 for v in rows.values())
    stages = sum(rows[label] for _, label in profile.STAGES)
    assert stages <= rows["total (C++)"] * 1.02 + 1e-3
    assert rows["total (C++)"] <= rows["wall time of estimate()"] + 1e-3
    assert "beside NGL's fit" not in table
