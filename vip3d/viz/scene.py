"""One scene of a nuScenes-layout dataset as the pictures and recordings draw it (no torch).

Built on `vip3d.data.nuscenes_reader.NuScenesReader` (the reader training uses: keyframes only,
LIDAR_TOP's ego pose, cameras mapped into that ego frame), adding what a viewer needs on top: the
global-frame boxes of every category (cones and barriers too), each agent's ground-truth future,
the SimScenes cue states where the dataset has `simscenes_cues.json`, and the town's HD map.
Real nuScenes reads the same way (no cues there).
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from vip3d.data.geometry import invert, quat_yaw, transform
from vip3d.data.nuscenes_reader import KEY_CHANNEL, NuScenesReader
from vip3d.errors import UserError
from vip3d.viz.hdmap import MapView, load_map

FUTURE_STEPS = 12  # 6 s at 2 Hz, as in the paper


def class_of(category: str) -> str:
    """nuScenes category name -> vip3d class ("vehicle", "pedestrian") or "other" (cones, barriers)."""
    if category.startswith("vehicle."):
        return "vehicle"
    if category.startswith("human.pedestrian"):
        return "pedestrian"
    return "other"


@dataclass(frozen=True)
class CueView:
    """An agent's cue state at one keyframe (`simscenes_cues.json`); head_yaw is global [rad]."""

    turn_signal: str  # "off" | "left" | "right" | "hazard"
    indicator_lit: bool  # blink phase at this keyframe
    brake: bool
    head_yaw: float | None
    intent: str
    ambiguous: bool

    def label(self) -> str:
        """Short text for a box label: "L", "R" or "HAZ" for a signal, "BRK" for brake lights."""
        parts = {"left": ["L"], "right": ["R"], "hazard": ["HAZ"]}.get(self.turn_signal, [])
        if self.brake:
            parts.append("BRK")
        return " ".join(parts)


@dataclass(frozen=True)
class AgentView:
    """One annotated box at one keyframe, global frame.

    Attributes:
        token: sample_annotation token; instance_token: its instance (stable across the scene).
        instance_index: row of the instance in `instance.json` (a short stable id for labels).
        category: nuScenes category name; class_name: its vip3d class (see `class_of`).
        translation: (3,) box centre [m]; size_wlh: (3,) [m]; rotation_wxyz: (4,); yaw [rad].
        future_xy: (12, 2) centre at the next 12 keyframes [m]; future_valid: (12,) bool.
        cue: cue state, None where the dataset has no cue table (real nuScenes).
    """

    token: str
    instance_token: str
    instance_index: int
    category: str
    class_name: str
    translation: np.ndarray
    size_wlh: np.ndarray
    rotation_wxyz: np.ndarray
    yaw: float
    future_xy: np.ndarray
    future_valid: np.ndarray
    cue: CueView | None


@dataclass(frozen=True)
class CameraView:
    """One camera image of a keyframe: (W, H), K (3, 3), T_ego_cam (4, 4) (OpenCV axes -> ego)."""

    name: str
    width: int
    height: int
    K: np.ndarray
    T_ego_cam: np.ndarray
    image_path: Path


@dataclass(frozen=True)
class LidarView:
    """A keyframe's LIDAR_TOP cloud: its `.pcd.bin` and T_ego_lidar (4, 4), lidar -> the sample's ego."""

    path: Path
    T_ego_lidar: np.ndarray

    def points(self) -> np.ndarray:
        """(N, 3) x, y, z in the lidar frame [m] (the file: float32 x, y, z, intensity, ring per point)."""
        try:
            raw = np.fromfile(self.path, dtype=np.float32)
        except OSError:
            raise UserError(f"{self.path}: lidar point cloud missing") from None
        if raw.size % 5:
            raise UserError(f"{self.path}: {raw.size} floats, not 5 per point (x, y, z, intensity, ring)")
        return raw.reshape(-1, 5)[:, :3]


@dataclass(frozen=True)
class FrameView:
    """One keyframe: index in the scene, sample token, time [us], ego pose (4, 4), cameras, boxes, and
    the LIDAR_TOP cloud (None where the sample has none)."""

    index: int
    sample_token: str
    timestamp_us: int
    T_global_ego: np.ndarray
    cameras: tuple[CameraView, ...]  # in the reader's camera order, those present
    agents: tuple[AgentView, ...]
    lidar: LidarView | None = None

    def camera(self, name: str) -> CameraView | None:
        """The camera called `name`, or None."""
        return next((c for c in self.cameras if c.name == name), None)


