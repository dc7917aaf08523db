"""A tiny but valid nuScenes v1.0-layout dataset for fast vip3d tests (no simulator involved).

    root = make_fake_nuscenes(tmp_path / "ds")           # 2 scenes x 6 samples, 200x112 JPEGs
    root = make_fake_nuscenes(tmp_path / "big", num_scenes=1, num_samples=3, image_wh=(1600, 900))

What is in it (all numbers are exact, so tests can hand-compute expectations):
- keyframes 0.5 s apart (timestamps in us); each sample has 6 CAM_* and a LIDAR_TOP key
  sample_data, plus 2 non-key sweeps per channel between keyframes (records only, no files,
  like a nuScenes download without the sweeps folder) that a reader must ignore;
- the ego drives straight at EGO_SPEED_MPS from SCENE_STARTS[i] with heading SCENE_YAWS[i];
- cameras placed like the DESIGN.md nuScenes rig, intrinsics scaled from 1600x900 to image_wh;
- agents (instance names in `AGENTS`), positions in the scene frame (x along the ego's initial
  heading, y left of it, origin at the ego's start), ``pos(k)`` at keyframe k:
    car_ahead    vehicle.car, all samples, moves at 4 m/s along x
    truck_late   vehicle.truck, samples 1..3 only (tests chain ends)
    ped          human.pedestrian.adult, moves at 1 m/s along +y
    parked       vehicle.car + vehicle.parked, static
    cone         movable_object.trafficcone, static (ignored by vip3d)
    car_gap      vehicle.car, annotated in every sample except sample 2 (prev/next skip it)
  sample_annotation has no velocity field (like real nuScenes);
- map "fake-town": lane "lane_straight" (arcline LSR, 0/80/0 m), lane connector "lane_curve"
  (arcline LSL, a quarter circle of radius 10 m, left), and one crosswalk rectangle; all in
  the global frame of scene 0 (see MAP_* constants);
- simscenes_splits.json (train: scene 0, val: the others) and simscenes_cues.json when asked.
"""
from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
from PIL import Image

from vip3d.data.geometry import matrix_to_quat, yaw_to_quat

VERSION = "v1.0-fake"
LOCATION = "fake-town"
KEYFRAME_US = 500_000
EGO_SPEED_MPS = 5.0
SCENE_STARTS = ((600.0, 1200.0), (650.0, 1150.0), (700.0, 1100.0))
SCENE_YAWS = (0.0, math.pi / 2, -0.5)
#: nuScenes-like rig at 1600x900: name -> (f, cx, cy, translation, yaw of the optical axis [deg]).
RIG = {
    "CAM_FRONT": (1266.42, 816.27, 491.51, (1.701, 0.016, 1.511), 0.0),
    "CAM_FRONT_RIGHT": (1260.85, 807.97, 495.33, (1.551, -0.493, 1.496), -55.0),
    "CAM_FRONT_LEFT": (1272.60, 826.62, 479.75, (1.524, 0.495, 1.509), 55.0),
    "CAM_BACK": (809.22, 829.22, 481.78, (0.028, 0.003, 1.579), 180.0),
    "CAM_BACK_LEFT": (1256.74, 792.11, 492.78, (1.036, 0.485, 1.591), 110.0),
    "CAM_BACK_RIGHT": (1259.51, 807.25, 501.20, (1.015, -0.481, 1.562), -110.0),
}
AGENTS = {
    # name: (category, attribute, size_wlh, yaw in scene frame, pos(k) -> (x, y, z), samples or None)
    "car_ahead": ("vehicle.car", "vehicle.moving", (1.9, 4.5, 1.6), 0.0,
                  lambda k: (10.0 + 4.0 * 0.5 * k, 0.0, 0.8), None),
    "truck_late": ("vehicle.truck", "vehicle.moving", (2.5, 8.0, 3.0), math.pi,
                   lambda k: (30.0 - 3.0 * 0.5 * k, 3.5, 1.5), (1, 2, 3)),
    "ped": ("human.pedestrian.adult", "pedestrian.moving", (0.6, 0.7, 1.75), math.pi / 2,
            lambda k: (15.0, -6.0 + 1.0 * 0.5 * k, 0.9), None),
    "parked": ("vehicle.car", "vehicle.parked", (1.8, 4.2, 1.5), 0.1,
               lambda k: (5.0, -4.0, 0.75), None),
    "cone": ("movable_object.trafficcone", "", (0.3, 0.3, 0.7), 0.0,
             lambda k: (8.0, 2.5, 0.35), None),
    "car_gap": ("vehicle.car", "vehicle.moving", (1.9, 4.6, 1.5), math.pi,
                lambda k: (-12.0 - 2.0 * 0.5 * k, -3.5, 0.75), "gap"),
}
MAP_STRAIGHT = {"start_pose": [590.0, 1200.0, 0.0], "shape": "LSR", "radius": 999.0,
                "segment_length": [0.0, 80.0, 0.0]}
