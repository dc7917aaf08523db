"""Training ViP3D end to end: a loop you can read top to bottom, checkpoints you can resume exactly.

    summary = train(TrainRun(data_dir, cfg, out_dir, seed=0, resume=False))
    model, cfg = load_checkpoint(out_dir / "checkpoint.pt")   # vip3d.checkpoint

Determinism (what makes ``--resume`` give the losses of an uninterrupted run): the clip order of
epoch e is ``permutation(default_rng([seed, e]))``, flips are drawn from (seed, epoch, index) by
the dataset, the model has no dropout, and a checkpoint holds model, optimiser, scheduler, every RNG
state and the position (epoch, batch) in the data order (vip3d.checkpoint, which writes it
atomically: a crash never leaves half a checkpoint).

The run directory holds ``checkpoint.pt`` and ``metrics.jsonl`` (one JSON object per step, plus
``{"step", "val_loss", ...}`` rows for the validation loss).

Under ``torchrun --nproc-per-node N`` the same function trains data-parallel (vip3d/distributed.py):
``train.batch_size`` stays the global batch and ``train.lr`` its rate, each rank trains on its share
of every batch, the losses are normalised over the whole batch, and only rank 0 writes the
checkpoint, the metrics and the progress bar. The checkpoint holds every rank's RNG state; a resume
with another number of processes continues weights, optimiser, schedule and data order (the data
position counts global batches), with all ranks on rank 0's RNG state.
"""
from __future__ import annotations

import contextlib
import json
import math
import time
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import torch
from torch.utils.data import DataLoader
from tqdm import tqdm

from vip3d import distributed
from vip3d.checkpoint import (CHECKPOINT, RESUME_KEYS, checkpoint_config, load_model_state, read_checkpoint,
                              rng_state, save_checkpoint, set_rng_state)
from vip3d.config import Stage, ViP3DConfig
from vip3d.criterion import ViP3DCriterion, build_criterion
from vip3d.data.batch import ClipBatch
from vip3d.data.cues import balanced_weights, cue_class_counts
from vip3d.data.dataset import ClipDataset, collate_clips
from vip3d.errors import NonFiniteError, UserError, naming
from vip3d.feature_cache import check_frozen, freeze_backbone
from vip3d.files import write_text_atomic
from vip3d.model import ViP3D, build_model
from vip3d.output_paths import check_output_dir
from vip3d.weights import init_from_perception, is_perception_key, read_weights

METRICS = "metrics.jsonl"
INIT = "init.json"  # what a run started from (``TrainRun.init``): path, sha256, tensors loaded


@dataclass(frozen=True)
class TrainRun:
    """One invocation of training.

    Attributes:
        data_dir: nuScenes-layout dataset root.
        cfg: the run's configuration (a preset, possibly overridden by a file).
        out_dir: run directory (checkpoint.pt, metrics.jsonl).
        seed: seeds the initial weights, the data order and the flips.
        resume: continue from out_dir/checkpoint.pt (its config and seed win over ``cfg`` / ``seed``).
        max_steps: overrides train.max_steps (the schedule's length) of the config in use.
        max_minutes: stop (with a checkpoint) once the run has taken this much wall-clock time [min] in
            all: a resumed run counts the time up to its checkpoint (kept in it), so a run killed and
            resumed stops where an uninterrupted one would; None: no limit.
        device: torch device name.
        init: a perception checkpoint or weights file whose perception part (backbone, FPN, image
            head, DETR3D head) the new run starts from, architecture and weights (``with_perception_of``,
            vip3d/weights.py); None: random weights.
        init_lr_scale: with ``init``, the perception part trains at this multiple of ``train.lr``, the
            rest at ``train.lr`` (DETR3D puts 0.1 on its pretrained backbone; results/perception/
            README.md measures it); kept in the run's init.json, so a resume uses the same.
        progress: show the progress bar (rank 0 only).
        freeze_backbone: freeze the backbone and FPN of ``init``: they run without gradient every step
            (about 2x the steps per hour on cpu-small, results/speed/README.md) and stay as loaded. Kept
            in the run's init.json: a resumed run keeps its backbone frozen without the flag.
        feature_cache: freeze them too (``freeze_backbone`` implied) and read their features from this
            folder (vip3d/feature_cache.py), computed once per image set; None: no files.
    """

    data_dir: Path
    cfg: ViP3DConfig
    out_dir: Path
    seed: int = 0
    resume: bool = False
    max_steps: int | None = None
    max_minutes: float | None = None
    device: str = "cpu"
    init: Path | None = None
    init_lr_scale: float = 0.1
    progress: bool = True
    feature_cache: Path | None = None
    freeze_backbone: bool = False

    @property
    def frozen(self) -> bool:
        """Whether this invocation asks for a frozen backbone + FPN (the flag or a feature cache)."""
        return self.freeze_backbone or self.feature_cache is not None


