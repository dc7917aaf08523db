"""The choices of ViP3DConfig's fields (vip3d/config.py re-exports them): a config file or ``--set``
gives the value string, ``vip3d.config_io`` turns it into the member or names the allowed values."""
from __future__ import annotations

import enum


class BlockType(enum.Enum):
    """Residual block of the backbone."""

    BASIC = "basic"  # two 3x3 convs (ResNet-18/34)
    BOTTLENECK = "bottleneck"  # 1x1-3x3-1x1, 4x expansion (ResNet-50)


class NormType(enum.Enum):
    """Normalisation in the backbone."""

    BATCH = "batch"
    GROUP = "group"  # batch-size independent: same in training and streaming inference


class DecoderKind(enum.Enum):
    """Trajectory decoder (vip3d/model/decoders/)."""

    REGRESSION = "regression"  # min-of-K regression (decoders/regression.py)
    GOAL = "goal"  # goal-based, TNT-style (decoders/goal.py)
    HEATMAP = "heatmap"  # heatmap, HOME-style (decoders/heatmap.py)


class ImagePrecision(enum.Enum):
    """Number format of the image convolutions (backbone, FPN, image-head trunk; model/precision.py)."""

    AUTO = "auto"  # bfloat16 on a CPU with bfloat16 matrix units (AMX / AVX512-BF16), else float32
    FLOAT32 = "float32"
    BFLOAT16 = "bfloat16"  # weights, optimiser and all geometry stay float32


class PredictionFrame(enum.Enum):
    """Coordinates the decoder predicts in (the paper's Table: allocentric is better)."""

    ALLOCENTRIC = "allocentric"  # agent's own frame (origin at its centre, x along its yaw)
    EGOCENTRIC = "egocentric"  # ego frame, offsets from the agent's centre


class MapFrame(enum.Enum):
    """Coordinates of the map polylines an agent query attends to (model/map_encoder.py)."""

    EGO = "ego"  # the frame's polylines in the ego frame, the agent's pose added to its query (as first built)
    AGENT = "agent"  # each agent's nearest polylines in its own frame (origin at its centre, x along its yaw)


class Stage(enum.Enum):
    """What `vip3d train` trains."""

    FULL = "full"  # ViP3D end to end: detection, tracking and trajectories over clips
    PERCEPTION = "perception"  # a single-frame detector: backbone, FPN, image head, DETR3D head (perception_stage)


class BirthPass(enum.Enum):
    """Where a frame's newborn tracks come from at inference (vip3d/track_rules.py)."""

    JOINT = "joint"  # the paper's: detection queries decoded together with the track queries
    SEPARATE = "separate"  # the detection queries decoded a second time without track queries


class RuleScore(enum.Enum):
    """The score the birth / miss rules read at inference."""

    CLASS = "class"  # the highest class probability
    DETECTION = "detection"  # the reported box's score (FrameOutput.detection_scores)


class ReportedVelocity(enum.Enum):
    """The velocity of a reported track's box at inference."""

    REGRESSED = "regressed"  # the decoder's
    MOTION = "motion"  # a moved track's displacement over its kept centres / time; else the decoder's


class FrameHeading(enum.Enum):
    """The x axis of a traditional pipeline's allocentric predictor frame (``vip3d predict --frame-heading``)."""

    BOX = "box"  # the box's yaw
    MOTION = "motion"  # the track's direction of motion over its past (box yaw where it did not move)


#: the FrameHeading values, as the predict / experiments options spell them
FRAME_HEADINGS = tuple(h.value for h in FrameHeading)
