"""Where each BEV cell of the student's alignment looks in each camera image.

The BEV grid covers the teacher's BEV square (DESIGN section 2: ego at the horizontal
centre, ``bev_ego_offset_px`` above the bottom edge, facing up). Cell ``(i, j)`` of a
``grid x grid`` map spans BEV pixel rows ``[i s, (i + 1) s)`` and columns
``[j s, (j + 1) s)`` with ``s = bev_size / grid``; its centre is the ground point
(z = 0) of the centre pixel, ego frame (``cat_gym.sensors.bev_layout``: ``row = size - offset
- 0.5 - ppm x``, ``col = size / 2 - 0.5 - ppm y``). Projected by a camera of the rig
(``Camera.project``, as ``env.unwrapped.cameras``) it lands at pixel ``(u, v)``; the
student's encoder sees each image with its top ``crop_top`` rows cut, so the sampling
location is ``(u, v - crop_top)`` in ``grid_sample``'s normalised coordinates
(``align_corners=False``: -1 and 1 are the outer edges of the outer pixels, so the
same value addresses a feature map of any stride that tiles the image exactly).
A cell is valid for a camera when its centre lies in front of it and inside the
cropped image.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from cat_gym.presets import bev_ego_offset_px


def bev_cell_centres(grid: int, bev_size: int, pixels_per_meter: float) -> np.ndarray:
    """(grid, grid, 2) ego-frame ``(x, y)`` metres of the cell centres, row 0 the farthest ahead, column 0 the leftmost."""
    if isinstance(grid, bool) or not isinstance(grid, int) or grid < 1 or bev_size % grid:
        raise ValueError(f"grid={grid!r} must be a positive integer that divides bev_size={bev_size}")
    cell = bev_size / grid
    centre = np.arange(grid) * cell + 0.5 * (cell - 1.0)  # pixel coordinate of each cell's centre
    ego_row = bev_size - bev_ego_offset_px(bev_size) - 0.5
    x = (ego_row - centre) / pixels_per_meter
    y = (0.5 * bev_size - 0.5 - centre) / pixels_per_meter
    return np.stack(np.meshgrid(x, y, indexing="ij"), axis=-1)


def reference_points(cameras: Sequence, grid: int, bev_size: int, pixels_per_meter: float, crop_top: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """(locations (grid * grid, N, 2) float32 in [-1, 1] where valid, validity (grid * grid, N) bool) for the N cameras.

    ``cameras``: objects with ``project``, ``width`` and ``height`` (``cat_gym.sensors.camera.make_rig``);
    cells are in row-major order. Invalid locations are set to 0 (the image centre): they are never used."""
    ground = bev_cell_centres(grid, bev_size, pixels_per_meter).reshape(-1, 2)
    locations, valid = [], []
    for camera in cameras:
        uv = camera.project(ground)
        height = camera.height - crop_top
        if height < 1:
            raise ValueError(f"crop_top={crop_top} leaves nothing of a {camera.height}-row image")
        with np.errstate(invalid="ignore"):
            norm = np.stack([2.0 * (uv[:, 0] + 0.5) / camera.width - 1.0, 2.0 * (uv[:, 1] - crop_top + 0.5) / height - 1.0], axis=-1)
            ok = np.isfinite(norm).all(axis=-1) & (np.abs(norm) <= 1.0).all(axis=-1)
        locations.append(np.where(ok[:, None], norm, 0.0))
        valid.append(ok)
    return np.stack(locations, axis=1).astype(np.float32), np.stack(valid, axis=1)
