"""Benchmark: the profile of a preset's training step (or of a streaming frame), part by part.

Each part of the model is wrapped for the run (nothing in vip3d changes): its forward time is taken
from the moment it is entered to the moment it returns, less the parts it calls (exclusive time);
its backward time from identity marks on its outputs: when autograd reaches a part's output the
clock counts for that part until the next mark (another part's output, or a part's input, which
counts for the glue between parts). The marks are exact for a chain of parts and approximate where
autograd interleaves branches. FLOPs per part (forward + backward) come from
``torch.utils.flop_counter.FlopCounterMode`` (matrix products and convolutions only: it has no count
for grid_sample, norms or element-wise work), measured on one step of its own. The share of the peak
is against a large ``torch.matmul`` timed here on the same threads: bfloat16 where the CPU has
bfloat16 units (AMX / AVX512-BF16), else float32.

    python benchmarks/step_profile.py --data DIR [--preset cpu-small] [--threads 1] [--steps 5]
    python benchmarks/step_profile.py --data DIR --streaming [--threads 2] [--frames 20]
"""
from __future__ import annotations

import argparse
import statistics
import time
from collections import defaultdict
from contextlib import contextmanager
from dataclasses import replace

import torch

#: the parts, in the order printed; "glue" is everything between them (cat, masks, propagation maths).
PARTS = ("backbone", "FPN", "image head", "DETR3D sampling", "DETR3D decoder", "tracker", "map encoder",
         "agent-map attention", "trajectory decoder", "matching", "loss", "glue")


class PartClock:
    """Exclusive wall time per part, forward and backward, over the steps between ``reset`` calls."""

    def __init__(self):
        self.stack: list[str] = []
        self.fwd: dict[str, float] = defaultdict(float)
        self.bwd: dict[str, float] = defaultdict(float)
        self.t = time.perf_counter()
        self.bwd_part: str | None = None
        # FLOPs per part likewise, while a FlopCounterMode runs (``count_flops``)
        self.counter = None
        self.flops: dict[str, float] = defaultdict(float)
        self.flops_seen = 0

    def reset(self) -> None:
        """Forget what was counted."""
        self.fwd.clear()
        self.bwd.clear()

    def _count(self, part: str) -> None:
        if self.counter is not None:
            seen = sum(self.counter.get_flop_counts().get("Global", {}).values())
            self.flops[part] += seen - self.flops_seen
            self.flops_seen = seen

    def _switch(self) -> None:
        now = time.perf_counter()
        part = self.stack[-1] if self.stack else "glue"
        self.fwd[part] += now - self.t
        self._count(part)
        self.t = now

    @contextmanager
    def part(self, name: str):
        """Count the time inside as ``name``'s (less the parts entered inside it)."""
        self._switch()
        self.stack.append(name)
        try:
            with torch.profiler.record_function(name):
                yield
        finally:
            self._switch()
            self.stack.pop()

    def mark_backward(self, name: str) -> None:
        """Autograd has reached a tensor of ``name``: count the backward time from now as its."""
        now = time.perf_counter()
        if self.bwd_part is not None:
            self.bwd[self.bwd_part] += now - self.t_bwd
            self._count(self.bwd_part)
        self.bwd_part, self.t_bwd = name, now

    @contextmanager
    def backward(self):
        """Around ``loss.backward()``: starts in the loss, ends with the last mark's part."""
        self.bwd_part, self.t_bwd = "loss", time.perf_counter()
        yield
        self.mark_backward("glue")
        self.bwd_part, self.t = None, time.perf_counter()


class _Mark(torch.autograd.Function):
    """Identity whose backward tells the clock that autograd reached it."""

    @staticmethod
    def forward(ctx, x, clock, name):
        ctx.clock, ctx.name = clock, name
        return x.view_as(x)

    @staticmethod
    def backward(ctx, grad):
        ctx.clock.mark_backward(ctx.name)
        return grad, None, None


def _mark(obj, clock: PartClock, name: str):
    """``obj`` (a tensor, or a list / tuple / dataclass of them) with marks on its tensors that need grad."""
    if isinstance(obj, torch.Tensor):
        return _Mark.apply(obj, clock, name) if obj.requires_grad else obj
    if isinstance(obj, (list, tuple)) and not hasattr(obj, "_fields"):
        return type(obj)(_mark(o, clock, name) for o in obj)
    if hasattr(obj, "__dataclass_fields__"):
        return replace(obj, **{k: _mark(getattr(obj, k), clock, name) for k in obj.__dataclass_fields__
                               if isinstance(getattr(obj, k), (torch.Tensor, list, tuple))})
    return obj


def timed(fn, clock: PartClock, name: str, mark_inputs: bool = True):
    """``fn`` counted as part ``name``: forward time inside, backward time from marks on its outputs
    (and, unless not ``mark_inputs``, marks on its tensor inputs that end its backward)."""
    def wrapper(*args, **kwargs):
        if mark_inputs:
            args = tuple(_mark(a, clock, "glue") for a in args)
        with clock.part(name):
            out = fn(*args, **kwargs)
        return _mark(out, clock, name)
    return wrapper


