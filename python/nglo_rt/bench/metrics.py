"""Normal-estimation error metrics (the PCPNet / oriented-normal evaluation).

Per point, with ``n_gt`` and the prediction ``n`` both normalised:

* unoriented error ``arccos(|n_gt . n|)`` in degrees, in [0, 90];
* oriented error ``arccos(n_gt . n)`` in degrees, in [0, 180].

A prediction that is non-finite or has zero length counts as the worst
possible error: 90 (unoriented) and 180 (oriented), whatever flip is applied.

Per cloud (:func:`cloud_metrics`):

* ``rmse_u``: RMSE of unoriented errors;
* ``rmse_o``: RMSE of oriented errors of the field as predicted;
* ``rmse_o_flip``: the published oriented evaluation: the whole field is
  negated when fewer than half of the points are within 90 degrees of the
  truth (``n_gt . n > 0``), then RMSE of oriented errors;
* ``pgp_u`` / ``pgp_o`` / ``pgp_o_flip``: (91,) percentage of good points,
  the share of points whose error is strictly below ``t`` degrees for
  ``t = 0, 1, ..., 90``.

:func:`aggregate` averages over shapes within a category, then over categories.
"""

from __future__ import annotations

from typing import Iterable, Mapping

import numpy as np

from .datasets import CATEGORIES

__all__ = [
    "PGP_THRESHOLDS",
    "angular_errors",
    "rmse",
    "pgp",
    "should_flip",
    "cloud_metrics",
    "aggregate",
]

#: Thresholds (degrees) of the PGP curves: 0, 1, ..., 90.
PGP_THRESHOLDS = np.arange(91, dtype=np.float64)