def with_perception_of(cfg: ViP3DConfig, perception: ViP3DConfig) -> ViP3DConfig:
    """``cfg`` with the perception part of ``perception`` (a perception checkpoint's config): its
    backbone, DETR3D head, image precision and the images it learned on (size, rows kept), all but
    the cue head and the lamp target, which stay ``cfg``'s (a fine-tuned ViP3D drops them unless its
    own config asks for them), and the lamp window, ``cfg``'s where it asks for one (it starts from scratch where
    the weights have none: weights.FRESH_PERCEPTION_MODULES), else the weights'."""
    try:
        head = replace(perception.model.head, cue_head=cfg.model.head.cue_head, lamp_target=cfg.model.head.lamp_target,
                       lamp_window=cfg.model.head.lamp_window or perception.model.head.lamp_window)
        model = replace(cfg.model, backbone=perception.model.backbone, head=head,
                        image_precision=perception.model.image_precision)
        data = replace(cfg.data, image_hw=perception.data.image_hw, crop_rows=perception.data.crop_rows)
        return replace(cfg, model=model, data=data)
    except ValueError as err:
        raise UserError(f"the perception weights' backbone and head do not fit this config: {err}") from None


def learning_rate_factor(step: int, warmup_steps: int, max_steps: int, min_ratio: float) -> float:
    """Linear warm-up to 1 over ``warmup_steps``, then cosine decay to ``min_ratio`` at ``max_steps``."""
    if step < warmup_steps:
        return (step + 1) / warmup_steps
    progress = min(1.0, (step - warmup_steps) / max(1, max_steps - warmup_steps))
    return min_ratio + (1 - min_ratio) * 0.5 * (1 + math.cos(math.pi * progress))


def epoch_batches(num_clips: int, batch_size: int, seed: int, epoch: int) -> list[list[int]]:
    """The clip indices of every batch of epoch ``epoch``: a function of (seed, epoch) only."""
    order = np.random.default_rng([seed, epoch]).permutation(num_clips).tolist()
    full = len(order) // batch_size * batch_size or len(order)  # drop a ragged tail, unless it is all there is
    return [order[i:i + batch_size] for i in range(0, full, batch_size)]


def check_finite_inputs(clip: ClipBatch) -> None:
    """Raise NonFiniteError naming the field and sample of the first non-finite input."""
    for t, frame in enumerate(clip.frames):
        for name in ("images", "ego_to_image", "T_global_ego", "gt_boxes", "gt_future", "map_polylines"):
            value = getattr(frame, name)
            if not torch.isfinite(value).all():
                bad = torch.nonzero(~torch.isfinite(value.flatten(1)).all(dim=1))[0].item()
                raise NonFiniteError(f"non-finite input '{name}' in frame {t} of sample {frame.sample_token[bad]} "
                                     f"(scene {frame.scene_name[bad]})")


def metric_rows(path: Path) -> list[tuple[str, dict]]:
    """(line, row) of every row of a metrics file ([] when there is none). A half-written last line
    (a run killed while logging a step past its checkpoint) is dropped; a broken line before it is
    no kill's doing and raises UserError naming it."""
    if not path.exists():
        return []
    numbered = [(n, line) for n, line in enumerate(path.read_text(errors="replace").splitlines(), 1) if line.strip()]
    rows = []
    for i, (n, line) in enumerate(numbered):
        try:
            row = json.loads(line)
        except ValueError:
            row = None
        if not isinstance(row, dict) or not isinstance(row.get("step"), int):
            if i == len(numbered) - 1:
                break
            raise UserError(f"{path}: line {n} is not a metrics row (JSON with a 'step'): {line[:60]!r}; "
                            "delete that line to resume")
        rows.append((line, row))
    return rows


