"""The OSMesa shader-cache leak must not come back: memory and the shader cache stay flat (render time: an opt-in benchmark)."""

import time

import numpy as np
import pytest

from renderers import gl_fixes
from renderers.sample_world import make_agent
from renderers.types import AgentKind, LampState

LAMP_CYCLE = [LampState(), LampState(left_indicator_lit=True), LampState(brake_lit=True),
              LampState(right_indicator_lit=True, brake_lit=True)]


def rss_mb() -> float:
    with open("/proc/self/statm") as f:
        pages = int(f.read().split()[1])
    import os

    return pages * os.sysconf("SC_PAGE_SIZE") / 2**20


def agents_at(step: int):
    """Ten cars on a ring, moving a little and switching lamps every step (exercises mesh swaps)."""
    out = []
    for k in range(10):
        ang = 2 * np.pi * k / 10 + 0.01 * step
        out.append(make_agent(k + 1, AgentKind.CAR, 15 * np.cos(ang), 15 * np.sin(ang), ang + np.pi / 2,
                              lamps=LAMP_CYCLE[(step + k) % len(LAMP_CYCLE)]))
    out.append(make_agent(11, AgentKind.PEDESTRIAN, 6.0, 3.0, 0.0, head_yaw=0.05 * step))
    return out


def test_memory_and_shader_cache_stay_flat(renderer, flat_world):
    assert gl_fixes.is_applied()
    renderer.set_scene(flat_world, agents_at(0))
    for step in range(8):  # warm-up: every program compiled, every lamp-state mesh built once
        renderer.render(np.eye(4), agents_at(step))
    programs, rss0 = renderer.program_cache.size(), rss_mb()
    for step in range(8, 68):
        renderer.render(np.eye(4), agents_at(step))
    growth = rss_mb() - rss0
    # Render time is checked in the opt-in benchmark below (a unit test timing failed on a loaded
    # machine: 42 -> 805 ms beside a training run).
    assert renderer.program_cache.size() == programs, "shader programs are being recompiled"
    assert growth < 30.0, f"RSS grew by {growth:.1f} MB over 60 renders"


@pytest.mark.benchmark
def test_render_time_stays_flat(renderer, flat_world):
    """A leak makes every render slower: the median time of the last 20 renders stays within 1.5x the first."""
    renderer.set_scene(flat_world, agents_at(0))
    for step in range(8):
        renderer.render(np.eye(4), agents_at(step))
    times = []
    for step in range(8, 68):
        t = time.perf_counter()
        renderer.render(np.eye(4), agents_at(step))
        times.append(time.perf_counter() - t)
    first, last = np.median(times[:20]), np.median(times[-20:])
    print(f"\nrender time, median of renders 8-27 / 48-67: {first * 1e3:.1f} / {last * 1e3:.1f} ms")
    assert last < 1.5 * first, f"render time grows: {first * 1e3:.1f} -> {last * 1e3:.1f} ms"


def test_leak_check_detects_missing_fix(renderer, flat_world):
    """Without gl_fixes' cache key every draw compiles a new program: the check above would fail."""
    agents = agents_at(0)
    renderer.set_scene(flat_world, agents)
    renderer.render(np.eye(4), agents)
    before = renderer.program_cache.size()
    gl_fixes.remove()
    try:
        renderer.render(np.eye(4), agents)
        leaked = renderer.program_cache.size() - before
    finally:
        gl_fixes.apply()
        cache = renderer.program_cache._program_cache
        for key in [k for k in cache if not isinstance(k[0], int)]:
            cache.pop(key).delete()
    assert leaked >= 12, f"expected one new program per draw without the fix, got {leaked}"
    renderer.render(np.eye(4), agents)
    assert renderer.program_cache.size() == before
