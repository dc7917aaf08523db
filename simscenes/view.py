"""`simscenes view`: a rerun recording (and pictures) of one generated scene, ground truth only.

The drawing lives in `vip3d.viz`, which reads any nuScenes-layout dataset; simscenes may import
vip3d (never the reverse), and one reader for both keeps the two views of a dataset identical.
"""
from __future__ import annotations

from pathlib import Path

from simscenes.errors import UserError
from vip3d.errors import UserError as Vip3dUserError
from vip3d.viz.outputs import VisualizeRequest, require_output, visualize
from vip3d.viz.recording import RecordingOptions
from vip3d.viz.scene import DatasetView


def view_scene(root: Path, scene: str | None, output: Path | None, png_dir: Path | None = None,
               keyframes: str = "mid", images: bool = True, progress: bool = True,
               version: str | None = None, lidar: bool = True) -> list[Path]:
    """Write `output` (.rrd; None: no recording) and pictures under `png_dir` (None: none) for `scene`
    (None: the first). One of the two must be given: it writes nowhere unasked."""
    try:
        require_output(output, png_dir)
        data = DatasetView(root, version)
        name = scene if scene is not None else (data.scene_names() or [None])[0]
        if name is None:
            raise UserError(f"{root}: the dataset has no scenes")
        req = VisualizeRequest(scene=name, recording=output, png_dir=png_dir, keyframes=keyframes,
                               options=RecordingOptions(images=images, lidar=lidar), progress=progress)
        _, written = visualize(data, None, req)
    except Vip3dUserError as err:  # the same one-line message, under simscenes' error type
        raise UserError(str(err)) from None
    return written