def truncate_metrics(path: Path, last_step: int) -> None:
    """Drop metric rows after ``last_step`` (steps a killed run logged past its last checkpoint) and
    a half-written last line."""
    if not path.exists():
        return
    rows = [line for line, row in metric_rows(path) if row["step"] <= last_step]
    write_text_atomic(path, "".join(r + "\n" for r in rows))


def last_logged_loss(path: Path) -> dict[str, float]:
    """The loss terms of the last row of a metrics file ({} when it has none)."""
    rows = metric_rows(path)
    if not rows:
        return {}
    meta = ("step", "epoch", "lr", "num_matched", "grad_norm", "data_s", "step_s")  # the rest of a row: the loss
    return {k: v for k, v in rows[-1][1].items() if k not in meta and not k.startswith("val_")}


@torch.no_grad()
def validation_loss(model: ViP3D, criterion: ViP3DCriterion, clips: list[ClipBatch], device: str,
                    predict: bool = True) -> dict[str, float]:
    """Mean loss terms over fixed validation clips (eval mode; no RNG is consumed)."""
    model.eval()
    sums: dict[str, float] = {}
    for clip in clips:
        loss = criterion(model, clip.to(device), predict=predict)
        for k, v in {"val_loss": float(loss.total.detach()), **{f"val_{n}": v for n, v in loss.terms.items()}}.items():
            sums[k] = sums.get(k, 0.0) + v
    model.train()
    return {k: v / len(clips) for k, v in sums.items()}


class _LossStep(torch.nn.Module):
    """The model and its loss as one forward, the call DistributedDataParallel wraps (its hooks see the
    parameters the loss used)."""

    def __init__(self, model: ViP3D):
        super().__init__()
        self.model = model

    def forward(self, criterion: ViP3DCriterion, clip: ClipBatch, erase: float, predict: bool):
        return criterion(self.model, clip, erase, predict)


@contextlib.contextmanager
def _closing(bar: tqdm):
    """Close the progress bar on any exit, so an error message starts on a line of its own."""
    try:
        yield bar
    finally:
        bar.close()


def train(run: TrainRun) -> dict:
    """Train until max_steps or max_minutes; returns a summary (steps, last loss, timings; ``elapsed_s``
    counts the runs before a resume, as far as their checkpoints say). Under torchrun: data-parallel
    over the processes (see the module docstring)."""
    ranks = distributed.setup(run.device)
    try:
        return _train(run, ranks)
    finally:
        distributed.teardown(ranks)


@dataclass
class _Parts:
    """What a run trains and with what: the model, its loss, optimiser and schedule, and the module a
    step calls (``_LossStep``, wrapped in DistributedDataParallel under torchrun)."""

    model: ViP3D
    criterion: ViP3DCriterion
    optimizer: torch.optim.Optimizer
    scheduler: torch.optim.lr_scheduler.LambdaLR
    step_module: torch.nn.Module | None = None
    frozen: bool = False  # backbone + FPN frozen (``freeze_backbone``), as asked or as the run started


@dataclass
class _Position:
    """Where a run is: steps done, and the epoch and batch of the next step in the data order."""

    step: int = 0
    epoch: int = 0
    batch: int = 0