def _normalised(pred: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(unit vectors with invalid rows zeroed, (N,) bool validity)."""
    pred = np.asarray(pred, dtype=np.float64)
    length = np.linalg.norm(pred, axis=1)
    valid = np.isfinite(length) & (length > 0)
    unit = np.zeros_like(pred)
    unit[valid] = pred[valid] / length[valid, None]
    return unit, valid


def _check(pred: np.ndarray, gt: np.ndarray) -> None:
    if np.shape(pred) != np.shape(gt) or np.ndim(gt) != 2 or np.shape(gt)[1] != 3:
        raise ValueError(f"pred and gt must both be (N,3); got {np.shape(pred)} and {np.shape(gt)}")


def angular_errors(pred: np.ndarray, gt: np.ndarray, *, oriented: bool) -> np.ndarray:
    """Per-point angle between predicted and true normals.

    Args:
        pred: (N,3) predicted normals (any length; invalid rows allowed).
        gt: (N,3) true normals (normalised here).
        oriented: False for ``arccos(|cos|)`` in [0, 90], True for
            ``arccos(cos)`` in [0, 180].
    Returns:
        (N,) float64 errors in degrees.
    """
    _check(pred, gt)
    p, valid = _normalised(pred)
    g, _ = _normalised(gt)
    cos = np.einsum("ij,ij->i", p, g)
    if not oriented:
        cos = np.abs(cos)
    err = np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))
    err[~valid] = 180.0 if oriented else 90.0
    return err


def rmse(errors: np.ndarray) -> float:
    """Root mean square of per-point errors (degrees)."""
    errors = np.asarray(errors, dtype=np.float64)
    return float(np.sqrt(np.mean(errors * errors))) if errors.size else float("nan")


def pgp(errors: np.ndarray, thresholds: np.ndarray = PGP_THRESHOLDS) -> np.ndarray:
    """Share of points with error strictly below each threshold -> (T,) float64."""
    errors = np.sort(np.asarray(errors, dtype=np.float64))
    if errors.size == 0:
        return np.full(len(thresholds), np.nan)
    return np.searchsorted(errors, thresholds, side="left") / errors.size


def should_flip(pred: np.ndarray, gt: np.ndarray) -> bool:
    """True when fewer than half of the points are within 90 degrees of the truth."""
    _check(pred, gt)
    p, valid = _normalised(pred)
    g, _ = _normalised(gt)
    agree = (np.einsum("ij,ij->i", p, g) > 0) & valid
    return bool(2 * int(agree.sum()) < len(agree))


def cloud_metrics(pred: np.ndarray, gt: np.ndarray, idx: np.ndarray | None = None) -> dict:
    """All per-cloud metrics for one prediction.

    Args:
        pred, gt: (N,3) predicted and true normals.
        idx: optional indices of the evaluated points (e.g. ``cloud.eval_idx``);
            without it every row is evaluated.
    Returns:
        dict with floats ``rmse_u``, ``rmse_o``, ``rmse_o_flip``, bool
        ``flipped``, and (91,) float64 arrays ``pgp_u``, ``pgp_o``, ``pgp_o_flip``.
    """
    if idx is not None:
        pred, gt = np.asarray(pred)[idx], np.asarray(gt)[idx]
    err_u = angular_errors(pred, gt, oriented=False)
    err_o = angular_errors(pred, gt, oriented=True)
    flipped = should_flip(pred, gt)
    # Negating every vector maps angle a to 180 - a; invalid rows stay at 180.
    if flipped:
        err_f = np.where(_normalised(pred)[1], 180.0 - err_o, 180.0)
    else:
        err_f = err_o
    return {
        "rmse_u": rmse(err_u),
        "rmse_o": rmse(err_o),
        "rmse_o_flip": rmse(err_f),
        "flipped": flipped,
        "pgp_u": pgp(err_u),
        "pgp_o": pgp(err_o),
        "pgp_o_flip": pgp(err_f),
    }


def _metric_items(record: Mapping) -> dict:
    """The metric values of a record: its ``metrics`` mapping, or every numeric entry."""
    source = record["metrics"] if "metrics" in record else record
    out = {}
    for key, value in source.items():
        if key in ("category", "shape", "name", "method"):
            continue
        arr = np.asarray(value)
        if arr.dtype.kind in "biuf":  # booleans (``flipped``) average to a share
            out[key] = arr.astype(np.float64)
    return out


def aggregate(records: Iterable[Mapping]) -> dict[str, dict]:
    """Average per-cloud metrics: over shapes within each category, then over categories.

    Args:
        records: mappings with a ``category`` and either a ``metrics``
            mapping (as returned by :func:`cloud_metrics`) or the metric
            entries themselves. Records of one method only.
    Returns:
        ``{category: {metric: mean, ..., "n_shapes": k}, ..., "average": {...}}``
        with categories in :data:`CATEGORIES` order (unknown ones after), and
        ``"average"`` the unweighted mean over the categories present. Array
        metrics (PGP curves) are averaged element-wise; ``flipped`` becomes
        the share of clouds that the flip rule negated.
    """
    groups: dict[str, list[dict]] = {}
    for rec in records:
        groups.setdefault(str(rec["category"]), []).append(_metric_items(rec))
    order = [c for c in CATEGORIES if c in groups] + sorted(set(groups) - set(CATEGORIES))
    result: dict[str, dict] = {}
    for cat in order:
        items = groups[cat]
        keys = [k for k in items[0] if all(k in it for it in items)]
        result[cat] = {k: _mean([it[k] for it in items]) for k in keys}
        result[cat]["n_shapes"] = len(items)
    if order:
        keys = [k for k in result[order[0]] if k != "n_shapes" and all(k in result[c] for c in order)]
        result["average"] = {k: _mean([result[c][k] for c in order]) for k in keys}
        result["average"]["n_categories"] = len(order)
    return result


def _mean(values: list) -> float | np.ndarray:
    m = np.mean(np.stack([np.asarray(v, dtype=np.float64) for v in values]), axis=0)
    return float(m) if np.ndim(m) == 0 else m
