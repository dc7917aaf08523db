"""Benchmark: one 20 s scene (40 keyframes, six cameras at 400x225) simulated, rendered, encoded
and written, with the time split by stage. Target: <= 10 s per scene on one core.

    taskset -c 0 .venv/bin/python benchmarks/generate_bench.py [--preset default] [--keyframes 40]
"""
from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("PYOPENGL_PLATFORM", "osmesa")
os.environ.setdefault("LP_NUM_THREADS", "1")  # llvmpipe: one render thread for a one-core figure
os.environ.setdefault("OMP_NUM_THREADS", "1")


def main() -> int:
    """Generate one scene in a temporary folder and print the split."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--preset", default="default")
    ap.add_argument("--keyframes", type=int, default=40)
    ap.add_argument("--scale", type=float, default=0.25)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--scene", type=int, default=0, help="scene index (picks the town)")
    args = ap.parse_args()

    from simscenes.generate import GenerateConfig, generate_scene, keyframe_override, scene_name

    with tempfile.TemporaryDirectory() as tmp:
        cfg = GenerateConfig(out_dir=Path(tmp), scenes=1, seed=args.seed, preset=args.preset,
                             rig_scale=args.scale, progress=False,
                             world_overrides=keyframe_override(args.preset, args.keyframes))
        t0 = time.perf_counter()
        from renderers import renderer  # noqa: F401  (import cost is not per scene)
        t_import = time.perf_counter() - t0
        t = generate_scene(cfg, args.scene)
        parts = __import__("json").loads((Path(tmp) / ".simscenes" / "scenes" / f"{scene_name(args.scene)}.json").read_text())
        size = sum(p.stat().st_size for p in Path(tmp).rglob("*") if p.is_file())
    n_ann = len(parts["tables"]["sample_annotation"])
    n_inst = len(parts["tables"]["instance"])
    cpus = sorted(os.sched_getaffinity(0))
    print(f"generate_bench: preset {args.preset}, {t['keyframes']} keyframes, scale {args.scale}, "
          f"town of scene {args.scene}, cpus {cpus}")
    print(f"  annotated instances {n_inst}, annotations {n_ann} ({n_ann / t['keyframes']:.1f} per keyframe), "
          f"agents simulated per keyframe {t.get('agents_per_keyframe', float('nan')):.1f}, on disk {size / 1e6:.1f} MB")
    print(f"  {'stage':<10s} {'wall':>7s}   {'CPU':>5s}   (load average {os.getloadavg()[0]:.1f}: wall includes waiting)")
    for key in ("simulate_s", "render_s", "visibility_s", "lidar_s", "encode_s", "write_s", "tables_s"):
        cpu = t.get(key[:-2] + "_cpu_s")
        print(f"  {key[:-2]:<10s} {t[key]:7.2f} s " + (f"{cpu:5.2f} s" if cpu is not None else ""))
    print(f"  total      {t['total_s']:7.2f} s wall, {t['cpu_s']:.2f} s CPU of this process "
          f"(target <= 10 s; renderer import {t_import:.2f} s not counted)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