def _train(run: TrainRun, ranks: distributed.Ranks) -> dict:
    """``train`` on this rank: the run's config, its data, its model and state, then the loop."""
    started = time.monotonic()
    out = Path(run.out_dir)
    ckpt_path, metrics_path = out / CHECKPOINT, out / METRICS
    cfg, seed, resume_payload = _run_config(run, ckpt_path)
    if resume_payload is not None:
        started -= resume_payload.get("elapsed_s", 0.0)  # a checkpoint from before the field: no time counted
    check_output_dir(out)
    distributed.barrier(ranks)  # every rank has checked the folder before rank 0 writes into it
    train_set, val_clips = _clips(run, cfg, seed, ranks)
    parts = _build(run, cfg, seed, train_set, ranks, fresh=resume_payload is None)
    if resume_payload is not None:
        pos = _restore(parts, resume_payload, ckpt_path, ranks)
        if ranks.is_main:
            truncate_metrics(metrics_path, pos.step)
    else:
        pos = _Position()
        rank_rng = distributed.gather_objects(rng_state(), ranks)
        if ranks.is_main:
            metrics_path.write_text("")
            save_checkpoint(ckpt_path, parts.model, parts.optimizer, parts.scheduler, cfg, 0, 0, 0, seed,
                            time.monotonic() - started, rank_rng)
    distributed.barrier(ranks)
    if parts.frozen:
        freeze_backbone(parts.model, run.feature_cache)
    parts.step_module = _step_module(parts.model, ranks, ranks.device)
    first_step = pos.step
    last = last_logged_loss(metrics_path) if resume_payload is not None else {}  # a finished run resumed: its own
    timing = _loop(run, ranks, cfg, seed, parts, train_set, val_clips, pos, ckpt_path, metrics_path, started, last)
    steps_here = max(1, pos.step - first_step)
    return {"step": pos.step, "last": timing["last"], "mean_step_s": timing["step_s"] / steps_here,
            "data_share": timing["data_s"] / max(timing["step_s"], 1e-9), "checkpoint": str(ckpt_path),
            "elapsed_s": time.monotonic() - started}  # with a resumed run's time before the resume


def _run_config(run: TrainRun, ckpt_path: Path) -> tuple[ViP3DConfig, int, dict | None]:
    """The config and seed this run trains with (a resumed run's own, from its checkpoint, whose
    payload is the third value; a new run's with ``--init``'s perception part) and its schedule's length."""
    cfg, seed, resume_payload = run.cfg, run.seed, None
    if run.resume and run.init is not None:
        raise UserError("--init starts a new run from perception weights; a resumed run already holds its "
                        "weights: drop --init")
    if run.frozen:
        check_frozen(run.feature_cache, pretrained=run.init is not None or run.resume)
    if run.resume:
        if not ckpt_path.is_file():
            raise UserError(f"{ckpt_path}: nothing to resume (no checkpoint); drop --resume to start a new run")
        resume_payload = read_checkpoint(ckpt_path, "cpu", RESUME_KEYS)
        cfg = checkpoint_config(resume_payload, ckpt_path)
        try:
            seed = int(resume_payload["seed"])
        except (TypeError, ValueError) as err:
            raise UserError(f"{ckpt_path}: not a vip3d checkpoint: its config does not load ({err})") from None
    elif ckpt_path.exists():
        raise UserError(f"{ckpt_path.parent} already holds a checkpoint; pass --resume to continue it or choose "
                        "another --out")
    if run.init is not None and resume_payload is None:
        cfg = with_perception_of(cfg, read_weights(run.init)[1])
    if run.max_steps is not None:
        cfg = replace(cfg, train=replace(cfg.train, max_steps=run.max_steps))
    return cfg, seed, resume_payload


def _clips(run: TrainRun, cfg: ViP3DConfig, seed: int, ranks: distributed.Ranks) -> tuple[ClipDataset, list]:
    """Training clips in a (seed, epoch)-determined order, and a few fixed validation clips (rank 0's)."""
    tc = cfg.train
    clip_data = cfg.data
    train_set = ClipDataset(run.data_dir, "train", clip_data, seed=seed)
    val_clips = []
    if tc.val_every > 0:
        try:
            val_set = ClipDataset(train_set.reader, "val", replace(clip_data, augment=False), seed=seed)
            val_clips = [val_set[i] for i in range(min(tc.val_clips, len(val_set)))]
        except UserError:
            val_clips = []  # no val split with full clips: no validation loss
    distributed.check_batch(tc.batch_size, len(train_set), ranks)
    if not ranks.is_main:
        val_clips = []  # rank 0 alone computes the validation loss
    return train_set, val_clips


