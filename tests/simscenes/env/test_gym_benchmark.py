"""Benchmark (opt-in: --run-benchmark): environment steps per second, six cameras vs ground truth only."""
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[3] / "benchmarks"))

from env_bench import bench  # noqa: E402


@pytest.mark.benchmark
def test_steps_per_second_with_and_without_cameras():
    cams = bench("Intersection", "cameras_400x225", 20)
    gt = bench("Intersection", "ground_truth_only", 100)
    print(f"\nsimscenes/Intersection-v0 at 2 Hz: {cams['steps_per_s']:.1f} steps/s with six 400x225 cameras, "
          f"{gt['steps_per_s']:.1f} with ground truth only (World.step {100 * gt['world_step_share']:.0f}% of it)")
    assert gt["steps_per_s"] > 3 * cams["steps_per_s"]  # rendering dominates a camera step
