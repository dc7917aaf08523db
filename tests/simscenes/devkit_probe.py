"""Run by test_devkit_env.py inside nuscenes-devkit's own environment (scripts/devkit_env.sh), never by
pytest itself: `python devkit_probe.py DATAROOT VERSION OUT_DIR`. It uses the devkit as a user would
on a generated dataset and writes OUT_DIR/report.json with what the devkit read, for the test to
compare with the project's own tables and geometry, and the pictures the devkit drew."""
from __future__ import annotations

import importlib.metadata
import json
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")

import numpy as np  # noqa: E402
from nuscenes.nuscenes import NuScenes  # noqa: E402

from simscenes.export.devkit_compat import attach_map_masks, open_map  # noqa: E402

# The devkit's polygon layers that a town has (lane_connector is none: the devkit reaches it through lanes).
LAYERS = ["lane", "ped_crossing", "walkway", "stop_line", "drivable_area"]


def _lidar_ego_poses(nusc: NuScenes, scene: dict) -> list[list[float]]:
    """(x, y) of the LIDAR_TOP ego pose of each sample of `scene`, in time order."""
    out, token = [], scene["first_sample_token"]
    while token:
        sample = nusc.get("sample", token)
        pose = nusc.get("ego_pose", nusc.get("sample_data", sample["data"]["LIDAR_TOP"])["ego_pose_token"])
        out.append([float(pose["translation"][0]), float(pose["translation"][1])])
        token = sample["next"]
    return out


def main(dataroot: str, version: str, out_dir: str) -> None:
    out = Path(out_dir)
    nusc = NuScenes(version=version, dataroot=dataroot, verbose=False)
    report: dict = {"numpy": np.__version__, "devkit": importlib.metadata.version("nuscenes-devkit"),
                    "scenes": [s["name"] for s in nusc.scene],
                    "anns_per_sample": {s["token"]: len(s["anns"]) for s in nusc.sample},
                    "channels": sorted(nusc.sample[0]["data"])}
    first = nusc.get("sample", nusc.scene[0]["first_sample_token"])
    _path, boxes, _K = nusc.get_sample_data(first["data"]["CAM_FRONT"])
    report["cam_front_boxes"] = sorted(b.token for b in boxes)

    report["masks_attached"] = attach_map_masks(nusc)
    nusc.render_sample(first["token"], out_path=str(out / "sample.png"), verbose=False)

    report["locations"] = {}
    for location in sorted({log["location"] for log in nusc.log}):
        scenes = [s for s in nusc.scene if nusc.get("log", s["log_token"])["location"] == location]
        poses = [p for s in scenes for p in _lidar_ego_poses(nusc, s)]
        log = next(lg for lg in nusc.log if lg["location"] == location)
        mask = nusc.get("map", log["map_token"])["mask"]
        px, py = mask.to_pixel_coords([p[0] for p in poses], [p[1] for p in poses])
        nusc.render_egoposes_on_map(location, out_path=str(out / f"egoposes_{location}.png"))

        nmap = open_map(dataroot, location)
        x, y = poses[0]
        patch = (x - 20.0, y - 20.0, x + 20.0, y + 20.0)
        report["locations"][location] = {
            "poses": poses,
            "pixels": [[int(a), int(b)] for a, b in zip(px, py)],
            "mask_shape": list(mask.mask().shape),
            "on_mask": [bool(v) for v in mask.is_on_mask([p[0] for p in poses], [p[1] for p in poses])],
            "lane_on_point": [nmap.record_on_point(px_, py_, "lane") for px_, py_ in poses],
            "drivable_on_point": [nmap.record_on_point(px_, py_, "drivable_area") for px_, py_ in poses],
            "closest_lane": [nmap.get_closest_lane(px_, py_, radius=5.0) for px_, py_ in poses],
            "patch": list(patch),
            "records_in_patch": {k: sorted(v) for k, v in
                                 nmap.get_records_in_patch(patch, LAYERS, mode="intersect").items()},
        }
    (out / "report.json").write_text(json.dumps(report, indent=1))


if __name__ == "__main__":
    main(*sys.argv[1:4])
