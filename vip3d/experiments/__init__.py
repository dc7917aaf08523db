"""`vip3d experiments`: the paper's tables as a resumable grid of cells (vip3d.experiments.grid), apart
from the model package: its cell lock (cell_lock), its tables (tables) and its Ray executor (ray_executor)."""
