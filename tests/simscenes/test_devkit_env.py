"""nuscenes-devkit as users install it: in its own environment (scripts/devkit_env.sh: `pip install
nuscenes-devkit==1.2.0`, its own pins, numpy<2), run in a subprocess (devkit_probe.py) on a dataset
`simscenes generate` writes. What the devkit read and drew is compared here with the project's own
tables and with shapely on the project's HD map.

Without the environment these tests skip, saying so; under CI (CI set) they fail instead, since
scripts/setup.sh builds it (~40 s, ~560 MB)."""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import shapely
from PIL import Image

from simscenes.generate import GenerateConfig, generate_dataset, keyframe_override

REPO = Path(__file__).resolve().parents[2]
DEVKIT_PYTHON = Path(os.environ.get("DEVKIT_VENV", REPO / ".venv-devkit")) / "bin" / "python"
VERSION = "v1.0-mini"
FG_RGB = (167, 174, 186)  # render_egoposes_on_map's default colour of the mask's foreground


@pytest.fixture(scope="module")
def probed(tmp_path_factory):
    """(dataset root, the devkit's report, the folder of its pictures)."""
    if not DEVKIT_PYTHON.exists():
        why = f"no devkit environment at {DEVKIT_PYTHON.parent.parent}: run scripts/devkit_env.sh"
        if os.environ.get("CI"):
            pytest.fail(why)
        pytest.skip(why)
    root = tmp_path_factory.mktemp("devkit_env") / "ds"
    generate_dataset(GenerateConfig(out_dir=root, scenes=2, seed=11, preset="mini", rig_scale=0.25,
                                    world_overrides=keyframe_override("mini", 3), progress=False))
    out = root.parent / "probe"
    out.mkdir()
    env = {**os.environ, "PYTHONPATH": str(REPO), "MPLBACKEND": "Agg"}
    proc = subprocess.run([str(DEVKIT_PYTHON), str(Path(__file__).with_name("devkit_probe.py")), str(root),
                           VERSION, str(out)], env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return root, json.loads((out / "report.json").read_text()), out


def _table(root: Path, name: str) -> list[dict]:
    return json.loads((root / VERSION / f"{name}.json").read_text())


def _shapes(root: Path, location: str) -> dict[str, list[tuple[str, shapely.Polygon]]]:
    """(token, polygon) of every record of each polygon layer of the town's HD map, in file order."""
    m = json.loads((root / "maps" / "expansion" / f"{location}.json").read_text())
    nodes = {n["token"]: (n["x"], n["y"]) for n in m["node"]}
    polys = {p["token"]: shapely.Polygon([nodes[t] for t in p["exterior_node_tokens"]]) for p in m["polygon"]}
    out = {layer: [(r["token"], polys[r["polygon_token"]]) for r in m[layer]]
           for layer in ("lane", "lane_connector", "ped_crossing", "walkway", "stop_line")}
    out["drivable_area"] = [(r["token"], shapely.union_all([polys[t] for t in r["polygon_tokens"]]))
                            for r in m["drivable_area"]]
    return out


def _non_white(img: np.ndarray) -> float:
    return float((img[..., :3].min(axis=-1) < 240).mean())


def test_the_devkit_runs_with_its_own_pins(probed):
    _, report, _ = probed
    assert report["devkit"] == "1.2.0" and report["numpy"].startswith("1.")  # not the project's numpy 2


def test_nuscenes_loads_every_scene_sample_and_annotation(probed):
    root, report, _ = probed
    assert report["scenes"] == [s["name"] for s in _table(root, "scene")]
    anns = {}
    for a in _table(root, "sample_annotation"):
        anns[a["sample_token"]] = anns.get(a["sample_token"], 0) + 1
    assert report["anns_per_sample"] == {s["token"]: anns.get(s["token"], 0) for s in _table(root, "sample")}
    assert report["channels"] == sorted(["LIDAR_TOP", "CAM_FRONT", "CAM_FRONT_RIGHT", "CAM_FRONT_LEFT",
                                         "CAM_BACK", "CAM_BACK_LEFT", "CAM_BACK_RIGHT"])
    first = _table(root, "scene")[0]["first_sample_token"]
    mine = {a["token"] for a in _table(root, "sample_annotation") if a["sample_token"] == first}
    assert report["cam_front_boxes"] and set(report["cam_front_boxes"]) <= mine


def test_render_sample_draws_seven_panels(probed):
    _, report, out = probed
    img = np.asarray(Image.open(out / "sample.png").convert("RGB"))
    assert img.shape == (2400, 1600, 3)  # figsize (16, 24) at 100 dpi: 4 rows x 2 columns of panels
    cells = [_non_white(img[r * 600:(r + 1) * 600, c * 800:(c + 1) * 800]) for r in range(4) for c in range(2)]
    assert min(cells[:7]) > 0.2, cells  # LIDAR_TOP with its map underlay, then the six cameras
    assert cells[7] < 0.01, cells  # the eighth cell has no sensor: blank


def test_egoposes_land_on_drivable_pixels_of_the_map_mask(probed):
    root, report, out = probed
    maps = _table(root, "map")
    logs = {lg["location"]: lg["token"] for lg in _table(root, "log")}
    assert report["masks_attached"] == len(maps) == len(report["locations"]) == 2
    for location, rec in report["locations"].items():
        record = next(m for m in maps if logs[location] in m["log_tokens"])
        raster = np.asarray(Image.open(root / record["filename"]))
        assert raster.dtype == np.uint8 and set(np.unique(raster)) == {0, 255}
        assert rec["mask_shape"] == list(raster.shape)  # read at its own 0.1 m per pixel
        x0, y0 = record["simscenes_mask_origin_m"]
        poses = np.array(rec["poses"])
        by_hand = np.column_stack([np.round((poses[:, 0] - x0) / 0.1),
                                   np.round(raster.shape[0] - (poses[:, 1] - y0) / 0.1)]).astype(int)
        assert rec["pixels"] == by_hand.tolist()
        assert all(rec["on_mask"]) and all(raster[py, px] == 255 for px, py in rec["pixels"])
        drivable = _shapes(root, location)["drivable_area"][0][1]
        assert all(drivable.contains(shapely.Point(p)) for p in poses)  # on the road, not a sidewalk
        picture = np.asarray(Image.open(out / f"egoposes_{location}.png").convert("RGB"))
        assert (picture == FG_RGB).all(axis=-1).mean() > 0.01  # the mask is drawn under the poses


def test_map_api_finds_the_records_shapely_finds(probed):
    root, report, _ = probed
    for location, rec in report["locations"].items():
        shapes = _shapes(root, location)
        for pose, lane, drivable, closest in zip(rec["poses"], rec["lane_on_point"], rec["drivable_on_point"],
                                                 rec["closest_lane"]):
            point = shapely.Point(pose)
            assert lane == next((t for t, p in shapes["lane"] if p.contains(point)), "")
            assert drivable == shapes["drivable_area"][0][0]
            under = {t for layer in ("lane", "lane_connector") for t, p in shapes[layer] if p.contains(point)}
            assert closest in under
        patch = shapely.box(*rec["patch"])
        expected = {layer: sorted(t for t, p in shapes[layer] if p.intersects(patch)) for layer in rec["records_in_patch"]}
        assert rec["records_in_patch"] == expected
        assert expected["lane"] and expected["walkway"]  # the query had something to find


@pytest.mark.skipif(sys.platform != "linux", reason="the environment is built for Linux")
def test_devkit_env_script_is_idempotent():
    """A second run of scripts/devkit_env.sh on a built environment only checks (no download)."""
    if not DEVKIT_PYTHON.exists():
        pytest.skip("no devkit environment: run scripts/devkit_env.sh")
    env = {**os.environ, "DEVKIT_VENV": str(DEVKIT_PYTHON.parent.parent)}
    proc = subprocess.run(["bash", str(REPO / "scripts" / "devkit_env.sh")], env=env, capture_output=True,
                          text=True, timeout=60)
    assert proc.returncode == 0 and "has nuscenes-devkit 1.2.0" in proc.stdout
