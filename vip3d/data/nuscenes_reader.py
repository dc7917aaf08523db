"""A reader of the nuScenes v1.0 layout (SimScenes datasets and the real nuScenes).

Only keyframes are used: a sample's sensor data are the ``is_key_frame`` sample_data records of
that sample (non-key sweeps are dropped while loading, which also keeps real trainval small in
memory). As in nuScenes, a sample's ego pose is the ego pose of its LIDAR_TOP sample_data
(CAM_FRONT's when a dataset has no lidar). Each camera's ``T_ego_cam`` maps into *that* ego frame
through the camera's own ego pose: ``inv(T_global_ego_lidar) @ T_global_ego_cam @ T_ego_cam``,
which is the calibrated sensor itself when all ego poses of a sample agree (SimScenes).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from vip3d.data.config import CAMERA_NAMES
from vip3d.data.geometry import invert, quat_yaw, transform
from vip3d.data.tables import TABLES, TokenIndex, find_version_dir, load_extension, load_table
from vip3d.errors import UserError

KEY_CHANNEL = "LIDAR_TOP"
#: Category prefix -> vip3d label; other categories are not ground truth for vip3d.
CATEGORY_PREFIXES = (("vehicle.", 0), ("human.pedestrian.", 1))
#: Velocity from neighbouring annotations farther apart than this is unknown (devkit's rule) [s].
MAX_VELOCITY_DT_S = 1.5


def category_label(name: str) -> int | None:
    """vip3d label of a nuScenes category name (0 vehicle, 1 pedestrian), None if not used."""
    for prefix, label in CATEGORY_PREFIXES:
        if name.startswith(prefix):
            return label
    return None


@dataclass(frozen=True)
class CameraInfo:
    """One camera image of a sample. ``T_ego_cam`` (4, 4): camera (OpenCV) -> the sample's ego."""

    channel: str
    path: Path
    width: int
    height: int
    intrinsics: np.ndarray
    T_ego_cam: np.ndarray


@dataclass(frozen=True)
class SampleInfo:
    """One keyframe: where it sits in its scene, the ego pose (4, 4) and the cameras by channel."""

    token: str
    scene_name: str
    scene_token: str
    index: int
    timestamp_us: int
    location: str
    T_global_ego: np.ndarray
    cameras: dict[str, CameraInfo]


@dataclass(frozen=True)
class SceneInfo:
    """A scene and its sample tokens in time order."""

    token: str
    name: str
    location: str
    sample_tokens: tuple[str, ...]


@dataclass(frozen=True)
class Annotation:
    """One vehicle or pedestrian box at one sample, global frame.

    translation (3,) [m], size_wlh (3,) [m], rotation (4,) (w, x, y, z), yaw [rad],
    velocity (2,) [m/s] (from the record when it has one, else from the neighbouring annotations
    like the devkit's ``box_velocity``; NaN when unknown, as there: a lone annotation, or neighbours
    too far apart in time).
    """

    token: str
    sample_token: str
    instance_token: str
    instance_index: int
    category: str
    label: int
    attributes: tuple[str, ...]
    translation: np.ndarray
    size_wlh: np.ndarray
    rotation: np.ndarray
    yaw: float
    velocity: np.ndarray


