"""ViP3D configuration: frozen dataclasses, named presets, and loading a JSON/TOML override file.

A run is described by one ``ViP3DConfig`` (model + data + train). Presets are module constants:
``CPU_TINY`` (tests), ``CPU_SMALL`` (the testbed model that learns in under an hour on 2 cores),
``PAPER`` (the paper's sizes, for a GPU). A config file overrides a preset field by field:

    {"model": {"head": {"num_layers": 2}}, "train": {"lr": 2e-4}}

Unknown keys are an error naming the key path (``model.head.num_layer``).
"""
from __future__ import annotations

import enum
import json
import math
import tomllib
import typing
from dataclasses import dataclass, field, fields, is_dataclass, replace
from pathlib import Path

from vip3d.data.config import CPU_SMALL_DATA, CPU_TINY_DATA, PAPER_DATA, DataConfig
from vip3d.errors import UserError


class BlockType(enum.Enum):
    """Residual block of the backbone."""

    BASIC = "basic"  # two 3x3 convs (ResNet-18/34)
    BOTTLENECK = "bottleneck"  # 1x1-3x3-1x1, 4x expansion (ResNet-50)


class NormType(enum.Enum):
    """Normalisation in the backbone."""

    BATCH = "batch"
    GROUP = "group"  # batch-size independent: same in training and streaming inference


class DecoderKind(enum.Enum):
    """Trajectory decoder (vip3d/model/decoders/); goal-based and heatmap decoders add members."""

    REGRESSION = "regression"  # min-of-K regression (decoders/regression.py)
    GOAL = "goal"  # goal-based, TNT-style (decoders/goal.py, added with the evaluation issue)
    HEATMAP = "heatmap"  # heatmap, HOME-style (decoders/heatmap.py, added with the evaluation issue)


class ImagePrecision(enum.Enum):
    """Number format of the image convolutions (backbone, FPN, image-head trunk; model/precision.py)."""

    AUTO = "auto"  # bfloat16 on a CPU with bfloat16 matrix units (AMX / AVX512-BF16), else float32
    FLOAT32 = "float32"
    BFLOAT16 = "bfloat16"  # weights, optimiser and all geometry stay float32


class PredictionFrame(enum.Enum):
    """Coordinates the decoder predicts in (the paper's Table: allocentric is better)."""

    ALLOCENTRIC = "allocentric"  # agent's own frame (origin at its centre, x along its yaw)
    EGOCENTRIC = "egocentric"  # ego frame, offsets from the agent's centre


class Stage(enum.Enum):
    """What `vip3d train` trains."""

    FULL = "full"  # ViP3D end to end: detection, tracking and trajectories over clips
    PERCEPTION = "perception"  # a single-frame detector: backbone, FPN, image head, DETR3D head (perception_stage)


#: the heading of an allocentric frame: the box's yaw or the track's direction of motion
#: (PredictionConfig.frame_heading; the traditional pipelines' PredictRun.frame_heading)
FRAME_HEADINGS = ("box", "motion")


@dataclass(frozen=True)
class BackboneConfig:
    """ResNet image backbone.

    Attributes:
        block: residual block type.
        layers: blocks per stage (4 stages); (3, 4, 6, 3) with BOTTLENECK is ResNet-50.
        widths: base channels per stage (a Bottleneck stage outputs 4x this).
        stem_channels: channels of the 7x7 stride-2 stem.
        norm: normalisation layer.
        out_stages: stages (0-based) fed to the FPN; stage i has stride 4 * 2**i.
    """

    block: BlockType = BlockType.BASIC
    layers: tuple[int, ...] = (1, 1, 1, 1)
    widths: tuple[int, ...] = (32, 64, 128, 256)
    stem_channels: int = 32
    norm: NormType = NormType.GROUP
    out_stages: tuple[int, ...] = (1, 2, 3)

    def __post_init__(self):
        if len(self.layers) != 4 or len(self.widths) != 4 or min(self.layers) < 1:
            raise ValueError("BackboneConfig: layers and widths need 4 stages, each with >= 1 block")
        if not self.out_stages or sorted(set(self.out_stages)) != list(self.out_stages) or self.out_stages[-1] > 3:
            raise ValueError(f"BackboneConfig.out_stages must be increasing stage indices in 0..3, got {self.out_stages}")


