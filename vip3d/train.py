"""Training ViP3D end to end: a loop you can read top to bottom, checkpoints you can resume exactly.

    summary = train(TrainRun(data_dir, cfg, out_dir, seed=0, resume=False))
    model, cfg = load_checkpoint(out_dir / "checkpoint.pt")

Determinism (what makes ``--resume`` give the losses of an uninterrupted run): the clip order of
epoch e is ``permutation(default_rng([seed, e]))``, flips are drawn from (seed, epoch, index) by
the dataset, the model has no dropout, and a checkpoint holds model, optimiser, scheduler, every RNG
state and the position (epoch, batch) in the data order. Checkpoints are written to a temporary
file and renamed over the old one, so a crash never leaves half a checkpoint.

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
import os
import random
import time
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import torch
from torch.utils.data import DataLoader
from tqdm import tqdm

from vip3d import distributed
from vip3d.config import Stage, ViP3DConfig, from_dict, to_dict
from vip3d.criterion import ViP3DCriterion, build_criterion
from vip3d.data.batch import ClipBatch
from vip3d.data.cues import balanced_weights, cue_class_counts
from vip3d.data.dataset import ClipDataset, collate_clips
from vip3d.errors import NonFiniteError, UserError, naming
from vip3d.feature_cache import check_feature_cache, freeze_with_cache
from vip3d.model import ViP3D, build_model
from vip3d.output_paths import check_output_dir
from vip3d.safe_load import safe_torch_load
from vip3d.weights import WEIGHTS_FORMAT, init_from_perception, read_weights

CHECKPOINT = "checkpoint.pt"
METRICS = "metrics.jsonl"
INIT = "init.json"  # what a run started from (``TrainRun.init``): path, sha256, tensors loaded
#: what ``save_checkpoint`` writes and ``--resume`` needs
RESUME_KEYS = ("model", "optimizer", "scheduler", "rng", "step", "epoch", "batch", "seed", "config")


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
        progress: show the progress bar (rank 0 only).
        feature_cache: freeze the backbone and FPN (of ``init`` or the resumed run) and read their
            features from this folder (vip3d/feature_cache.py); None: they train.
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
    progress: bool = True
    feature_cache: Path | None = None


def with_perception_of(cfg: ViP3DConfig, perception: ViP3DConfig) -> ViP3DConfig:
    """``cfg`` with the perception part of ``perception`` (a perception checkpoint's config): its
    backbone, DETR3D head, image precision and the images it learned on (size, rows kept), all but
    the cue head, which stays ``cfg``'s (a fine-tuned ViP3D drops a cue head unless its own config
    asks for one)."""
    head = replace(perception.model.head, cue_head=cfg.model.head.cue_head)
    model = replace(cfg.model, backbone=perception.model.backbone, head=head,
                    image_precision=perception.model.image_precision)
    data = replace(cfg.data, image_hw=perception.data.image_hw, crop_rows=perception.data.crop_rows)
    try:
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


def rng_state() -> dict:
    """Every RNG state a step could touch."""
    state = {"torch": torch.get_rng_state(), "numpy": np.random.get_state(), "python": random.getstate()}
    if torch.cuda.is_available():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def set_rng_state(state: dict) -> None:
    """Restore what ``rng_state`` saved."""
    torch.set_rng_state(state["torch"])
    np.random.set_state(state["numpy"])
    random.setstate(state["python"])
    if "cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])


def save_checkpoint(path: Path, model, optimizer, scheduler, cfg: ViP3DConfig, step: int, epoch: int,
                    batch: int, seed: int, elapsed_s: float = 0.0, rank_rng: list[dict] | None = None) -> None:
    """Write the checkpoint atomically (temporary file + os.replace); ``elapsed_s``: the run's wall-clock
    time so far, across resumes (what ``TrainRun.max_minutes`` limits); ``rank_rng``: every rank's
    ``rng_state()`` of a run under torchrun (rank 0's is also ``rng``)."""
    payload = {"format": 1, "model": model.state_dict(), "optimizer": optimizer.state_dict(),
               "scheduler": scheduler.state_dict(), "rng": rng_state(), "step": step, "epoch": epoch,
               "batch": batch, "seed": seed, "config": to_dict(cfg), "elapsed_s": elapsed_s}
    if rank_rng is not None and len(rank_rng) > 1:
        payload["rank_rng"] = rank_rng
    tmp = path.with_name(path.name + ".tmp")
    try:
        with naming(tmp):
            torch.save(payload, tmp)
            os.replace(tmp, path)
    except BaseException as err:
        tmp.unlink(missing_ok=True)  # a full disk: the old checkpoint stays, no half a new one beside it
        if isinstance(err, RuntimeError):  # torch's stream writer reports a failed write so, without errno
            raise UserError(f"cannot write the checkpoint {tmp} ({_first_line(err)}: is the disk full?); "
                            f"{path} is kept as it was: free some space and rerun with --resume") from None
        raise


def check_device(device: str) -> None:
    """Raise UserError unless ``device`` names a torch device that works here (before a checkpoint is
    read onto it, so that a wrong name is not blamed on the checkpoint)."""
    try:
        torch.device(device)
    except RuntimeError:
        raise UserError(f"unknown torch device '{device}'; use cpu or cuda (cuda:N for the N-th GPU)") from None
    try:
        torch.empty(0, device=device)
    except Exception as err:  # AssertionError without CUDA, RuntimeError for a missing GPU, ...
        raise UserError(f"device '{device}' is not available here ({_first_line(err)}); use cpu") from None


def _first_line(err: Exception) -> str:
    """The first sentence of an exception's message (torch's run on for lines)."""
    text = str(err).strip()
    return text.splitlines()[0].split(". ")[0].strip() if text else type(err).__name__


def read_checkpoint(path: Path, device: str = "cpu", required: tuple[str, ...] = ("config",)) -> dict:
    """The payload of a checkpoint or weights file, read onto ``device``; a file torch cannot read (cut
    short, random bytes) or one without the ``required`` entries raises UserError naming it, and
    one that asks to run code is refused unread (vip3d.safe_load)."""
    payload = safe_torch_load(path, map_location=device)
    if not isinstance(payload, dict):
        raise UserError(f"{path}: not a vip3d checkpoint: it holds a {type(payload).__name__}, not a checkpoint's dict")
    missing = [k for k in required if k not in payload]
    if missing:
        raise UserError(f"{path}: not a vip3d checkpoint: it lacks {', '.join(repr(k) for k in missing)}")
    return payload


def load_checkpoint(path: str | Path, device: str = "cpu") -> tuple[ViP3D, ViP3DConfig]:
    """The trained model (eval mode, on ``device``) and its configuration; a perception weights
    file (vip3d/weights.py) gives a model whose tracker, map encoder and decoder are untrained."""
    path = Path(path)
    if not path.is_file():
        raise UserError(f"{path}: checkpoint not found")
    check_device(device)
    payload = read_checkpoint(path, device)
    try:
        cfg = from_dict(payload["config"])
    except (KeyError, TypeError, ValueError, AttributeError) as err:
        raise UserError(f"{path}: not a vip3d checkpoint: its config does not load ({err})") from None
    if payload.get("format") == WEIGHTS_FORMAT:  # perception weights: the rest of the model stays untrained
        torch.manual_seed(0)
        model = build_model(cfg.model).to(device)
        init_from_perception(model, path)
        return model.eval(), cfg
    if "model" not in payload:
        raise UserError(f"{path}: not a vip3d checkpoint: it lacks 'model'")
    model = build_model(cfg.model).to(device)
    load_model_state(model, payload["model"], path)
    return model.eval(), cfg


def load_model_state(model: ViP3D, state: dict, path: Path) -> None:
    """``model.load_state_dict(state)``; weights that do not fit (missing, unexpected, reshaped) raise
    UserError naming the checkpoint ``path`` and the first mismatch."""
    try:
        model.load_state_dict(state)
    except (RuntimeError, TypeError, AttributeError) as err:
        first = str(err).splitlines()[1:2]
        raise UserError(f"{path}: its weights do not fit this version's model (the checkpoint is from an "
                        f"older or changed vip3d; train it again): {first[0].strip() if first else err}") from None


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
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text("".join(r + "\n" for r in rows))
    os.replace(tmp, path)


def last_logged_loss(path: Path) -> dict[str, float]:
    """The loss terms of the last row of a metrics file ({} when it has none)."""
    rows = metric_rows(path)
    if not rows:
        return {}
    meta = ("step", "epoch", "lr", "num_matched", "grad_norm", "data_s", "step_s")  # the rest of a row: the loss
    return {k: v for k, v in rows[-1][1].items() if k not in meta and not k.startswith("val_")}


@torch.no_grad()
def validation_loss(model: ViP3D, criterion: ViP3DCriterion, clips: list[ClipBatch], device: str,
                    history: int = 0, predict: bool = True) -> dict[str, float]:
    """Mean loss terms over fixed validation clips (eval mode; no RNG is consumed)."""
    model.eval()
    sums: dict[str, float] = {}
    for clip in clips:
        loss = criterion(model, clip.to(device), history, predict=predict)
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

    def forward(self, criterion: ViP3DCriterion, clip: ClipBatch, history: int, erase: float, insert: float,
                predict: bool):
        return criterion(self.model, clip, history, erase, insert, predict)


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


def _train(run: TrainRun, ranks: distributed.Ranks) -> dict:
    """``train`` on this rank."""
    started = time.monotonic()
    device = ranks.device
    out = Path(run.out_dir)
    ckpt_path, metrics_path = out / CHECKPOINT, out / METRICS
    cfg, seed = run.cfg, run.seed
    resume_payload = None
    if run.resume and run.init is not None:
        raise UserError("--init starts a new run from perception weights; a resumed run already holds its "
                        "weights: drop --init")
    if run.feature_cache is not None:
        check_feature_cache(run.feature_cache, pretrained=run.init is not None or run.resume)
    if run.resume:
        if not ckpt_path.is_file():
            raise UserError(f"{ckpt_path}: nothing to resume (no checkpoint); drop --resume to start a new run")
        resume_payload = read_checkpoint(ckpt_path, "cpu", RESUME_KEYS)
        try:
            cfg, seed = from_dict(resume_payload["config"]), int(resume_payload["seed"])
        except (KeyError, TypeError, ValueError, AttributeError) as err:
            raise UserError(f"{ckpt_path}: not a vip3d checkpoint: its config does not load ({err})") from None
        started -= resume_payload.get("elapsed_s", 0.0)  # a checkpoint from before the field: no time counted
    elif ckpt_path.exists():
        raise UserError(f"{out} already holds a checkpoint; pass --resume to continue it or choose another --out")
    if run.init is not None and resume_payload is None:
        cfg = with_perception_of(cfg, read_weights(run.init)[1])
    if run.max_steps is not None:
        cfg = replace(cfg, train=replace(cfg.train, max_steps=run.max_steps))
    check_output_dir(out)
    distributed.barrier(ranks)  # every rank has checked the folder before rank 0 writes into it
    tc = cfg.train

    # --- data: training clips in a (seed, epoch)-determined order, a few fixed validation clips
    # a clip is history_frames (run without gradient) + clip_len supervised keyframes
    clip_data = replace(cfg.data, clip_len=cfg.data.clip_len + tc.history_frames)
    try:
        train_set = ClipDataset(run.data_dir, "train", clip_data, seed=seed)
    except UserError as err:
        if not tc.history_frames:
            raise
        raise UserError(f"{err} (a training clip: train.history_frames {tc.history_frames} + "
                        f"data.clip_len {cfg.data.clip_len})") from None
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

    # --- model, loss, optimiser, schedule
    torch.manual_seed(seed)
    model = build_model(cfg.model).to(device).train()
    if run.init is not None and resume_payload is None:
        info = init_from_perception(model, run.init)
        if ranks.is_main:
            with naming(out / INIT):
                (out / INIT).write_text(json.dumps(info, indent=1) + "\n")
    cue_weights = None
    if cfg.model.head.cue_head:  # balanced over the train split's agents (a lit indicator is rare)
        counts = cue_class_counts(train_set.reader, train_set.scene_names)
        cue_weights = [torch.tensor(balanced_weights(c), dtype=torch.float32) for c in counts]
    criterion = build_criterion(tc.loss, model, cue_weights)
    predict = tc.stage is Stage.FULL  # the perception stage trains a detector: no trajectory terms
    optimizer = torch.optim.AdamW(model.parameters(), lr=tc.lr, weight_decay=tc.weight_decay)
    scheduler = torch.optim.lr_scheduler.LambdaLR(
        optimizer, lambda s: learning_rate_factor(s, tc.warmup_steps, tc.max_steps, tc.min_lr_ratio))
    step, epoch, batch_index = 0, 0, 0
    if resume_payload is not None:
        load_model_state(model, resume_payload["model"], ckpt_path)
        try:
            optimizer.load_state_dict(resume_payload["optimizer"])
            scheduler.load_state_dict(resume_payload["scheduler"])
            rank_rng = resume_payload.get("rank_rng", [resume_payload["rng"]])
            # the same number of processes: each its own stream; another number: rank 0's for all
            set_rng_state(rank_rng[ranks.rank] if len(rank_rng) == ranks.world else resume_payload["rng"])
        except (KeyError, TypeError, ValueError, RuntimeError) as err:
            raise UserError(f"{ckpt_path}: its optimiser, schedule or RNG state does not load ({err}); "
                            "start a new run in another --out") from None
        step, epoch, batch_index = resume_payload["step"], resume_payload["epoch"], resume_payload["batch"]
        if ranks.is_main:
            truncate_metrics(metrics_path, step)
    else:
        rank_rng = distributed.gather_objects(rng_state(), ranks)
        if ranks.is_main:
            metrics_path.write_text("")
            save_checkpoint(ckpt_path, model, optimizer, scheduler, cfg, step, epoch, batch_index, seed,
                            time.monotonic() - started, rank_rng)
    distributed.barrier(ranks)
    if run.feature_cache is not None:
        freeze_with_cache(model, run.feature_cache)
    # several processes: DDP averages the gradients in the backward pass (the losses are normalised
    # over the global batch, vip3d/distributed.py); a loss term a rank's clips lack leaves parameters unused
    step_module = _LossStep(model)
    if ranks.world > 1:
        step_module = torch.nn.parallel.DistributedDataParallel(
            step_module, device_ids=[torch.device(device)] if device.startswith("cuda") else None,
            find_unused_parameters=True)

    bar = tqdm(total=tc.max_steps, initial=step, desc=f"train {cfg.name}", dynamic_ncols=True,
               disable=not (ranks.is_main and run.progress))
    data_s_total = step_s_total = 0.0
    last = last_logged_loss(metrics_path) if resume_payload is not None else {}  # a finished run resumed: its own
    stopped_by_time = False
    log_file = metrics_path.open("a") if ranks.is_main else contextlib.nullcontext()
    with log_file as log, _closing(bar):
        while step < tc.max_steps and not stopped_by_time:
            # items are (clip index, epoch): the epoch picks the clip's flip (ClipDataset)
            batches = [ranks.share([(i, epoch) for i in b])
                       for b in epoch_batches(len(train_set), tc.batch_size, seed, epoch)]
            # its own generator: a loader draws its base seed when iterated, and from torch's global RNG
            # that draw (one more after a resume) would shift the track-erasing draws of later steps
            loader = DataLoader(train_set, batch_sampler=batches[batch_index:], collate_fn=collate_clips,
                                num_workers=tc.num_workers, generator=torch.Generator().manual_seed(seed))
            t_data = time.perf_counter()
            for clip in loader:
                data_s = time.perf_counter() - t_data
                check_finite_inputs(clip)
                clip = clip.to(device)

                try:
                    with distributed.global_batch(ranks):
                        loss = step_module(criterion, clip, tc.history_frames, tc.track_erase, tc.track_insert,
                                           predict)
                except NonFiniteError as err:  # the matcher's: the outputs went NaN before any loss term
                    raise NonFiniteError(f"{err} at step {step + 1} (samples {clip.frames[0].sample_token}): "
                                         f"training diverged, lower train.lr; last good checkpoint {ckpt_path} "
                                         "kept") from None
                if not torch.isfinite(loss.total):
                    bad = [k for k, v in loss.terms.items() if not math.isfinite(v)] or ["total"]
                    raise NonFiniteError(f"non-finite loss term '{bad[0]}' at step {step + 1} "
                                         f"(samples {clip.frames[0].sample_token}); last good checkpoint {ckpt_path} kept")
                optimizer.zero_grad(set_to_none=True)
                loss.total.backward()
                grad_norm = torch.nn.utils.clip_grad_norm_(model.parameters(), tc.grad_clip_norm)
                if not torch.isfinite(grad_norm):
                    raise NonFiniteError(f"non-finite gradient at step {step + 1}; last good checkpoint {ckpt_path} kept")
                lr = optimizer.param_groups[0]["lr"]  # the rate this step used
                optimizer.step()
                scheduler.step()
                step, batch_index = step + 1, batch_index + 1
                step_s = time.perf_counter() - t_data

                data_s_total, step_s_total = data_s_total + data_s, step_s_total + step_s
                # the global batch's terms: the mean of the ranks' (each normalised over the whole batch)
                last = distributed.mean_over_ranks({"loss": float(loss.total.detach()), **loss.terms}, ranks)
                num_matched = int(distributed.sum_over_ranks(loss.num_matched, ranks))
                row = {"step": step, "epoch": epoch, "lr": lr, **last,
                       "num_matched": num_matched, "grad_norm": float(grad_norm), "data_s": data_s, "step_s": step_s}
                if val_clips and step % tc.val_every == 0:
                    try:
                        row.update(validation_loss(model, criterion, val_clips, device, tc.history_frames,
                                                   predict))
                    except NonFiniteError as err:
                        raise NonFiniteError(f"{err} in the validation loss after step {step}: training "
                                             f"diverged, lower train.lr; last good checkpoint {ckpt_path} kept") from None
                if ranks.is_main:
                    with naming(metrics_path):  # a full disk: a half line, which a resume drops
                        log.write(json.dumps(row) + "\n")
                        log.flush()
                bar.update(1)
                bar.set_postfix({k: f"{v:.3f}" for k, v in last.items()}, refresh=False)

                elapsed_s = time.monotonic() - started
                out_of_time = run.max_minutes is not None and elapsed_s > 60 * run.max_minutes
                if run.max_minutes is not None:  # rank 0's clock decides for all
                    out_of_time = distributed.any_rank(out_of_time and ranks.is_main, ranks)
                if step % tc.checkpoint_every == 0 or step == tc.max_steps or out_of_time:
                    rank_rng = distributed.gather_objects(rng_state(), ranks)
                    if ranks.is_main:
                        save_checkpoint(ckpt_path, model, optimizer, scheduler, cfg, step, epoch, batch_index,
                                        seed, elapsed_s, rank_rng)
                        bar.write(f"step {step}: " + " ".join(f"{k} {v:.4f}" for k, v in last.items()))
                if step >= tc.max_steps or out_of_time:
                    stopped_by_time = out_of_time
                    break
                t_data = time.perf_counter()
            else:
                epoch, batch_index = epoch + 1, 0
    steps_here = max(1, step - (resume_payload["step"] if resume_payload else 0))
    return {"step": step, "last": last, "mean_step_s": step_s_total / steps_here,
            "data_share": data_s_total / max(step_s_total, 1e-9), "checkpoint": str(ckpt_path),
            "elapsed_s": time.monotonic() - started}  # with a resumed run's time before the resume
