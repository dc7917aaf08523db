"""nuscenes-devkit on a SimScenes dataset: the two places where the devkit assumes real nuScenes.

    from nuscenes.nuscenes import NuScenes
    from simscenes.export.devkit_compat import attach_map_masks, open_map

    nusc = NuScenes(version="v1.0-mini", dataroot=root)
    attach_map_masks(nusc)                    # before anything draws the map masks
    nusc.render_egoposes_on_map("simtown-intersection-0")
    nmap = open_map(root, "simtown-intersection-0")
    nmap.get_closest_lane(x, y)

1. `NuScenesMap` accepts only nuScenes' four city names (`map_api.locations`); `open_map` adds the
   town's name to that list for its one call and takes it out again. Nothing else is lifted.
2. A nuScenes map mask has its bottom-left corner at the global origin; a SimScenes town is centred
   on it, so its mask's corner is elsewhere, written in the map record as `simscenes_mask_origin_m`
   (see `simscenes.writer.map_mask`). Without `attach_map_masks` the devkit's plain masks place every
   pose shifted by that corner (76-225 m along x or y in the four towns; often off the raster):
   `render_egoposes_on_map` draws the poses beside the roads, and the map underlay of `render_sample`
   / `render_sample_data(LIDAR_TOP)` shows the wrong place (no error is raised).

This module needs only the devkit and its numpy (it runs in the devkit's own environment, numpy<2,
from a source checkout on PYTHONPATH: importing `simscenes` there skips the gymnasium registration).
"""
from __future__ import annotations

import os

import numpy as np
from nuscenes.map_expansion import map_api
from nuscenes.utils.map_mask import MapMask

ORIGIN_KEY = "simscenes_mask_origin_m"  # map record field: global (x, y) of the raster's bottom-left corner [m]


class OriginMapMask(MapMask):
    """The devkit's MapMask with the raster's bottom-left corner at `origin_xy_m` instead of (0, 0)."""

    def __init__(self, img_file: str, origin_xy_m, resolution: float = 0.1):
        super().__init__(img_file, resolution)
        self.origin_xy_m = (float(origin_xy_m[0]), float(origin_xy_m[1]))

    @property
    def transform_matrix(self) -> np.ndarray:
        """Global (x, y, z, 1) -> pixel (column, row, z, 1): the devkit's matrix after moving the origin."""
        shift = np.eye(4)
        shift[:2, 3] = [-self.origin_xy_m[0], -self.origin_xy_m[1]]
        return super().transform_matrix @ shift


def attach_map_masks(nusc) -> int:
    """Give every map record of `nusc` (a NuScenes) that names its origin an `OriginMapMask`; returns
    how many. Records without the field (real nuScenes) keep the devkit's own mask."""
    count = 0
    for record in nusc.map:
        if ORIGIN_KEY in record:
            old = record["mask"]
            record["mask"] = OriginMapMask(os.path.join(nusc.dataroot, record["filename"]),
                                           record[ORIGIN_KEY], resolution=old.resolution)
            count += 1
    return count


def open_map(dataroot, location: str) -> map_api.NuScenesMap:
    """`NuScenesMap(dataroot, location)` for a SimScenes town (`log.location`), whose name the devkit's
    city list does not hold."""
    added = location not in map_api.locations
    if added:
        map_api.locations.append(location)
    try:
        return map_api.NuScenesMap(dataroot=str(dataroot), map_name=location)
    finally:
        if added:
            map_api.locations.remove(location)