@dataclass(frozen=True)
class HeadConfig:
    """DETR3D detection head.

    Attributes:
        hidden_dim: query / feature width (the paper's 256).
        num_layers: decoder layers, each refining the reference points.
        num_heads: attention heads of the query self-attention.
        ffn_dim: hidden width of each layer's feed-forward net.
        num_queries: newborn detection queries per frame (the paper's up to 300).
        grid_init: start reference points on a regular xy grid instead of at random.
        pc_range: (x_min, y_min, z_min, x_max, y_max, z_max) of reference points, ego frame [m].
            The ego frame has the ground at z = 0 (nuScenes: origin on the ground under the rear
            axle), so z spans -1..3 m and the grid's mid height is 1 m, about where box centres are.
            (DETR3D's -5..3 is in the LiDAR frame, 1.8 m up: in the ego frame its mid height lies
            1 m under the road, and near queries then sampled the image far below their objects.)
        num_classes: object classes (vehicle, pedestrian).
        dropout: dropout in attention / FFN (0 keeps training bit-reproducible and resumable).
        image_aux: a dense auxiliary head on the finest FPN level (per-camera centre heatmaps and
            depth, model/image_aux.py) that stands in for the paper's pretrained backbone.
        num_proposals: extra newborn detection queries per frame whose reference points are the
            image head's strongest heatmap peaks lifted to 3D with its depth (needs image_aux;
            0: only the grid queries, as DETR3D).
        quality_branch: a branch per decoder layer that predicts how near each query's box centre
            is to its agent (trained on the matched queries towards exp(-distance /
            ``LossConfig.quality_scale_m``), as IoU-aware / centerness branches are); a reported
            box then scores sqrt(class probability x quality) (``FrameOutput.detection_scores``).
            The tracker's birth / miss rules keep the class probability.
        nms_radius_m: inference, the detector's boxes (``vip3d predict --method detections`` and the
            traditional pipelines' input) pass a class-wise circle NMS of this ground-plane radius
            [m] (``boxes.circle_nms``; 0: every query's box is reported). ViP3D's own tracks have the
            tracker's birth rules instead.
        cue_head: a branch on the last layer's queries predicting each box's cue attributes
            (indicator lit, brake lit, a pedestrian's head; vip3d/data/cues.py), trained with
            ``LossConfig.cue`` on SimScenes' cue tables.
        keypoints: each query samples the image at its box's centre, its four lamp corners and its
            top (a pedestrian's head), from the previous layer's box, instead of its centre alone.
        learned_keypoints: points per query at learned offsets from its box (in box units, as
            Sparse4D's keypoints), sampled besides the fixed ones (with ``keypoints``).
    """

    hidden_dim: int = 256
    num_layers: int = 6
    num_heads: int = 8
    ffn_dim: int = 512
    num_queries: int = 300
    grid_init: bool = True
    pc_range: tuple[float, float, float, float, float, float] = (-51.2, -51.2, -1.0, 51.2, 51.2, 3.0)
    num_classes: int = 2
    dropout: float = 0.0
    image_aux: bool = True
    num_proposals: int = 0
    quality_branch: bool = False
    nms_radius_m: float = 0.0
    cue_head: bool = False
    keypoints: bool = False
    learned_keypoints: int = 2

    def __post_init__(self):
        if self.hidden_dim % self.num_heads:
            raise ValueError(f"HeadConfig: hidden_dim {self.hidden_dim} not divisible by num_heads {self.num_heads}")
        lo, hi = self.pc_range[:3], self.pc_range[3:]
        if len(self.pc_range) != 6 or any(a >= b for a, b in zip(lo, hi)):
            raise ValueError(f"HeadConfig.pc_range must be (x0, y0, z0, x1, y1, z1) with x0 < x1 etc, got {self.pc_range}")
        if self.num_layers < 1 or self.num_queries < 1:
            raise ValueError("HeadConfig: num_layers and num_queries must be >= 1")
        if self.nms_radius_m < 0:
            raise ValueError(f"HeadConfig.nms_radius_m must be >= 0 m, got {self.nms_radius_m}")
        if self.num_proposals < 0 or (self.num_proposals and not self.image_aux):
            raise ValueError("HeadConfig: num_proposals must be >= 0 and needs image_aux")
        if self.learned_keypoints < 0:
            raise ValueError(f"HeadConfig.learned_keypoints must be >= 0, got {self.learned_keypoints}")

    @property
    def num_newborn(self) -> int:
        """Newborn detection queries per frame: the grid queries and the heatmap proposals."""
        return self.num_queries + self.num_proposals


