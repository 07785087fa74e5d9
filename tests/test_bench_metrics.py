"""Tests for nglo_rt.bench.metrics: angular errors, RMSE, flip rule, PGP, aggregation."""

import numpy as np
import pytest

from nglo_rt.bench import metrics


def _random_unit(n, rng):
    v = rng.standard_normal((n, 3))
    return v / np.linalg.norm(v, axis=1, keepdims=True)


def _at_angle(gt, degrees, rng):
    """Unit vectors making exactly `degrees` with each row of gt."""
    a = np.radians(np.broadcast_to(degrees, (len(gt),)))[:, None]
    perp = np.cross(gt, rng.standard_normal(gt.shape))
    perp /= np.linalg.norm(perp, axis=1, keepdims=True)
    return np.cos(a) * gt + np.sin(a) * perp


@pytest.fixture
def gt():
    return _random_unit(400, np.random.default_rng(1))


def test_perfect_prediction_has_zero_error(gt):
    m = metrics.cloud_metrics(gt.copy(), gt)
    assert m["rmse_u"] == pytest.approx(0, abs=1e-5)
    assert m["rmse_o"] == pytest.approx(0, abs=1e-5)
    assert m["rmse_o_flip"] == pytest.approx(0, abs=1e-5)
    assert not m["flipped"]
    for key in ("pgp_u", "pgp_o", "pgp_o_flip"):
        assert m[key].shape == (91,)
        np.testing.assert_array_equal(m[key][1:], 1.0)


def test_prediction_length_does_not_matter(gt):
    scale = np.random.default_rng(2).uniform(0.01, 100, (len(gt), 1))
    pred = _at_angle(gt, 20.0, np.random.default_rng(3))
    a = metrics.cloud_metrics(pred, gt)
    b = metrics.cloud_metrics(pred * scale, gt)
    assert a["rmse_o"] == pytest.approx(b["rmse_o"], abs=1e-9)
    assert a["rmse_o"] == pytest.approx(20.0, abs=1e-6)


def test_all_flipped_is_180_as_is_and_0_with_flip(gt):
    m = metrics.cloud_metrics(-gt, gt)
    assert m["rmse_o"] == pytest.approx(180.0, abs=1e-5)
    assert m["rmse_o_flip"] == pytest.approx(0.0, abs=1e-5)
    assert m["rmse_u"] == pytest.approx(0.0, abs=1e-5)
    assert m["flipped"]
    np.testing.assert_array_equal(m["pgp_o"], 0.0)
    np.testing.assert_array_equal(m["pgp_o_flip"][1:], 1.0)


@pytest.mark.parametrize("angle", [5.0, 30.0, 60.0, 89.0])
def test_known_angle_gives_that_rmse(gt, angle):
    pred = _at_angle(gt, angle, np.random.default_rng(4))
    m = metrics.cloud_metrics(pred, gt)
    assert m["rmse_u"] == pytest.approx(angle, abs=1e-6)
    assert m["rmse_o"] == pytest.approx(angle, abs=1e-6)
    assert m["rmse_o_flip"] == pytest.approx(angle, abs=1e-6)


def test_obtuse_angle_unoriented_vs_oriented(gt):
    pred = _at_angle(gt, 150.0, np.random.default_rng(5))
    m = metrics.cloud_metrics(pred, gt)
    assert m["rmse_u"] == pytest.approx(30.0, abs=1e-6)
    assert m["rmse_o"] == pytest.approx(150.0, abs=1e-6)
    # Every point is more than 90 degrees off, so the published evaluation flips.
    assert m["flipped"]
    assert m["rmse_o_flip"] == pytest.approx(30.0, abs=1e-6)


def test_mixed_angles_rmse_is_root_mean_square(gt):
    angles = np.where(np.arange(len(gt)) % 2 == 0, 10.0, 20.0)
    pred = _at_angle(gt, angles, np.random.default_rng(6))
    err = metrics.angular_errors(pred, gt, oriented=True)
    np.testing.assert_allclose(err, angles, atol=1e-6)
    assert metrics.rmse(err) == pytest.approx(np.sqrt((100.0 + 400.0) / 2), abs=1e-6)


