"""ViP3D configuration: one frozen ``ViP3DConfig`` (model + data + train) per run, and its presets
``CPU_TINY`` (tests), ``CPU_SMALL`` (the testbed model for 2 CPU cores), ``PAPER`` (the paper's sizes).

A config file (``{"model": {"head": {"num_layers": 2}}}``) or ``--set model.head.num_layers=2``
overrides a preset field by field; an unknown key is an error naming its path. Each field's doc is
one line (what, unit); why a preset holds its value, with the measurements: results/settings.md.
"""
from __future__ import annotations

from dataclasses import dataclass, field, replace

from vip3d.config_enums import (FRAME_HEADINGS, BirthPass, BlockType, DecoderKind, FrameHeading,  # noqa: F401
                                ImagePrecision, MapFrame, NormType, PredictionFrame, ReportedVelocity, RuleScore, Stage)
# the file / --set / dict functions live in config_io; callers read them (and the enums) from here too
from vip3d.config_io import apply_set, changed, load_config, override, parse_set, to_dict  # noqa: F401
from vip3d.config_legacy import to_old_paths, upgrade
from vip3d.data.config import CLASSES, CPU_SMALL_DATA, CPU_TINY_DATA, PAPER_DATA, DataConfig
from vip3d.errors import UserError


NUM_CLASSES = len(CLASSES)  #: vehicle, pedestrian (vip3d.data.config.CLASSES)
MOTION_FRAMES = 4  #: box centres each track keeps, one per frame (2 s at 2 Hz; model/tracker.py)


@dataclass(frozen=True)
class BackboneConfig:
    """ResNet image backbone."""

    block: BlockType = BlockType.BASIC  # residual block type
    layers: tuple[int, ...] = (1, 1, 1, 1)  # blocks per stage (4 stages); (3, 4, 6, 3) + BOTTLENECK is ResNet-50
    widths: tuple[int, ...] = (32, 64, 128, 256)  # base channels per stage (a Bottleneck stage outputs 4x)
    stem_channels: int = 32  # channels of the 7x7 stride-2 stem
    norm: NormType = NormType.GROUP  # normalisation layer
    out_stages: tuple[int, ...] = (1, 2, 3)  # stages (0-based) fed to the FPN; stage i has stride 4 * 2**i

    def __post_init__(self):
        if len(self.layers) != 4 or len(self.widths) != 4 or min(self.layers) < 1:
            raise ValueError("BackboneConfig: layers and widths need 4 stages, each with >= 1 block")
        if not self.out_stages or sorted(set(self.out_stages)) != list(self.out_stages) or self.out_stages[-1] > 3:
            raise ValueError(f"BackboneConfig.out_stages must be increasing stage indices in 0..3, got {self.out_stages}")


@dataclass(frozen=True)
class HeadConfig:
    """DETR3D detection head (range of its reference points: model/detr3d_head.py PC_RANGE)."""

    hidden_dim: int = 256  # query / feature width (the paper's 256)
    num_layers: int = 6  # decoder layers, each refining the reference points
    num_heads: int = 8  # attention heads of the query self-attention
    ffn_dim: int = 512  # hidden width of each layer's feed-forward net
    num_queries: int = 300  # newborn detection queries per frame on a regular xy grid (the paper's up to 300)
    image_aux: bool = True  # dense per-camera centre-heatmap + depth head on the finest FPN level (model/image_aux.py)
    num_proposals: int = 0  # extra newborn queries at the image head's strongest peaks lifted to 3D (needs image_aux)
    quality_branch: bool = False  # per-layer branch predicting box-centre quality; a box scores sqrt(class x quality)
    nms_radius_m: float = 0.0  # class-wise circle NMS radius of the detector's reported boxes [m] (0: off)
    cue_head: bool = False  # branch predicting each box's cue attributes (indicator, brake, head; data/cues.py)
    keypoints: bool = False  # sample the image at the box's centre, lamp corners, top and learned offsets
    lamp_window: int = 0  # half-side [cells of the finest FPN level] of the window each lamp / top keypoint searches (0: off)
    lamp_target: bool = False  # the image head also predicts each lamp's / head's cue attributes from the finest level's cells (needs image_aux)

    def __post_init__(self):
        if self.hidden_dim % self.num_heads:
            raise ValueError(f"HeadConfig: hidden_dim {self.hidden_dim} not divisible by num_heads {self.num_heads}")
        if self.num_layers < 1 or self.num_queries < 1 or self.nms_radius_m < 0:
            raise ValueError("HeadConfig: num_layers and num_queries must be >= 1, nms_radius_m >= 0")
        if self.num_proposals < 0 or (self.num_proposals and not self.image_aux):
            raise ValueError("HeadConfig: num_proposals must be >= 0 and needs image_aux")
        if self.lamp_target and not self.image_aux:
            raise ValueError("HeadConfig: lamp_target needs image_aux (the image head predicts it)")
        if self.lamp_window < 0 or (self.lamp_window and not self.keypoints):
            raise ValueError(f"HeadConfig: lamp_window must be >= 0 and needs keypoints, got {self.lamp_window} "
                             f"with keypoints={self.keypoints}")

    @property
    def num_classes(self) -> int:
        """Object classes (vehicle, pedestrian)."""
        return NUM_CLASSES

    @property
    def num_newborn(self) -> int:
        """Newborn detection queries per frame: the grid queries and the heatmap proposals."""
        return self.num_queries + self.num_proposals


