"""`vip3d experiments`: the paper's tables as a resumable grid of cells, apart from the model package.

grid (the walk and the tables) -> cells (what each kind of cell computes) -> cache (a cell computed
once, found again by the hash of its spec; lost: retraining a cell whose files are not here;
cell_lock) ; options (presets, GridOptions), tables (the Markdown), ray_executor (cells as Ray tasks).
"""
