"""Shared pytest set-up: opt-in marks for slow tests and benchmarks, OSMesa for every test."""
import importlib.util
import os
import sys
from pathlib import Path

os.environ.setdefault("PYOPENGL_PLATFORM", "osmesa")

import pytest

BENCHMARKS = Path(__file__).resolve().parents[1] / "benchmarks"


def pytest_addoption(parser):
    parser.addoption("--run-slow", action="store_true", help="also run tests marked slow")
    parser.addoption("--run-benchmark", action="store_true", help="also run benchmarks")


def pytest_collection_modifyitems(config, items):
    skip_slow = pytest.mark.skip(reason="slow: pass --run-slow")
    skip_bench = pytest.mark.skip(reason="benchmark: pass --run-benchmark")
    for item in items:
        if "benchmark" in item.keywords and not config.getoption("--run-benchmark"):
            item.add_marker(skip_bench)
        elif "slow" in item.keywords and not config.getoption("--run-slow"):
            item.add_marker(skip_slow)


@pytest.fixture(scope="module")
def ray_local():
    """A local Ray instance of 2 CPUs for a module's Ray tests, stopped after them (Ray's processes
    would otherwise stay beside every later test)."""
    ray = pytest.importorskip("ray")
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    yield ray
    ray.shutdown()


@pytest.fixture(scope="session")
def load_benchmark():
    """``load_benchmark(name)``: the module of ``benchmarks/<name>.py`` (scripts, not a package),
    registered in ``sys.modules`` so its dataclasses can look their module up."""
    def load(name: str):
        spec = importlib.util.spec_from_file_location(f"bench_{name}", BENCHMARKS / f"{name}.py")
        module = importlib.util.module_from_spec(spec)
        sys.modules[spec.name] = module
        spec.loader.exec_module(module)
        return module
    return load
