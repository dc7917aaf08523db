"""Ground truth in the global frame, per sample token, for evaluation (no images, no padding)."""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from vip3d.data.nuscenes_reader import NuScenesReader
from vip3d.data.splits import split_scene_names

CUE_FIELDS = ("turn_signal", "indicator_lit", "brake", "head_yaw", "intent", "ambiguous")


@dataclass(frozen=True)
class GTAgent:
    """One vehicle or pedestrian at one sample, global frame.

    Attributes:
        translation: (3,) box centre [m]. size_wlh: (3,) [m]. rotation: (4,) (w, x, y, z).
        yaw: [rad] about +z. velocity: (2,) [m/s], NaN when unknown (``Annotation.velocity``).
        future_xy: (T, 2) centre at the next T keyframes [m]; future_valid: (T,) bool.
        cue: the simscenes_cues.json fields (CUE_FIELDS) of this annotation, None without them.
        intent: the simscenes_intents.json record of the instance, None without it.
    """

    sample_token: str
    annotation_token: str
    instance_token: str
    instance_index: int
    label: int
    category: str
    attributes: tuple[str, ...]
    translation: np.ndarray
    size_wlh: np.ndarray
    rotation: np.ndarray
    yaw: float
    velocity: np.ndarray
    future_xy: np.ndarray
    future_valid: np.ndarray
    cue: dict | None
    intent: dict | None

    @property
    def ambiguous(self) -> bool | None:
        """SimScenes: the intent is not yet readable from motion at this sample (None if unknown)."""
        return None if self.cue is None else bool(self.cue["ambiguous"])

    @property
    def cued(self) -> bool | None:
        """SimScenes: ambiguous from motion, and a cue of its intent shows at this sample (a turn
        signal switched on, lit or not at this instant; a pedestrian's head yaw). None if unknown.

        The cue records describe the simulated agent, so a dataset rendered with --hide-cues selects
        the same agents: there the cue is in the record, not in the images.
        """
        if self.cue is None:
            return None
        signal = (self.cue.get("turn_signal") or "off") != "off"
        return bool(self.cue["ambiguous"]) and (signal or self.cue.get("head_yaw") is not None)


class GroundTruth:
    """``gt.agents(sample_token)``: the labelled agents of a sample with their global futures."""

    def __init__(self, root: Path | str | NuScenesReader, future_steps: int = 12):
        self.reader = root if isinstance(root, NuScenesReader) else NuScenesReader(root)
        self.future_steps = future_steps
        self._cache: dict[str, list[GTAgent]] = {}

    @property
    def has_cues(self) -> bool:
        """Whether the dataset carries simscenes_cues.json."""
        return bool(self.reader.cues)

    def sample_tokens(self, split: str) -> list[str]:
        """Sample tokens of a split, scene by scene in time order (the streaming order)."""
        return [tok for name in split_scene_names(self.reader, split)
                for tok in self.reader.scene(name).sample_tokens]

    def scene_of(self, sample_token: str) -> str:
        """Scene name of a sample."""
        return self.reader.scenes[self.reader.position(sample_token)[0]].name

    def agents(self, sample_token: str) -> list[GTAgent]:
        """Vehicles and pedestrians annotated at ``sample_token`` (cached)."""
        if sample_token not in self._cache:
            out = []
            for ann in self.reader.annotations(sample_token):
                fut, ok = self.reader.trajectory(ann.token, self.future_steps, forward=True)
                cue = self.reader.cues.get(ann.token)
                out.append(GTAgent(
                    sample_token, ann.token, ann.instance_token, ann.instance_index, ann.label,
                    ann.category, ann.attributes, ann.translation, ann.size_wlh, ann.rotation,
                    ann.yaw, ann.velocity, fut, ok,
                    None if cue is None else {k: cue.get(k) for k in CUE_FIELDS},
                    self.reader.intents.get(ann.instance_token)))
            self._cache[sample_token] = out
        return self._cache[sample_token]
