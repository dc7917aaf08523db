"""Modules that must load without torch (2 s and 1 GB on import): the configuration, the pictures and
recordings, and `simscenes view`, which draws a dataset without any model."""
import subprocess
import sys

TORCH_FREE = ("vip3d.config", "vip3d.viz", "vip3d.viz.recording", "vip3d.viz.pictures", "vip3d.viz.scene",
              "vip3d.files", "vip3d.jsonable", "simscenes.commands.view", "simscenes.view",
              "vip3d.commands.experiments", "vip3d.experiments.options")


def test_config_viz_and_simscenes_view_import_without_torch():
    code = ("import importlib, sys\n"
            f"for name in {TORCH_FREE!r}:\n"
            "    importlib.import_module(name)\n"
            "    assert 'torch' not in sys.modules, name + ' imports torch'\n")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr.strip().splitlines()[-1:]


def test_the_check_sees_torch_when_it_is_imported():
    """The subprocess check itself: a module that does import torch is caught."""
    done = subprocess.run([sys.executable, "-c", "import sys, vip3d.checkpoint; assert 'torch' not in sys.modules"],
                          capture_output=True, text=True)
    assert done.returncode == 1 and "AssertionError" in done.stderr