@dataclass(frozen=True)
class TrackerConfig:
    """Query tracker (MOTR-style) and its inference thresholds.

    Attributes:
        memory_bank_size: past states kept per track query for temporal attention.
        birth_score: a detection query becomes a track at score >= this (inference).
        miss_score: a track scoring below this is missed this frame (inference).
        max_misses: a track missed this many consecutive frames is killed (inference).
        max_tracks: at most this many track queries are carried (oldest tracks first).
        birth_suppress_m: a newborn is not born within this distance [m] of a same-class track
            that is alive this frame or of a higher-scoring newborn (0: off). Training supervises a
            newborn query on a tracked agent as empty, but an hour on a CPU does not learn that well:
            without the rule 30% of the reported boxes had another within 2 m.
        displacement_weight: how a track's velocity (which moves its reference point to the next
            frame) is estimated. A newborn has only its regressed velocity, which one image barely
            determines (the cpu-small model regressed ~0.2 m/s for vehicles driving 8 m/s, and its
            tracks fell 4-6 m behind their agents within 3 frames). A track's own displacement
            between its last two boxes does determine it: its first displacement replaces the
            regressed velocity, later ones are blended in with this weight (exponential smoothing;
            0: the regressed velocity only, as MUTR3D).
        snap_radius_m: before the decoder refines a track query, its propagated reference point
            moves to the nearest heatmap proposal (HeadConfig.num_proposals) of its class within
            this ground-plane distance [m], when there is one whose peak reaches
            ``snap_min_peak`` (0: off). The image head finds where the agent went; the track query
            keeps its identity and memory. Without it a track whose velocity is off (one image
            barely gives velocity) samples the image where its agent was.
        snap_min_peak: the heatmap probability a proposal needs to take a track's reference point.
        miss_unsnapped: at inference, a track that found no proposal to snap to counts as missed
            this frame (not reported; killed after max_misses such frames) whatever its score: the
            image head sees nothing of its class near where it should be.
        birth_pass: where a frame's newborn tracks come from at inference. "joint" (the paper's):
            the detection queries decoded together with the track queries. "separate": the same
            frame's detection queries decoded a second time without track queries (as on a scene's
            first frame; the image features are shared), then the birth rules and
            ``birth_suppress_m`` against the live tracks; the joint pass still updates the tracks.
            Why: an hour on a CPU teaches the joint decoder's detection queries to stay silent once
            tracks exist (training clips are 3 frames, so a newborn after the first is rare), and the
            tracker then reported under half of the agents its own detector found alone. The
            separate pass does not see the tracks, so its candidates are suppressed near every live
            track, a missed one too.
        merge_radius_m: at inference, a track alive this frame within this distance [m] of an older
            same-class track alive this frame is killed, the older keeps the agent (0: off). Two
            track queries on one agent do not suppress each other reliably (each was trained alone on
            its agent); with birth_pass "separate" 62% of the reported boxes had another within 3 m.
        rule_score: the score the birth / miss rules read at inference. "class": the highest class
            probability. "detection": the score of the reported box (``FrameOutput.detection_scores``,
            sqrt(class x predicted quality) with HeadConfig.quality_branch, the class score without).
            A track query keeps a high class score where its agent is gone (in training a carried
            query almost always holds one); its predicted quality drops there.
        reid_radius_m: at inference, a newborn within this distance [m] of a same-class track missed
            this frame takes over that track's id, and the missed track is killed (nearest first,
            newborns in score order, each track once; 0: off). Without it an agent whose track
            missed a frame and whose box came back further than ``birth_suppress_m`` away got a new
            id (with birth_pass "separate", vehicle ID switches on val went from 7 to 74).
        motion_frames: box centres (global frame) each track keeps, one per frame, from which its
            motion is measured: the displacement from the oldest of them to its current centre
            (``QueryTracker.motion``; 4 at 2 Hz = 2 s, the traditional predictor's past).
        motion_min_speed_mps: a track has moved when that displacement exceeds this speed [m/s]
            times the time it took (below it, box jitter outweighs the motion).
        reported_velocity: the velocity of a reported track's box at inference. "regressed": the
            decoder's (DETR3D's; one image barely gives it: the cpu-small detector's median speed on
            moving vehicles was 0.01 m/s, theirs 8.3). "motion": where the track has moved, its
            displacement divided by the time it took; the regressed one elsewhere and for newborns.
    """

    memory_bank_size: int = 4
    birth_score: float = 0.4
    miss_score: float = 0.35
    max_misses: int = 5
    max_tracks: int = 300
    birth_suppress_m: float = 1.5
    displacement_weight: float = 0.0
    snap_radius_m: float = 0.0
    snap_min_peak: float = 0.1
    miss_unsnapped: bool = False
    birth_pass: str = "joint"
    merge_radius_m: float = 0.0
    rule_score: str = "class"
    reid_radius_m: float = 0.0
    motion_frames: int = 4
    motion_min_speed_mps: float = 0.5
    reported_velocity: str = "regressed"

    def __post_init__(self):
        if self.motion_frames < 1:
            raise ValueError(f"TrackerConfig.motion_frames must be >= 1, got {self.motion_frames}")
        if not self.motion_min_speed_mps >= 0:
            raise ValueError(f"TrackerConfig.motion_min_speed_mps must be >= 0, got {self.motion_min_speed_mps}")
        if self.reported_velocity not in ("regressed", "motion"):
            raise ValueError(f"TrackerConfig.reported_velocity must be 'regressed' or 'motion', "
                             f"got {self.reported_velocity!r}")
        if self.rule_score not in ("class", "detection"):
            raise ValueError(f"TrackerConfig.rule_score must be 'class' or 'detection', got {self.rule_score!r}")
        if self.birth_pass not in ("joint", "separate"):
            raise ValueError(f"TrackerConfig.birth_pass must be 'joint' or 'separate', got {self.birth_pass!r}")
        if self.miss_unsnapped and not self.snap_radius_m > 0:
            raise ValueError("TrackerConfig.miss_unsnapped needs snap_radius_m > 0 (otherwise no track ever snaps)")
        if self.snap_radius_m < 0 or not 0.0 <= self.snap_min_peak <= 1.0:
            raise ValueError(f"TrackerConfig: need snap_radius_m >= 0 and 0 <= snap_min_peak <= 1, "
                             f"got {self.snap_radius_m}, {self.snap_min_peak}")
        if not 0.0 <= self.displacement_weight <= 1.0:
            raise ValueError(f"TrackerConfig.displacement_weight must be in [0, 1], got {self.displacement_weight}")
        for name in ("birth_suppress_m", "merge_radius_m", "reid_radius_m"):
            if getattr(self, name) < 0:
                raise ValueError(f"TrackerConfig.{name} must be >= 0, got {getattr(self, name)}")
        if not 0.0 <= self.miss_score <= self.birth_score <= 1.0:
            raise ValueError(f"TrackerConfig: need 0 <= miss_score <= birth_score <= 1, got {self.miss_score}, {self.birth_score}")
        if self.memory_bank_size < 1 or self.max_misses < 1 or self.max_tracks < 1:
            raise ValueError("TrackerConfig: memory_bank_size, max_misses, max_tracks must be >= 1")