@dataclass(frozen=True)
class SceneView:
    """A scene's keyframes in time order and its town's map (None if the map file is missing)."""

    name: str
    token: str
    location: str
    frames: tuple[FrameView, ...]
    map: MapView | None


def _cue(record: dict | None) -> CueView | None:
    if record is None:
        return None
    head = record.get("head_yaw")
    return CueView(str(record.get("turn_signal", "off")), bool(record.get("indicator_lit", False)),
                   bool(record.get("brake", False)), None if head is None else float(head),
                   str(record.get("intent", "")), bool(record.get("ambiguous", False)))


class DatasetView:
    """A dataset opened for looking at: `scene(name)` builds a `SceneView` (map files cached)."""

    def __init__(self, root: Path | str, version: str | None = None):
        self.reader = NuScenesReader(root, version)
        self._maps: dict[str, MapView | None] = {}

    def scene_names(self) -> list[str]:
        """All scene names, in scene-table order."""
        return self.reader.scene_names()

    def scene_of_sample(self, sample_token: str) -> str | None:
        """Name of the scene a sample belongs to, or None for a token the dataset does not have."""
        if sample_token not in self.reader.samples:
            return None
        return self.reader.scenes[self.reader.position(sample_token)[0]].name

    def map(self, location: str) -> MapView | None:
        """The town's map, or None when `maps/expansion/<location>.json` is missing."""
        if location not in self._maps:
            path = self.reader.map_path(location)
            self._maps[location] = load_map(path) if path.is_file() else None
        return self._maps[location]

    def scene(self, name: str) -> SceneView:
        """The keyframes of scene `name` (one-line error listing some scenes if it does not exist)."""
        if name not in self.reader.scene_by_name:
            names = self.scene_names()
            shown = ", ".join(names[:6]) + (" ..." if len(names) > 6 else "")
            raise UserError(f"{self.reader.meta_dir}: no scene named {name!r} (scenes: {shown})")
        info = self.reader.scene(name)
        frames = tuple(self._frame(k, tok) for k, tok in enumerate(info.sample_tokens))
        return SceneView(info.name, info.token, info.location, frames, self.map(info.location))

    def _frame(self, index: int, token: str) -> FrameView:
        s = self.reader.sample(token)
        cams = tuple(CameraView(c.channel, c.width, c.height, c.intrinsics, c.T_ego_cam, c.path)
                     for c in s.cameras.values())
        agents = tuple(self._agent(a) for a in self.reader.sample_annotations.get(token, []))
        return FrameView(index, token, s.timestamp_us, s.T_global_ego, cams, agents, self._lidar(token, s.T_global_ego))

    def _lidar(self, token: str, T_global_ego: np.ndarray) -> LidarView | None:
        r = self.reader
        sd = r.sample_data.get(token, {}).get(KEY_CHANNEL)
        if sd is None:
            return None
        cs = r.calibrated.get(sd["calibrated_sensor_token"], f"sample_data {sd['token']}")
        ep = r.ego_poses.get(sd["ego_pose_token"], f"sample_data {sd['token']}")
        T = invert(T_global_ego) @ transform(ep["translation"], ep["rotation"]) @ transform(cs["translation"],
                                                                                         cs["rotation"])
        return LidarView(r.root / sd["filename"], T)

    def _agent(self, ann: dict) -> AgentView:
        r = self.reader
        where = f"sample_annotation {ann['token']}"
        inst = r.instances.get(ann["instance_token"], where)
        category = r.categories.get(inst["category_token"], f"instance {inst['token']}")["name"]
        future, valid = r.trajectory(ann["token"], FUTURE_STEPS)
        rotation = np.asarray(ann["rotation"], dtype=np.float64)
        return AgentView(
            ann["token"], ann["instance_token"], r.instance_index(ann["instance_token"]), category,
            class_of(category), np.asarray(ann["translation"], dtype=np.float64),
            np.asarray(ann["size"], dtype=np.float64), rotation, quat_yaw(rotation), future, valid,
            _cue(r.cues.get(ann["token"])),
        )
