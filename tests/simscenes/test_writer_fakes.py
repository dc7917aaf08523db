"""Hand-built stand-ins for the world and the renderer, used by the writer and validator tests.

`fake_scene` builds a SceneRecord-shaped object (the contract in docs/CONTRACTS.md) with a few
boxes on flat ground; `raycast_frames` renders CameraFrame-shaped depth and instance images by
exact ray/box and ray/ground intersection, so geometry in the written tables can be checked
against independent pixels.
"""
from __future__ import annotations

import enum
import math
from dataclasses import dataclass

import numpy as np

from renderers.rig import CameraRig, nuscenes_rig
from renderers.types import AgentKind, AgentVisual


class TurnSignal(enum.Enum):
    OFF = 0
    LEFT = 1
    RIGHT = 2
    HAZARD = 3


@dataclass(frozen=True)
class CueState:
    turn_signal: TurnSignal
    indicator_lit: bool
    brake: bool
    head_yaw: float | None
    intent: str
    ambiguous: bool


@dataclass(frozen=True)
class AgentState:
    instance_id: int
    kind: AgentKind
    category: str
    attribute: str
    translation: np.ndarray
    size_wlh: np.ndarray
    yaw: float
    velocity: np.ndarray
    visual: AgentVisual
    cue: CueState


@dataclass(frozen=True)
class Keyframe:
    timestamp_us: int
    T_global_ego: np.ndarray
    ego_velocity: np.ndarray
    agents: list


@dataclass(frozen=True)
class IntentRecord:
    intent: str
    signalled: bool
    noisy: bool
    manoeuvre_start_us: int | None


@dataclass(frozen=True)
class CameraFrame:
    name: str
    rgb: np.ndarray
    depth: np.ndarray
    instance: np.ndarray


@dataclass(frozen=True)
class FakeScene:
    name: str
    town_name: str
    seed: int
    keyframes: list
    intents: dict


# id -> (category, attribute, kind, start xy, size wlh, yaw, velocity xy)
AGENTS = {
    1: ("vehicle.car", "vehicle.moving", AgentKind.CAR, (15.0, 0.0), (1.8, 4.5, 1.6), 0.0, (5.0, 0.0)),
    2: ("vehicle.truck", "vehicle.stopped", AgentKind.TRUCK, (-12.0, 3.5), (2.4, 7.0, 3.0), math.pi, (0.0, 0.0)),
    3: ("human.pedestrian.adult", "pedestrian.standing", AgentKind.PEDESTRIAN, (8.0, -6.0), (0.6, 0.6, 1.75), 1.0, (0.0, 0.0)),
    # A cone hidden behind car 1 (seen from the cameras at 1.5 m, car 1 covers it): never annotated.
    4: ("movable_object.trafficcone", "", AgentKind.CONE, (25.0, 0.0), (0.4, 0.4, 0.7), 0.0, (5.0, 0.0)),
    # Out of the 60 m annotation range.
    5: ("vehicle.car", "vehicle.parked", AgentKind.PARKED_CAR, (90.0, 20.0), (1.8, 4.5, 1.5), 0.5, (0.0, 0.0)),
}
EGO_SPEED_MPS = 5.0


def fake_scene(num_keyframes: int = 4, name: str = "scene-0000") -> FakeScene:
    """Ego driving +x at 5 m/s with car 1 keeping 15 m ahead; the others stand still."""
    kfs = []
    for k in range(num_keyframes):
        t = 0.5 * k
        T = np.eye(4)
        T[0, 3] = EGO_SPEED_MPS * t
        agents = []
        for iid, (cat, attr, kind, xy, wlh, yaw, vel) in AGENTS.items():
            pos = np.array([xy[0] + vel[0] * t, xy[1] + vel[1] * t, wlh[2] / 2])
            vis = AgentVisual(instance_id=iid, kind=kind, size_wlh=np.array(wlh), translation=pos, yaw=yaw)
            cue = CueState(TurnSignal.LEFT if iid == 1 else TurnSignal.OFF, iid == 1 and k % 2 == 0,
                           iid == 2, 0.3 if iid == 3 else None, "left" if iid == 1 else "static", k < 2)
            agents.append(AgentState(iid, kind, cat, attr, pos, np.array(wlh), yaw, np.array(vel), vis, cue))
        kfs.append(Keyframe(1_000_000 + 500_000 * k, T, np.array([EGO_SPEED_MPS, 0.0]), agents))
    intents = {1: IntentRecord("left", True, False, 2_000_000), 2: IntentRecord("parked", False, False, None),
               3: IntentRecord("wait", True, False, None)}
    return FakeScene(name, "town-test", 7, kfs, intents)


