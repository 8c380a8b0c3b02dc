"""RMD, the ray-based map descriptor: for each keypoint of a lattice over a map, how far the map is free along N rays.

A map here is a batch of obstacle masks, (B, H, W) bool or float (> 0.5 is an obstacle). The keypoints are the
centres of an ``M1 x M2`` lattice over the map, ``((j + 0.5) / M2, (i + 0.5) / M1)`` in (x, y) map coordinates
(x along columns, y along rows, both 0..1). From each keypoint, ``N`` rays leave at angles ``2 pi k / N``
counter-clockwise from +x as displayed (+x to the right, up the page; row index grows downward). A ray is marched
one cell at a time out to ``max_range`` (a fraction of the map's width); its descriptor is the distance to its first
obstacle cell (the map's border counts as one) over ``max_range``, in [0, 1]: 0 when the keypoint itself lies on an
obstacle, 1 when the ray stays free out to its range. Each keypoint's descriptor is its N distances followed by
its (x, y): ``(B, M1 * M2, N + 2)``, keypoints in row-major order (row 0, the top of the map, first).

``unknown_ray_distances`` measures the same rays on a map's explored channel: the distance to the first unknown
cell (``ModelConfig.map_explored``, task v2), so a ray into unseen space does not read as free.

Everything is batched gathers on one tensor, so a batch of maps costs one pass; on this project's 9 x 9 x 8 setting
and 128-cell maps, about 41k samples per map.
"""

from __future__ import annotations

import math
from functools import lru_cache

import torch


def lattice(rows: int = 9, cols: int = 9, device: torch.device | str | None = None) -> torch.Tensor:
    """The keypoints' (x, y) map coordinates in 0..1, (rows * cols, 2), row-major from the top-left."""
    ys = (torch.arange(rows, dtype=torch.float32, device=device) + 0.5) / rows
    xs = (torch.arange(cols, dtype=torch.float32, device=device) + 0.5) / cols
    grid_y, grid_x = torch.meshgrid(ys, xs, indexing="ij")
    return torch.stack([grid_x.reshape(-1), grid_y.reshape(-1)], dim=1)


def ray_directions(rays: int = 8, device: torch.device | str | None = None) -> torch.Tensor:
    """Unit (dx, dy) in map coordinates of ``rays`` rays, counter-clockwise as displayed (dy < 0 goes up the page)."""
    angles = torch.arange(rays, dtype=torch.float32, device=device) * (2 * math.pi / rays)
    return torch.stack([torch.cos(angles), -torch.sin(angles)], dim=1)


def ray_descriptors(
    obstacles: torch.Tensor,
    rows: int = 9,
    cols: int = 9,
    rays: int = 8,
    max_range: float = 0.5,
) -> torch.Tensor:
    """RMD of a batch of obstacle maps (B, H, W): (B, rows * cols, rays + 2), as the module docstring says.

    ``max_range`` is the longest ray as a fraction of the map's width (the rays are marched in steps of one
    cell of the wider side, so thin strokes are not jumped over along the axes; dilate diagonal one-pixel
    lines first, as ``sketch_obstacles`` does).
    """
    if obstacles.dim() != 3:
        raise ValueError(f"obstacles must be (B, H, W), got shape {tuple(obstacles.shape)}")
    if rows < 1 or cols < 1 or rays < 1 or not max_range > 0:
        raise ValueError(f"need positive rows, cols, rays and max_range, got {rows}, {cols}, {rays}, {max_range}")
    batch, height, width = obstacles.shape
    occupied = (obstacles > 0.5) if obstacles.dtype != torch.bool else obstacles
    keypoints, t, flat, outside = _ray_cells(height, width, rows, cols, rays, float(max_range), str(obstacles.device))
    samples = t.shape[0] - 1
    hit = occupied.reshape(batch, -1)[:, flat].reshape(batch, *outside.shape) | outside  # (B, K, N, S + 1)
    first = torch.where(
        hit.any(-1), hit.to(torch.uint8).argmax(-1), torch.full_like(hit[..., 0], samples, dtype=torch.long)
    )
    distance = t[first] / max_range  # (B, K, N) in [0, 1]
    return torch.cat([distance, keypoints.expand(batch, -1, -1)], dim=2)


def unknown_ray_distances(
    explored: torch.Tensor,
    rows: int = 9,
    cols: int = 9,
    rays: int = 8,
    max_range: float = 0.5,
) -> torch.Tensor:
    """Per keypoint and ray, the distance to the first unknown cell of a batch of explored masks (B, H, W):
    (B, rows * cols, rays) in [0, 1], as a fraction of ``max_range`` exactly as ``ray_descriptors`` measures the
    distance to the first obstacle (the same keypoints, rays and samples; off the map counts as unknown, 1 where
    the whole ray is explored). A keypoint on an unknown cell reads 0. Batched gathers in torch, like the RMD."""
    if explored.dim() != 3:
        raise ValueError(f"explored must be (B, H, W), got shape {tuple(explored.shape)}")
    unknown = ~explored if explored.dtype == torch.bool else explored <= 0.5
    return ray_descriptors(unknown, rows, cols, rays, max_range)[..., :rays]


@lru_cache(maxsize=16)
def _ray_cells(height: int, width: int, rows: int, cols: int, rays: int, max_range: float, device: str):
    """The constant part of ``ray_descriptors`` for one map size: keypoints, sample distances, the cell index of
    every sample (K * N * (S + 1),) and whether it is off the map (K, N, S + 1); computed once per size."""
    keypoints = lattice(rows, cols, device)  # (K, 2)
    directions = ray_directions(rays, device)  # (N, 2)
    cell = 1.0 / max(height, width)
    samples = max(1, int(math.ceil(max_range / cell)))
    t = torch.arange(0, samples + 1, dtype=torch.float32, device=device) * (max_range / samples)  # (S + 1,), 0 first
    # Points (K, N, S + 1, 2) in map coordinates, then cells; off the map is an obstacle (the border is a wall).
    points = keypoints[:, None, None, :] + directions[None, :, None, :] * t[None, None, :, None]
    cx = torch.floor(points[..., 0] * width).long()
    cy = torch.floor(points[..., 1] * height).long()
    inside = (cx >= 0) & (cx < width) & (cy >= 0) & (cy < height)
    flat = (cy.clamp(0, height - 1) * width + cx.clamp(0, width - 1)).reshape(-1)
    return keypoints, t, flat, ~inside


def sketch_obstacles(sketch: torch.Tensor, threshold: float = 170.0, dilate: int = 1) -> torch.Tensor:
    """The dark strokes of sketches (B, 3, S, S) uint8 as obstacle masks (B, S, S) bool.

    A pixel is ink when all its channels are below ``threshold`` (the pen is (30, 30, 30) on white; the blue and
    purple markers have a bright channel and are not walls); ``dilate`` cells of max-pooling close the diagonal
    gaps of one-pixel strokes that a ray could slip through.
    """
    if sketch.dim() != 4 or sketch.shape[1] != 3:
        raise ValueError(f"sketch must be (B, 3, S, S), got shape {tuple(sketch.shape)}")
    ink = (sketch.amax(dim=1) < threshold).float()
    if dilate > 0:
        ink = torch.nn.functional.max_pool2d(ink[:, None], 2 * dilate + 1, stride=1, padding=dilate)[:, 0]
    return ink > 0.5