@dataclass(frozen=True)
class MapConfig:
    """VectorNet map encoder and agent-map cross attention.

    Attributes:
        enabled: encode the HD map (off: agents attend to nothing, the "no map" ablation).
        vector_features: F, features per map vector as vip3d/data/maps.py writes them.
        hidden_dim: width of vector / polyline features (the prediction width).
        subgraph_layers: per-polyline MLP + max-pool layers.
        global_layers: self-attention layers among polylines.
        num_heads: attention heads (global graph and agent-map attention).
    """

    enabled: bool = True
    vector_features: int = 8  # len(vip3d.data.maps.MAP_FEATURES)
    hidden_dim: int = 128
    subgraph_layers: int = 3
    global_layers: int = 1
    num_heads: int = 4

    def __post_init__(self):
        if self.hidden_dim % self.num_heads or self.subgraph_layers < 1:
            raise ValueError("MapConfig: hidden_dim must divide by num_heads, subgraph_layers >= 1")


@dataclass(frozen=True)
class PredictionConfig:
    """Trajectory prediction from the tracked agent queries.

    Attributes:
        decoder: which TrajectoryDecoder build_model wires in.
        frame: allocentric (default) or egocentric prediction coordinates.
        hidden_dim: prediction width (the paper's 128).
        num_modes: K trajectories per agent.
        future_steps: T, future positions (12 at 2 Hz = 6 s).
        detach_pose: use the detected centre / yaw as the allocentric frame without gradient, so
            the trajectory loss trains the queries' features, not the box regression.
        frame_heading: the x axis of a track's allocentric frame. "box": its box's yaw (the
            paper's detected pose). "motion": the direction of its motion, from the oldest of its
            last ``TrackerConfig.motion_frames`` box centres to the current one, where it moved
            faster than ``TrackerConfig.motion_min_speed_mps`` (its box yaw elsewhere and for
            newborns, which have no past); always without gradient. Why: the cpu-small detector's
            vehicle boxes face the wrong way on 14% of its tracks and its pedestrian yaw is near
            random, while a track's displacement over 2 s is not; the same rule for the traditional
            pipelines' GT-trained predictor (``vip3d predict --frame-heading motion``) took their
            pedestrian EPA from 0.136 to 0.196. Off in the presets: for ViP3D's own head, trained in
            its own yaw's frames, it measured no gain (results/README.md: at inference EPA 0.098 ->
            0.091; 273 more training steps in either frame 0.070 / 0.073).
        motion_input_frames: 0 (the paper, and the presets), or how many of a track's last box
            centres (``TrackerConfig.motion_frames`` at most) its agent feature also receives before
            the map attention and the decoder, as offsets from its current centre in its allocentric
            frame through a small MLP whose output layer starts at zero (``ViP3D.motion_embed``; a
            checkpoint without it starts out predicting the same). Why: a predictor on ViP3D's own
            tracks that reads their past centres beat ViP3D's head on the same boxes (EPA 0.207
            against 0.125, results/README.md, Table 2), and its detector's regressed velocity is
            near 0 (its median speed 0.01 m/s against the ground truth's 8 m/s): the query alone
            carries little of how the agent moved. Training clips of 3 frames give a track at most 2.
    """

    decoder: DecoderKind = DecoderKind.REGRESSION
    frame: PredictionFrame = PredictionFrame.ALLOCENTRIC
    hidden_dim: int = 128
    num_modes: int = 6
    future_steps: int = 12
    detach_pose: bool = True
    frame_heading: str = "box"
    motion_input_frames: int = 0

    def __post_init__(self):
        if self.num_modes < 1 or self.future_steps < 1:
            raise ValueError("PredictionConfig: num_modes and future_steps must be >= 1")
        if self.motion_input_frames < 0:
            raise ValueError(f"PredictionConfig.motion_input_frames must be >= 0, got {self.motion_input_frames}")
        if self.frame_heading not in FRAME_HEADINGS:
            raise ValueError(f"PredictionConfig.frame_heading must be one of {', '.join(FRAME_HEADINGS)}, "
                             f"got {self.frame_heading!r}")