def _build(run: TrainRun, cfg: ViP3DConfig, seed: int, train_set: ClipDataset, ranks: distributed.Ranks,
           fresh: bool) -> _Parts:
    """Model (seeded; a new run's from ``--init``'s perception weights), loss, optimiser, schedule."""
    tc = cfg.train
    torch.manual_seed(seed)
    model = build_model(cfg.model).to(ranks.device).train()
    out = Path(run.out_dir)
    lr_scale = 1.0  # a run from random weights, or from --init before the scale existed: one rate
    frozen = run.frozen
    new_keys: list[str] = []  # perception keys the weights lacked (their own initialisation): the full rate
    if run.init is not None and fresh:
        info = {**init_from_perception(model, run.init), "lr_scale": run.init_lr_scale,
                "frozen_backbone": run.frozen}
        lr_scale, frozen, new_keys = run.init_lr_scale, run.frozen, info["fresh"]
        if ranks.is_main:
            with naming(out / INIT):  # atomic: a resume reads its lr_scale
                write_text_atomic(out / INIT, json.dumps(info, indent=1) + "\n")
    elif not fresh and (out / INIT).is_file():
        lr_scale, started_frozen, new_keys = _init_record(out / INIT)
        if started_frozen is False and run.frozen:
            raise UserError(f"{out}: this run was started with its backbone and FPN training; a resumed run "
                            "keeps that: drop --freeze-backbone / --feature-cache, or start a new run with --init")
        frozen = run.frozen or bool(started_frozen)
    cue_weights = None
    if cfg.model.head.cue_head or cfg.model.head.lamp_target:  # balanced over the train split's agents (a lit indicator is rare)
        counts = cue_class_counts(train_set.reader, train_set.scene_names)
        cue_weights = [torch.tensor(balanced_weights(c), dtype=torch.float32) for c in counts]
    criterion = build_criterion(tc.loss, model, cue_weights)
    optimizer = torch.optim.AdamW(parameter_groups(model, lr_scale, tc.lr, new_keys), lr=tc.lr,
                                  weight_decay=tc.weight_decay)
    scheduler = torch.optim.lr_scheduler.LambdaLR(
        optimizer, lambda s: learning_rate_factor(s, tc.warmup_steps, tc.max_steps, tc.min_lr_ratio))
    return _Parts(model, criterion, optimizer, scheduler, frozen=frozen)


def parameter_groups(model: torch.nn.Module, lr_scale: float, lr: float, new_keys=()) -> list[dict]:
    """AdamW's groups: everything at ``lr`` (scale 1), or the rest at ``lr`` and the perception part
    (``weights.PERCEPTION_PREFIXES``) at ``lr_scale * lr`` but for ``new_keys``, perception modules
    the weights did not have (they start from scratch, as the rest); the schedule scales both alike."""
    if lr_scale == 1.0:
        return [{"params": list(model.parameters())}]
    named, new = list(model.named_parameters()), set(new_keys)
    pretrained = [is_perception_key(n) and n not in new for n, _ in named]
    return [{"params": [p for (_, p), pre in zip(named, pretrained) if not pre]},
            {"params": [p for (_, p), pre in zip(named, pretrained) if pre], "lr": lr_scale * lr}]


def _init_record(path: Path) -> tuple[float, bool | None, list[str]]:
    """What a run from --init was started with (its init.json): the perception part's learning-rate
    multiple, whether its backbone + FPN were frozen (None: a run from before the field), and the
    perception keys the weights lacked (``init_from_perception``'s "fresh"; none before the field)."""
    try:
        record = json.loads(path.read_text())
        scale = float(record.get("lr_scale", 1.0))
        frozen = record.get("frozen_backbone")
        new_keys = [str(k) for k in record.get("fresh", [])]
    except (OSError, ValueError, TypeError, AttributeError) as err:
        raise UserError(f"{path}: unreadable ({err}); it records what the run started from") from None
    if not (math.isfinite(scale) and scale > 0):
        raise UserError(f"{path}: lr_scale {scale} is not a positive number")
    if frozen is not None and not isinstance(frozen, bool):
        raise UserError(f"{path}: frozen_backbone {frozen!r} is not true or false")
    return scale, frozen, new_keys


