"""Occupancy-grid maps on the host: the `Map` type, ROS map_server files, clearance and regions."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True, eq=False)
class Map:
    """One occupancy grid in world metres.

    `occupied[i, j]` covers x in [origin_x + j*res, origin_x + (j+1)*res] and
    y in [origin_y + i*res, origin_y + (i+1)*res]: row 0 is the *bottom* of the map (smallest y),
    i.e. the image flipped vertically. Unknown cells are stored as occupied.
    """

    occupied: np.ndarray  # [H, W] bool, True = obstacle or unknown; row 0 = lowest y
    resolution: float  # metres per cell
    origin: tuple[float, float]  # world (x, y) in metres of the lower-left corner of cell [0, 0]
    name: str = "map"  # file stem or a user-given name
    source: str | None = None  # path of the YAML it was loaded from, if any

    @property
    def shape(self) -> tuple[int, int]:
        """(H, W) in cells."""
        return tuple(self.occupied.shape)

    @property
    def size_m(self) -> tuple[float, float]:
        """(width, height) in metres."""
        h, w = self.occupied.shape
        return (w * self.resolution, h * self.resolution)