MAP_CURVE = {"start_pose": [670.0, 1200.0, 0.0], "shape": "LSL", "radius": 10.0,
             "segment_length": [10.0 * math.pi / 2, 0.0, 0.0]}
MAP_CROSSWALK = ((620.0, 1195.0), (624.0, 1195.0), (624.0, 1205.0), (620.0, 1205.0))


def agent_samples(name: str, num_samples: int) -> list[int]:
    """Keyframe indices at which agent ``name`` is annotated."""
    rule = AGENTS[name][5]
    if rule is None:
        return list(range(num_samples))
    if rule == "gap":
        return [k for k in range(num_samples) if k != 2]
    return [k for k in rule if k < num_samples]


def scene_to_global(scene: int, xy) -> tuple[float, float]:
    """A point of scene ``scene``'s frame (origin at the ego start, x along its heading) in global."""
    (x0, y0), yaw = SCENE_STARTS[scene], SCENE_YAWS[scene]
    c, s = math.cos(yaw), math.sin(yaw)
    return x0 + c * xy[0] - s * xy[1], y0 + s * xy[0] + c * xy[1]


def ego_pose(scene: int, k: int) -> tuple[tuple[float, float, float], float]:
    """Global ego translation and yaw at keyframe ``k`` of ``scene``."""
    x, y = scene_to_global(scene, (EGO_SPEED_MPS * 0.5 * k, 0.0))
    return (x, y, 0.0), SCENE_YAWS[scene]


def camera_matrix(name: str, image_wh: tuple[int, int]) -> tuple[list[list[float]], np.ndarray]:
    """(K scaled to image_wh, T_ego_cam (4, 4)) of camera ``name``."""
    f, cx, cy, t, yaw_deg = RIG[name]
    sx, sy = image_wh[0] / 1600.0, image_wh[1] / 900.0
    k = [[f * sx, 0.0, cx * sx], [0.0, f * sy, cy * sy], [0.0, 0.0, 1.0]]
    a = math.radians(yaw_deg)
    z_cam = np.array([math.cos(a), math.sin(a), 0.0])   # optical axis
    x_cam = np.array([math.sin(a), -math.cos(a), 0.0])  # image right
    y_cam = np.array([0.0, 0.0, -1.0])                  # image down
    T = np.eye(4)
    T[:3, :3] = np.stack([x_cam, y_cam, z_cam], axis=1)
    T[:3, 3] = t
    return k, T


def _token(*parts) -> str:
    return "_".join(str(p) for p in parts)


