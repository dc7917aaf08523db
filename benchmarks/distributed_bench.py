"""Benchmark: past one machine, on this one. Side by side in one run, so that the ratios hold on a
shared host:

    generate  N scenes with --workers 1, --workers 2 and --executor ray (2 CPUs): seconds per scene,
              the speed-up over one worker, and the peak resident memory of each worker process
    train     vip3d train with 1 process and under torchrun with 2 gloo processes at the same global
              batch: seconds per step, and the all-reduces of a step (one of all gradients, and the
              one-number ones of the loss's global counts; measured on their own, 2 gloo processes)
              as a share of the 2-process step

    .venv/bin/python benchmarks/distributed_bench.py generate [--scenes 4] [--keyframes 8]
    .venv/bin/python benchmarks/distributed_bench.py train [--preset cpu-tiny] [--steps 8] [--data DIR]
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

os.environ.setdefault("PYOPENGL_PLATFORM", "osmesa")
os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("LP_NUM_THREADS", "1")  # llvmpipe: one render thread per worker
REPO = Path(__file__).resolve().parents[1]


class WorkerMemory:
    """Peak VmRSS [MiB] of every descendant process whose command line contains ``marker``, sampled."""

    def __init__(self, marker: str, period_s: float = 0.2):
        self.marker, self.period_s, self.peak = marker, period_s, {}
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def __enter__(self):
        self._thread.start()
        return self

    def __exit__(self, *exc):
        self._stop.set()
        self._thread.join()

    def _descendants(self) -> list[int]:
        children: dict[int, list[int]] = {}
        for d in Path("/proc").iterdir():
            if d.name.isdigit():
                try:
                    ppid = int((d / "stat").read_text().rsplit(")", 1)[1].split()[1])
                except (OSError, IndexError, ValueError):
                    continue
                children.setdefault(ppid, []).append(int(d.name))
        out, todo = [], [os.getpid()]
        while todo:
            for c in children.get(todo.pop(), []):
                out.append(c)
                todo.append(c)
        return out

    def _run(self) -> None:
        while not self._stop.is_set():
            for pid in self._descendants():
                try:
                    cmd = Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
                    if self.marker not in cmd:
                        continue
                    rss = next(int(line.split()[1]) for line in Path(f"/proc/{pid}/status").read_text().splitlines()
                               if line.startswith("VmRSS:")) / 1024
                except (OSError, StopIteration, ValueError):
                    continue
                self.peak[pid] = max(self.peak.get(pid, 0.0), rss)
            self._stop.wait(self.period_s)


def bench_generate(args) -> dict:
    """Seconds per scene and worker memory for 1 worker, 2 workers and Ray."""
    from simscenes.generate import GenerateConfig, generate_dataset, keyframe_override

    def cfg(out, **kw):
        kw.setdefault("scenes", args.scenes)
        return GenerateConfig(out_dir=out, seed=args.seed, preset=args.preset,
                              rig_scale=0.25, world_overrides=keyframe_override(args.preset, args.keyframes),
                              progress=False, **kw)

    rows = {}
    with tempfile.TemporaryDirectory() as tmp:
        generate_dataset(cfg(Path(tmp) / "warm", scenes=1))  # imports and the renderer of this process
        for name, kw, marker in (("workers 1", {}, None), ("workers 2", {"workers": 2}, "multiprocessing"),
                                 ("ray 2 CPUs", {"executor": "ray"}, "ray::")):
            if name.startswith("ray"):
                import ray
                t0 = time.perf_counter()
                ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
                ray_init_s = time.perf_counter() - t0
            t0 = time.perf_counter()
            with WorkerMemory(marker or "\0never") as mem:
                summary = generate_dataset(cfg(Path(tmp) / name.replace(" ", "-"), **kw))
            wall = time.perf_counter() - t0
            in_worker = [t["total_s"] for t in summary["timings"].values()]  # a scene's wall time in its worker
            cpu = [t["cpu_s"] for t in summary["timings"].values()]  # and its CPU time (the host is shared)
            if name.startswith("ray"):
                ray.shutdown()
            rss = sorted(mem.peak.values(), reverse=True)
            workers = kw.get("workers", 2 if "executor" in kw else 1)
            rows[name] = {"wall_s": wall, "s_per_scene": wall / args.scenes,
                          "scene_s_in_worker": sum(in_worker) / len(in_worker),
                          # steady state, start-up aside: scenes per second of all workers together
                          "steady_s_per_scene": sum(in_worker) / len(in_worker) / workers,
                          "scene_cpu_s": sum(cpu) / len(cpu),
                          "worker_peak_rss_mib": [round(r) for r in rss[:4]]}
            if name.startswith("ray"):
                rows[name]["ray_init_s"] = ray_init_s
                rows[name]["renderers_built"] = sum(t["renderer_built"] for t in summary["timings"].values())
                rows[name]["worker_processes"] = len({t["pid"] for t in summary["timings"].values()})
        import resource
        rows["workers 1"]["worker_peak_rss_mib"] = [round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024)]
    one, steady = rows["workers 1"]["wall_s"], rows["workers 1"]["steady_s_per_scene"]
    for r in rows.values():
        r["speedup_vs_1"] = one / r["wall_s"]
        r["steady_speedup_vs_1"] = steady / r["steady_s_per_scene"]
    return rows


def _allreduce_worker(rank: int, world: int, numel: int, repeats: int, port: int, out: str) -> None:
    import torch
    import torch.distributed as dist

    torch.set_num_threads(1)
    dist.init_process_group("gloo", init_method=f"tcp://127.0.0.1:{port}", rank=rank, world_size=world)
    times = {}
    for name, n, reps in (("allreduce_s", numel, repeats), ("scalar_allreduce_s", 1, 20 * repeats)):
        t = torch.randn(n)
        dist.all_reduce(t)  # warm-up
        dist.barrier()
        t0 = time.perf_counter()
        for _ in range(reps):
            dist.all_reduce(t)
        times[name] = (time.perf_counter() - t0) / reps
    if rank == 0:
        Path(out).write_text(json.dumps(times))
    dist.destroy_process_group()


def _scalar_allreduces_per_step(preset: str, data: Path) -> int:
    """How many one-number all-reduces (vip3d.distributed.batch_div) one rank's training step makes:
    the step's loss on one clip, the global counts replaced by counting calls."""
    import torch

    from vip3d import distributed
    from vip3d.config import get_preset
    from vip3d.criterion import build_criterion
    from vip3d.data.dataset import ClipDataset
    from vip3d.model import build_model

    cfg = get_preset(preset)
    calls = []

    def count(value, like):
        calls.append(1)
        return torch.as_tensor(value, dtype=like.dtype).reshape(())

    real_count, real_world = distributed._global_count, distributed.dist.get_world_size
    distributed._global_count, distributed.dist.get_world_size = count, lambda: 1
    try:
        model = build_model(cfg.model).train()
        clip = ClipDataset(data, "train", cfg.data)[0]
        with distributed.global_batch(distributed.Ranks(world=2)):
            build_criterion(cfg.train.loss, model)(model, clip, 0, 0.0, 0.0, True)
    finally:
        distributed._global_count, distributed.dist.get_world_size = real_count, real_world
    return len(calls)