def instrument(model, criterion, clock: PartClock) -> None:
    """Wrap the model's and the criterion's parts (instance attributes; the classes stay as they are)."""
    import vip3d.model.detr3d_head as detr3d_head

    parts = {"backbone": model.backbone, "FPN": model.fpn, "image head": model.image_aux,
             "map encoder": model.map_encoder, "agent-map attention": model.agent_map,
             "trajectory decoder": model.decoder}
    for name, module in parts.items():
        if module is not None:
            module.forward = timed(module.forward, clock, name)
    for layer in model.head.layers:
        layer.forward = timed(layer.forward, clock, "DETR3D decoder")
    for branch in (*model.head.cls_branches, *model.head.reg_branches, *(model.head.quality_branches or ())):
        branch.forward = timed(branch.forward, clock, "DETR3D decoder")
    original = detr3d_head.sample_multiview
    detr3d_head.sample_multiview = timed(original, clock, "DETR3D sampling")
    for method in ("propagate", "temporal_update", "carry", "past_offsets"):
        setattr(model.tracker, method, timed(getattr(model.tracker, method), clock, "tracker"))
    # the inference-time rules (vip3d/model/track_rules.py), module functions: timed where they are called
    from vip3d.model import track_rules
    from vip3d.model import vip3d as vip3d_module

    vip3d_module.snap = timed(track_rules.snap, clock, "tracker")
    for name in ("keep", "rule_scores", "reported_velocity"):
        setattr(track_rules, name, timed(getattr(track_rules, name), clock, "tracker"))
    if criterion is None:
        return
    criterion.assign = timed(criterion.assign, clock, "matching", mark_inputs=False)
    criterion.layer_assignment = timed(criterion.layer_assignment, clock, "matching", mark_inputs=False)
    criterion.clip_loss = timed(criterion.clip_loss, clock, "loss", mark_inputs=False)


def matmul_peak_gflops(dtype: torch.dtype, n: int = 2048, repeats: int = 5) -> float:
    """The best GFLOP/s of an (n x n) @ (n x n) ``torch.matmul`` in ``dtype`` on this process's threads."""
    a, b = torch.randn(n, n).to(dtype), torch.randn(n, n).to(dtype)
    torch.matmul(a, b)
    best = float("inf")
    for _ in range(repeats):
        t = time.perf_counter()
        torch.matmul(a, b)
        best = min(best, time.perf_counter() - t)
    return 2 * n ** 3 / best / 1e9


def part_flops(clock: PartClock, step) -> dict[str, float]:
    """FLOPs of one ``step()`` (forward + backward) per part, attributed by ``clock`` as its time is."""
    from torch.utils.flop_counter import FlopCounterMode

    clock.flops.clear()
    with FlopCounterMode(display=False) as counter:
        clock.counter, clock.flops_seen = counter, 0
        try:
            step()
        finally:
            clock.counter = None
        total = float(sum(counter.get_flop_counts().get("Global", {}).values()))
    out = dict(clock.flops)
    out["glue"] = out.get("glue", 0.0) + total - sum(out.values())  # after the last switch
    out["total"] = total
    return out


def _print_table(title: str, clock_steps: list[tuple[dict, dict]], flops: dict[str, float] | None,
                 peak: float, peak_name: str) -> None:
    fwd = {p: statistics.median(f.get(p, 0.0) for f, _ in clock_steps) for p in PARTS}
    bwd = {p: statistics.median(b.get(p, 0.0) for _, b in clock_steps) for p in PARTS}
    total = sum(fwd.values()) + sum(bwd.values())
    print(title)
    head = f"{'part':<22}{'fwd ms':>9}{'bwd ms':>9}{'share':>7}"
    if flops:
        head += f"{'GFLOP':>8}{'GFLOP/s':>9}{'of peak':>8}"
    print(head)
    for p in PARTS:
        t = fwd[p] + bwd[p]
        line = f"{p:<22}{1e3 * fwd[p]:9.1f}{1e3 * bwd[p]:9.1f}{t / total:7.0%}"
        if flops:
            g = flops.get(p, 0.0) / 1e9
            line += f"{g:8.2f}{g / t if t else 0:9.1f}{g / t / peak if t else 0:8.0%}"
        print(line)
    line = f"{'sum of parts':<22}{1e3 * sum(fwd.values()):9.1f}{1e3 * sum(bwd.values()):9.1f}{1:7.0%}"
    if flops:
        g = flops["total"] / 1e9
        line += f"{g:8.2f}{g / total:9.1f}{g / total / peak:8.0%}"
    print(line)
    print(f"(peak: {peak:.0f} GFLOP/s, {peak_name} 2048^3 torch.matmul on these threads)")