def make_fake_nuscenes(root: Path, num_scenes: int = 2, num_samples: int = 6,
                       image_wh: tuple[int, int] = (200, 112), cues: bool = True,
                       splits: bool = True) -> Path:
    """Write the fake dataset under ``root`` and return ``root`` (see the module docstring)."""
    if not 1 <= num_scenes <= len(SCENE_STARTS):
        raise ValueError(f"num_scenes must be 1..{len(SCENE_STARTS)}")
    root = Path(root)
    meta = root / VERSION
    meta.mkdir(parents=True, exist_ok=True)
    t = {name: [] for name in ("scene", "sample", "sample_data", "sample_annotation", "instance",
                               "category", "attribute", "visibility", "sensor", "calibrated_sensor",
                               "ego_pose", "log", "map")}
    cats = sorted({a[0] for a in AGENTS.values()})
    t["category"] = [{"token": _token("cat", c), "name": c, "description": ""} for c in cats]
    attrs = sorted({a[1] for a in AGENTS.values() if a[1]})
    t["attribute"] = [{"token": _token("attr", a), "name": a, "description": ""} for a in attrs]
    t["visibility"] = [{"token": str(i), "level": lvl, "description": ""}
                       for i, lvl in enumerate(["v0-40", "v40-60", "v60-80", "v80-100"], 1)]
    channels = list(RIG) + ["LIDAR_TOP"]
    t["sensor"] = [{"token": _token("sensor", c), "channel": c,
                    "modality": "lidar" if c == "LIDAR_TOP" else "camera"} for c in channels]
    t["log"] = [{"token": _token("log", s), "logfile": f"log{s}", "vehicle": "fake",
                 "date_captured": "2026-01-01", "location": LOCATION} for s in range(num_scenes)]
    t["map"] = [{"token": "map0", "log_tokens": [lg["token"] for lg in t["log"]],
                 "category": "semantic_prior", "filename": "maps/fake.png"}]
    cue_records = []
    rng = np.random.default_rng(0)
    for s in range(num_scenes):
        scene_name = f"scene-{s:04d}"
        for c in channels:
            rec = {"token": _token("cs", s, c), "sensor_token": _token("sensor", c),
                   "translation": [0.94, 0.0, 1.84], "rotation": [1.0, 0.0, 0.0, 0.0],
                   "camera_intrinsic": []}
            if c != "LIDAR_TOP":
                k, T = camera_matrix(c, image_wh)
                rec.update(translation=T[:3, 3].tolist(), rotation=matrix_to_quat(T[:3, :3]),
                           camera_intrinsic=k)
            t["calibrated_sensor"].append(rec)
        sample_tokens = [_token("sample", s, k) for k in range(num_samples)]
        t0 = 1_700_000_000_000_000 + s * 100_000_000
        for k, tok in enumerate(sample_tokens):
            ts = t0 + k * KEYFRAME_US
            t["sample"].append({"token": tok, "timestamp": ts, "scene_token": _token("scene", s),
                                "prev": sample_tokens[k - 1] if k else "",
                                "next": sample_tokens[k + 1] if k + 1 < num_samples else ""})
        # sample_data: per channel a chain of key frames with 2 sweeps between them, in time order.
        for c in channels:
            chain = []
            for k in range(num_samples):
                for sweep in ([0] if k == num_samples - 1 else [0, 1, 2]):
                    chain.append((k, sweep))
            toks = [_token("sd", s, c, k, w) for k, w in chain]
            for i, (k, sweep) in enumerate(chain):
                ts = t0 + k * KEYFRAME_US + sweep * KEYFRAME_US // 3
                trans, yaw = ego_pose(s, k + sweep / 3.0)
                ep = _token("ep", s, c, k, sweep)
                t["ego_pose"].append({"token": ep, "timestamp": ts, "translation": list(trans),
                                      "rotation": yaw_to_quat(yaw)})
                key = sweep == 0
                folder = "samples" if key else "sweeps"
                ext = "pcd.bin" if c == "LIDAR_TOP" else "jpg"
                fname = f"{folder}/{c}/{scene_name}__{c}__{ts}.{ext}"
                is_cam = c != "LIDAR_TOP"
                t["sample_data"].append({
                    "token": toks[i], "sample_token": sample_tokens[k], "ego_pose_token": ep,
                    "calibrated_sensor_token": _token("cs", s, c), "timestamp": ts,
                    "fileformat": "jpg" if is_cam else "pcd", "is_key_frame": key,
                    "height": image_wh[1] if is_cam else 0, "width": image_wh[0] if is_cam else 0,
                    "filename": fname, "prev": toks[i - 1] if i else "",
                    "next": toks[i + 1] if i + 1 < len(chain) else ""})
                if key:
                    path = root / fname
                    path.parent.mkdir(parents=True, exist_ok=True)
                    if is_cam:
                        _write_image(path, image_wh, rng)
                    else:
                        rng.standard_normal((16, 5)).astype(np.float32).tofile(path)
        t["scene"].append({"token": _token("scene", s), "log_token": _token("log", s),
                           "nbr_samples": num_samples, "first_sample_token": sample_tokens[0],
                           "last_sample_token": sample_tokens[-1], "name": scene_name,
                           "description": "fake"})
        for name, (cat, attr, size, yaw_s, pos, _) in AGENTS.items():
            ks = agent_samples(name, num_samples)
            if not ks:
                continue
            inst = _token("inst", s, name)
            anns = [_token("ann", s, name, k) for k in ks]
            t["instance"].append({"token": inst, "category_token": _token("cat", cat),
                                  "nbr_annotations": len(ks), "first_annotation_token": anns[0],
                                  "last_annotation_token": anns[-1]})
            for i, k in enumerate(ks):
                x, y, z = pos(k)
                gx, gy = scene_to_global(s, (x, y))
                t["sample_annotation"].append({
                    "token": anns[i], "sample_token": sample_tokens[k], "instance_token": inst,
                    "visibility_token": "4", "attribute_tokens": [_token("attr", attr)] if attr else [],
                    "translation": [gx, gy, z], "size": list(size),
                    "rotation": yaw_to_quat(yaw_s + SCENE_YAWS[s]),
                    "prev": anns[i - 1] if i else "", "next": anns[i + 1] if i + 1 < len(ks) else "",
                    "num_lidar_pts": 10, "num_radar_pts": 0})
                cue_records.append({
                    "sample_annotation_token": anns[i], "instance_token": inst,
                    "sample_token": sample_tokens[k], "turn_signal": "left" if name == "car_ahead" else "off",
                    "indicator_lit": name == "car_ahead" and k % 2 == 0, "brake": name == "truck_late",
                    "head_yaw": 1.0 if name == "ped" else None,
                    "intent": "left" if name == "car_ahead" else "straight", "ambiguous": k < 2})
    for name, records in t.items():
        (meta / f"{name}.json").write_text(json.dumps(records))
    if splits:
        names = [sc["name"] for sc in t["scene"]]
        (meta / "simscenes_splits.json").write_text(json.dumps({"train": names[:1], "val": names[1:]}))
    if cues:
        (meta / "simscenes_cues.json").write_text(json.dumps(cue_records))
    _write_map(root)
    return root