@dataclass(frozen=True)
class ModelConfig:
    """The whole ViP3D model, one nested config per part.

    Attributes:
        image_precision: number format of the image convolutions (model/precision.py).
    """

    backbone: BackboneConfig = field(default_factory=BackboneConfig)
    head: HeadConfig = field(default_factory=HeadConfig)
    tracker: TrackerConfig = field(default_factory=TrackerConfig)
    map: MapConfig = field(default_factory=MapConfig)
    prediction: PredictionConfig = field(default_factory=PredictionConfig)
    image_precision: ImagePrecision = ImagePrecision.FLOAT32

    def __post_init__(self):
        if self.tracker.snap_radius_m > 0 and not self.head.num_proposals:
            raise ValueError("ModelConfig: tracker.snap_radius_m snaps tracks to heatmap proposals and needs "
                             "head.num_proposals > 0")
        if self.map.hidden_dim != self.prediction.hidden_dim:
            raise ValueError(f"ModelConfig: map.hidden_dim {self.map.hidden_dim} != prediction.hidden_dim {self.prediction.hidden_dim}")
        if self.prediction.motion_input_frames > self.tracker.motion_frames:
            raise ValueError(f"ModelConfig: prediction.motion_input_frames {self.prediction.motion_input_frames} > "
                             f"tracker.motion_frames {self.tracker.motion_frames} (the centres a track keeps)")


@dataclass(frozen=True)
class LossConfig:
    """Loss weights (the criterion's weight table) and loss shapes.

    Attributes:
        cls: weight of the focal classification loss.
        box: weight of the L1 box loss.
        traj: weight of the trajectory regression (min-of-K) loss.
        traj_mode: weight of the mode classification loss.
        box_component_weights: per box-code entry (x, y, z, log w, log l, log h, sin, cos, vx, vy).
        focal_alpha / focal_gamma: sigmoid focal loss parameters.
        aux_layers: also supervise every intermediate decoder layer (DETR's auxiliary losses).
        match_cls / match_box: weights of the matching cost terms.
        image_heat / image_depth / image_offset: weights of the image auxiliary head's heatmap,
            depth and sub-cell offset terms (used when model.head.image_aux).
        quality: weight of the quality branch's binary cross-entropy (used when model.head.quality_branch).
        quality_scale_m: a matched query's quality target is exp(-d / this), d its box centre's
            ground-plane distance to its agent [m] (1 m: 0.61 at 0.5 m, 0.14 at 2 m).
        cue: weight of the cue head's class-weighted cross-entropy (used when model.head.cue_head).
    """

    cls: float = 2.0
    box: float = 0.25
    traj: float = 0.5
    traj_mode: float = 0.5
    box_component_weights: tuple[float, ...] = (1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 0.2, 0.2)
    focal_alpha: float = 0.25
    focal_gamma: float = 2.0
    aux_layers: bool = True
    match_cls: float = 2.0
    match_box: float = 0.25
    image_heat: float = 1.0
    image_depth: float = 1.0
    image_offset: float = 1.0
    quality: float = 1.0
    quality_scale_m: float = 1.0
    cue: float = 1.0

    def __post_init__(self):
        if not self.quality_scale_m > 0:
            raise ValueError(f"LossConfig.quality_scale_m must be > 0 m, got {self.quality_scale_m}")
        if len(self.box_component_weights) != 10:
            raise ValueError("LossConfig.box_component_weights needs 10 entries (x y z logw logl logh sin cos vx vy)")


