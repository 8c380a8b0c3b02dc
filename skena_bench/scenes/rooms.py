"""Rooms from free space alone: watershed basins of the distance to the nearest wall, split at doorways.

Used where a scene comes without rooms: the sketch pipeline's room segmentation and the mesh importer's rooms.
"""

from __future__ import annotations

import heapq

import numpy as np
from scipy import ndimage


def room_labels(free: np.ndarray, cell: float, door_width: float = 1.0) -> np.ndarray:
    """int32 (H, W): watershed basins of the free cells of ``free`` (bool, cells of ``cell`` metres), 1..K (0 outside).

    Basin centres are the maxima of the distance to the nearest wall that stand well above the half-width of a
    door, so basins split at doorways.
    """
    dist = ndimage.distance_transform_edt(free) * cell
    size = max(3, int(round(door_width / cell)) | 1)
    peaks = (dist == ndimage.maximum_filter(dist, size=size)) & (dist > door_width / 2 + 0.1)
    markers, count = ndimage.label(ndimage.binary_dilation(peaks, iterations=2) & free)
    if count == 0:
        markers, count = ndimage.label(free)
    return _priority_flood(-dist, markers, free)


def _priority_flood(height: np.ndarray, markers: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """Watershed by priority flooding: cells join the basin that reaches them at the lowest level first.

    (scipy's ``watershed_ift`` minimises the largest step on a path instead, which ties
    every cell near a wall between neighbouring rooms and splits rooms badly.)
    """
    labels = markers.astype(np.int32).copy()
    rows, cols = height.shape
    heap = [(float(height[r, c]), int(r), int(c)) for r, c in np.argwhere(labels > 0)]
    heapq.heapify(heap)
    while heap:
        _, r, c = heapq.heappop(heap)
        for nr, nc in ((r - 1, c), (r + 1, c), (r, c - 1), (r, c + 1)):
            if 0 <= nr < rows and 0 <= nc < cols and mask[nr, nc] and labels[nr, nc] == 0:
                labels[nr, nc] = labels[r, c]
                heapq.heappush(heap, (float(height[nr, nc]), nr, nc))
    return labels
