"""How the side of the normals is chosen: ``orient=`` and ``viewpoint=`` of :func:`estimate`."""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

from ._validate import as_points

UP = (0.0, 0.0, 1.0)


@dataclasses.dataclass(frozen=True)
class EstimateInfo:
    """What one :func:`estimate` call decided about the side of its normals.

    ``side`` is the rule that was applied: ``"outward"`` (a closed surface, or one too noisy for
    the ray check to tell that is not terrain-like: normals face away from the inside),
    ``"inward"`` (a scene seen from within, a street or a room without its ceiling: the inside
    the ray check found is open to the sky, its floor within its walls, and normals face into
    it), ``"up"``
    (an open, terrain-like sheet: normals face +z), ``"view"`` (one open view of a scene, as a
    range image: a single layer of surface along its mean normal; the side it bulges to is taken
    as the side it was seen from, and every normal facing away from that direction is turned
    round), ``"bulge"``
    (another open surface: normals face the side it bulges to), ``"direction"`` or
    ``"viewpoint"`` (as asked). ``closed``: the ray check found an inside (unless that inside
    is a scene seen from within, or the cloud is terrain-like and scattered or open to the
    sky);
    ``scattered``: the points lie 0.45 point spacings or more off their surfaces (noise, the
    returns of leaves); ``rays_decided``: the
    share of its rays whose parity decided (closed clouds >= 0.5); ``vertical_share``: normals
    within 30 degrees of the z axis; ``turned``: the share of normals that the direction,
    viewpoint, up or view rule turned round one by one. ``tiles``: the number of spatial tiles the
    cloud was estimated in (1: whole; see ``tile_points``); ``largest_tile``: the points of the
    largest tile with its overlap margin (what memory grows with); ``tiles_turned``: the share
    of points whose tile the reconciliation of the tiles' sides turned round.
    """

    side: str
    closed: bool
    parity_checked: bool
    rays_decided: float
    vertical_share: float
    turned: float
    sheet_turned: float
    seconds: dict
    tiles: int = 1
    largest_tile: int = 0
    tiles_turned: float = 0.0
    scattered: bool = False

    @classmethod
    def from_core(cls, info: dict) -> "EstimateInfo":
        return cls(**{f.name: info[f.name] for f in dataclasses.fields(cls)})


def side_request(orient: Any, viewpoint: Any, n_points: int) -> tuple[str, tuple, np.ndarray | None]:
    """``(core mode, direction, viewpoints)`` for the public ``orient`` / ``viewpoint`` options.

    ``orient``: ``"auto"`` (default), ``"outward"``, ``"up"`` or a direction (3 numbers).
    ``viewpoint``: a sensor position (3,) or one per point (N, 3), in the cloud's units; it
    replaces ``orient`` (which must then be left at ``"auto"``).
    """
    if viewpoint is not None:
        if not (isinstance(orient, str) and orient == "auto"):
            raise ValueError("give either viewpoint or orient, not both")
        vp = np.asarray(viewpoint)
        if vp.ndim == 1:
            vp = vp.reshape(1, -1) if vp.shape == (3,) else vp
        vp = as_points(vp, "viewpoint")
        if vp.shape[0] not in (1, n_points):
            raise ValueError(f"viewpoint must be one position (3,) or one per point ({n_points}, 3), "
                             f"got shape {np.shape(viewpoint)}")
        return "viewpoint", UP, vp
    if isinstance(orient, str):
        if orient in ("auto", "outward"):
            return orient, UP, None
        if orient == "up":
            return "direction", UP, None
        raise ValueError(f"orient must be 'auto', 'outward', 'up' or a direction (x, y, z), got {orient!r}")
    try:
        d = np.asarray(orient, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(f"orient must be 'auto', 'outward', 'up' or a direction (x, y, z), "
                         f"got {orient!r}") from None
    if d.shape != (3,) or not np.isfinite(d).all() or not np.any(d != 0):
        raise ValueError(f"orient as a direction must be 3 finite numbers, not all zero, got {orient!r}")
    return "direction", tuple(float(v) for v in d), None
