"""Drive a simscenes gymnasium environment with a scripted policy and log the episode to a rerun
recording.

    python examples/scripted_rerun.py --town Roundabout --steps 40 -o episode.rrd
    rerun episode.rrd

The policy uses highway-env's meta-actions: SLOWER when an agent is within 6 m + 1.5 s x speed ahead in
the ego's corridor, FASTER when nothing is within 12 m + 2.5 s x speed, IDLE otherwise. The episode is written as a
nuScenes-format scene (`env.unwrapped.write_scene`, a temporary folder unless --dataset is given)
and drawn by the same code as `simscenes view` (vip3d.viz): map, six cameras with projected boxes,
ground-truth boxes with cue labels and their futures; the per-step rewards are its summary panel.
"""
from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

import gymnasium as gym
import numpy as np

import simscenes  # noqa: F401  (registers simscenes/<Town>-v0)
from simscenes.env import ENV_IDS
from simscenes.errors import UserError

TOWNS = {env_id.split("/")[1].split("-")[0]: env_id for env_id in ENV_IDS}  # "Intersection" -> id
IDLE, FASTER, SLOWER = 1, 3, 4


def policy(obs: dict) -> int:
    """The scripted meta-action for this observation (rules in the module docstring)."""
    a = obs["agents"][obs["agents_valid"].astype(bool)]
    speed = float(obs["ego"][3])
    corridor = (a[:, 0] > 0) & (np.abs(a[:, 1]) < 2.0)
    if (corridor & (a[:, 0] < 6.0 + 1.5 * speed)).any():
        return SLOWER
    if not (corridor & (a[:, 0] < 12.0 + 2.5 * speed)).any():
        return FASTER
    return IDLE


def drive(town: str, steps: int, seed: int, camera_scale: float):
    """Run one episode; returns the env (episode kept in it) and the per-step log rows."""
    env = gym.make(TOWNS[town], render_mode="rgb_array",
                   config={"action": {"type": "DiscreteMetaAction"}, "duration_s": steps * 0.5,
                           "observation": {"cameras": False, "camera_scale": camera_scale}})
    obs, info = env.reset(seed=seed)
    names = {IDLE: "IDLE", FASTER: "FASTER", SLOWER: "SLOWER"}
    rows = []
    for k in range(steps):
        action = policy(obs)
        obs, reward, terminated, truncated, info = env.step(action)
        rows.append((k + 1, info["time_s"], names[action], float(obs["ego"][3]), reward, info))
        if terminated or truncated:
            break
    return env, rows


def summary(rows) -> str:
    """The per-step log as a markdown table."""
    lines = ["| step | t [s] | action | speed [m/s] | reward | event |", "|---|---|---|---|---|---|"]
    for k, t, action, speed, reward, info in rows:
        event = ", ".join(e for e in ("crashed", "offroad", "arrived") if info[e])
        lines.append(f"| {k} | {t:.1f} | {action} | {speed:.2f} | {reward:.3f} | {event} |")
    lines.append(f"\nreturn {sum(r[4] for r in rows):.3f} over {len(rows)} steps")
    return "\n".join(lines)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--town", choices=sorted(TOWNS), default="Intersection")
    p.add_argument("--steps", type=int, default=40, help="policy steps of 0.5 s (default 40: 20 s)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--camera-scale", type=float, default=0.25, help="camera size as a share of 1600x900")
    p.add_argument("-o", "--output", type=Path, default=Path("episode.rrd"), help="recording to write")
    p.add_argument("--dataset", type=Path, default=None, help="keep the episode's nuScenes-format scene here")
    args = p.parse_args(argv)
    if args.steps < 1:
        print("scripted_rerun: error: --steps must be at least 1", file=sys.stderr)
        return 2
    from vip3d.errors import UserError as Vip3dUserError
    from vip3d.viz.outputs import VisualizeRequest, visualize
    from vip3d.viz.scene import DatasetView

    try:
        env, rows = drive(args.town, args.steps, args.seed, args.camera_scale)
        with tempfile.TemporaryDirectory(prefix="simscenes-episode-") as tmp:
            root = args.dataset if args.dataset is not None else Path(tmp) / "episode"
            env.unwrapped.write_scene(root, "scene-0000")
            req = VisualizeRequest(scene="scene-0000", recording=args.output, summary_markdown=summary(rows),
                                   progress=False)
            visualize(DatasetView(root), None, req)
    except (UserError, Vip3dUserError) as err:
        print(f"scripted_rerun: error: {err}", file=sys.stderr)
        return 2
    print(summary(rows).splitlines()[-1])
    print(f"open the recording with: rerun {args.output}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
