"""Model tests: one intra-op thread (the 2 cores are shared; OpenMP spinning on a loaded machine is
far slower than one thread) and the synthetic-batch helper importable by name."""
import sys
from pathlib import Path

import torch

torch.set_num_threads(1)
sys.path.insert(0, str(Path(__file__).resolve().parent))
