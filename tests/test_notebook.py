"""notebooks/quickstart.ipynb runs end to end (nbclient), so it cannot rot, and is committed with
its outputs (`make notebook` reruns it in place).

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


def test_committed_notebook_shows_its_outputs():
    """The committed notebook is valid nbformat 4 and was run top to bottom by scripts/run_notebook.py
    (`make notebook`): every code cell in order, no error, both pictures and the printed lines there."""
    nb = nbformat.read(NOTEBOOK, as_version=4)
    nbformat.validate(nb)
    code = [c for c in nb.cells if c.cell_type == "code"]
    assert len(code) == 7
    assert [c.execution_count for c in code] == list(range(1, 8))
    assert not [o for c in code for o in c.outputs if o.get("output_type") == "error"]
    assert len(_outputs(nb, "image/png")) == 2  # the camera mosaic and the bird's-eye view
    printed = "".join(o.get("text", "") for c in code for o in c.outputs if o.get("output_type") == "stream")
    assert "v1.0-mini: 3 scenes" in printed and "quickstart.rrd" in printed
    sources = "\n".join(c.source for c in code)
    for command in ('"generate"', '"train"', '"predict"', '"eval"', '"visualize"'):
        assert command in sources
