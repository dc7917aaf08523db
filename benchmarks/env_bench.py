"""Benchmark of the gymnasium environments: policy steps per second at the 2 Hz keyframe rate.

    .venv/bin/python benchmarks/env_bench.py [--steps 60] [--towns Intersection,Arterial] [--json out.json]

Pinned to one core (CPU 0; llvmpipe is given one thread), preset "mini", continuous zero action
(the ego keeps its speed). Two observation settings per town: six RGB cameras at 400x225 (plus
the ground truth), and ground truth only (agents, ego, lanes; no rendering). An episode that ends
is reset (the reset is not timed). Prints wall-clock and CPU steps per second and, for the
ground-truth run, the share of time spent in the world's own simulation step (World.step).
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time

os.environ.setdefault("PYOPENGL_PLATFORM", "osmesa")
os.environ.setdefault("LP_NUM_THREADS", "1")  # llvmpipe: one rendering thread, on the one core

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)

import gymnasium as gym  # noqa: E402
import numpy as np  # noqa: E402

import simscenes  # noqa: E402,F401
from simscenes.agents.world import World  # noqa: E402

SETTINGS = {
    "cameras_400x225": {"observation": {"cameras": True, "camera_scale": 0.25}},
    "ground_truth_only": {"observation": {"cameras": False}},
}


def bench(town: str, setting: str, steps: int) -> dict:
    """Steps per second of one town and observation setting (after two warm-up steps)."""
    env = gym.make(f"simscenes/{town}-v0", config={**SETTINGS[setting], "duration_s": 1e6})
    env.reset(seed=0)
    action = np.zeros(2, np.float32)
    for _ in range(2):
        env.step(action)
    world_s = [0.0]
    original = World.step

    def timed(self, t_s, dt):
        t0 = time.perf_counter()
        original(self, t_s, dt)
        world_s[0] += time.perf_counter() - t0

    World.step = timed
    try:
        wall = cpu = 0.0
        for k in range(steps):
            t0, c0 = time.perf_counter(), time.process_time()
            _, _, terminated, truncated, _ = env.step(action)
            wall += time.perf_counter() - t0
            cpu += time.process_time() - c0
            if terminated or truncated:
                env.reset(seed=k + 1)
    finally:
        World.step = original
    env.close()
    return {"town": town, "setting": setting, "steps": steps, "steps_per_s": steps / wall,
            "cpu_steps_per_s": steps / cpu, "world_step_share": world_s[0] / wall}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--steps", type=int, default=60, help="timed policy steps per town and setting")
    p.add_argument("--towns", default="Intersection,TJunction,Roundabout,Arterial")
    p.add_argument("--json", default=None, help="also write the figures to this file")
    args = p.parse_args(argv)
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {0})
    rows = [bench(town, setting, args.steps) for town in args.towns.split(",") for setting in SETTINGS]
    for r in rows:
        print(f"{r['town']:<13} {r['setting']:<18} {r['steps_per_s']:8.1f} steps/s wall, "
              f"{r['cpu_steps_per_s']:8.1f} per CPU s, World.step {100 * r['world_step_share']:4.0f}% of wall")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(rows, f, indent=2)
    return 0


if __name__ == "__main__":
    sys.exit(main())
