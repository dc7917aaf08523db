"""A rerun recording (`.rrd`) of one scene: cameras, lidar, map, ego, ground truth, cues and predictions.

Entity tree (global frame under /world, x east, y north, z up):

    /world/map/{lanes,lane_connectors,crosswalks,walkways,drivable}   LineStrips3D, static
    /world/ego                                      Transform3D: the ego pose of each keyframe
    /world/ego/body                                 Boxes3D of the ego car
    /world/ego/CAM_*                                Transform3D (camera -> ego) + Pinhole (OpenCV axes),
                                                    static when the same in every keyframe
    /world/ego/LIDAR_TOP                            Transform3D (lidar -> ego), static likewise
    /world/ego/LIDAR_TOP/points                     Points3D: the keyframe's cloud, coloured by range
    /world/ego/CAM_*/image                          EncodedImage (the JPEG as written)
    /world/ego/CAM_*/{gt_boxes,pred_boxes}          LineStrips2D: box wireframes projected into it
    /world/gt/boxes                                 Boxes3D, class colours, labels "veh 12 L BRK (left)"
    /world/gt/futures                               LineStrips3D: next 12 keyframes of each agent
    /world/gt/cues/{indicators,brakes,heads}        lit lamps as points, pedestrians' heads as arrows
    /world/pred/boxes                               Boxes3D, one colour per track id, labels "#7 0.91"
    /world/pred/trajectories                        LineStrips3D, K per agent, width/alpha by mode score
    /metrics/*                                      Scalars per keyframe
    /summary                                        TextDocument: the evaluation table, when given

Timelines: "keyframe" (sequence, index in the scene) and "time" (the sample timestamp).
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import rerun as rr

from vip3d.data.geometry import yaw_to_quat
from vip3d.errors import UserError
from vip3d.files import atomic_path
from vip3d.viz import colors
from vip3d.viz.blueprint import default_blueprint
from vip3d.viz.geometry import box_corners, project_box
from vip3d.viz.results import PredictedAgent
from vip3d.viz.scene import AgentView, CameraView, FrameView, SceneView

APP_ID = "simscenes_vip3d"
SHORT_CLASS = {"vehicle": "veh", "pedestrian": "ped", "other": "obj"}
# The ego body in the ego frame (origin under the rear axle): a compact car [m].
EGO_CENTER = (1.3, 0.0, 0.8)
EGO_HALF_SIZE = (2.1, 0.9, 0.8)


@dataclass(frozen=True)
class RecordingOptions:
    """What to put in a recording.

    Attributes:
        score_threshold: predictions below this detection score are not drawn.
        images: log the camera JPEGs (off gives a small map-and-boxes-only file).
        project_boxes: draw box wireframes into each camera image.
        lidar: log each keyframe's LIDAR_TOP point cloud.
    """

    score_threshold: float = 0.3
    images: bool = True
    project_boxes: bool = True
    lidar: bool = True

    def __post_init__(self):
        if not 0.0 <= self.score_threshold <= 1.0:
            raise ValueError(f"score_threshold must be in [0, 1], got {self.score_threshold}")


def _xyzw(q_wxyz) -> rr.Quaternion:
    w, x, y, z = q_wxyz
    return rr.Quaternion(xyzw=[x, y, z, w])


def _rgba(rgb, alpha: int = 255) -> list[int]:
    return [int(rgb[0]), int(rgb[1]), int(rgb[2]), int(alpha)]


# Intents worth a label: the ones a cue announces (going straight, parked and static are the default).
LABELLED_INTENTS = ("left", "right", "lane_change_left", "lane_change_right", "cross", "wait")


def gt_label(agent: AgentView) -> str:
    """Label of a ground-truth box: class, instance index, cue state and the simulator's intent,
    e.g. "veh 12 L BRK (left)"."""
    parts = [SHORT_CLASS[agent.class_name], str(agent.instance_index)]
    if agent.cue is not None:
        parts += [agent.cue.label()] if agent.cue.label() else []
        parts += [f"({agent.cue.intent})"] if agent.cue.intent in LABELLED_INTENTS else []
    return " ".join(parts)


def _log_map(rec: rr.RecordingStream, scene: SceneView) -> None:
    m = scene.map
    if m is None:
        return
    for name, lines, rgb, radius in (
        ("lanes", m.lanes, colors.LANE_COLOR, 0.08),
        ("lane_connectors", m.lane_connectors, colors.CONNECTOR_COLOR, 0.05),
        ("crosswalks", m.crosswalks, colors.CROSSWALK_COLOR, 0.1),
        ("walkways", m.walkways, colors.WALKWAY_COLOR, 0.04),
        ("drivable", m.drivable, (90, 90, 90), 0.04),
    ):
        if lines:
            strips = [np.column_stack([l, np.zeros(len(l))]) for l in lines]
            rec.log(f"world/map/{name}", rr.LineStrips3D(strips, radii=radius, colors=_rgba(rgb)), static=True)


def _same(a: np.ndarray, b: np.ndarray) -> bool:
    return a.shape == b.shape and bool(np.allclose(a, b, rtol=0.0, atol=1e-6))


def static_sensors(scene: SceneView) -> set[str]:
    """Sensors whose calibration is the same in every keyframe of `scene`, to be logged once as static.

    Always all of them in SimScenes (a keyframe's sensors share one ego pose); in real nuScenes each
    camera maps into the lidar's ego frame through its own ego pose, which moves between frames.
    """
    if not scene.frames:
        return set()
    first = scene.frames[0]
    out = set()
    for cam in first.cameras:
        others = [f.camera(cam.name) for f in scene.frames]
        if all(c is not None and (c.width, c.height) == (cam.width, cam.height) and _same(c.K, cam.K)
               and _same(c.T_ego_cam, cam.T_ego_cam) for c in others):
            out.add(cam.name)
    if first.lidar is not None and all(f.lidar is not None and _same(f.lidar.T_ego_lidar, first.lidar.T_ego_lidar)
                                       for f in scene.frames):
        out.add("LIDAR_TOP")
    return out


def _transform(t: np.ndarray) -> rr.Transform3D:
    return rr.Transform3D(translation=t[:3, 3], mat3x3=t[:3, :3])


def _log_calibration(rec, cam: CameraView, static: bool) -> None:
    rec.log(f"world/ego/{cam.name}", _transform(cam.T_ego_cam),
            rr.Pinhole(image_from_camera=cam.K, resolution=[cam.width, cam.height],
                       camera_xyz=rr.ViewCoordinates.RDF, image_plane_distance=2.0), static=static)


def _log_lidar(rec, frame: FrameView, static_calibration: bool) -> None:
    if not static_calibration:
        rec.log("world/ego/LIDAR_TOP", _transform(frame.lidar.T_ego_lidar))
    xyz = frame.lidar.points()
    rec.log("world/ego/LIDAR_TOP/points", rr.Points3D(xyz, colors=colors.range_colors(np.linalg.norm(xyz, axis=1)),
                                                      radii=0.05))


def _log_cameras(rec, frame: FrameView, preds: list[PredictedAgent], opts: RecordingOptions,
                 static: set[str]) -> None:
    for cam in frame.cameras:
        path = f"world/ego/{cam.name}"
        if cam.name not in static:
            _log_calibration(rec, cam, static=False)
        if opts.images:
            try:
                data = cam.image_path.read_bytes()
            except OSError:
                raise UserError(f"{cam.image_path}: camera image missing (sample {frame.sample_token})") from None
            media = "image/png" if cam.image_path.suffix.lower() == ".png" else "image/jpeg"
            rec.log(f"{path}/image", rr.EncodedImage(contents=data, media_type=media))
        if opts.project_boxes:
            _log_projected(rec, path, frame, cam, preds)


def _log_projected(rec, path: str, frame: FrameView, cam: CameraView, preds: list[PredictedAgent]) -> None:
    T_global_cam = frame.T_global_ego @ cam.T_ego_cam
    for name, items in (
        ("gt_boxes", [(box_corners(a.translation, a.size_wlh, a.yaw), colors.class_color(a.class_name))
                      for a in frame.agents]),
        ("pred_boxes", [(box_corners(p.translation, p.size_wlh, p.yaw), colors.track_color(p.track_id))
                        for p in preds]),
    ):
        strips, cols = [], []
        for corners, rgb in items:
            segs = project_box(corners, T_global_cam, cam.K, cam.width, cam.height)
            strips.extend(segs)
            cols.extend([_rgba(rgb)] * len(segs))
        # An empty batch clears what the previous keyframe drew.
        rec.log(f"{path}/{name}", rr.LineStrips2D(strips, colors=cols if cols else None, radii=0.8))


def _log_ground_truth(rec, frame: FrameView) -> None:
    agents = frame.agents
    rec.log("world/gt/boxes", rr.Boxes3D(
        centers=[a.translation for a in agents],
        half_sizes=[(a.size_wlh[1] / 2, a.size_wlh[0] / 2, a.size_wlh[2] / 2) for a in agents],
        quaternions=[_xyzw(a.rotation_wxyz) for a in agents],
        colors=[_rgba(colors.class_color(a.class_name)) for a in agents],
        labels=[gt_label(a) for a in agents],
    ))
    futures = []
    for a in agents:
        if a.class_name == "other" or not a.future_valid.any():
            continue
        xy = np.concatenate([a.translation[None, :2], a.future_xy[a.future_valid]])
        futures.append(np.column_stack([xy, np.full(len(xy), 0.05)]))
    rec.log("world/gt/futures", rr.LineStrips3D(futures, radii=0.06, colors=_rgba(colors.GT_FUTURE_COLOR)))
    indicators, brakes, heads_o, heads_v = [], [], [], []
    for a in agents:
        if a.cue is None:
            continue
        corners = box_corners(a.translation, a.size_wlh, a.yaw)  # 0 FL, 1 RL, 2 RR, 3 FR (bottom)
        lift = np.array([0.0, 0.0, 0.5 * a.size_wlh[2]])
        if a.cue.indicator_lit:
            sides = {"left": (0, 1), "right": (2, 3), "hazard": (0, 1, 2, 3)}.get(a.cue.turn_signal, ())
            indicators.extend(corners[i] + lift for i in sides)
        if a.cue.brake:
            brakes.extend(corners[i] + lift for i in (1, 2))
        if a.cue.head_yaw is not None:
            heads_o.append(a.translation + np.array([0.0, 0.0, 0.45 * a.size_wlh[2]]))
            heads_v.append([np.cos(a.cue.head_yaw), np.sin(a.cue.head_yaw), 0.0])
    rec.log("world/gt/cues/indicators", rr.Points3D(indicators, radii=0.25, colors=_rgba((255, 170, 0))))
    rec.log("world/gt/cues/brakes", rr.Points3D(brakes, radii=0.25, colors=_rgba((255, 0, 0))))
    rec.log("world/gt/cues/heads", rr.Arrows3D(origins=heads_o, vectors=heads_v, radii=0.06,
                                               colors=_rgba(colors.HEAD_COLOR)))


def _log_predictions(rec, preds: list[PredictedAgent]) -> None:
    rec.log("world/pred/boxes", rr.Boxes3D(
        centers=[p.translation for p in preds],
        half_sizes=[(p.size_wlh[1] / 2, p.size_wlh[0] / 2, p.size_wlh[2] / 2) for p in preds],
        quaternions=[_xyzw(yaw_to_quat(p.yaw)) for p in preds],
        colors=[_rgba(colors.track_color(p.track_id)) for p in preds],
        labels=[f"#{p.track_id} {p.score:.2f}" for p in preds],
    ))
    strips, radii, cols, labels = [], [], [], []
    for p in preds:
        if len(p.trajectories) == 0:
            continue
        best = float(p.traj_scores.max()) or 1.0
        for traj, s in zip(p.trajectories, p.traj_scores):
            xy = np.concatenate([p.translation[None, :2], traj])
            strips.append(np.column_stack([xy, np.full(len(xy), 0.1)]))
            rel = float(s) / best  # the most likely mode is drawn widest and opaque
            radii.append(0.03 + 0.09 * rel)
            cols.append(_rgba(colors.track_color(p.track_id), 60 + 195 * rel))
            labels.append(f"#{p.track_id} p={float(s):.2f}")
    rec.log("world/pred/trajectories", rr.LineStrips3D(strips, radii=radii or None, colors=cols or None,
                                                       labels=labels or None, show_labels=False))


def write_recording(
    scene: SceneView,
    path: Path,
    predictions: dict[str, list[PredictedAgent]] | None = None,
    metrics: dict[str, dict[str, float]] | None = None,
    options: RecordingOptions = RecordingOptions(),
    progress=None,
    summary_markdown: str | None = None,
) -> Path:
    """Write `scene` (and predictions per sample token, metrics per sample token) to an `.rrd` file.

    `summary_markdown` (e.g. the table `vip3d eval` writes) is shown as a static text panel.
    The file is written beside `path` and renamed when complete, so a crash leaves nothing half-written.
    `progress`, if given, is called with each frame index (e.g. a tqdm's update).
    """
    path = Path(path)
    rec = rr.RecordingStream(APP_ID, recording_id=f"{scene.name}")
    rec.set_log_time_enabled(False)  # wall-clock time would make two runs' files differ
    blueprint = default_blueprint([c.name for c in scene.frames[0].cameras] if scene.frames else [],
                                  with_metrics=predictions is not None or bool(metrics),
                                  with_summary=summary_markdown is not None)
    with atomic_path(path) as partial:
        rec.save(partial, default_blueprint=blueprint)
        rec.send_recording_name(f"{scene.name} ({scene.location})")
        rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        rec.log("world/ego/body", rr.Boxes3D(centers=[EGO_CENTER], half_sizes=[EGO_HALF_SIZE],
                                             colors=_rgba(colors.EGO_COLOR), labels=["ego"]), static=True)
        _log_map(rec, scene)
        static = static_sensors(scene)
        for cam in (scene.frames[0].cameras if scene.frames else ()):
            if cam.name in static:
                _log_calibration(rec, cam, static=True)
        if "LIDAR_TOP" in static and options.lidar:
            rec.log("world/ego/LIDAR_TOP", _transform(scene.frames[0].lidar.T_ego_lidar), static=True)
        if summary_markdown is not None:
            rec.log("summary", rr.TextDocument(summary_markdown, media_type=rr.MediaType.MARKDOWN), static=True)
        for frame in scene.frames:
            rec.set_time("keyframe", sequence=frame.index)
            rec.set_time("time", timestamp=np.datetime64(frame.timestamp_us, "us"))
            rec.log("world/ego", _transform(frame.T_global_ego))
            preds = [p for p in (predictions or {}).get(frame.sample_token, [])
                     if p.score >= options.score_threshold]
            _log_cameras(rec, frame, preds, options, static)
            if options.lidar and frame.lidar is not None:
                _log_lidar(rec, frame, "LIDAR_TOP" in static)
            _log_ground_truth(rec, frame)
            if predictions is not None:
                _log_predictions(rec, preds)
            for name, value in (metrics or {}).get(frame.sample_token, {}).items():
                if np.isfinite(value):
                    rec.log(f"metrics/{name}", rr.Scalars(float(value)))
            if progress is not None:
                progress(frame.index)
        rec.flush()
        rec.disconnect()  # closes the file sink and writes the footer
    return path