def raycast_frames(rig: CameraRig, keyframe) -> list[CameraFrame]:
    """Depth (z along the optical axis) and instance ids by exact intersection with boxes and z = 0."""
    frames = []
    for cam in rig.cameras:
        T = keyframe.T_global_ego @ cam.T_ego_cam
        v, u = np.mgrid[0:cam.height, 0:cam.width]
        d_cam = np.stack([(u - cam.K[0, 2]) / cam.K[0, 0], (v - cam.K[1, 2]) / cam.K[1, 1],
                          np.ones(u.shape)], -1).reshape(-1, 3)  # z = 1: ray parameter = depth
        d = d_cam @ T[:3, :3].T
        o = T[:3, 3]
        best = np.full(len(d), np.inf)
        inst = np.zeros(len(d), np.int32)
        with np.errstate(divide="ignore", invalid="ignore"):
            t_ground = np.where(d[:, 2] < 0, -o[2] / d[:, 2], np.inf)
        best = np.minimum(best, t_ground)
        for a in keyframe.agents:
            c, s = math.cos(a.yaw), math.sin(a.yaw)
            R = np.array([[c, s, 0], [-s, c, 0], [0, 0, 1]])  # global -> box
            ob = R @ (o - a.translation)
            db = d @ R.T
            half = np.array([a.size_wlh[1], a.size_wlh[0], a.size_wlh[2]]) / 2
            with np.errstate(divide="ignore", invalid="ignore"):
                t1 = (-half - ob) / db
                t2 = (half - ob) / db
            tn = np.nanmax(np.minimum(t1, t2), axis=1)
            tf = np.nanmin(np.maximum(t1, t2), axis=1)
            hit = (tn <= tf) & (tn > 0) & (tn < best)
            best[hit] = tn[hit]
            inst[hit] = a.instance_id
        depth = np.where(np.isfinite(best) & (best < 150), best, 0).astype(np.float32)
        inst[depth == 0] = 0
        rgb = np.full((len(d), 3), 90, np.uint8)
        rgb[inst > 0] = (inst[inst > 0, None] * np.array([50, 90, 130])) % 255
        rgb[depth == 0] = (150, 190, 240)
        frames.append(CameraFrame(cam.name, rgb.reshape(cam.height, cam.width, 3),
                                  depth.reshape(cam.height, cam.width), inst.reshape(cam.height, cam.width)))
    return frames


def test_raycast_depth_of_car_ahead_is_its_rear_face():
    """CAM_FRONT (1.511 m up) looks level at car 1 (1.6 m tall): its rear face is 15 - 2.25 - 1.701 = 11.049 m away."""
    rig = nuscenes_rig(0.1)
    kf = fake_scene(1).keyframes[0]
    front = raycast_frames(rig, kf)[0]
    cam = rig["CAM_FRONT"]
    u, v = int(round(cam.K[0, 2])), int(round(cam.K[1, 2]))
    assert front.instance[v, u] == 1
    assert abs(front.depth[v, u] - 11.049) < 1e-4
    assert (raycast_frames(rig, kf)[0].instance == 4).sum() == 0  # the cone is hidden


MAP_STUB = {"version": "1.3", "canvas_edge": [100.0, 100.0], "polygon": [], "line": [], "node": [],
            "drivable_area": [], "road_segment": [], "road_block": [], "lane": [], "ped_crossing": [],
            "walkway": [], "stop_line": [], "carpark_area": [], "road_divider": [], "lane_divider": [],
            "traffic_light": [], "lane_connector": [], "connectivity": {}, "arcline_path_3": {}}


def write_fake_dataset(root, version: str = "v1.0-test", scale: float = 0.1, num_keyframes: int = 4):
    """Write fake_scene() through the real writer into `root`; returns (frames per keyframe, rig)."""
    import json
    from pathlib import Path

    from simscenes.writer.config import WriterConfig
    from simscenes.writer.dataset import assemble_dataset
    from simscenes.writer.scene_writer import SceneWriter

    root = Path(root)
    rig = nuscenes_rig(scale)
    scene = fake_scene(num_keyframes)
    cfg = WriterConfig(lidar_stride_px=2)
    writer = SceneWriter(scene.name, scene.seed, scene.town_name, rig, cfg, root)
    all_frames = []
    for k, kf in enumerate(scene.keyframes):
        frames = raycast_frames(rig, kf)
        all_frames.append(frames)
        writer.add_keyframe(k, kf, frames, {1: 0.95, 2: 0.5, 3: 0.39})
    parts = writer.finish(scene.intents)
    (root / "maps" / "expansion").mkdir(parents=True, exist_ok=True)
    (root / "maps" / "expansion" / "town-test.json").write_text(json.dumps(MAP_STUB))
    gen = {"version": "test", "preset": "fake", "seed": 7, "hide_cues": False, "config": {}}
    assemble_dataset(root, version, [json.loads(json.dumps(parts))], gen, cfg, seed=7)
    return all_frames, rig