@dataclass(frozen=True)
class TrainConfig:
    """Optimisation and bookkeeping of `vip3d train`.

    Attributes:
        batch_size: clips per step; under torchrun the global batch, split over the processes.
        lr: peak AdamW learning rate of that batch, not scaled with the processes (4e-4 beat 1e-4
            in the CPU probe).
        weight_decay: AdamW decoupled weight decay.
        warmup_steps: linear warm-up from 0 to lr.
        max_steps: total steps; the cosine decays to min_lr_ratio * lr at this step.
        min_lr_ratio: final learning rate as a fraction of lr.
        grad_clip_norm: global gradient-norm clip.
        checkpoint_every: steps between checkpoints (plus one at the end).
        val_every: steps between validation losses (0: never).
        val_clips: clips of the val split used for the validation loss (the first ones, fixed).
        num_workers: DataLoader worker processes (0 loads in the training process).
        history_frames: keyframes run before each training clip without gradient or loss, only to
            carry track queries into it: the clip's frames then supervise track queries up to
            ``history_frames + clip_len - 1`` frames old, not 2 (0: the paper's 3-frame clips).
            Measured on cpu-small with 3: detection collapsed (vehicle AP at 2 m 0.000 after the hour):
            no supervised frame is then a clip's first, so the newborn queries are almost never
            matched (the agents are held by tracks from the history) and learn not to fire.
        track_erase: probability that a query holding an agent is dropped before the next frame of
            a training clip (MOTR's track query erasing), so that the agent is supervised there as a
            newborn of a detection query while other tracks are alive. Without it a clip's later
            frames almost never hold a newborn, and the detection queries learn to stay silent
            whenever tracks exist: of the vehicles within 30 m that the cpu-small model (hour, val)
            detected at >= 0.4 with no tracks carried, its tracker reported 36%; at 79% of the
            others its detection queries scored < 0.2 with no track within 5 m.
        track_insert: for each query holding an agent, the probability that the nearest detection
            query holding none is carried too, as a false-positive track the next frame supervises
            as empty (MOTR's false-positive track insertion; MOTR uses 0.3). Without it a carried
            query always holds an agent in training, and the track queries learn to keep a high
            score whatever they see: of the cpu-small model's (hour, train split) reported vehicle
            tracks 10+ keyframes old, 16% were more than 5 m from any vehicle (the Kalman filter's
            on the same detector: 2%).
        loss: loss weights.
        stage: what is trained (``perception_stage`` makes a config a single-frame detector's).
    """

    batch_size: int = 1
    lr: float = 4e-4
    weight_decay: float = 1e-2
    warmup_steps: int = 200
    max_steps: int = 20000
    min_lr_ratio: float = 0.05
    grad_clip_norm: float = 10.0
    checkpoint_every: int = 200
    val_every: int = 500
    val_clips: int = 8
    num_workers: int = 0
    history_frames: int = 0
    track_erase: float = 0.0
    track_insert: float = 0.0
    loss: LossConfig = field(default_factory=LossConfig)
    stage: Stage = Stage.FULL

    def __post_init__(self):
        if self.stage is Stage.PERCEPTION and (self.history_frames or self.track_erase or self.track_insert):
            raise ValueError("TrainConfig: the perception stage trains a single-frame detector: "
                             "history_frames, track_erase and track_insert must be 0")
        if self.history_frames < 0:
            raise ValueError(f"TrainConfig.history_frames must be >= 0, got {self.history_frames}")
        if not 0 <= self.track_erase < 1:
            raise ValueError(f"TrainConfig.track_erase must be in [0, 1), got {self.track_erase}")
        if not 0 <= self.track_insert <= 1:
            raise ValueError(f"TrainConfig.track_insert must be in [0, 1], got {self.track_insert}")
        if self.batch_size < 1 or self.max_steps < 1 or self.checkpoint_every < 1:
            raise ValueError("TrainConfig: batch_size, max_steps and checkpoint_every must be >= 1")
        if self.lr <= 0 or self.warmup_steps < 0 or not 0 <= self.min_lr_ratio <= 1:
            raise ValueError("TrainConfig: lr > 0, warmup_steps >= 0, 0 <= min_lr_ratio <= 1")