def cut_velocity_neighbours(root: Path) -> None:
    """truck_late's box at sample 1 of scene 1 made lone (chain cut after it), car_gap's first box of
    scene 0 linked straight to sample 4 (a 2 s one-sided gap, over the devkit's 1.5 s)."""
    path = root / "v1.0-fake" / "sample_annotation.json"
    anns = json.loads(path.read_text())
    by = {(a["sample_token"], a["instance_token"]): a for a in anns}
    truck1, truck2 = by["sample_1_1", "inst_1_truck_late"], by["sample_1_2", "inst_1_truck_late"]
    truck1["next"], truck2["prev"] = "", ""
    gap0, gap4 = by["sample_0_0", "inst_0_car_gap"], by["sample_0_4", "inst_0_car_gap"]
    gap0["next"], gap4["prev"] = gap4["token"], gap0["token"]
    path.write_text(json.dumps(anns))


def _write_image(path: Path, image_wh: tuple[int, int], rng: np.random.Generator) -> None:
    """A smooth colour gradient with a random tint (cheap to encode, valid JPEG)."""
    w, h = image_wh
    tint = rng.integers(0, 255, 3)
    u = np.linspace(0, 255, w)[None, :, None]
    v = np.linspace(0, 255, h)[:, None, None]
    img = (0.4 * u + 0.3 * v + 0.3 * tint[None, None, :]).astype(np.uint8)
    Image.fromarray(np.broadcast_to(img, (h, w, 3)).copy()).save(path, quality=85)


def _write_map(root: Path) -> None:
    """maps/expansion/fake-town.json in the map-expansion schema (only the layers vip3d reads filled)."""
    nodes = [{"token": f"n{i}", "x": x, "y": y} for i, (x, y) in enumerate(MAP_CROSSWALK)]
    m = {
        "version": "1.3", "canvas_edge": [2000.0, 2000.0],
        "node": nodes, "line": [],
        "polygon": [{"token": "poly_cw", "exterior_node_tokens": [n["token"] for n in nodes], "holes": []}],
        "lane": [{"token": "lane_straight", "polygon_token": "", "lane_type": "CAR",
                  "from_edge_line_token": "", "to_edge_line_token": "",
                  "left_lane_divider_segments": [], "right_lane_divider_segments": []}],
        "lane_connector": [{"token": "lane_curve", "polygon_token": ""}],
        "ped_crossing": [{"token": "cw0", "polygon_token": "poly_cw", "road_segment_token": ""}],
        "road_segment": [], "road_block": [], "walkway": [], "stop_line": [], "carpark_area": [],
        "drivable_area": [], "road_divider": [], "lane_divider": [], "traffic_light": [],
        "arcline_path_3": {"lane_straight": [MAP_STRAIGHT], "lane_curve": [MAP_CURVE]},
        "connectivity": {"lane_straight": {"incoming": [], "outgoing": ["lane_curve"]},
                         "lane_curve": {"incoming": ["lane_straight"], "outgoing": []}},
    }
    # The devkit opens the semantic-prior mask of map.json at load time: a tiny empty one.
    (root / "maps").mkdir(parents=True, exist_ok=True)
    Image.new("L", (20, 20)).save(root / "maps" / "fake.png")
    path = root / "maps" / "expansion" / f"{LOCATION}.json"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(m))
