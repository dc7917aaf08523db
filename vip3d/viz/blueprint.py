"""The default rerun layout: the 3D world (and metric plots) over a 2x3 grid of the six cameras."""
from __future__ import annotations

import rerun.blueprint as rrb

# nuScenes' usual arrangement: front row left to right, back row as seen from behind the car.
GRID_ORDER = ("CAM_FRONT_LEFT", "CAM_FRONT", "CAM_FRONT_RIGHT", "CAM_BACK_LEFT", "CAM_BACK", "CAM_BACK_RIGHT")


def default_blueprint(camera_names: list[str], with_metrics: bool, with_summary: bool = False) -> rrb.Blueprint:
    """3D view of /world on top, beside the /metrics plots and the /summary table when present;
    the camera views below."""
    world = rrb.Spatial3DView(origin="/world", name="world")
    side = ([rrb.TimeSeriesView(origin="/metrics", name="per-frame metrics")] if with_metrics else []) + (
        [rrb.TextDocumentView(origin="/summary", name="evaluation")] if with_summary else [])
    top = rrb.Horizontal(world, rrb.Vertical(*side), column_shares=[3, 1]) if side else world
    cams = [rrb.Spatial2DView(origin=f"/world/ego/{n}", name=n) for n in GRID_ORDER if n in camera_names]
    if not cams:
        return rrb.Blueprint(top)
    return rrb.Blueprint(rrb.Vertical(top, rrb.Grid(*cams, grid_columns=3), row_shares=[3, 2]))
