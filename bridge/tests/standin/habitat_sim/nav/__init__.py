"""Stand-in for `habitat_sim.nav` (habitat-sim 0.2.5 `src_python/habitat_sim/nav/__init__.py`,
bound in `src/esp/bindings/ShortestPathBindings.cpp`, behaviour of `src/esp/nav/PathFinder.cpp`):
`PathFinder`, `ShortestPath`, `MultiGoalShortestPath` over the stand-in's navigability grid.

As in habitat-sim: failures are NaN vectors (`snap_point`, the random samplers), `find_path`
returns a bool and leaves `geodesic_distance` infinite and `points` empty when there is no
path, `load_nav_mesh` returns False for a file it cannot read, and the random samplers raise
`RuntimeError` when there is no navigable area.
"""

from __future__ import annotations

import math
from typing import Any, List, Optional, Sequence, Tuple

import numpy as np

from .._world import NavGrid

ID_UNDEFINED = -1


def _nan3() -> "np.ndarray[Any, np.dtype[np.float32]]":
    return np.full(3, np.nan, dtype=np.float32)


def _vec3(p: Any) -> "np.ndarray[Any, np.dtype[np.float32]]":
    arr = np.asarray(p, dtype=np.float32).reshape(-1)
    if arr.size != 3:
        raise TypeError(f"expected a 3-vector, got {arr.size} components")
    return arr


class ShortestPath:
    """`habitat_sim.ShortestPath`."""

    def __init__(self) -> None:
        self.requested_start = np.zeros(3, dtype=np.float32)
        self.requested_end = np.zeros(3, dtype=np.float32)
        self.points: List["np.ndarray[Any, np.dtype[np.float32]]"] = []
        self.geodesic_distance = math.inf


class MultiGoalShortestPath:
    """`habitat_sim.MultiGoalShortestPath`."""

    def __init__(self) -> None:
        self.requested_start = np.zeros(3, dtype=np.float32)
        self.requested_ends: List["np.ndarray[Any, np.dtype[np.float32]]"] = []
        self.points: List["np.ndarray[Any, np.dtype[np.float32]]"] = []
        self.geodesic_distance = math.inf
        self.closest_end_point_index = -1


class PathFinder:
    """`habitat_sim.PathFinder`."""

    def __init__(self) -> None:
        self._grid: Optional[NavGrid] = None
        self._rng = np.random.RandomState(0)

    @property
    def is_loaded(self) -> bool:
        return self._grid is not None

    @property
    def navigable_area(self) -> float:
        return self._grid.area() if self._grid is not None else 0.0

    def load_nav_mesh(self, path: str) -> bool:
        try:
            self._grid = NavGrid.load(path)
        except Exception:
            self._grid = None
            return False
        return True

    def seed(self, new_seed: int) -> None:
        self._rng = np.random.RandomState(int(new_seed) % (2**32))

    def get_bounds(self) -> "Tuple[np.ndarray[Any, Any], np.ndarray[Any, Any]]":
        if self._grid is None:
            z = np.zeros(3, dtype=np.float32)
            return z, z.copy()
        return self._grid.bounds()

    def _require(self) -> NavGrid:
        if self._grid is None:
            raise RuntimeError("PathFinder: no navmesh loaded")
        return self._grid

    def is_navigable(self, pt: Sequence[float], max_y_delta: float = 0.5) -> bool:
        if self._grid is None:
            return False
        return self._grid.is_navigable(_vec3(pt), float(max_y_delta))

    def snap_point(self, point: Sequence[float], island_index: int = ID_UNDEFINED) -> "np.ndarray[Any, Any]":
        if self._grid is None:
            return _nan3()
        s = self._grid.snap(_vec3(point))
        return _nan3() if s is None else s

    def get_random_navigable_point(self, max_tries: int = 10, island_index: int = ID_UNDEFINED) -> "np.ndarray[Any, Any]":
        g = self._require()
        if g.area() <= 0.0:
            raise RuntimeError("NavMesh has no navigable area, this indicates an issue with the NavMesh")
        rs, cs = np.nonzero(g.free)
        i = int(self._rng.randint(rs.size))
        jitter = (self._rng.uniform(-0.45, 0.45, size=2) * g.cell).astype(np.float32)
        p = g.center(int(rs[i]), int(cs[i]))
        p[0] += jitter[0]
        p[2] += jitter[1]
        return p

    def get_random_navigable_point_near(
        self,
        circle_center: Sequence[float],
        radius: float,
        max_tries: int = 100,
        island_index: int = ID_UNDEFINED,
    ) -> "np.ndarray[Any, Any]":
        g = self._require()
        if g.area() <= 0.0:
            raise RuntimeError("NavMesh has no navigable area, this indicates an issue with the NavMesh")
        c = _vec3(circle_center)
        rs, cs = np.nonzero(g.free)
        cx = g.x0 + (cs + 0.5) * g.cell
        cz = g.z0 + (rs + 0.5) * g.cell
        d = np.sqrt((cx - c[0]) ** 2 + (cz - c[2]) ** 2 + (g.floor_y - c[1]) ** 2)
        ok = np.nonzero(d <= float(radius))[0]
        if ok.size == 0 or max_tries < 1:
            return _nan3()
        i = int(ok[self._rng.randint(ok.size)])
        return g.center(int(rs[i]), int(cs[i]))

    def find_path(self, path: Any) -> bool:
        if isinstance(path, MultiGoalShortestPath):
            return self._find_multi(path)
        path.points = []
        path.geodesic_distance = math.inf
        if self._grid is None:
            return False
        pts = self._grid.path(_vec3(path.requested_start), _vec3(path.requested_end))
        if pts is None:
            return False
        path.points = pts
        path.geodesic_distance = float(
            sum(np.linalg.norm(b.astype(np.float64) - a) for a, b in zip(pts[:-1], pts[1:]))
        )
        return True

    def _find_multi(self, path: MultiGoalShortestPath) -> bool:
        best: Optional[ShortestPath] = None
        best_i = -1
        for i, end in enumerate(path.requested_ends):
            sp = ShortestPath()
            sp.requested_start = path.requested_start
            sp.requested_end = end
            if self.find_path(sp) and (best is None or sp.geodesic_distance < best.geodesic_distance):
                best, best_i = sp, i
        path.points = best.points if best is not None else []
        path.geodesic_distance = best.geodesic_distance if best is not None else math.inf
        path.closest_end_point_index = best_i
        return best is not None


__all__ = ["MultiGoalShortestPath", "PathFinder", "ShortestPath"]