@dataclass(frozen=True)
class TrackerConfig:
    """Query tracker (MOTR-style): memory bank and propagation, in training and inference."""

    memory_bank_size: int = 4  # past states kept per track query for temporal attention
    max_tracks: int = 300  # at most this many track queries are carried (oldest first)
    displacement_weight: float = 0.0  # weight of a track's own displacement in its carried velocity (0: regressed only)

    def __post_init__(self):
        if not 0.0 <= self.displacement_weight <= 1.0 or self.memory_bank_size < 1 or self.max_tracks < 1:
            raise ValueError("TrackerConfig: need displacement_weight in [0, 1], memory_bank_size and max_tracks >= 1")


@dataclass(frozen=True)
class TrackRulesConfig:
    """The inference-time track rules (vip3d/model/track_rules.py, in the order it applies them)."""

    birth_pass: BirthPass = BirthPass.JOINT  # where newborn candidates come from; see results/settings.md#birth-pass
    rule_score: RuleScore = RuleScore.CLASS  # the score birth / miss read; see results/settings.md#rule-score
    birth_score: float = 0.4  # a detection query becomes a track at score >= this
    miss_score: float = 0.35  # a track scoring below this is missed this frame
    max_misses: int = 5  # a track missed this many consecutive frames is killed
    snap_radius_m: float = 0.0  # a track's reference point moves to a same-class proposal within this [m] (0: off; training too)
    miss_unsnapped: bool = False  # a track that found no proposal to snap to is missed
    merge_radius_m: float = 0.0  # a track within this of an older same-class live track is killed [m] (0: off)
    birth_suppress_m: float = 1.5  # no birth within this of a same-class live track or better newborn [m] (0: off)
    reid_radius_m: float = 0.0  # a newborn within this of a same-class missed track takes its id [m] (0: off)
    reported_velocity: ReportedVelocity = ReportedVelocity.REGRESSED  # see results/settings.md#reported-velocity

    def __post_init__(self):
        if self.miss_unsnapped and not self.snap_radius_m > 0:
            raise ValueError("TrackRulesConfig.miss_unsnapped needs snap_radius_m > 0 (otherwise no track ever snaps)")
        for name in ("snap_radius_m", "birth_suppress_m", "merge_radius_m", "reid_radius_m"):
            if getattr(self, name) < 0:
                raise ValueError(f"TrackRulesConfig.{name} must be >= 0, got {getattr(self, name)}")
        if not 0.0 <= self.miss_score <= self.birth_score <= 1.0 or self.max_misses < 1:
            raise ValueError(f"TrackRulesConfig: need 0 <= miss_score <= birth_score <= 1 and max_misses >= 1, "
                             f"got {self.miss_score}, {self.birth_score}, {self.max_misses}")


@dataclass(frozen=True)
class MapConfig:
    """VectorNet map encoder and agent-map cross attention."""

    enabled: bool = True  # encode the HD map (off: agents attend to nothing, the "no map" ablation)
    hidden_dim: int = 128  # width of vector / polyline features (= prediction.hidden_dim)
    subgraph_layers: int = 3  # per-polyline MLP + max-pool layers
    num_heads: int = 4  # attention heads (global graph and agent-map attention)
    frame: MapFrame = MapFrame.EGO  # coordinates of the polylines an agent attends to; see results/settings.md#map-frame
    agent_polylines: int = 16  # with frame AGENT: the nearest polylines of the frame's each agent reads
    agent_radius_m: float = 30.0  # with frame AGENT: polylines farther from the agent are dropped [m]

    def __post_init__(self):
        if self.hidden_dim % self.num_heads or self.subgraph_layers < 1:
            raise ValueError("MapConfig: hidden_dim must divide by num_heads, subgraph_layers >= 1")
        if self.agent_polylines < 1 or not self.agent_radius_m > 0:
            raise ValueError(f"MapConfig: agent_polylines must be >= 1 and agent_radius_m > 0, got "
                             f"{self.agent_polylines}, {self.agent_radius_m}")