def bench_train(args) -> dict:
    """Seconds per step, 1 process vs 2 gloo processes at one global batch; the all-reduce's share."""
    import socket

    import torch.multiprocessing as tmp_mp

    from vip3d.config import get_preset
    from vip3d.model import build_model

    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        data = args.data
        if data is None:
            sys.path.insert(0, str(REPO / "tests" / "vip3d"))
            from fake_nuscenes import make_fake_nuscenes
            data = make_fake_nuscenes(tmp / "ds", num_scenes=3)
        (tmp / "cfg.json").write_text(json.dumps({"train": {"batch_size": 2, "warmup_steps": 2, "val_every": 0,
                                                            "checkpoint_every": 1000}}))
        base = ["-m", "vip3d.cli", "train", "--data", str(data), "--preset", args.preset, "--config",
                str(tmp / "cfg.json"), "--max-steps", str(args.steps), "--threads", "1"]
        rows = {}
        for name, launcher in (("1 process", [sys.executable]),
                               ("2 gloo processes", [sys.executable, "-m", "torch.distributed.run", "--standalone",
                                                     "--nproc-per-node", "2"])):
            out = tmp / name.replace(" ", "-")
            t0 = time.perf_counter()
            subprocess.run([*launcher, *base, "--out", str(out)], check=True, cwd=REPO,
                           stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
            steps = [json.loads(line) for line in (out / "metrics.jsonl").read_text().splitlines()]
            later = [r["step_s"] for r in steps[1:]]  # the first step builds caches
            rows[name] = {"wall_s": time.perf_counter() - t0, "step_s": sum(later) / len(later),
                          "loss_last": steps[-1]["loss"]}
        numel = sum(p.numel() for p in build_model(get_preset(args.preset).model).parameters())
        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            port = s.getsockname()[1]
        tmp_mp.spawn(_allreduce_worker, args=(2, numel, 10, port, str(tmp / "ar.json")), nprocs=2, join=True)
        times = json.loads((tmp / "ar.json").read_text())
        scalars = _scalar_allreduces_per_step(args.preset, data)
    two = rows["2 gloo processes"]
    two["speedup_vs_1"] = rows["1 process"]["step_s"] / two["step_s"]
    two["gradient_allreduce_s"] = times["allreduce_s"]
    two["loss_count_allreduces"] = scalars
    two["loss_count_allreduce_s"] = scalars * times["scalar_allreduce_s"]
    two["allreduce_share_of_step"] = (times["allreduce_s"] + scalars * times["scalar_allreduce_s"]) / two["step_s"]
    return {"parameters": numel, **rows}


def main() -> int:
    """Run one benchmark and print its figures as JSON."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="what", required=True)
    g = sub.add_parser("generate")
    g.add_argument("--scenes", type=int, default=4)
    g.add_argument("--keyframes", type=int, default=8)
    g.add_argument("--preset", default="mini")
    g.add_argument("--seed", type=int, default=0)
    t = sub.add_parser("train")
    t.add_argument("--preset", default="cpu-tiny")
    t.add_argument("--steps", type=int, default=8)
    t.add_argument("--data", type=Path, default=None, help="dataset (default: the tests' fake one, 3 scenes)")
    args = ap.parse_args()
    figures = bench_generate(args) if args.what == "generate" else bench_train(args)
    print(json.dumps(figures, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
