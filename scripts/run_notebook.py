"""Run notebooks/quickstart.ipynb and save it with its outputs (`make notebook`), so the committed
notebook shows its text and pictures where notebooks are rendered.

Its work folder, runs/quickstart (QUICKSTART_DIR to change it), is started afresh: the notebook trains
into a new run folder. The notebook is replaced only once every cell has run without an error, through
a temporary file beside it.

    .venv/bin/python scripts/run_notebook.py [NOTEBOOK]
"""
from __future__ import annotations

import os
import shutil
import sys
from pathlib import Path

import nbformat
from nbclient import NotebookClient

from vip3d.files import write_text_atomic

REPO = Path(__file__).resolve().parents[1]


def main(argv: list[str]) -> int:
    notebook = Path(argv[0]) if argv else REPO / "notebooks" / "quickstart.ipynb"
    os.environ.setdefault("PYOPENGL_PLATFORM", "osmesa")
    work = Path(os.environ.get("QUICKSTART_DIR", REPO / "runs" / "quickstart"))
    if work.exists():
        shutil.rmtree(work)
    nb = nbformat.read(notebook, as_version=4)
    # No per-cell timestamps: a rerun changes only what the cells print and draw.
    NotebookClient(nb, timeout=1800, kernel_name="python3", record_timing=False,
                   resources={"metadata": {"path": str(notebook.parent)}}).execute()
    write_text_atomic(notebook, nbformat.writes(nb) + "\n")
    print(f"{notebook}: {sum(c.cell_type == 'code' for c in nb.cells)} code cells run, outputs saved")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