@dataclass(frozen=True)
class GoalDecoderConfig:
    """Candidate goals and selection of the goal (TNT) decoder (decoders/goal.py)."""

    num_random: int = 256  # fixed random candidates per agent
    radius_m: float = 60.0  # candidate disc radius [m] (6 s at 10 m/s is 60 m)
    use_map: bool = True  # add the map vectors' start points within radius_m as candidates
    nms_radius_m: float = 2.0  # goals closer than this to a chosen one are suppressed [m]

    def __post_init__(self):
        if self.num_random < 1 or not self.radius_m > 0 or self.nms_radius_m < 0:
            raise ValueError(f"GoalDecoderConfig: need num_random >= 1, radius_m > 0, nms_radius_m >= 0, got {self}")


@dataclass(frozen=True)
class HeatmapDecoderConfig:
    """The goal grid of the heatmap (HOME) decoder (decoders/heatmap.py)."""

    resolution_m: float = 2.0  # grid spacing [m] (1 m in the paper; coarser keeps CPU presets cheap)
    half_size_m: float = 40.0  # the grid covers [-half_size_m, half_size_m] in x and y [m]
    sigma_m: float = 2.0  # width of the Gaussian target [m]
    nms_radius_m: float = 3.0  # suppression radius of the goal selection [m]

    def __post_init__(self):
        if self.resolution_m <= 0 or self.half_size_m < self.resolution_m:
            raise ValueError(f"HeatmapDecoderConfig: need 0 < resolution_m <= half_size_m, got {self}")


@dataclass(frozen=True)
class PredictionConfig:
    """Trajectory prediction from the tracked agent queries (the pose is taken without gradient)."""

    decoder: DecoderKind = DecoderKind.REGRESSION  # which TrajectoryDecoder build_model wires in
    frame: PredictionFrame = PredictionFrame.ALLOCENTRIC  # prediction coordinates
    hidden_dim: int = 128  # prediction width (the paper's 128)
    num_modes: int = 6  # K trajectories per agent
    future_steps: int = 12  # T future positions at 2 Hz (= data.future_steps)
    motion_input_frames: int = 0  # past track centres fed to the agent feature (0: the paper); see results/settings.md#motion-input-frames
    frame_heading: FrameHeading = FrameHeading.BOX  # allocentric x axis: box yaw, or a moved track's motion; see results/settings.md#frame-heading
    goal: GoalDecoderConfig = field(default_factory=GoalDecoderConfig)  # with decoder "goal"
    heatmap: HeatmapDecoderConfig = field(default_factory=HeatmapDecoderConfig)  # with decoder "heatmap"

    def __post_init__(self):
        if self.num_modes < 1 or self.future_steps < 1:
            raise ValueError("PredictionConfig: num_modes and future_steps must be >= 1")
        if not 0 <= self.motion_input_frames <= MOTION_FRAMES:
            raise ValueError(f"PredictionConfig.motion_input_frames must be in 0..4, got {self.motion_input_frames}")


@dataclass(frozen=True)
class ModelConfig:
    """The whole ViP3D model, one nested config per part."""

    backbone: BackboneConfig = field(default_factory=BackboneConfig)
    head: HeadConfig = field(default_factory=HeadConfig)
    tracker: TrackerConfig = field(default_factory=TrackerConfig)
    track_rules: TrackRulesConfig = field(default_factory=TrackRulesConfig)
    map: MapConfig = field(default_factory=MapConfig)
    prediction: PredictionConfig = field(default_factory=PredictionConfig)
    image_precision: ImagePrecision = ImagePrecision.FLOAT32  # number format of the image convolutions

    def __post_init__(self):
        if self.track_rules.snap_radius_m > 0 and not self.head.num_proposals:
            raise ValueError("ModelConfig: track_rules.snap_radius_m snaps tracks to heatmap proposals and needs "
                             "head.num_proposals > 0")
        if self.map.hidden_dim != self.prediction.hidden_dim:
            raise ValueError(f"ModelConfig: map.hidden_dim {self.map.hidden_dim} != prediction.hidden_dim {self.prediction.hidden_dim}")