def _restore(parts: _Parts, payload: dict, ckpt_path: Path, ranks: distributed.Ranks) -> _Position:
    """Weights, optimiser, schedule and RNG state of a resumed run; where it stopped."""
    load_model_state(parts.model, payload["model"], ckpt_path)
    try:
        parts.optimizer.load_state_dict(payload["optimizer"])
        parts.scheduler.load_state_dict(payload["scheduler"])
        rank_rng = payload.get("rank_rng", [payload["rng"]])
        # the same number of processes: each its own stream; another number: rank 0's for all
        set_rng_state(rank_rng[ranks.rank] if len(rank_rng) == ranks.world else payload["rng"])
    except (KeyError, TypeError, ValueError, RuntimeError) as err:
        raise UserError(f"{ckpt_path}: its optimiser, schedule or RNG state does not load ({err}); "
                        "start a new run in another --out") from None
    return _Position(payload["step"], payload["epoch"], payload["batch"])


def _step_module(model: ViP3D, ranks: distributed.Ranks, device: str) -> torch.nn.Module:
    """The module a step calls: several processes wrap it in DDP, which averages the gradients in the
    backward pass (the losses are normalised over the global batch, vip3d/distributed.py); a loss
    term a rank's clips lack leaves parameters unused."""
    step_module = _LossStep(model)
    if ranks.world > 1:
        step_module = torch.nn.parallel.DistributedDataParallel(
            step_module, device_ids=[torch.device(device)] if device.startswith("cuda") else None,
            find_unused_parameters=True)
    return step_module


def _loop(run: TrainRun, ranks: distributed.Ranks, cfg: ViP3DConfig, seed: int, parts: _Parts,
          train_set: ClipDataset, val_clips: list, pos: _Position, ckpt_path: Path, metrics_path: Path,
          started: float, last: dict) -> dict:
    """Steps until max_steps or max_minutes, epoch after epoch from ``pos`` (advanced in place); each
    step logged, checkpoints every checkpoint_every steps and at the end. Returns the last loss terms
    and the data and step seconds summed."""
    tc = cfg.train
    bar = tqdm(total=tc.max_steps, initial=pos.step, desc=f"train {cfg.name}", dynamic_ncols=True,
               disable=not (ranks.is_main and run.progress))
    timing = {"data_s": 0.0, "step_s": 0.0, "last": last}
    stopped_by_time = False
    log_file = metrics_path.open("a") if ranks.is_main else contextlib.nullcontext()
    with log_file as log, _closing(bar):
        while pos.step < tc.max_steps and not stopped_by_time:
            # items are (clip index, epoch): the epoch picks the clip's flip (ClipDataset)
            batches = [ranks.share([(i, pos.epoch) for i in b])
                       for b in epoch_batches(len(train_set), tc.batch_size, seed, pos.epoch)]
            # its own generator: a loader draws its base seed when iterated, and from torch's global RNG
            # that draw (one more after a resume) would shift the track-erasing draws of later steps
            loader = DataLoader(train_set, batch_sampler=batches[pos.batch:], collate_fn=collate_clips,
                                num_workers=tc.num_workers, generator=torch.Generator().manual_seed(seed))
            t_data = time.perf_counter()
            for clip in loader:
                row, timing["last"] = _step(clip, cfg, parts, ranks, pos, ckpt_path, t_data)
                timing["data_s"], timing["step_s"] = timing["data_s"] + row["data_s"], timing["step_s"] + row["step_s"]
                if val_clips and pos.step % tc.val_every == 0:
                    row.update(_validation_row(parts, val_clips, ranks.device, cfg, pos.step, ckpt_path))
                if ranks.is_main:
                    with naming(metrics_path):  # a full disk: a half line, which a resume drops
                        log.write(json.dumps(row) + "\n")
                        log.flush()
                bar.update(1)
                bar.set_postfix({k: f"{v:.3f}" for k, v in timing["last"].items()}, refresh=False)
                out_of_time = _checkpoint_if_due(run, ranks, cfg, seed, parts, pos, ckpt_path, started,
                                                 timing["last"], bar)
                if pos.step >= tc.max_steps or out_of_time:
                    stopped_by_time = out_of_time
                    break
                t_data = time.perf_counter()
            else:
                pos.epoch, pos.batch = pos.epoch + 1, 0
    return timing


