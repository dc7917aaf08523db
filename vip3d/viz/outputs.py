"""One call that writes a scene's recording and pictures: what `vip3d visualize` and `simscenes view` run."""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from tqdm import tqdm

from vip3d.errors import UserError
from vip3d.viz.frame_metrics import frame_metrics
from vip3d.viz.pictures import birds_eye, camera_mosaic, save_png
from vip3d.viz.recording import RecordingOptions, write_recording
from vip3d.viz.results import ResultsFile
from vip3d.viz.scene import DatasetView, SceneView


@dataclass(frozen=True)
class VisualizeRequest:
    """What to draw and where.

    Attributes:
        scene: scene name; None picks the first scene that has predictions (or the first scene).
        recording: `.rrd` path, or None for no recording.
        png_dir: folder for the pictures, or None for none.
        keyframes: which keyframes get pictures: "mid", "all" or comma-separated indices ("0,10,-1").
        options: what the recording shows (score threshold, images, projected boxes).
        progress: show a progress bar.
        summary_markdown: text shown beside the 3D view (e.g. `vip3d eval`'s table), or None.
    """

    scene: str | None = None
    recording: Path | None = None
    png_dir: Path | None = None
    keyframes: str = "mid"
    options: RecordingOptions = RecordingOptions()
    progress: bool = True
    summary_markdown: str | None = None


def require_output(recording: Path | None, png_dir: Path | None) -> None:
    """Both viewing commands write only what they are asked for: a recording (-o), pictures
    (--png-dir), or both; neither is one line."""
    if recording is None and png_dir is None:
        raise UserError("nothing to write: give -o FILE.rrd (a rerun recording) and/or --png-dir DIR (pictures)")


def pick_scene(data: DatasetView, results: ResultsFile | None, name: str | None) -> str:
    """The scene to draw: `name`, else the first (in dataset order) that the results cover, else the first."""
    if name is not None:
        return name
    names = data.scene_names()
    if not names:
        raise UserError(f"{data.reader.meta_dir}: the dataset has no scenes")
    if results is not None and results.by_sample:
        covered = {data.scene_of_sample(t) for t in results.by_sample}
        if covered == {None}:
            raise UserError("the results' sample tokens are not in this dataset (wrong --data?)")
        return next(n for n in names if n in covered)
    return names[0]


def keyframe_indices(spec: str, count: int) -> list[int]:
    """Parse "mid" | "all" | "i,j,..." (negative counts from the end) into indices in [0, count)."""
    if spec == "mid":
        return [count // 2] if count else []
    if spec == "all":
        return list(range(count))
    try:
        picked = [int(s) for s in spec.split(",") if s.strip()]
    except ValueError:
        raise UserError(f"--keyframes {spec!r}: expected 'mid', 'all' or comma-separated integers") from None
    bad = [i for i in picked if not -count <= i < count]
    if bad:
        raise UserError(f"--keyframes {spec!r}: keyframe(s) {bad} not in a scene of {count} keyframes")
    return [i % count for i in picked]


def visualize(data: DatasetView, results: ResultsFile | None, req: VisualizeRequest) -> tuple[SceneView, list[Path]]:
    """Write the recording and pictures of one scene; returns the scene and the files written."""
    require_output(req.recording, req.png_dir)
    scene = data.scene(pick_scene(data, results, req.scene))
    picked = keyframe_indices(req.keyframes, len(scene.frames)) if req.png_dir is not None else []
    preds = None if results is None else {f.sample_token: results.by_sample.get(f.sample_token, [])
                                          for f in scene.frames}
    written: list[Path] = []
    if req.recording is not None:
        metrics = None if preds is None else {
            f.sample_token: frame_metrics(f.agents, preds[f.sample_token], req.options.score_threshold)
            for f in scene.frames}
        with tqdm(total=len(scene.frames), desc=f"recording {scene.name}", unit="frame",
                  disable=not req.progress) as bar:
            written.append(write_recording(scene, req.recording, preds, metrics, req.options,
                                           progress=lambda _: bar.update(), summary_markdown=req.summary_markdown))
    if req.png_dir is not None:
        for k in picked:
            frame = scene.frames[k]
            kept = [p for p in (preds or {}).get(frame.sample_token, []) if p.score >= req.options.score_threshold]
            stem = f"{scene.name}_{k:03d}"
            written.append(save_png(camera_mosaic(frame, kept if preds is not None else None),
                                    Path(req.png_dir) / f"{stem}_cameras.png"))
            title = f"{scene.name} ({scene.location}) keyframe {k}"
            written.append(save_png(birds_eye(frame, scene.map, kept if preds is not None else None, title=title),
                                    Path(req.png_dir) / f"{stem}_bev.png"))
    return scene, written