@dataclass(frozen=True)
class LossConfig:
    """Loss weights: the criterion's weight table (focal and box-code constants: vip3d/criterion.py)."""

    cls: float = 2.0  # focal classification loss (and the matcher's class cost)
    box: float = 0.25  # L1 box loss (and the matcher's box cost)
    traj: float = 0.5  # trajectory regression (min-of-K) loss
    traj_mode: float = 0.5  # mode classification loss
    aux_layers: bool = True  # also supervise every intermediate decoder layer (DETR's auxiliary losses)
    image_heat: float = 1.0  # image head's heatmap term (with head.image_aux)
    image_depth: float = 1.0  # image head's depth term
    image_offset: float = 1.0  # image head's sub-cell offset term
    quality: float = 1.0  # quality branch's binary cross-entropy (with head.quality_branch)
    cue: float = 1.0  # cue head's class-weighted cross-entropy (with head.cue_head)
    image_lamp: float = 1.0  # image head's class-weighted cue cross-entropy at the lamps (with head.lamp_target)


@dataclass(frozen=True)
class TrainConfig:
    """Optimisation and bookkeeping of `vip3d train`."""

    batch_size: int = 1  # clips per step; under torchrun the global batch, split over the processes
    lr: float = 4e-4  # peak AdamW learning rate of that batch (not scaled with the processes)
    weight_decay: float = 1e-2  # AdamW decoupled weight decay
    warmup_steps: int = 200  # linear warm-up from 0 to lr [steps]
    max_steps: int = 20000  # total steps; the cosine decays to min_lr_ratio * lr at this step
    min_lr_ratio: float = 0.05  # final learning rate as a fraction of lr
    grad_clip_norm: float = 10.0  # global gradient-norm clip
    checkpoint_every: int = 200  # steps between checkpoints (plus one at the end)
    val_every: int = 500  # steps between validation losses (0: never)
    val_clips: int = 8  # clips of the val split in the validation loss (the first ones, fixed)
    num_workers: int = 0  # DataLoader worker processes (0 loads in the training process)
    track_erase: float = 0.0  # probability a track query is dropped before the next frame (MOTR); see results/settings.md#track-erase
    loss: LossConfig = field(default_factory=LossConfig)
    stage: Stage = Stage.FULL  # what is trained (perception_stage makes a config a single-frame detector's)

    def __post_init__(self):
        if not 0 <= self.track_erase < 1 or (self.stage is Stage.PERCEPTION and self.track_erase):
            raise ValueError(f"TrainConfig.track_erase must be in [0, 1), and 0 in the perception stage, "
                             f"got {self.track_erase}")
        if self.batch_size < 1 or self.max_steps < 1 or self.checkpoint_every < 1:
            raise ValueError("TrainConfig: batch_size, max_steps and checkpoint_every must be >= 1")
        if self.lr <= 0 or self.warmup_steps < 0 or not 0 <= self.min_lr_ratio <= 1:
            raise ValueError("TrainConfig: lr > 0, warmup_steps >= 0, 0 <= min_lr_ratio <= 1")


@dataclass(frozen=True)
class ViP3DConfig:
    """A complete run: model, data and training."""

    name: str  # the preset it started from
    model: ModelConfig
    data: DataConfig
    train: TrainConfig

    def __post_init__(self):
        if self.model.prediction.future_steps != self.data.future_steps:
            raise ValueError(f"prediction.future_steps {self.model.prediction.future_steps} != data.future_steps {self.data.future_steps}")
        if self.train.stage is Stage.PERCEPTION and self.data.clip_len != 1:
            raise ValueError(f"the perception stage trains on single frames: data.clip_len must be 1, "
                             f"got {self.data.clip_len}")
        h, w = self.data.image_hw
        stride = 4 * 2 ** self.model.backbone.out_stages[-1]
        if h < stride or w < stride:
            raise ValueError(f"data.image_hw {self.data.image_hw} is smaller than the coarsest backbone stride {stride}")


# Why cpu-small holds these values, with the measurements: results/settings.md.
CPU_TINY = ViP3DConfig(
    name="cpu-tiny",
    model=ModelConfig(
        backbone=BackboneConfig(layers=(1, 1, 1, 1), widths=(8, 16, 32, 32), stem_channels=8, out_stages=(1, 2)),
        head=HeadConfig(hidden_dim=32, num_layers=2, num_heads=4, ffn_dim=64, num_queries=16, num_proposals=4),
        tracker=TrackerConfig(max_tracks=32),
        map=MapConfig(hidden_dim=32, subgraph_layers=2, num_heads=4),
        prediction=PredictionConfig(hidden_dim=32, num_modes=3),
    ),
    data=CPU_TINY_DATA,
    train=TrainConfig(warmup_steps=10, max_steps=200, checkpoint_every=50, val_every=0, val_clips=2),
)

