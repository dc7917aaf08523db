"""notebooks/quickstart.ipynb runs end to end (nbclient), so it cannot rot.

It generates 3 scenes of 16 keyframes, trains cpu-tiny for 20 steps, predicts, evaluates and writes
a recording: about 75 s on 2 busy cores, so it runs by default (the suite's longest test).
"""
import json
import sys
from pathlib import Path

import nbformat
from nbclient import NotebookClient

sys.path.insert(0, str(Path(__file__).resolve().parent / "vip3d" / "viz"))
from rrd_reading import verify  # noqa: E402

NOTEBOOK = Path(__file__).resolve().parents[1] / "notebooks" / "quickstart.ipynb"


def _outputs(nb, mime: str) -> list:
    return [o for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", [])
            if mime in o.get("data", {})]


def test_quickstart_notebook_runs(tmp_path, monkeypatch):
    monkeypatch.setenv("QUICKSTART_DIR", str(tmp_path))
    monkeypatch.setenv("PYOPENGL_PLATFORM", "osmesa")
    nb = nbformat.read(NOTEBOOK, as_version=4)
    NotebookClient(nb, timeout=900, kernel_name="python3",
                   resources={"metadata": {"path": str(NOTEBOOK.parent)}}).execute()
    errors = [o for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", [])
              if o.get("output_type") == "error"]
    assert not errors
    assert len(_outputs(nb, "image/png")) == 2  # the camera mosaic and the bird's-eye view
    assert verify(tmp_path / "quickstart.rrd").returncode == 0
    metrics = json.loads((tmp_path / "metrics.json").read_text())
    assert isinstance(metrics, dict) and metrics
    assert sorted(p.suffix for p in (tmp_path / "pictures").iterdir()) == [".png", ".png"]


def test_notebook_is_clean_and_valid():
    """The committed notebook has no outputs (they would go stale) and is valid nbformat 4."""
    nb = nbformat.read(NOTEBOOK, as_version=4)
    nbformat.validate(nb)
    code = [c for c in nb.cells if c.cell_type == "code"]
    assert len(code) == 7 and all(not c.outputs and c.execution_count is None for c in code)
    sources = "\n".join(c.source for c in code)
    for command in ('"generate"', '"train"', '"predict"', '"eval"', '"visualize"'):
        assert command in sources
