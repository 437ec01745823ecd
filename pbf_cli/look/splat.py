"""Drawing particles without a plotting library: orthographic views of the tank, and shaded
discs splatted into an RGB image with a depth buffer (NumPy only)."""

from __future__ import annotations

import math

import numpy as np

from .run_folder import LookError, Run

VIEWS = ("side", "front", "top", "iso")


def view_basis(view: str) -> np.ndarray:
    """3x3 rows: screen right, screen up, towards the viewer (orthographic camera)."""
    if view == "side":  # looking along -z: x to the right, y up (the 2D view)
        return np.array([[1.0, 0, 0], [0, 1, 0], [0, 0, 1]])
    if view == "front":  # looking along -x from x+: z to the left... so -z to the right, y up
        return np.array([[0, 0, -1.0], [0, 1, 0], [1, 0, 0]])
    if view == "top":  # looking down -y: x to the right, -z up
        return np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]])
    if view == "iso":  # azimuth 30 deg from +z towards +x, elevation 25 deg
        az, el = math.radians(30.0), math.radians(25.0)
        toward = np.array([math.sin(az) * math.cos(el), math.sin(el), math.cos(az) * math.cos(el)])
        right = np.cross([0.0, 1.0, 0.0], toward)
        right /= np.linalg.norm(right)
        return np.array([right, np.cross(toward, right), toward])
    raise LookError(f"--view: expected one of {', '.join(VIEWS)}, got {view!r}")


def box_edges(lo: np.ndarray, hi: np.ndarray, dim: int) -> list[tuple[np.ndarray, np.ndarray]]:
    """The domain box's edges as pairs of 3D points (4 in 2D, 12 in 3D)."""
    if dim == 2:
        c = [np.array([x, y, 0.0]) for x, y in ((lo[0], lo[1]), (hi[0], lo[1]),
                                                  (hi[0], hi[1]), (lo[0], hi[1]))]
        return [(c[i], c[(i + 1) % 4]) for i in range(4)]
    corners = {(i, j, k): np.array([(lo, hi)[i][0], (lo, hi)[j][1], (lo, hi)[k][2]])
               for i in (0, 1) for j in (0, 1) for k in (0, 1)}
    edges = []
    for key, p in corners.items():
        for a in range(3):
            if key[a] == 0:
                other = list(key)
                other[a] = 1
                edges.append((p, corners[tuple(other)]))
    return edges


def pusher_polygon(run: Run, lo: np.ndarray, hi: np.ndarray) -> np.ndarray | None:
    """The moving wall at its current position: a segment (2D) or rectangle (3D), 3D points."""
    p = run.pusher()
    if p is None:
        return None
    c = (hi if p.side > 0 else lo)[p.axis]
    others = [a for a in range(run.dim) if a != p.axis]
    pts = []
    spans = [(lo[a], hi[a]) for a in others]
    square = [(0, 0), (1, 0), (1, 1), (0, 1), (0, 0)] if run.dim == 3 else [(0,), (1,)]
    for corner in square:
        q = np.zeros(3)
        q[p.axis] = c
        for a, side, span in zip(others, corner, spans):
            q[a] = span[side]
        pts.append(q)
    return np.array(pts)


def disc(radius: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Pixel offsets (dy, dx) of a disc and the sphere's height there (0..1, 1 at the centre)."""
    r = max(radius, 0.5)
    n = int(math.ceil(r - 0.5))
    dy, dx = np.mgrid[-n:n + 1, -n:n + 1]
    d2 = (dx * dx + dy * dy) / (r * r)
    keep = d2 <= 1.0
    return dy[keep], dx[keep], np.sqrt(np.clip(1.0 - d2[keep], 0.0, 1.0))


def splat(u: np.ndarray, v: np.ndarray, depth: np.ndarray, rgb: np.ndarray,
          size: tuple[int, int], radius_px: float, radius_m: float,
          background: tuple[float, float, float] = (1.0, 1.0, 1.0)) -> np.ndarray:
    """Shaded discs at pixel centres (u right, v down) into an (h, w, 3) float32 image.

    Nearer particles (larger depth = closer to the viewer) hide farther ones, per pixel, with
    the sphere's own bulge, so neighbouring spheres intersect as balls would."""
    w, h = size
    img = np.empty((h * w, 3), dtype=np.float32)
    img[:] = background
    if len(u) == 0:
        return img.reshape(h, w, 3)
    dy, dx, bulge = disc(radius_px)
    cx = np.rint(u).astype(np.int64)
    cy = np.rint(v).astype(np.int64)
    px = cx[:, None] + dx[None, :]
    py = cy[:, None] + dy[None, :]
    inside = (px >= 0) & (px < w) & (py >= 0) & (py < h)
    pix = (py * w + px)[inside]
    z = (depth[:, None] + radius_m * bulge[None, :])[inside]
    zbuf = np.full(h * w, -np.inf, dtype=np.float64)
    np.maximum.at(zbuf, pix, z)
    front = z >= zbuf[pix]
    which = np.broadcast_to(np.arange(len(u))[:, None], px.shape)[inside][front]
    shade = (0.45 + 0.55 * np.broadcast_to(bulge[None, :], px.shape)[inside][front])
    img[pix[front]] = rgb[which] * shade[:, None].astype(np.float32)
    return img.reshape(h, w, 3)