CPU_SMALL = ViP3DConfig(
    name="cpu-small",
    model=ModelConfig(
        backbone=BackboneConfig(layers=(1, 1, 1, 1), widths=(32, 64, 128, 256), stem_channels=32, out_stages=(0, 1, 2, 3)),
        head=HeadConfig(hidden_dim=128, num_layers=3, num_heads=8, ffn_dim=256, num_queries=100, num_proposals=32,
                        quality_branch=True, nms_radius_m=2.0),
        tracker=TrackerConfig(max_tracks=100),
        track_rules=TrackRulesConfig(birth_pass=BirthPass.SEPARATE, rule_score=RuleScore.DETECTION, birth_score=0.45,
                                     miss_score=0.35, snap_radius_m=5.0, miss_unsnapped=True, merge_radius_m=2.5,
                                     birth_suppress_m=2.5),
        map=MapConfig(hidden_dim=64, subgraph_layers=3, num_heads=4),
        prediction=PredictionConfig(hidden_dim=64, num_modes=6),
        image_precision=ImagePrecision.AUTO,
    ),
    data=replace(CPU_SMALL_DATA, augment=True, image_hw=(112, 400), crop_rows=(0.3, 0.8)),
    train=TrainConfig(warmup_steps=200, max_steps=4200, checkpoint_every=200, val_every=500, val_clips=8,
                      track_erase=0.2),
)

PAPER = ViP3DConfig(
    name="paper",
    model=ModelConfig(
        backbone=BackboneConfig(block=BlockType.BOTTLENECK, layers=(3, 4, 6, 3), widths=(64, 128, 256, 512),
                                stem_channels=64, norm=NormType.BATCH, out_stages=(1, 2, 3)),
        head=HeadConfig(hidden_dim=256, num_layers=6, num_heads=8, ffn_dim=512, num_queries=300),
        map=MapConfig(hidden_dim=128, subgraph_layers=3, num_heads=8),
        prediction=PredictionConfig(hidden_dim=128, num_modes=6),
    ),
    data=PAPER_DATA,
    train=TrainConfig(batch_size=8, lr=2e-4, warmup_steps=500, max_steps=80000, checkpoint_every=1000, val_every=2000),
)

PRESETS: dict[str, ViP3DConfig] = {c.name: c for c in (CPU_TINY, CPU_SMALL, PAPER)}


def perception_stage(cfg: ViP3DConfig) -> ViP3DConfig:
    """``cfg`` as a single-frame detector's run (``vip3d train --stage perception``): clips of one keyframe,
    as many frames per step as a clip of ``cfg`` holds, no track erasing; the model is ``cfg``'s."""
    if cfg.train.stage is Stage.PERCEPTION:
        return cfg
    frames = cfg.train.batch_size * cfg.data.clip_len
    return replace(cfg, data=replace(cfg.data, clip_len=1),
                   train=replace(cfg.train, stage=Stage.PERCEPTION, batch_size=frames, track_erase=0.0))


def get_preset(name: str) -> ViP3DConfig:
    """The preset called ``name`` (cpu-tiny, cpu-small, paper)."""
    if name not in PRESETS:
        raise UserError(f"unknown preset '{name}'; choose one of {', '.join(PRESETS)}")
    return PRESETS[name]


def _defaults(name: str) -> ViP3DConfig:
    """Every field at its dataclass default."""
    return ViP3DConfig(name=name, model=ModelConfig(), data=DataConfig(), train=TrainConfig())


def changed_fields(cfg: ViP3DConfig) -> dict:
    """``cfg``'s fields off their dataclass defaults (and the name), moved ones at their old paths
    (``config_legacy``): the same across versions, so the experiment grid hashes it."""
    return to_old_paths({"name": cfg.name, **changed(to_dict(cfg), to_dict(_defaults(cfg.name)))})


def from_dict(values: dict) -> ViP3DConfig:
    """The ViP3DConfig ``to_dict`` wrote (a checkpoint's) on the dataclass defaults, older versions'
    keys mapped by ``config_legacy``. A field the dict lacks takes its default, the behaviour from
    before it existed (new features default off), not the preset's: an old checkpoint runs as trained."""
    try:
        return override(_defaults(str(values.get("name", ""))), upgrade(values))
    except (KeyError, TypeError, ValueError) as err:
        raise UserError(f"checkpoint config: {err.args[0] if err.args else err}") from None
