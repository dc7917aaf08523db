"""One scene -> its files (JPEGs, point clouds) and its share of the nuScenes tables ("parts").

Keyframes are streamed in one at a time (all 40 keyframes' images would not fit comfortably in
memory); prev/next links and instance summaries are filled in by `finish`. Everything is written
under a staging folder with the dataset's relative layout; `simscenes.generate` moves it in.
"""
from __future__ import annotations

import enum
import io
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from PIL import Image

from renderers.rig import CameraRig
from simscenes.errors import naming
from simscenes.lidar import T_ego_lidar, depth_to_cloud, points_in_boxes
from simscenes.writer.config import WriterConfig
from simscenes.writer.geometry import quaternion_from_matrix, quaternion_from_yaw
from simscenes.writer.static_tables import (ATTRIBUTES, CATEGORIES, LIDAR_CHANNEL, attribute_token,
                                            category_token, sensor_token, visibility_token)
from simscenes.writer.tokens import make_token

# Tables a scene contributes to (the static ones and `map` are global).
SCENE_TABLES = ("scene", "sample", "sample_data", "sample_annotation", "instance", "ego_pose",
                "calibrated_sensor", "log", "simscenes_cues", "simscenes_intents")


def _enum_text(value) -> str:
    """Lower-case name of an enum member (or the string itself)."""
    if isinstance(value, enum.Enum):
        return value.name.lower()
    return str(value).lower()


def encode_jpeg(rgb: np.ndarray, quality: int) -> bytes:
    """Baseline JPEG bytes of an (H, W, 3) uint8 image; fixed settings so that bytes repeat."""
    buf = io.BytesIO()
    Image.fromarray(np.ascontiguousarray(rgb, dtype=np.uint8), "RGB").save(
        buf, format="JPEG", quality=quality, optimize=False, progressive=False, subsampling=2)
    return buf.getvalue()


@dataclass
class WriteTimings:
    """Seconds spent in the writer, by stage."""

    lidar_s: float = 0.0
    encode_s: float = 0.0
    write_s: float = 0.0
    tables_s: float = 0.0