@dataclass(frozen=True)
class ViP3DConfig:
    """A complete run: model, data and training."""

    name: str
    model: ModelConfig
    data: DataConfig
    train: TrainConfig

    def __post_init__(self):
        if self.model.prediction.future_steps != self.data.future_steps:
            raise ValueError(f"prediction.future_steps {self.model.prediction.future_steps} != data.future_steps {self.data.future_steps}")
        if self.model.head.num_classes != len(self.data.classes):
            raise ValueError(f"head.num_classes {self.model.head.num_classes} != len(data.classes) {len(self.data.classes)}")
        if self.train.stage is Stage.PERCEPTION and self.data.clip_len != 1:
            raise ValueError(f"the perception stage trains on single frames: data.clip_len must be 1, "
                             f"got {self.data.clip_len}")
        h, w = self.data.image_hw
        stride = 4 * 2 ** self.model.backbone.out_stages[-1]
        if h < stride or w < stride:
            raise ValueError(f"data.image_hw {self.data.image_hw} is smaller than the coarsest backbone stride {stride}")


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
        # stage 0 (stride 4) feeds the FPN too: the image head's finest map is 50x28, not 25x14 (at 1500
        # detection-only steps, with the wider depth targets: vehicle / pedestrian AP at 2 m 0.163 / 0.198;
        # the same head at stride 8 without them 0.110 / 0.188; see model/image_aux.py)
        backbone=BackboneConfig(layers=(1, 1, 1, 1), widths=(32, 64, 128, 256), stem_channels=32, out_stages=(0, 1, 2, 3)),
        # the quality branch and snapping, measured in the hour on the small dataset (val): vehicle /
        # pedestrian AP at 2 m 0.364 / 0.439 (0.332 / 0.395 when the same model's boxes are ranked by
        # the class score alone); ViP3D's own tracks EPA +0.046 (-0.068 without miss_unsnapped, -0.258
        # with snapping off; on the train split +0.057 against -0.013 without miss_unsnapped)
        # circle NMS at 2 m, chosen on the train split (the hour's model: vehicle / pedestrian AP at 2 m
        # 0.405 / 0.434 without, 0.432 / 0.457 at 1 m, 0.438 / 0.461 at 1.5 m, 0.438 / 0.464 at 2 m,
        # 0.434 / 0.460 at 2.5 m); on val 0.364 / 0.439 -> 0.390 / 0.447
        head=HeadConfig(hidden_dim=128, num_layers=3, num_heads=8, ffn_dim=256, num_queries=100, num_proposals=32,
                        quality_branch=True, nms_radius_m=2.0),
        # births from the separate detector pass, the rules on the reported box's score, duplicate
        # tracks merged; chosen on the train split (the hour's model with track erasing, EPA mean):
        # the joint pass on class scores +0.096; separate, class scores, birth 0.6 / miss 0.35 +0.109
        # (0.4: -0.36, 62% of the boxes had another within 3 m before merge_radius_m); joint on
        # detection scores +0.139; separate on detection scores, birth / miss 0.4 / 0.3 +0.158,
        # 0.45 / 0.35 +0.170, 0.5 / 0.4 +0.168, 0.6 / 0.5 +0.112 (the Kalman filter: +0.161)
        tracker=TrackerConfig(max_tracks=100, snap_radius_m=5.0, miss_unsnapped=True, birth_pass="separate",
                              rule_score="detection", birth_score=0.45, miss_score=0.35, birth_suppress_m=2.5,
                              merge_radius_m=2.5),
        map=MapConfig(hidden_dim=64, subgraph_layers=3, num_heads=4),
        prediction=PredictionConfig(hidden_dim=64, num_modes=6),
        image_precision=ImagePrecision.AUTO,
    ),
    # flips with left/right cameras swapped (DESIGN lessons); the band of rows 0.3-0.8 around the horizon
    # at 400x112: twice the pixels per agent of 200x112 for twice the pixels. With bfloat16 convolutions
    # (AUTO) that costs ~0.85 s per step (2 threads, here): vehicle / pedestrian AP at 2 m 0.343 / 0.380
    # after the hour, against 0.294 / 0.338 at 200x112 in float32 (5456 steps of 0.64 s) and 0.291 / 0.361
    # for this band in float32 (2700 steps of 1.18 s)
    data=replace(CPU_SMALL_DATA, augment=True, image_hw=(112, 400), crop_rows=(0.3, 0.8)),
    # 4200 steps is about an hour at ~0.85 s per step, so the cosine ends with the hour. Track erasing
    # 0.2, measured in the hour (3500 steps: the machine ran 1.0 s per step that day): ViP3D's EPA
    # +0.046 -> +0.071 on val, +0.057 -> +0.096 on the train split (pedestrians +0.123 -> +0.174)
    train=TrainConfig(warmup_steps=200, max_steps=4200, checkpoint_every=200, val_every=500, val_clips=8,
                      track_erase=0.2),
)

PAPER = ViP3DConfig(
    name="paper",
    model=ModelConfig(
        backbone=BackboneConfig(block=BlockType.BOTTLENECK, layers=(3, 4, 6, 3), widths=(64, 128, 256, 512),
                                stem_channels=64, norm=NormType.BATCH, out_stages=(1, 2, 3)),
        head=HeadConfig(hidden_dim=256, num_layers=6, num_heads=8, ffn_dim=512, num_queries=300),
        tracker=TrackerConfig(max_tracks=300),
        map=MapConfig(hidden_dim=128, subgraph_layers=3, num_heads=8),
        prediction=PredictionConfig(hidden_dim=128, num_modes=6),
    ),
    data=PAPER_DATA,
    train=TrainConfig(batch_size=8, lr=2e-4, warmup_steps=500, max_steps=80000, checkpoint_every=1000, val_every=2000),
)

PRESETS: dict[str, ViP3DConfig] = {c.name: c for c in (CPU_TINY, CPU_SMALL, PAPER)}


def perception_stage(cfg: ViP3DConfig) -> ViP3DConfig:
    """``cfg`` as a single-frame detector's run (``vip3d train --stage perception``): clips of one
    keyframe, as many frames per step as a clip of ``cfg`` holds, no tracking augmentations; the
    model is ``cfg``'s (its tracker, map encoder and decoder stay untrained)."""
    if cfg.train.stage is Stage.PERCEPTION:
        return cfg
    frames = cfg.train.batch_size * cfg.data.clip_len
    return replace(cfg, data=replace(cfg.data, clip_len=1),
                   train=replace(cfg.train, stage=Stage.PERCEPTION, batch_size=frames, history_frames=0,
                                 track_erase=0.0, track_insert=0.0))


def get_preset(name: str) -> ViP3DConfig:
    """The preset called ``name`` (cpu-tiny, cpu-small, paper)."""
    if name not in PRESETS:
        raise UserError(f"unknown preset '{name}'; choose one of {', '.join(PRESETS)}")
    return PRESETS[name]


