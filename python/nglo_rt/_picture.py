"""A dependency-free picture of a point cloud: orthographic point splats and a PNG encoder."""

from __future__ import annotations

import struct
import zlib
from pathlib import Path

import numpy as np


def _view(azimuth_deg: float, elevation_deg: float) -> np.ndarray:
    a, e = np.radians(azimuth_deg), np.radians(elevation_deg)
    forward = np.array([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.sin(e)])
    right = np.cross(forward, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    up = np.cross(right, forward)
    return np.stack([right, up, forward])  # rows: screen x, screen y, depth (away from viewer)


def render(points: np.ndarray, colours: np.ndarray, *, normals: np.ndarray | None = None,
           size: int = 480, azimuth_deg: float = -60.0, elevation_deg: float = 25.0) -> np.ndarray:
    """(size, size, 3) uint8 image of points (N, 3) with colours (N, 3) in [0, 1]: the nearest
    point wins each pixel (3 x 3 splats), white background; with ``normals`` (N, 3) the colours
    are shaded by how directly each point faces the viewer."""
    r = _view(azimuth_deg, elevation_deg)
    if normals is not None:
        facing = np.abs(normals @ r[2]) / np.maximum(np.linalg.norm(normals, axis=1), 1e-12)
        colours = colours * (0.35 + 0.65 * facing)[:, None]
    q = (points - points.mean(0)) @ r.T
    half = np.abs(q[:, :2]).max() * 1.05 or 1.0
    px = ((q[:, 0] / half + 1) * 0.5 * (size - 2)).astype(int)
    py = ((1 - (q[:, 1] / half + 1) * 0.5) * (size - 2)).astype(int)
    image = np.full((size, size, 3), 255, np.uint8)
    rgb = (np.clip(colours, 0, 1) * 255).astype(np.uint8)
    px, py = np.clip(px, 1, size - 2), np.clip(py, 1, size - 2)
    offsets = [(dx, dy) for dx in (-1, 0, 1) for dy in (-1, 0, 1)]
    ys = np.concatenate([py + dy for _, dy in offsets])
    xs = np.concatenate([px + dx for dx, _ in offsets])
    depth = np.tile(q[:, 2], len(offsets))
    order = np.argsort(-depth, kind="stable")  # far to near: numpy keeps the last write, the nearest
    image[ys[order], xs[order]] = np.tile(rgb, (len(offsets), 1))[order]
    return image


def error_colours(errors_deg: np.ndarray, *, worst_deg: float = 30.0) -> np.ndarray:
    """Blue (0 deg) through yellow to red (>= worst_deg), (N, 3) in [0, 1]."""
    t = np.clip(errors_deg / worst_deg, 0, 1)[:, None]
    blue, yellow, red = np.array([0.15, 0.3, 0.9]), np.array([1.0, 0.85, 0.1]), np.array([0.85, 0.1, 0.1])
    return np.where(t < 0.5, blue + (yellow - blue) * (2 * t), yellow + (red - yellow) * (2 * t - 1))


def write_png(path: str | Path, image: np.ndarray) -> None:
    """Writes an (H, W, 3) uint8 image as an 8-bit RGB PNG."""
    h, w, _ = image.shape
    raw = b"".join(b"\x00" + image[y].tobytes() for y in range(h))  # filter type 0 per row

    def chunk(kind: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))

    png = (b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, 8, 2, 0, 0, 0))
           + chunk(b"IDAT", zlib.compress(raw, 6)) + chunk(b"IEND", b""))
    Path(path).write_bytes(png)