@dataclass
class SceneWriter:
    """Turns one simulated scene into files under `staging_dir` and table parts.

    Attributes:
        scene_name: e.g. "scene-0003"; prefixes file names and seeds tokens.
        scene_seed: the scene's seed (part of every token, so datasets with other seeds never collide).
        town_name: `log.location`.
        rig: the camera rig the frames were rendered with.
        cfg: writer settings.
        staging_dir: root of the scene's files (dataset-relative layout below it).
        description: `scene.description`.
    """

    scene_name: str
    scene_seed: int
    town_name: str
    rig: CameraRig
    cfg: WriterConfig
    staging_dir: Path
    description: str = ""
    timings: WriteTimings = field(default_factory=WriteTimings)
    _parts: dict = field(default_factory=lambda: {t: [] for t in SCENE_TABLES})
    _ann_by_instance: dict = field(default_factory=dict)  # instance_id -> [annotation records]
    _category_by_instance: dict = field(default_factory=dict)
    _last_timestamp: int | None = None

    def __post_init__(self):
        self.staging_dir = Path(self.staging_dir)
        self._key = f"{self.scene_name}:{self.scene_seed}"
        self.log_token = self.token("log")
        self.scene_token = self.token("scene")
        self._write_calibration()

    def token(self, *parts) -> str:
        """Token of a record of this scene."""
        return make_token(self._key, *parts)

    def _write_calibration(self) -> None:
        for cam in self.rig.cameras:
            self._parts["calibrated_sensor"].append({
                "token": self.token("calibrated_sensor", cam.name),
                "sensor_token": sensor_token(cam.name),
                "translation": [float(v) for v in cam.T_ego_cam[:3, 3]],
                "rotation": quaternion_from_matrix(cam.T_ego_cam[:3, :3]),
                "camera_intrinsic": [[float(v) for v in row] for row in cam.K],
            })
        T = T_ego_lidar()
        self._parts["calibrated_sensor"].append({
            "token": self.token("calibrated_sensor", LIDAR_CHANNEL),
            "sensor_token": sensor_token(LIDAR_CHANNEL),
            "translation": [float(v) for v in T[:3, 3]],
            "rotation": quaternion_from_matrix(T[:3, :3]),
            "camera_intrinsic": [],
        })

    def _put_file(self, rel: str, data: bytes) -> None:
        path = self.staging_dir / rel
        with naming(path):
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_bytes(data)

    def add_keyframe(self, index: int, keyframe, frames, visibility: dict[int, float]) -> None:
        """Write keyframe `index`: six JPEGs, the LIDAR_TOP cloud, its sample, sample_data and annotations.

        `frames` are the renderer's CameraFrames in rig order; `visibility` maps instance id to the
        visible fraction the renderer measured (missing ids count as 0).
        """
        ts = int(keyframe.timestamp_us)
        if self._last_timestamp is not None and ts <= self._last_timestamp:
            raise ValueError(f"{self.scene_name}: keyframe {index} timestamp {ts} is not after {self._last_timestamp}")
        self._last_timestamp = ts
        names = [f.name for f in frames]
        if tuple(names) != self.rig.names:
            raise ValueError(f"{self.scene_name}: frames {names} are not the rig's cameras {self.rig.names}")
        sample_token = self.token("sample", index)
        self._parts["sample"].append({"token": sample_token, "timestamp": ts, "prev": "", "next": "",
                                      "scene_token": self.scene_token})
        T_ge = np.asarray(keyframe.T_global_ego, dtype=np.float64)
        pose = {"translation": [float(v) for v in T_ge[:3, 3]], "rotation": quaternion_from_matrix(T_ge[:3, :3])}

        t0 = time.perf_counter()
        cloud = depth_to_cloud(self.rig, [f.depth for f in frames], [f.rgb for f in frames],
                               [f.instance for f in frames], self.cfg.lidar_stride_px,
                               self.cfg.lidar_max_range_m, self.cfg.lidar_num_rings)
        t1 = time.perf_counter()
        self.timings.lidar_s += t1 - t0
        channels = [(f.name, f) for f in frames] + [(LIDAR_CHANNEL, None)]
        for channel, frame in channels:
            if frame is not None:
                rel = f"samples/{channel}/{self.scene_name}__{channel}__{ts}.jpg"
                t_enc = time.perf_counter()
                data = encode_jpeg(frame.rgb, self.cfg.jpeg_quality)
                self.timings.encode_s += time.perf_counter() - t_enc
                h, w = frame.rgb.shape[:2]
                fmt = "jpg"
            else:
                rel = f"samples/{channel}/{self.scene_name}__{channel}__{ts}.pcd.bin"
                data, w, h, fmt = cloud.to_bytes(), 0, 0, "pcd"
            t_w = time.perf_counter()
            self._put_file(rel, data)
            self.timings.write_s += time.perf_counter() - t_w
            sd_token = self.token("sample_data", channel, index)
            # As in nuScenes, every sample_data has its own ego pose with the same token.
            self._parts["ego_pose"].append({"token": sd_token, "timestamp": ts, **pose})
            self._parts["sample_data"].append({
                "token": sd_token, "sample_token": sample_token, "ego_pose_token": sd_token,
                "calibrated_sensor_token": self.token("calibrated_sensor", channel),
                "timestamp": ts, "fileformat": fmt, "is_key_frame": True, "height": int(h),
                "width": int(w), "filename": rel, "prev": "", "next": ""})
        t2 = time.perf_counter()
        self._annotate(index, sample_token, keyframe, frames, visibility, cloud, T_ge)
        self.timings.tables_s += time.perf_counter() - t2

    def _annotate(self, index, sample_token, keyframe, frames, visibility, cloud, T_ge) -> None:
        agents = list(keyframe.agents)
        if not agents:
            return
        ego_xy = T_ge[:2, 3]
        centers = np.array([np.asarray(a.translation, dtype=np.float64) for a in agents])
        in_range = np.linalg.norm(centers[:, :2] - ego_xy, axis=1) <= self.cfg.annotate_range_m
        T_global_lidar = T_ge @ T_ego_lidar()
        pts = cloud.points[:, :3].astype(np.float64) @ T_global_lidar[:3, :3].T + T_global_lidar[:3, 3]
        sizes = np.array([np.asarray(a.size_wlh, dtype=np.float64) for a in agents])
        yaws = np.array([float(a.yaw) for a in agents])
        # A point counts for a box if it lies inside it and hit an object, not the ground or a kerb
        # under the box (boxes stand on the ground, so ground points graze their bottom face).
        on_object = cloud.instance != 0
        inside = points_in_boxes(pts[on_object], centers, sizes + 2 * self.cfg.lidar_box_margin_m, yaws)
        n_pts = inside.sum(axis=1)
        ids, counts = np.unique(np.concatenate([f.instance.ravel() for f in frames]), return_counts=True)
        pixels = dict(zip(ids.tolist(), counts.tolist()))
        for i, agent in enumerate(agents):
            iid = int(agent.instance_id)
            seen = n_pts[i] > 0 or pixels.get(iid, 0) > 0
            if not in_range[i] or not (seen or self.cfg.annotate_occluded):
                continue
            if agent.category not in CATEGORIES:
                raise ValueError(f"{self.scene_name}: agent {iid} has unknown category {agent.category!r}")
            if agent.attribute and agent.attribute not in ATTRIBUTES:
                raise ValueError(f"{self.scene_name}: agent {iid} has unknown attribute {agent.attribute!r}")
            prev_cat = self._category_by_instance.setdefault(iid, agent.category)
            if prev_cat != agent.category:
                raise ValueError(f"{self.scene_name}: agent {iid} changed category {prev_cat} -> {agent.category}")
            ann_token = self.token("sample_annotation", iid, index)
            inst_token = self.token("instance", iid)
            ann = {
                "token": ann_token, "sample_token": sample_token, "instance_token": inst_token,
                "visibility_token": visibility_token(float(visibility.get(iid, 0.0))),
                "attribute_tokens": [attribute_token(agent.attribute)] if agent.attribute else [],
                "translation": [float(v) for v in centers[i]],
                "size": [float(v) for v in sizes[i]],
                "rotation": quaternion_from_yaw(yaws[i]),
                "velocity": [float(v) for v in np.asarray(agent.velocity, dtype=np.float64)[:2]],
                "prev": "", "next": "",
                "num_lidar_pts": int(n_pts[i]), "num_radar_pts": 0,
            }
            self._parts["sample_annotation"].append(ann)
            self._ann_by_instance.setdefault(iid, []).append(ann)
            cue = agent.cue
            self._parts["simscenes_cues"].append({
                "sample_annotation_token": ann_token, "instance_token": inst_token,
                "sample_token": sample_token, "turn_signal": _enum_text(cue.turn_signal),
                "indicator_lit": bool(cue.indicator_lit), "brake": bool(cue.brake),
                "head_yaw": None if cue.head_yaw is None else float(cue.head_yaw),
                "intent": str(cue.intent), "ambiguous": bool(cue.ambiguous)})

    def finish(self, intents: dict) -> dict:
        """Link prev/next, add scene, log, instance and intent records; write and return the parts."""
        p = self._parts
        if not p["sample"]:
            raise ValueError(f"{self.scene_name}: no keyframes were added")
        _link(p["sample"])
        by_channel: dict[str, list] = {}
        for sd in p["sample_data"]:
            by_channel.setdefault(sd["calibrated_sensor_token"], []).append(sd)
        for chain in by_channel.values():
            _link(chain)
        for iid in sorted(self._ann_by_instance):
            anns = self._ann_by_instance[iid]
            _link(anns)
            p["instance"].append({
                "token": self.token("instance", iid),
                "category_token": category_token(self._category_by_instance[iid]),
                "nbr_annotations": len(anns), "first_annotation_token": anns[0]["token"],
                "last_annotation_token": anns[-1]["token"]})
            rec = intents.get(iid)
            if rec is not None:
                start = getattr(rec, "manoeuvre_start_us", None)
                p["simscenes_intents"].append({
                    "instance_token": self.token("instance", iid), "scene_token": self.scene_token,
                    "intent": str(rec.intent), "signalled": bool(rec.signalled), "noisy": bool(rec.noisy),
                    "manoeuvre_start_timestamp": None if start is None else int(start)})
        p["scene"].append({
            "token": self.scene_token, "log_token": self.log_token, "nbr_samples": len(p["sample"]),
            "first_sample_token": p["sample"][0]["token"], "last_sample_token": p["sample"][-1]["token"],
            "name": self.scene_name, "description": self.description})
        p["log"].append({"token": self.log_token, "logfile": self.scene_name, "vehicle": "simscenes-ego",
                         "date_captured": "2026-01-01", "location": self.town_name})
        return {"scene_name": self.scene_name, "town_name": self.town_name, "log_token": self.log_token,
                "tables": p}


def _link(records: list[dict]) -> None:
    """Fill prev/next of records given in time order."""
    for a, b in zip(records[:-1], records[1:]):
        a["next"] = b["token"]
        b["prev"] = a["token"]