def main() -> int:
    """Profile a preset's training step (or streaming frames) and print the table."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", required=True, help="nuScenes-layout dataset (its train split)")
    ap.add_argument("--preset", default="cpu-small")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--steps", type=int, default=5, help="timed training steps (after 2 warm-up steps)")
    ap.add_argument("--streaming", action="store_true", help="profile streaming inference frames instead")
    ap.add_argument("--frames", type=int, default=20, help="timed streaming frames (after 3 warm-up frames)")
    ap.add_argument("--init", help="perception weights to start from (streaming: a detector that fires)")
    args = ap.parse_args()

    from vip3d.config import get_preset
    from vip3d.model import build_model
    from vip3d.model.precision import cpu_has_bf16_units

    torch.set_num_threads(args.threads)
    bf16 = cpu_has_bf16_units()
    peak_name = "bfloat16" if bf16 else "float32"
    peak = matmul_peak_gflops(torch.bfloat16 if bf16 else torch.float32)
    fp32_peak = peak if not bf16 else matmul_peak_gflops(torch.float32)
    cfg = get_preset(args.preset)
    if args.init:  # the weights' own perception architecture (as `vip3d train --init`)
        from vip3d.train import with_perception_of
        from vip3d.weights import read_weights
        cfg = with_perception_of(cfg, read_weights(args.init)[1])
    torch.manual_seed(0)
    model = build_model(cfg.model)
    if args.init:  # trained perception weights: tracks are born, as in a real stream
        from vip3d.weights import init_from_perception
        init_from_perception(model, args.init)
    print(f"{args.preset}, {args.threads} thread(s), bf16 units: {bf16}; float32 matmul peak {fp32_peak:.0f} GFLOP/s")
    if args.streaming:
        return _streaming(args, cfg, model, peak, peak_name)
    return _training(args, cfg, model, peak, peak_name)


def _training(args, cfg, model, peak: float, peak_name: str) -> int:
    from vip3d.criterion import build_criterion
    from vip3d.data.dataset import ClipDataset, collate_clips

    tc = cfg.train
    model.train()
    data = ClipDataset(args.data, "train", cfg.data, seed=0)
    criterion = build_criterion(tc.loss, model)
    optimizer = torch.optim.AdamW(model.parameters(), lr=tc.lr)
    n_steps = args.steps + 3  # 2 warm-up, 1 FLOP count
    clips = [collate_clips([data[(i % len(data), 0)] for i in range(k, k + tc.batch_size)])
             for k in range(0, n_steps * tc.batch_size, tc.batch_size)]
    clock = PartClock()
    instrument(model, criterion, clock)

    def step(clip):
        loss = criterion(model, clip, tc.track_erase)
        with clock.part("optimiser"):
            optimizer.zero_grad(set_to_none=True)
        with clock.backward():
            loss.total.backward()
        with clock.part("optimiser"):
            torch.nn.utils.clip_grad_norm_(model.parameters(), tc.grad_clip_norm)
            optimizer.step()

    flops = part_flops(clock, lambda: step(clips[0]))
    for clip in clips[1:3]:
        step(clip)
    per_step, walls = [], []
    for clip in clips[3:]:
        clock.reset()
        clock.t = time.perf_counter()
        t = time.perf_counter()
        step(clip)
        walls.append(time.perf_counter() - t)
        per_step.append((dict(clock.fwd), dict(clock.bwd)))
    opt = statistics.median(f.pop("optimiser", 0.0) for f, _ in per_step)
    frame = clips[0].frames[0]
    _print_table(f"training step: {cfg.data.clip_len} frames x {frame.images.shape[0]} clip(s) x "
                 f"{frame.images.shape[1]} cameras of {tuple(frame.images.shape[-2:])}; medians of {args.steps} steps",
                 per_step, flops, peak, peak_name)
    wall = statistics.median(walls)
    print(f"{'optimiser (AdamW, clip)':<22}{1e3 * opt:9.1f}")
    print(f"training step (wall): {wall:.3f} s; {flops['total'] / 1e9:.1f} GFLOP counted: "
          f"{flops['total'] / 1e9 / wall:.1f} GFLOP/s, {flops['total'] / 1e9 / wall / peak:.0%} of the {peak_name} peak")
    return 0


def _streaming(args, cfg, model, peak: float, peak_name: str) -> int:
    from vip3d.data.dataset import ClipDataset, collate_clips
    from vip3d.inference import StreamingInference

    data = ClipDataset(args.data, "train", replace(cfg.data, clip_len=1, augment=False), seed=0)
    frames = [collate_clips([data[(i % len(data), 0)]]).frames[0] for i in range(args.frames + 3)]
    clock = PartClock()
    instrument(model, None, clock)
    stream = StreamingInference(model, cfg)
    walls, per_frame = [], []
    for i, frame in enumerate(frames):
        clock.reset()
        clock.t = t = time.perf_counter()
        stream.step(frame)
        if i >= 3:
            walls.append(time.perf_counter() - t)
            per_frame.append((dict(clock.fwd), {}))
    _print_table(f"streaming frame: 1 x {frames[0].images.shape[1]} cameras of {tuple(frames[0].images.shape[-2:])}; "
                 f"medians of {args.frames} frames", per_frame, None, peak, peak_name)
    print(f"streaming frame (wall): {1e3 * statistics.median(walls):.1f} ms")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