def load_config(path: str | Path, base: ViP3DConfig) -> ViP3DConfig:
    """``base`` overridden by the JSON (.json) or TOML (.toml) file at ``path``."""
    path = Path(path)
    try:
        text = path.read_bytes()
        overrides = tomllib.loads(text.decode()) if path.suffix == ".toml" else json.loads(text)
    except FileNotFoundError:
        raise UserError(f"{path}: config file not found") from None
    except IsADirectoryError:
        raise UserError(f"{path}: is a folder; give a .json or .toml config file") from None
    except OSError as err:
        raise UserError(f"{path}: cannot read the config file ({err.strerror})") from None
    except (json.JSONDecodeError, tomllib.TOMLDecodeError, UnicodeDecodeError) as err:
        raise UserError(f"{path}: not valid {'TOML' if path.suffix == '.toml' else 'JSON'}: {err}") from None
    if not isinstance(overrides, dict):
        raise UserError(f"{path}: the top level must be a table/object")
    try:
        return override(base, overrides)
    except (KeyError, TypeError, ValueError) as err:
        raise UserError(f"{path}: {err.args[0] if err.args else err}") from None


def override(cfg, values: dict, prefix: str = ""):
    """A copy of dataclass ``cfg`` with ``values`` (nested dicts) applied; unknown keys raise KeyError."""
    hints = typing.get_type_hints(type(cfg))
    names = {f.name for f in fields(cfg)}
    changes = {}
    for key, value in values.items():
        path = f"{prefix}{key}"
        if key not in names:
            raise KeyError(f"unknown config key '{path}'")
        current = getattr(cfg, key)
        if is_dataclass(current):
            if not isinstance(value, dict):
                raise TypeError(f"config key '{path}' must be a table/object")
            changes[key] = override(current, value, prefix=f"{path}.")
        else:
            changes[key] = _coerce(value, hints[key], path)
    try:
        return replace(cfg, **changes)
    except ValueError as err:
        raise ValueError(f"{prefix or 'config'}: {err}") from None


def _coerce(value, hint, path: str):
    """``value`` (from JSON/TOML) converted to the field type ``hint`` (enums, tuples, numbers)."""
    origin = typing.get_origin(hint)
    if isinstance(hint, type) and issubclass(hint, enum.Enum):
        try:
            return hint(value)
        except ValueError:
            raise ValueError(f"config key '{path}': '{value}' is not one of {[m.value for m in hint]}") from None
    if origin is tuple:
        if not isinstance(value, list | tuple):
            raise TypeError(f"config key '{path}' must be a list")
        args = typing.get_args(hint)
        item = args[0] if args else object
        return tuple(_coerce(v, item, path) for v in value)
    if hint is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise TypeError(f"config key '{path}' must be a number, got {value!r}")
        if not math.isfinite(value):  # JSON's NaN / Infinity, TOML's nan / inf: no field means them
            raise ValueError(f"config key '{path}' must be a finite number, got {value!r}")
        return float(value)
    if hint in (int, bool, str) and type(value) is not hint:
        raise TypeError(f"config key '{path}' must be {hint.__name__}, got {value!r}")
    return value


def to_dict(cfg) -> dict:
    """A JSON-ready nested dict of a config dataclass (enums by value, tuples as lists)."""
    out = {}
    for f in fields(cfg):
        v = getattr(cfg, f.name)
        if is_dataclass(v):
            out[f.name] = to_dict(v)
        elif isinstance(v, enum.Enum):
            out[f.name] = v.value
        elif isinstance(v, tuple):
            out[f.name] = list(v)
        else:
            out[f.name] = v
    return out


def _defaults(name: str) -> ViP3DConfig:
    """Every field at its dataclass default (what ``from_dict`` applies a dict on)."""
    return ViP3DConfig(name=name, model=ModelConfig(), data=DataConfig(), train=TrainConfig())


def changed_fields(cfg: ViP3DConfig) -> dict:
    """The nested dict of ``cfg``'s fields that differ from their dataclass defaults (and the name):
    ``from_dict(changed_fields(cfg)) == cfg``. Unlike ``to_dict`` it does not change when a field
    is added at its default (the old behaviour), so it identifies a configuration across versions
    (vip3d.experiments hashes it)."""
    def diff(full: dict, base: dict) -> dict:
        out = {}
        for key, value in full.items():
            if isinstance(value, dict):
                sub = diff(value, base[key])
                if sub:
                    out[key] = sub
            elif value != base[key]:
                out[key] = value
        return out
    return {"name": cfg.name, **diff(to_dict(cfg), to_dict(_defaults(cfg.name)))}


def from_dict(values: dict) -> ViP3DConfig:
    """The ViP3DConfig ``to_dict`` wrote (a checkpoint's), applied on the dataclass defaults.

    A field the dict lacks was added after it was written: it takes its dataclass default, which by
    this project's rule is the behaviour from before the field existed (new features default off),
    so an old checkpoint keeps running as it was trained and evaluated. Not the preset's value: a
    preset turns new features on (cpu-small's ``tracker.birth_pass`` "separate"), which would change
    an old checkpoint's results, or its architecture (``head.quality_branch``: weights it lacks).
    """
    return override(_defaults(str(values.get("name", ""))), values)
