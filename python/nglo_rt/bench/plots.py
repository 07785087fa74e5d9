"""Benchmark figures: PGP curves and per-point error pictures (PNG).

matplotlib is imported lazily, and only its object-oriented Agg API is used
(``Figure`` + ``FigureCanvasAgg``), so importing this module is free and
plotting never touches pyplot's global backend state.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np

__all__ = ["plot_pgp", "render_error_picture", "VIEWS"]

#: (azimuth, elevation) in degrees of the camera directions used per cloud.
VIEWS: tuple[tuple[float, float], ...] = ((35.0, 25.0), (215.0, 25.0), (0.0, 85.0))


def _figure(width: float, height: float):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width, height), dpi=110, layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def _save(fig, path: str | os.PathLike) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, bbox_inches="tight")
    return path


def plot_pgp(curves: Mapping[str, np.ndarray], path: str | os.PathLike, title: str = "") -> Path:
    """Plot percentage-of-good-points curves.

    Args:
        curves: method name -> (91,) share of points with error below
            t = 0..90 degrees (values in [0, 1]).
        path: output PNG path (parent folders are created).
        title: figure title.
    Returns:
        The written path.
    """
    fig = _figure(6.0, 4.2)
    ax = fig.add_subplot(1, 1, 1)
    t = np.arange(91)
    for method, curve in curves.items():
        curve = np.asarray(curve, dtype=np.float64)
        if curve.shape != (91,):
            raise ValueError(f"PGP curve for {method!r} must have shape (91,), got {curve.shape}")
        ax.plot(t, 100.0 * curve, label=method, linewidth=1.6)
    ax.set_xlim(0, 90)
    ax.set_ylim(0, 100)
    ax.set_xticks(range(0, 91, 10))
    ax.set_xlabel("angle threshold (degrees)")
    ax.set_ylabel("points with smaller error (%)")
    ax.grid(True, alpha=0.3)
    if title:
        ax.set_title(title)
    if curves:
        ax.legend(loc="lower right", fontsize="small")
    return _save(fig, path)


def _camera(azimuth: float, elevation: float) -> np.ndarray:
    """Rows: screen right, screen up, toward the viewer."""
    az, el = np.radians(azimuth), np.radians(elevation)
    toward = np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
    right = np.cross([0.0, 0.0, 1.0], toward)
    if np.linalg.norm(right) < 1e-6:  # looking straight down the z axis
        right = np.array([0.0, 1.0, 0.0])
    right /= np.linalg.norm(right)
    return np.stack([right, np.cross(toward, right), toward])


def _unpack(item) -> tuple[str, np.ndarray, np.ndarray, np.ndarray | None]:
    """-> (label, coloured points (M,3), errors (M,), context points (K,3) or None)."""
    if len(item) == 3:
        label, points, errors = item
        points = np.asarray(points, dtype=np.float64)
        return str(label), points, np.asarray(errors, dtype=np.float64), None
    cloud, errors = item
    errors = np.asarray(errors, dtype=np.float64)
    if len(errors) == cloud.n_points:
        return cloud.name, cloud.points, errors, None
    if len(errors) == len(cloud.eval_idx):
        return cloud.name, cloud.points[cloud.eval_idx], errors, cloud.points
    raise ValueError(
        f"{cloud.name}: {len(errors)} errors match neither the {cloud.n_points} points "
        f"nor the {len(cloud.eval_idx)} evaluation indices"
    )


def render_error_picture(
    clouds_and_errors: Sequence,
    path: str | os.PathLike,
    *,
    vmax: float | None = None,
    title: str = "",
    max_points: int = 40_000,
    seed: int = 0,
) -> Path:
    """Render clouds as point scatters coloured by per-point angular error.

    Each row is one cloud seen from the :data:`VIEWS` directions (orthographic,
    drawn back to front so near points cover far ones), with one shared
    colour bar in degrees.

    Args:
        clouds_and_errors: items ``(cloud, errors)`` with a
            :class:`~nglo_rt.bench.datasets.Cloud` and (N,) errors for all its
            points or (n_eval,) errors for ``cloud.eval_idx`` (then the other
            points are drawn grey for context), or ``(label, points (M,3),
            errors (M,))``.
        path: output PNG path.
        vmax: top of the colour scale; default 90 when all errors are <= 90
            (unoriented), else 180.
        title: figure title.
        max_points: per cloud, at most this many points are drawn (seeded subsample).
        seed: seed of that subsample.
    Returns:
        The written path.
    """
    from matplotlib import colormaps
    from matplotlib.cm import ScalarMappable
    from matplotlib.colors import Normalize

    items = [_unpack(it) for it in clouds_and_errors]
    if not items:
        raise ValueError("nothing to render")
    if vmax is None:
        finite = [e[np.isfinite(e)] for _, _, e, _ in items]
        top = max((float(f.max()) for f in finite if f.size), default=0.0)
        vmax = 90.0 if top <= 90.0 else 180.0
    cmap = colormaps["turbo"]  # blue = good, red = failure
    norm = Normalize(vmin=0.0, vmax=vmax)
    rng = np.random.default_rng(seed)
    panel = 3.0
    fig = _figure(panel * len(VIEWS) + 0.9, panel * len(items) + (0.4 if title else 0.0))
    axes = fig.subplots(len(items), len(VIEWS), squeeze=False)
    for row, (label, pts, err, context) in enumerate(items):
        if len(pts) != len(err):
            raise ValueError(f"{label}: {len(pts)} points but {len(err)} errors")
        err = np.nan_to_num(err, nan=vmax, posinf=vmax)
        err_rmse = float(np.sqrt(np.mean(err**2)))
        keep = rng.permutation(len(pts))[:max_points]
        pts, err = pts[keep], err[keep]
        colours = cmap(norm(err))
        sizes = np.full(len(pts), float(np.clip(9000.0 / len(pts), 0.5, 14.0)))
        if context is not None:
            # Grey, smaller context points show the shape around the evaluated ones.
            ctx = context[rng.permutation(len(context))[:max_points]]
            grey = np.tile([0.82, 0.82, 0.82, 1.0], (len(ctx), 1))
            ctx_size = float(np.clip(6000.0 / len(ctx), 0.2, 6.0))
            pts = np.concatenate([ctx, pts])
            colours = np.concatenate([grey, colours])
            sizes = np.concatenate([np.full(len(ctx), ctx_size), 2.0 * sizes])
        centre = (pts.min(axis=0) + pts.max(axis=0)) / 2
        radius = 0.55 * np.linalg.norm(pts.max(axis=0) - pts.min(axis=0))
        for col, (az, el) in enumerate(VIEWS):
            ax = axes[row, col]
            screen = (pts - centre) @ _camera(az, el).T
            order = np.argsort(screen[:, 2])  # far first, near last
            # Darken far points a little: a cheap depth cue for the 3-D shape.
            depth = (screen[:, 2] + radius) / (2 * radius)
            shaded = colours.copy()
            shaded[:, :3] *= (0.55 + 0.45 * np.clip(depth, 0, 1))[:, None]
            ax.scatter(screen[order, 0], screen[order, 1], c=shaded[order], s=sizes[order],
                       marker="o", linewidths=0, rasterized=True)
            ax.set_xlim(-radius, radius)
            ax.set_ylim(-radius, radius)
            ax.set_aspect("equal")
            ax.set_xticks([])
            ax.set_yticks([])
            for spine in ax.spines.values():
                spine.set_visible(False)
            if col == 0:
                ax.set_ylabel(label, fontsize="small")
                ax.text(0.02, 0.02, f"RMSE {err_rmse:.1f}\N{DEGREE SIGN}",
                        transform=ax.transAxes, fontsize="x-small", va="bottom")
    fig.colorbar(ScalarMappable(norm=norm, cmap=cmap), ax=axes, shrink=0.6,
                 label="angular error (degrees)")
    if title:
        fig.suptitle(title)
    return _save(fig, path)
