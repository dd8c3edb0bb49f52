# SPDX-License-Identifier: GPL-3.0-or-later
"""A tiny orthographic renderer: point clouds with a skeleton on top, saved as PNG.

Enough to eyeball a benchmark result without Blender or matplotlib: numpy does the
projection and the depth test, Pillow only draws the skeleton lines and writes the file.
"""

from __future__ import annotations

import numpy as np

# Rows: screen right, screen up, towards the viewer (right-handed). The shapes of
# core.samples have z up and their length along x (the quadruped faces +x).
_VIEWS = {
    "side": np.array([[1.0, 0, 0], [0, 0, 1], [0, -1, 0]]),  # from -y
    "front": np.array([[0, 1.0, 0], [0, 0, 1], [1, 0, 0]]),  # from +x, facing the head
    "top": np.array([[1.0, 0, 0], [0, 1, 0], [0, 0, 1]]),  # from +z
}


def _iso() -> np.ndarray:
    # The side view turned 35 degrees about z, then raised 25 degrees to look down.
    az, el = np.radians(35.0), np.radians(25.0)
    yaw = np.array([[np.cos(az), np.sin(az), 0], [-np.sin(az), np.cos(az), 0], [0, 0, 1]])
    pitch = np.array([[1, 0, 0], [0, np.cos(el), -np.sin(el)], [0, np.sin(el), np.cos(el)]])
    return pitch @ _VIEWS["side"] @ yaw


_VIEWS["iso"] = _iso()


def scatter_png(path, points, skeleton_nodes=None, skeleton_edges=None, view="side", size=800) -> None:
    """Write an orthographic picture of `points` (and a skeleton) to the PNG at `path`.

    Points are 2x2 grey dots, darker when nearer, with a z-buffer so the far side never
    shows through. Skeleton edges are red lines drawn over the cloud; nodes are red
    dots, junctions (degree >= 3) blue and ends (degree 1) green. `view` is one of
    "side", "front", "top", "iso".
    """
    from PIL import Image, ImageDraw

    if view not in _VIEWS:
        raise ValueError(f"unknown view {view!r}; choose one of {', '.join(_VIEWS)}")
    rot = _VIEWS[view]
    pts = np.asarray(points, float).reshape(-1, 3) @ rot.T
    nodes = np.zeros((0, 3)) if skeleton_nodes is None else np.asarray(skeleton_nodes, float).reshape(-1, 3) @ rot.T
    edges = np.zeros((0, 2), np.int64) if skeleton_edges is None else np.asarray(skeleton_edges).reshape(-1, 2)

    # Fit everything into the square with a margin, keeping the aspect ratio.
    both = np.vstack([pts[:, :2], nodes[:, :2], np.zeros((0 if len(pts) + len(nodes) else 1, 2))])
    lo, hi = both.min(0), both.max(0)
    margin = 0.04 * size
    scale = (size - 2 * margin - 2) / max(float((hi - lo).max()), 1e-12)
    offset = (size - scale * (hi - lo)) / 2 - scale * lo

    def to_pixels(p: np.ndarray) -> np.ndarray:
        xy = p[:, :2] * scale + offset
        return np.stack([xy[:, 0], size - 1 - xy[:, 1]], axis=1)

    image = np.full((size, size, 3), 255, np.uint8)
    if len(pts):
        px = np.clip(to_pixels(pts).astype(np.int64), 0, size - 2)
        depth = pts[:, 2]
        span = max(float(np.ptp(depth)), 1e-12)
        shade = (210 - 150 * (depth - depth.min()) / span).astype(np.uint8)
        # Each point covers 2x2 pixels; per pixel the nearest point wins.
        dx, dy = np.array([0, 1, 0, 1]), np.array([0, 0, 1, 1])
        flat = ((px[:, 1:2] + dy) * size + (px[:, 0:1] + dx)).ravel()
        who = np.repeat(np.arange(len(pts)), 4)
        order = np.lexsort((-depth[who], flat))
        first = order[np.r_[True, flat[order][1:] != flat[order][:-1]]]
        image.reshape(-1, 3)[flat[first]] = shade[who[first], None]

    picture = Image.fromarray(image)
    if len(nodes):
        draw = ImageDraw.Draw(picture)
        xy = to_pixels(nodes)
        for a, b in edges:
            draw.line([tuple(xy[a]), tuple(xy[b])], fill=(220, 30, 30), width=2)
        degree = np.bincount(edges.ravel(), minlength=len(nodes))
        # Plain nodes first, so that ends and junctions stay visible on top of them.
        for kind, colour, rad in (
            ((degree != 1) & (degree < 3), (220, 30, 30), 1.5),
            (degree == 1, (20, 160, 40), 4),
            (degree >= 3, (30, 60, 230), 5),
        ):
            for x, y in xy[kind]:
                draw.ellipse([x - rad, y - rad, x + rad, y + rad], fill=colour)
    picture.save(path)


def view_frame(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(centre, rotation) for the "side" view: the scan's own axes, the longest extent
    along screen x, the next along screen up and the thinnest as depth (scans are
    usually axis-aligned, so this keeps them upright more often than PCA would)."""
    order = np.argsort(np.ptp(points, axis=0))[::-1]  # longest, middle, thinnest
    rot = np.eye(3)[[order[0], order[2], order[1]]]  # rows -> scene x, y (depth), z (up)
    if np.linalg.det(rot) < 0:
        rot[1] = -rot[1]
    return points.mean(axis=0), rot
