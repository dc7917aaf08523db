"""What defines a `vip3d experiments` grid: its presets (sizes) and the options of one invocation."""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from vip3d.baselines.predictor_config import PredictorConfig, PredictorTrainConfig

# the ViP3D models beside the default (allocentric regression) and their rows' names (Tables 3 and 4)
OTHER_MODELS = (("allocentric-goal", "goal"), ("allocentric-heatmap", "heatmap"), ("egocentric-regression", "egocentric"))
# the default model's flavours (vip3d.experiments.cells.MODEL_FLAVOURS) and their rows' names
FLAVOUR_ROWS = (("no-cue-init", "vip3d-no-cue-init"), ("cue-loss", "vip3d-cue-loss"), ("lamp-window", "vip3d-lamp-window"))


@dataclass(frozen=True)
class ExperimentPreset:
    """Sizes of a grid.

    Attributes:
        name: preset name.
        model_preset: vip3d.config preset of the ViP3D models.
        max_steps: ViP3D training steps (None: the preset's).
        predictor: trajectory-predictor sizes (decoder / frame / query_dim are set per cell).
        predictor_train: its training.
        track_match_threshold_m: matching of ViP3D tracks to GT for the Table 2 predictors [m].
    """

    name: str
    model_preset: str
    max_steps: int | None
    predictor: PredictorConfig
    predictor_train: PredictorTrainConfig
    track_match_threshold_m: float = 2.0


PRESETS = {
    # for tests: a few steps of everything; the generous track matching lets an untrained model feed
    # the Table 2 predictors
    "cpu-tiny": ExperimentPreset("cpu-tiny", "cpu-tiny", 2, PredictorConfig(hidden_dim=16, num_modes=3),
                                 PredictorTrainConfig(steps=3, batch_size=16), track_match_threshold_m=60.0),
    "cpu-small": ExperimentPreset("cpu-small", "cpu-small", None, PredictorConfig(hidden_dim=64, num_modes=6),
                                  PredictorTrainConfig(steps=3000, batch_size=128, max_minutes=10.0)),
}


@dataclass(frozen=True)
class GridOptions:
    """One `vip3d experiments` invocation.

    Attributes:
        preset: an ExperimentPreset name. data: dataset root. data_hidden: the same scenes rendered
        with cues hidden (None: no cue ablation). out: results folder. seeds: training seeds whose
        cells run; the tables also gather the finished cells of the seeds of the tables already in
        ``out`` (its experiments.json), so a run of one seed adds to them instead of replacing them
        (``Grid.table_seeds``).
        max_steps: steps of each ViP3D training, also its schedule's length (None: the preset's).
        max_minutes: wall-clock limit of each ViP3D training [min] (None: train max_steps). A time
            limit makes a model depend on the host: the same cell, retrained on the same machine on
            another day, had 1985 steps instead of 2797 and val EPA 0.060 instead of 0.133; a step
            budget (``max_steps``, no ``max_minutes``) gives the same model again.
        eval_future_steps: prediction horizon evaluated (12 = 6 s). only: run only cells whose name
        contains one of these strings (None: all). progress: progress bars. threads: torch CPU
        threads of every cell (not part of a cell's identity: it changes how many steps a
        ``max_minutes`` training gets, which its done.json records).
        frame_heading: the heading of the traditional pipelines' (allocentric) predictor frames,
            ``PredictRun.frame_heading``: "box" (each box's yaw, as the first grid ran) or "motion"
            (each track's direction of motion where it moved; their predictors learned in GT frames,
            whose yaw follows the motion). ViP3D's own frame is its box's yaw.
        config: a JSON / TOML file of ViP3DConfig fields over the model preset, as `vip3d train
            --config` (e.g. ``{"model": {"prediction": {"motion_input_frames": 2}}}``) for every ViP3D
            model of the grid; the variants still set ``prediction.frame`` and ``prediction.decoder``.
            The changed fields are in each model cell's spec, so another config trains other cells
            (give it its own ``out``: the tables are the last invocation's).
        set_items: ``--set KEY=VALUE`` items applied over ``config`` (``vip3d.config.apply_set``).
        init: perception weights every ViP3D model of the grid starts from (``TrainRun.init``; their
            sha256 is in each model cell's spec); None: from random weights (the spec without it, so
            the grids trained from scratch keep their cells).
        init_no_cues: perception weights trained like ``init`` but without cue supervision, the start of
            the "no-cue-init" model (its row is not run without them, or without ``init``).
        dry_run: list each cell as done, to run, or blocked (it needs a file that a finished cell
            wrote and that is not here), run none, write nothing.
        reproduce_lost: a cell to run that needs a file a finished cell wrote and that is not here
            (a checkout on another machine) retrains that cell aside first, with the threads its
            done.json records where it does (else ``threads``), and puts the file back if the retrain
            gives the same weights (``weights_sha256``; records from before it: the same steps and
            last loss); training under a step budget repeats bit for bit with the same threads on
            the same kind of CPU. Otherwise the cell is blocked, the reason saying what differed and
            which readers of the old draw to remove (the retrain is kept), unless no finished cell read
            the lost file: then the retrain replaces that cell.
        executor: "local" (every cell in this process, in order) or "ray" (cells as Ray tasks as soon
            as what they read is done, vip3d.experiments.ray_executor; the same records).
        address: the Ray cluster to join (None: a local Ray instance on this machine).
        feature_cache: freeze the backbone and FPN of every fine-tuned ViP3D model and detector (needs
            ``init``) and read their features from this folder (``TrainRun.feature_cache``,
            vip3d/feature_cache.py; one folder serves every cell of the grid: its files are keyed by
            the frozen weights and the images). The spec of each such cell says ``frozen_backbone``
            (another model than a full fine-tuning: other cells); the folder itself is not part of it
            (the features read are the same from any folder, warm or cold). None: everything trains.
    """

    preset: str
    data: Path
    out: Path
    data_hidden: Path | None = None
    seeds: tuple[int, ...] = (0, 1, 2)
    max_minutes: float | None = None
    eval_future_steps: int = 12
    max_steps: int | None = None
    only: tuple[str, ...] | None = None
    progress: bool = True
    threads: int = 1
    frame_heading: str = "box"
    config: Path | None = None
    set_items: tuple[str, ...] = ()
    dry_run: bool = False
    reproduce_lost: bool = False
    init: Path | None = None
    init_no_cues: Path | None = None
    executor: str = "local"
    address: str | None = None
    feature_cache: Path | None = None
