"""Renderer benchmark: seconds per six-camera keyframe, against naive pyrender use, and memory.

    .venv/bin/python benchmarks/render_bench.py [--keyframes 500] [--naive-keyframes 2]

Pinned to one core (CPU 0). A keyframe = 6 cameras at 400x225, RGB + depth + instance ids, in the
sample town (intersection, markings, crosswalks, sidewalks, 20 buildings, trees) with 40 agents that
move and switch lamps every keyframe. "naive" = what pyrender's examples do: a new Scene with
meshes from trimesh every frame, OffscreenRenderer.render for colour+depth and for segmentation,
PBR shading, and no shader-cache fix; it runs in a subprocess so the fix is not applied there.
Prints one line per figure and a JSON summary.
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time

os.environ.setdefault("PYOPENGL_PLATFORM", "osmesa")

import numpy as np  # noqa: E402

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)

from renderers.sample_world import sample_agents, sample_town  # noqa: E402
from renderers.types import AgentVisual, LampState  # noqa: E402

EGO_START = np.array([-40.0, -1.75])
EGO_SPEED_MPS = 8.0
AGENT_SPEED_MPS = 5.0
DT_S = 0.5


def rss_mb() -> float:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20


def keyframe(agents0: list[AgentVisual], k: int) -> tuple[np.ndarray, list[AgentVisual]]:
    """Ego pose and agents at keyframe k: everyone drives along its heading, lamps blink."""
    T = np.eye(4)
    T[:2, 3] = EGO_START + [((EGO_SPEED_MPS * DT_S * k) % 80.0), 0.0]
    out = []
    for a in agents0:
        moving = a.kind.value in ("car", "truck", "bus", "bicycle", "pedestrian")
        d = (AGENT_SPEED_MPS * DT_S * k) % 60.0 if moving else 0.0
        t = a.translation + d * np.array([np.cos(a.yaw), np.sin(a.yaw), 0.0])
        blink = (k + a.instance_id) % 2 == 0
        lamps = LampState(left_indicator_lit=a.lamps.left_indicator_lit and blink,
                          right_indicator_lit=a.lamps.right_indicator_lit and blink,
                          brake_lit=a.lamps.brake_lit and (k // 4) % 2 == 0)
        out.append(AgentVisual(a.instance_id, a.kind, a.size_wlh, t, a.yaw, a.color, lamps,
                               head_yaw=float(np.sin(0.3 * k + a.instance_id))))
    return T, out


def scene_inputs(n_agents: int):
    town = sample_town(n_buildings=20)
    agents = [a for a in sample_agents(80) if abs(a.translation[1] - EGO_START[1]) > 2.5 or a.kind.value in (
        "pedestrian", "cone")][:n_agents]
    return town, agents


def run_fast(n_keyframes: int, n_agents: int) -> dict:
    from renderers.renderer import SixCameraRenderer
    from renderers.rig import nuscenes_rig
    from renderers.visibility import SilhouetteCounter, boxes_2d, visibility_fractions

    rig = nuscenes_rig(0.25)
    town, agents0 = scene_inputs(n_agents)
    r = SixCameraRenderer(rig)
    t0 = time.perf_counter()
    r.set_scene(town, agents0)
    set_scene_s = time.perf_counter() - t0
    counter = SilhouetteCounter(rig)
    times, cpu_times, vis_times, rss = [], [], [], []
    for k in range(n_keyframes):
        T, agents = keyframe(agents0, k)
        t, c = time.perf_counter(), time.process_time()
        frames = r.render(T, agents)
        times.append(time.perf_counter() - t)
        cpu_times.append(time.process_time() - c)
        if k < 20:
            t = time.perf_counter()
            visibility_fractions(frames, rig, T, agents, counter=counter)
            boxes_2d(frames)
            vis_times.append(time.perf_counter() - t)
        rss.append(rss_mb())
    warm = times[3:] if len(times) > 5 else times
    return {
        "set_scene_s": set_scene_s,
        "keyframe_s_mean": float(np.mean(warm)), "keyframe_s_median": float(np.median(warm)),
        "keyframe_s_first": times[0], "keyframe_cpu_s_mean": float(np.mean(cpu_times[3:] or cpu_times)), "visibility_and_boxes_s_mean": float(np.mean(vis_times[1:])),
        "rss_mb_after_first": rss[0], "rss_mb_after_20": rss[min(19, len(rss) - 1)], "rss_mb_end": rss[-1],
        "rss_growth_mb_from_first": rss[-1] - rss[0], "rss_growth_mb_from_20": rss[-1] - rss[min(19, len(rss) - 1)],
        "keyframes": n_keyframes, "agents": len(agents0),
        "shader_programs": r.program_cache.size(),
    }


def run_naive(n_keyframes: int, n_agents: int) -> dict:
    """pyrender as its examples use it: rebuild everything each frame, default shaders, no fix."""
    if not hasattr(np, "infty"):
        np.infty = np.inf  # needed just to run at all under numpy 2; the shader-cache fix is NOT applied
    import pyrender
    import trimesh

    from renderers.assets import agent_pose, build_agent_asset, head_pose, lamp_colors
    from renderers.rig import nuscenes_rig
    from renderers.static_mesh import static_world_soup

    rig = nuscenes_rig(0.25)
    town, agents0 = scene_inputs(n_agents)
    r = pyrender.OffscreenRenderer(rig.cameras[0].width, rig.cameras[0].height)
    static = static_world_soup(town)

    def tm(soup, colors):
        n = len(soup.positions)
        m = trimesh.Trimesh(soup.positions, np.arange(n).reshape(-1, 3), process=False)
        m.visual.vertex_colors = (np.clip(colors, 0, 1) * 255).astype(np.uint8)
        return pyrender.Mesh.from_trimesh(m)

    times, cpu_times = [], []
    for k in range(n_keyframes):
        T_ego, agents = keyframe(agents0, k)
        t, c = time.perf_counter(), time.process_time()
        scene = pyrender.Scene(bg_color=(0.62, 0.75, 0.9, 1.0), ambient_light=(0.35,) * 3)
        scene.add(tm(static, static.colors))
        scene.add(pyrender.DirectionalLight(intensity=3.0), pose=np.eye(4))
        seg = {}
        for a in agents:
            asset = build_agent_asset(a.kind, a.size_wlh, a.color)
            T = agent_pose(a)
            seg[scene.add(tm(asset.body, lamp_colors(asset.body, a.lamps)), pose=T)] = (a.instance_id, 0, 0)
            if asset.head is not None:
                seg[scene.add(tm(asset.head, asset.head.colors), pose=head_pose(T, asset.head_pivot, a, False))] = (
                    a.instance_id, 0, 0)
        for cam in rig:
            K = cam.K
            node = scene.add(pyrender.IntrinsicsCamera(K[0, 0], K[1, 1], K[0, 2], K[1, 2], znear=0.1, zfar=200.0),
                             pose=T_ego @ cam.T_ego_cam @ np.diag([1.0, -1, -1, 1]))
            scene.main_camera_node = node
            r.render(scene)
            r.render(scene, pyrender.RenderFlags.SEG, seg)
        times.append(time.perf_counter() - t)
        cpu_times.append(time.process_time() - c)
    return {"keyframe_s_mean": float(np.mean(times)), "keyframe_cpu_s_mean": float(np.mean(cpu_times)),
            "keyframes": n_keyframes, "rss_mb_end": rss_mb()}


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--keyframes", type=int, default=500, help="keyframes for the fast path (and RSS)")
    p.add_argument("--naive-keyframes", type=int, default=2, help="keyframes for the naive path")
    p.add_argument("--agents", type=int, default=40)
    p.add_argument("--naive", action="store_true", help="internal: run only the naive path, print JSON")
    p.add_argument("--no-pin", action="store_true", help="do not pin to CPU 0")
    args = p.parse_args()
    if not args.no_pin:
        os.sched_setaffinity(0, {0})
    if args.naive:
        print(json.dumps(run_naive(args.naive_keyframes, args.agents)))
        return 0
    cmd = [sys.executable, os.path.abspath(__file__), "--naive", "--naive-keyframes", str(args.naive_keyframes),
           "--agents", str(args.agents)]
    naive = json.loads(subprocess.run(cmd, check=True, capture_output=True, text=True).stdout.strip().splitlines()[-1])
    fast = run_fast(args.keyframes, args.agents)
    print(f"agents: {fast['agents']}, keyframes: {fast['keyframes']} (6 cameras 400x225, RGB + depth + ids, 1 core)")
    print(f"set_scene: {fast['set_scene_s']:.2f} s")
    print(f"fast  keyframe: mean {fast['keyframe_s_mean']:.3f} s, median {fast['keyframe_s_median']:.3f} s "
          f"(first {fast['keyframe_s_first']:.3f} s); CPU time {fast['keyframe_cpu_s_mean']:.3f} s; target <= 0.15 s")
    print(f"naive keyframe: mean {naive['keyframe_s_mean']:.3f} s, CPU time {naive['keyframe_cpu_s_mean']:.3f} s "
          f"over {naive['keyframes']} keyframes (RSS {naive['rss_mb_end']:.0f} MB at the end)")
    print(f"speed-up vs naive: {naive['keyframe_s_mean'] / fast['keyframe_s_mean']:.1f}x wall, "
          f"{naive['keyframe_cpu_s_mean'] / fast['keyframe_cpu_s_mean']:.1f}x CPU")
    print(f"visibility + 2D boxes: {fast['visibility_and_boxes_s_mean']:.3f} s per keyframe")
    print(f"RSS: {fast['rss_mb_after_first']:.0f} MB after keyframe 1, {fast['rss_mb_end']:.0f} MB after "
          f"{fast['keyframes']}: growth {fast['rss_growth_mb_from_first']:.1f} MB "
          f"({fast['rss_growth_mb_from_20']:.1f} MB after warm-up); target <= 50 MB")
    print(json.dumps({"fast": fast, "naive": naive}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