class NuScenesReader:
    """Tables of one dataset, indexed; ``NuScenesReader(root)`` finds the single ``v1.0-*`` folder."""

    def __init__(self, root: Path | str, version: str | None = None):
        self.root = Path(root)
        self.meta_dir = find_version_dir(self.root, version)
        self.version = self.meta_dir.name
        t = {name: load_table(self.meta_dir, name) for name in TABLES if name not in ("sample_data", "ego_pose")}
        key_data = [r for r in load_table(self.meta_dir, "sample_data") if r["is_key_frame"]]
        used_poses = {r["ego_pose_token"] for r in key_data}
        poses = [r for r in load_table(self.meta_dir, "ego_pose") if r["token"] in used_poses]
        self.samples = TokenIndex("sample", t["sample"])
        self.annotations_by_token = TokenIndex("sample_annotation", t["sample_annotation"])
        self.instances = TokenIndex("instance", t["instance"])
        self.categories = TokenIndex("category", t["category"])
        self.attributes = TokenIndex("attribute", t["attribute"])
        self.sensors = TokenIndex("sensor", t["sensor"])
        self.calibrated = TokenIndex("calibrated_sensor", t["calibrated_sensor"])
        self.ego_poses = TokenIndex("ego_pose", poses)
        self.logs = TokenIndex("log", t["log"])
        self.scene_records = TokenIndex("scene", t["scene"])
        self.instance_tokens = [r["token"] for r in t["instance"]]
        self._instance_index = {tok: i for i, tok in enumerate(self.instance_tokens)}
        # sample -> channel -> key sample_data (what the devkit calls sample['data']).
        self.sample_data: dict[str, dict[str, dict]] = {}
        for sd in key_data:
            self.samples.get(sd["sample_token"], f"sample_data {sd['token']}")
            cs = self.calibrated.get(sd["calibrated_sensor_token"], f"sample_data {sd['token']}")
            channel = self.sensors.get(cs["sensor_token"], f"calibrated_sensor {cs['token']}")["channel"]
            self.sample_data.setdefault(sd["sample_token"], {})[channel] = sd
        self.sample_annotations: dict[str, list[dict]] = {}
        for ann in t["sample_annotation"]:
            self.samples.get(ann["sample_token"], f"sample_annotation {ann['token']}")
            self.sample_annotations.setdefault(ann["sample_token"], []).append(ann)
        self.scenes = [self._walk_scene(sc) for sc in t["scene"]]
        self.scene_by_name = {sc.name: sc for sc in self.scenes}
        self._position = {tok: (si, k) for si, sc in enumerate(self.scenes)
                          for k, tok in enumerate(sc.sample_tokens)}
        self.cues = self._index_extension("simscenes_cues", "sample_annotation_token")
        self.intents = self._index_extension("simscenes_intents", "instance_token")
        self._sample_cache: dict[str, SampleInfo] = {}

    # ----------------------------------------------------------------------------- structure
    def _walk_scene(self, scene: dict) -> SceneInfo:
        """Follow sample.next from the scene's first sample."""
        log = self.logs.get(scene["log_token"], f"scene {scene['name']}")
        tokens, tok = [], scene["first_sample_token"]
        while tok:
            rec = self.samples.get(tok, f"scene {scene['name']} sample chain")
            if rec["scene_token"] != scene["token"]:
                raise UserError(f"sample {tok} is in the chain of scene {scene['name']} "
                                f"but belongs to scene {rec['scene_token']}")
            tokens.append(tok)
            if len(tokens) > len(self.samples):
                raise UserError(f"scene {scene['name']}: sample.next chain loops")
            tok = rec["next"]
        return SceneInfo(scene["token"], scene["name"], log["location"], tuple(tokens))

    def _index_extension(self, name: str, key: str) -> dict[str, dict]:
        records = load_extension(self.meta_dir, name)
        if records is None:
            return {}
        if not isinstance(records, list) or any(not isinstance(r, dict) or key not in r for r in records):
            raise UserError(f"{self.meta_dir / name}.json: expected a list of records with '{key}'")
        return {r[key]: r for r in records}

    def scene_names(self) -> list[str]:
        """All scene names, in scene-table order."""
        return [sc.name for sc in self.scenes]

    def scene(self, name: str) -> SceneInfo:
        """The scene called ``name``."""
        if name not in self.scene_by_name:
            raise UserError(f"scene {name!r} is not in {self.meta_dir / 'scene.json'}")
        return self.scene_by_name[name]

    def position(self, sample_token: str) -> tuple[int, int]:
        """(scene index, keyframe index in the scene) of a sample."""
        if sample_token not in self._position:
            raise UserError(f"sample {sample_token!r} is in no scene's sample chain")
        return self._position[sample_token]

    def instance_index(self, instance_token: str) -> int:
        """Row of an instance in instance.json: a stable integer id across frames."""
        if instance_token not in self._instance_index:
            raise UserError(f"instance token {instance_token!r} is not in instance.json (dangling token)")
        return self._instance_index[instance_token]

    def map_path(self, location: str) -> Path:
        """``maps/expansion/<location>.json``."""
        return self.root / "maps" / "expansion" / f"{location}.json"

    # ----------------------------------------------------------------------------- samples
    def _ego_pose(self, sd: dict) -> np.ndarray:
        ep = self.ego_poses.get(sd["ego_pose_token"], f"sample_data {sd['token']}")
        return transform(ep["translation"], ep["rotation"])

    def sample(self, token: str) -> SampleInfo:
        """Keyframe ``token`` with its ego pose and the cameras vip3d uses (cached)."""
        if token not in self._sample_cache:
            self._sample_cache[token] = self._build_sample(token)
        return self._sample_cache[token]

    def _build_sample(self, token: str) -> SampleInfo:
        scene_index, k = self.position(token)
        scene = self.scenes[scene_index]
        data = self.sample_data.get(token, {})
        key = data.get(KEY_CHANNEL) or data.get("CAM_FRONT")
        if key is None:
            raise UserError(f"sample {token} has no key-frame {KEY_CHANNEL} or CAM_FRONT sample_data")
        T_global_ego = self._ego_pose(key)
        T_ego_global = invert(T_global_ego)
        cameras = {}
        for channel in CAMERA_NAMES:
            sd = data.get(channel)
            if sd is None:
                continue
            cs = self.calibrated.get(sd["calibrated_sensor_token"], f"sample_data {sd['token']}")
            K = np.asarray(cs["camera_intrinsic"], dtype=np.float64)
            if K.shape != (3, 3):
                raise UserError(f"calibrated_sensor {cs['token']} ({channel}): camera_intrinsic "
                                f"must be 3x3, got shape {K.shape}")
            T_cam = T_ego_global @ self._ego_pose(sd) @ transform(cs["translation"], cs["rotation"])
            if not (sd.get("width") and sd.get("height")):
                raise UserError(f"sample_data {sd['token']} ({channel}) lacks image width/height")
            cameras[channel] = CameraInfo(channel, self.root / sd["filename"], int(sd["width"]),
                                          int(sd["height"]), K, T_cam)
        rec = self.samples.get(token, "sample index")
        return SampleInfo(token, scene.name, scene.token, k, int(rec["timestamp"]), scene.location,
                          T_global_ego, cameras)

    # ----------------------------------------------------------------------------- annotations
    def annotations(self, sample_token: str) -> list[Annotation]:
        """The vehicle and pedestrian annotations of a sample (other categories left out)."""
        out = []
        for ann in self.sample_annotations.get(sample_token, []):
            where = f"sample_annotation {ann['token']}"
            inst = self.instances.get(ann["instance_token"], where)
            cat = self.categories.get(inst["category_token"], f"instance {inst['token']}")["name"]
            label = category_label(cat)
            if label is None:
                continue
            attrs = tuple(self.attributes.get(a, where)["name"] for a in ann.get("attribute_tokens", []))
            out.append(Annotation(
                ann["token"], sample_token, ann["instance_token"], self.instance_index(ann["instance_token"]),
                cat, label, attrs, np.asarray(ann["translation"], dtype=np.float64),
                np.asarray(ann["size"], dtype=np.float64), np.asarray(ann["rotation"], dtype=np.float64),
                quat_yaw(ann["rotation"]), self._velocity(ann)))
        return out

    def _timestamp_s(self, ann: dict) -> float:
        return self.samples.get(ann["sample_token"], f"sample_annotation {ann['token']}")["timestamp"] * 1e-6

    def _velocity(self, ann: dict) -> np.ndarray:
        """Global xy velocity [m/s]: the record's own, else a central difference (devkit rule), else NaN."""
        v = ann.get("velocity")
        if v is not None and len(v) >= 2 and all(math.isfinite(float(c)) for c in v[:2]):
            return np.asarray(v[:2], dtype=np.float64)
        where = f"sample_annotation {ann['token']}"
        first = self.annotations_by_token.get(ann["prev"], where) if ann["prev"] else ann
        last = self.annotations_by_token.get(ann["next"], where) if ann["next"] else ann
        dt = self._timestamp_s(last) - self._timestamp_s(first)
        max_dt = MAX_VELOCITY_DT_S * (2 if ann["prev"] and ann["next"] else 1)
        if first is last or dt <= 0 or dt > max_dt:
            return np.full(2, np.nan)
        return (np.asarray(last["translation"][:2]) - np.asarray(first["translation"][:2])) / dt

    def trajectory(self, annotation_token: str, steps: int, forward: bool = True) -> tuple[np.ndarray, np.ndarray]:
        """Global centre xy of an instance at the next (or previous) ``steps`` keyframes.

        Follows the annotation's next (prev) chain and places each box by its sample's keyframe
        offset, so a keyframe where the instance is not annotated stays invalid. Returns
        xy (steps, 2) [m] and valid (steps,) bool; slot i is keyframe +-(i + 1), nearest first.
        """
        xy, valid = np.zeros((steps, 2)), np.zeros(steps, dtype=bool)
        for offset, ann in self.chain(annotation_token, steps, forward):
            xy[offset - 1] = ann["translation"][:2]
            valid[offset - 1] = True
        return xy, valid

    def chain(self, annotation_token: str, steps: int, forward: bool = True) -> list[tuple[int, dict]]:
        """(keyframe offset 1..steps, sample_annotation record) of an instance's boxes at the next (or
        previous) ``steps`` keyframes, nearest first, following its next (prev) chain."""
        out = []
        ann = self.annotations_by_token.get(annotation_token, "trajectory query")
        scene, k0 = self.position(ann["sample_token"])
        link = "next" if forward else "prev"
        while ann[link]:
            ann = self.annotations_by_token.get(ann[link], f"sample_annotation {ann['token']}.{link}")
            s, k = self.position(ann["sample_token"])
            offset = (k - k0) if forward else (k0 - k)
            if s != scene or offset <= 0:
                raise UserError(f"sample_annotation {ann['token']}: {link} chain leaves its scene or goes back in time")
            if offset > steps:
                break
            out.append((offset, ann))
        return out