def _step(clip: ClipBatch, cfg: ViP3DConfig, parts: _Parts, ranks: distributed.Ranks, pos: _Position,
          ckpt_path: Path, t_data: float) -> tuple[dict, dict[str, float]]:
    """One optimiser step on ``clip`` (``pos`` advanced); its metrics row and loss terms. A non-finite
    input, loss or gradient stops the run, naming the step; the last good checkpoint stays."""
    tc = cfg.train
    data_s = time.perf_counter() - t_data
    check_finite_inputs(clip)
    clip = clip.to(ranks.device)
    try:
        with distributed.global_batch(ranks):
            loss = parts.step_module(parts.criterion, clip, tc.track_erase,
                                     tc.stage is Stage.FULL)  # the perception stage trains a detector: no trajectories
    except NonFiniteError as err:  # the matcher's: the outputs went NaN before any loss term
        raise NonFiniteError(f"{err} at step {pos.step + 1} (samples {clip.frames[0].sample_token}): "
                             f"training diverged, lower train.lr; last good checkpoint {ckpt_path} "
                             "kept") from None
    if not torch.isfinite(loss.total):
        bad = [k for k, v in loss.terms.items() if not math.isfinite(v)] or ["total"]
        raise NonFiniteError(f"non-finite loss term '{bad[0]}' at step {pos.step + 1} "
                             f"(samples {clip.frames[0].sample_token}); last good checkpoint {ckpt_path} kept")
    parts.optimizer.zero_grad(set_to_none=True)
    loss.total.backward()
    grad_norm = torch.nn.utils.clip_grad_norm_(parts.model.parameters(), tc.grad_clip_norm)
    if not torch.isfinite(grad_norm):
        raise NonFiniteError(f"non-finite gradient at step {pos.step + 1}; last good checkpoint {ckpt_path} kept")
    lr = parts.optimizer.param_groups[0]["lr"]  # the rate this step used
    parts.optimizer.step()
    parts.scheduler.step()
    pos.step, pos.batch = pos.step + 1, pos.batch + 1
    step_s = time.perf_counter() - t_data
    # the global batch's terms: the mean of the ranks' (each normalised over the whole batch)
    terms = distributed.mean_over_ranks({"loss": float(loss.total.detach()), **loss.terms}, ranks)
    num_matched = int(distributed.sum_over_ranks(loss.num_matched, ranks))
    row = {"step": pos.step, "epoch": pos.epoch, "lr": lr, **terms,
           "num_matched": num_matched, "grad_norm": float(grad_norm), "data_s": data_s, "step_s": step_s}
    return row, terms


def _validation_row(parts: _Parts, val_clips: list, device: str, cfg: ViP3DConfig, step: int,
                    ckpt_path: Path) -> dict:
    """The validation loss terms after ``step``; a non-finite one stops the run."""
    try:
        return validation_loss(parts.model, parts.criterion, val_clips, device,
                               cfg.train.stage is Stage.FULL)
    except NonFiniteError as err:
        raise NonFiniteError(f"{err} in the validation loss after step {step}: training "
                             f"diverged, lower train.lr; last good checkpoint {ckpt_path} kept") from None


def _checkpoint_if_due(run: TrainRun, ranks: distributed.Ranks, cfg: ViP3DConfig, seed: int, parts: _Parts,
                       pos: _Position, ckpt_path: Path, started: float, last: dict, bar: tqdm) -> bool:
    """Write the checkpoint every checkpoint_every steps, at max_steps and when out of time (rank 0's
    clock decides for all); whether the run is out of time."""
    elapsed_s = time.monotonic() - started
    out_of_time = run.max_minutes is not None and elapsed_s > 60 * run.max_minutes
    if run.max_minutes is not None:
        out_of_time = distributed.any_rank(out_of_time and ranks.is_main, ranks)
    if pos.step % cfg.train.checkpoint_every == 0 or pos.step == cfg.train.max_steps or out_of_time:
        rank_rng = distributed.gather_objects(rng_state(), ranks)
        if ranks.is_main:
            save_checkpoint(ckpt_path, parts.model, parts.optimizer, parts.scheduler, cfg, pos.step, pos.epoch,
                            pos.batch, seed, elapsed_s, rank_rng)
            bar.write(f"step {pos.step}: " + " ".join(f"{k} {v:.4f}" for k, v in last.items()))
    return out_of_time
