"""Benchmark (opt-in: --run-benchmark): simulation time per 20 s scene of the default preset."""
import time

import numpy as np
import pytest

from simscenes.config import DEFAULT
from simscenes.scene import simulate_scene, town_for_scene


@pytest.mark.benchmark
def test_simulation_time_per_scene():
    times, agents = [], []
    for i in range(8):  # two scenes of each town kind
        town = town_for_scene(DEFAULT, 0, i)
        t0 = time.process_time()
        rec = simulate_scene(DEFAULT, town, 1000 + i)
        times.append(time.process_time() - t0)
        agents.append(np.mean([sum(np.linalg.norm(a.translation[:2] - kf.T_global_ego[:2, 3]) < 60
                                   for a in kf.agents) for kf in rec.keyframes]))
    print(f"\nsimulation CPU time per scene: mean {np.mean(times):.3f} s, max {np.max(times):.3f} s; "
          f"agents within 60 m of the ego: mean {np.mean(agents):.1f}")
    assert np.mean(times) < 2.0
