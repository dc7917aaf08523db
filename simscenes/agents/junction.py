"""Conflict-zone reservation at junctions, so that crossing and merging paths never overlap.

The junction area is cut into 0.5 m cells. A vehicle about to pass its stop line asks for every cell
its box will sweep between the stop line and the junction exit (boxes sampled along its route with a
0.4 m margin); for each cell it knows the centre arclengths [first, last] at which its box covers it.
A request is granted when every cell it shares with an earlier holder will, at that holder's present
speed (at least 1 m/s), be released at least SLACK_S before the requester could reach it at its cruise
speed; and when it does not conflict with an older request still waiting (first come, first served,
so nobody starves). Holders release a cell once their centre passes its `last` arclength.

Because those predictions can fail (a holder may brake), a granted vehicle also yields inside the
junction: it treats the first cell still held by an earlier holder as a stopped obstacle. Priority is
the grant order and no one ever waits for a later grantee, so the scheme cannot deadlock.
"""
from __future__ import annotations

import numpy as np

from simscenes.town.base import Route

CELL_M = 0.5
MARGIN_M = 0.4
STEP_M = 0.25


def swept_cells(route: Route, width: float, length: float) -> dict[int, tuple[float, float]]:
    """Cell id -> (first, last) centre arclength [m] at which a (width, length) box on `route` covers it."""
    s0, s1 = route.junction_span
    s_vals = np.arange(s0 - length / 2, s1 + length / 2 + STEP_M, 2 * STEP_M)  # (P,)
    gx = np.arange(-length / 2 - MARGIN_M, length / 2 + MARGIN_M + 1e-9, STEP_M)
    gy = np.arange(-width / 2 - MARGIN_M, width / 2 + MARGIN_M + 1e-9, STEP_M)
    local = np.stack(np.meshgrid(gx, gy, indexing="ij"), axis=-1).reshape(-1, 2)  # (Q, 2)
    poses = [route.pose(float(s)) for s in s_vals]
    c = np.array([p for p, _ in poses])  # (P, 2)
    yaw = np.array([h for _, h in poses])
    cos, sin = np.cos(yaw)[:, None], np.sin(yaw)[:, None]
    x = c[:, :1] + cos * local[None, :, 0] - sin * local[None, :, 1]  # (P, Q)
    y = c[:, 1:] + sin * local[None, :, 0] + cos * local[None, :, 1]
    ids = (np.floor(x / CELL_M).astype(np.int64) * 1_000_003 + np.floor(y / CELL_M).astype(np.int64)).ravel()
    s_rep = np.repeat(s_vals, local.shape[0])
    uniq, inv = np.unique(ids, return_inverse=True)
    last = np.full(len(uniq), -np.inf)
    first = np.full(len(uniq), np.inf)
    np.maximum.at(last, inv, s_rep)
    np.minimum.at(first, inv, s_rep)
    return {int(u): (float(f), float(l)) for u, f, l in zip(uniq.tolist(), first.tolist(), last.tolist())}


_CACHE: dict[tuple, tuple[Route, dict[int, float]]] = {}


def size_class(width: float, length: float) -> tuple[float, float]:
    """Box size rounded up (0.1 m wide, 0.5 m long) so that swept cells can be shared and cached."""
    return float(np.ceil(width * 10 - 1e-6) / 10), float(np.ceil(length * 2 - 1e-6) / 2)


SLACK_S = 1.0  # [s] a shared cell must be free this long before the requester can reach it


class JunctionManager:
    """Grants and releases junction reservations (one manager per scene)."""

    def __init__(self):
        self.holders: dict[int, list[int]] = {}  # cell -> holder iids in grant order
        self.held: dict[int, dict[int, tuple[float, float]]] = {}  # iid -> {cell: (first, last)}
        self.yield_to: dict[int, list[tuple[float, int, int]]] = {}  # iid -> [(first, cell, earlier holder)]
        self.waiting: dict[int, tuple[float, dict[int, tuple[float, float]], float]] = {}  # iid -> (since, cells, v_max)

    def cells(self, route: Route, width: float, length: float) -> dict[int, tuple[float, float]]:
        """Swept cells of a box on a route (cached per route and size class)."""
        w, l = size_class(width, length)
        key = (id(route), w, l)
        hit = _CACHE.get(key)
        if hit is None or hit[0] is not route:  # the route is kept in the value, so ids cannot alias
            if len(_CACHE) > 4096:
                _CACHE.clear()
            hit = _CACHE[key] = (route, swept_cells(route, w, l))
        return hit[1]

    def request(self, iid: int, t_s: float, route: Route, width: float, length: float, v_max: float) -> None:
        """Queue a request (idempotent); v_max: the fastest the requester may cross [m/s]."""
        if iid not in self.waiting and iid not in self.held:
            self.waiting[iid] = (t_s, self.cells(route, width, length), v_max)

    def withdraw(self, iid: int) -> None:
        """Drop a queued request (e.g. the light turned red before it was granted)."""
        self.waiting.pop(iid, None)

    def update_positions(self, positions: dict[int, float]) -> None:
        """Release the cells each holder's centre (route arclength in `positions`) has passed."""
        for iid in list(self.held):
            s = positions.get(iid)
            cells = self.held[iid]
            done = [c for c, (_f, last) in cells.items() if s is None or s > last + 0.1]
            for c in done:
                del cells[c]
                hs = self.holders[c]
                hs.remove(iid)
                if not hs:
                    del self.holders[c]
            if not cells:
                del self.held[iid]
                self.yield_to.pop(iid, None)

    def grant(self, positions: dict[int, float], speeds: dict[int, float], ready: set[int]) -> list[int]:
        """Grant every request that can go now, oldest first; returns the granted iids in order.

        Requests not in `ready` (red light, pedestrians on the crossing) keep their place in the queue
        but neither go nor hold anybody up this step.
        """
        granted = []
        order = sorted((i for i in self.waiting if i in ready), key=lambda i: (self.waiting[i][0], i))
        blocked_cells: set[int] = set()  # cells wanted by older requests still waiting
        for iid in order:
            _since, cells, v_max = self.waiting[iid]
            s_me = positions[iid]
            ok = not (blocked_cells & cells.keys())
            shared = []
            if ok:
                for c, (first, _last) in cells.items():
                    for h in self.holders.get(c, ()):
                        if h == iid:
                            continue
                        release_s = (self.held[h][c][1] - positions.get(h, np.inf)) / max(speeds.get(h, 0.0), 1.0)
                        arrive_s = max(first - s_me, 0.0) / max(v_max, 0.1)
                        if release_s + SLACK_S > arrive_s:
                            ok = False
                            break
                        shared.append((first, c, h))
                    if not ok:
                        break
            if ok:
                del self.waiting[iid]
                self.held[iid] = dict(cells)
                for c in cells:
                    self.holders.setdefault(c, []).append(iid)
                self.yield_to[iid] = sorted(shared)
                granted.append(iid)
            else:
                blocked_cells |= cells.keys()
        return granted

    def yield_gap(self, iid: int, s: float) -> float:
        """Centre arclength distance [m] to the first cell an earlier holder still occupies (inf if none)."""
        todo = self.yield_to.get(iid)
        if not todo:
            return np.inf
        while todo and todo[0][2] not in self.holders.get(todo[0][1], ()):
            todo.pop(0)
        return todo[0][0] - s if todo else np.inf