def test_flip_rule_needs_fewer_than_half_agreeing(gt):
    pred = gt.copy()
    pred[: len(gt) // 2] *= -1  # exactly half agree: no flip
    assert not metrics.should_flip(pred, gt)
    pred[len(gt) // 2] *= -1  # one fewer than half agree: flip
    assert metrics.should_flip(pred, gt)
    m = metrics.cloud_metrics(pred, gt)
    # After the flip the former majority is right: the as-is error is larger.
    assert m["rmse_o_flip"] < m["rmse_o"]


@pytest.mark.parametrize("bad", [np.nan, np.inf, 0.0])
def test_invalid_predictions_count_as_worst(gt, bad):
    pred = gt.copy()
    pred[:100] = bad
    err_u = metrics.angular_errors(pred, gt, oriented=False)
    err_o = metrics.angular_errors(pred, gt, oriented=True)
    np.testing.assert_array_equal(err_u[:100], 90.0)
    np.testing.assert_array_equal(err_o[:100], 180.0)
    np.testing.assert_allclose(err_o[100:], 0.0, atol=1e-5)
    m = metrics.cloud_metrics(pred, gt)
    assert m["rmse_u"] == pytest.approx(np.sqrt(100 * 90.0**2 / len(gt)), rel=1e-6)
    assert m["rmse_o"] == pytest.approx(np.sqrt(100 * 180.0**2 / len(gt)), rel=1e-6)
    # Invalid rows stay worst even when the field gets flipped.
    flipped = metrics.cloud_metrics(-pred, gt)
    assert flipped["flipped"]
    assert flipped["rmse_o_flip"] == pytest.approx(m["rmse_o"], rel=1e-6)
    assert np.all(np.isfinite(m["pgp_u"]))


def test_all_invalid_is_worst_everywhere(gt):
    m = metrics.cloud_metrics(np.full_like(gt, np.nan), gt)
    assert m["rmse_u"] == pytest.approx(90.0)
    assert m["rmse_o"] == pytest.approx(180.0)
    assert m["rmse_o_flip"] == pytest.approx(180.0)
    np.testing.assert_array_equal(m["pgp_u"], 0.0)


def test_pgp_counts_errors_strictly_below_threshold():
    errors = np.array([0.5, 10.0, 10.0, 45.2, 89.9])
    curve = metrics.pgp(errors)
    assert curve.shape == (91,)
    assert curve[0] == 0.0
    assert curve[1] == pytest.approx(0.2)
    assert curve[10] == pytest.approx(0.2)  # 10.0 is not below 10
    assert curve[11] == pytest.approx(0.6)
    assert curve[46] == pytest.approx(0.8)
    assert curve[90] == pytest.approx(1.0)


def test_pgp_is_monotone_and_ends_at_one(gt):
    rng = np.random.default_rng(7)
    pred = _at_angle(gt, rng.uniform(0, 85, len(gt)), rng)
    m = metrics.cloud_metrics(pred, gt)
    for key in ("pgp_u", "pgp_o", "pgp_o_flip"):
        assert np.all(np.diff(m[key]) >= 0)
        assert m[key][0] == 0.0
        assert m[key][-1] == 1.0
    pred30 = _at_angle(gt, 30.0, rng)
    curve = metrics.cloud_metrics(pred30, gt)["pgp_u"]
    assert np.all(curve[:30] == 0.0) and np.all(curve[31:] == 1.0)


def test_shape_mismatch_raises(gt):
    with pytest.raises(ValueError):
        metrics.cloud_metrics(gt[:10], gt)
    with pytest.raises(ValueError):
        metrics.angular_errors(gt[:, :2], gt[:, :2], oriented=True)


def test_aggregate_means_shapes_then_categories():
    def rec(category, shape, value, with_metrics_key):
        m = {"rmse_u": value, "rmse_o": 2 * value, "pgp_u": np.full(91, value / 100)}
        if with_metrics_key:
            return {"category": category, "shape": shape, "metrics": m}
        return {"category": category, "shape": shape, **m}

    records = [
        rec("noise_high", "a", 30.0, True),
        rec("no_noise", "a", 10.0, False),
        rec("no_noise", "b", 20.0, True),
        rec("no_noise", "c", 30.0, False),
    ]
    agg = metrics.aggregate(records)
    assert list(agg) == ["no_noise", "noise_high", "average"]  # CATEGORIES order
    assert agg["no_noise"]["rmse_u"] == pytest.approx(20.0)
    assert agg["no_noise"]["n_shapes"] == 3
    assert agg["noise_high"]["rmse_o"] == pytest.approx(60.0)
    # Unweighted over categories, not over the four records.
    assert agg["average"]["rmse_u"] == pytest.approx(25.0)
    assert agg["average"]["rmse_o"] == pytest.approx(50.0)
    np.testing.assert_allclose(agg["average"]["pgp_u"], 0.25)


def test_aggregate_of_cloud_metrics(gt):
    rng = np.random.default_rng(8)
    records = [
        {"category": "no_noise", "shape": "s", **metrics.cloud_metrics(gt, gt)},
        {"category": "noise_low", "shape": "s", **metrics.cloud_metrics(_at_angle(gt, 40.0, rng), gt)},
    ]
    agg = metrics.aggregate(records)
    assert agg["average"]["rmse_u"] == pytest.approx(20.0, abs=1e-5)
    assert agg["average"]["pgp_u"].shape == (91,)
    assert agg["average"]["flipped"] == 0.0  # share of flipped clouds


def test_cloud_metrics_index_selects_evaluated_points(gt):
    pred = gt.copy()
    pred[::2] = np.nan  # only the odd rows are evaluated below
    m = metrics.cloud_metrics(pred, gt, idx=np.arange(1, len(gt), 2))
    assert m["rmse_o"] == pytest.approx(0.0, abs=1e-5)


def test_plots_write_png_files(tmp_path, gt):
    pytest.importorskip("matplotlib")
    from nglo_rt.bench import plots

    rng = np.random.default_rng(9)
    pred = _at_angle(gt, rng.uniform(0, 60, len(gt)), rng)
    curves = {"exact": metrics.cloud_metrics(gt, gt)["pgp_u"],
              "noisy": metrics.cloud_metrics(pred, gt)["pgp_u"]}
    out = plots.plot_pgp(curves, tmp_path / "sub" / "pgp.png", "PGP")
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    errors = metrics.angular_errors(pred, gt, oriented=False)
    pic = plots.render_error_picture([("cloud", gt, errors), ("again", 2 * gt, errors)],
                                     tmp_path / "err.png", title="errors")
    assert pic.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    with pytest.raises(ValueError):
        plots.plot_pgp({"bad": np.zeros(10)}, tmp_path / "bad.png")
