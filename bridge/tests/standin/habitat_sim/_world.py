"""The stand-in's world: an analytic scene of axis-aligned boxes and a navigability grid.

Not part of habitat-sim's API: this is what the stand-in renders and plans on instead of a
glTF scene and a Recast navmesh. Both files are JSON whatever their names, so a test lays
them out with HM3D's names (`ID.basis.glb`, `ID.basis.navmesh`, `ID.semantic.glb`,
`ID.semantic.txt`) and the bridge's path logic runs unchanged.

Scene file (`ID.basis.glb`)::

    {"format": "scope-standin-scene/1",
     "boxes": [{"min": [x, y, z], "max": [x, y, z], "semantic_id": 3, "color": [r, g, b]}],
     "objects": [{"id": "chair_3", "semantic_id": 3, "category": "chair",
                  "category_index": 5, "region": "0_1", "empty_aabb": false}],
     "regions": [{"id": "0_1", "category": "kitchen"}]}

An object's AABB is the union of the boxes with its `semantic_id` (or an empty box when
`empty_aabb` is true, as some HM3D annotations have).

Navmesh file (`ID.basis.navmesh`)::

    {"format": "scope-standin-navmesh/1", "cell_m": 0.1, "origin_xz": [x0, z0],
     "floor_y": 0.0, "rows": ["..##..", ...]}

Row `r`, column `c` is the square cell `[x0 + c·cell, x0 + (c+1)·cell] × [z0 + r·cell, …]`;
`.` is navigable. Paths run 8-connected over cell centres (no corner cutting), shortened
by line-of-sight, so in open floor the geodesic distance is the straight-line distance.
"""

from __future__ import annotations

import heapq
import json
import math
from typing import Any, Dict, List, Optional, Sequence, Tuple

import numpy as np

SCENE_FORMAT = "scope-standin-scene/1"
NAVMESH_FORMAT = "scope-standin-navmesh/1"


class Box:
    """One axis-aligned box of the scene."""

    def __init__(self, lo: Sequence[float], hi: Sequence[float], semantic_id: int,
                 color: Sequence[int]) -> None:
        self.lo = np.asarray(lo, dtype=np.float64)
        self.hi = np.asarray(hi, dtype=np.float64)
        self.semantic_id = int(semantic_id)
        self.color = np.asarray(color, dtype=np.uint8)


class Scene:
    """The boxes, objects and regions of a scene file."""

    def __init__(self, obj: Dict[str, Any]) -> None:
        if obj.get("format") != SCENE_FORMAT:
            raise ValueError(f"not a {SCENE_FORMAT} file")
        self.boxes = [
            Box(b["min"], b["max"], b.get("semantic_id", 0), b.get("color", [128, 128, 128]))
            for b in obj.get("boxes", [])
        ]
        self.objects: List[Dict[str, Any]] = list(obj.get("objects", []))
        self.regions: List[Dict[str, Any]] = list(obj.get("regions", []))
        if self.boxes:
            self.lo = np.stack([b.lo for b in self.boxes])
            self.hi = np.stack([b.hi for b in self.boxes])
        else:
            self.lo = np.zeros((0, 3))
            self.hi = np.zeros((0, 3))
        self.ids = np.array([b.semantic_id for b in self.boxes], dtype=np.uint32)
        self.colors = (
            np.stack([b.color for b in self.boxes]) if self.boxes else np.zeros((0, 3), np.uint8)
        )

    @classmethod
    def load(cls, path: str) -> "Scene":
        with open(path, "rb") as fh:
            data = fh.read()
        if data[:4] == b"glTF":
            raise ValueError(
                f"{path} is a real glTF binary; this stand-in renders only its own JSON scenes"
            )
        return cls(json.loads(data.decode("utf-8")))

    def aabb_of(self, semantic_id: int) -> Optional[Tuple["np.ndarray[Any, Any]", "np.ndarray[Any, Any]"]]:
        sel = self.ids == semantic_id
        if not np.any(sel):
            return None
        return self.lo[sel].min(axis=0), self.hi[sel].max(axis=0)

    def cast(
        self, origin: "np.ndarray[Any, Any]", dirs: "np.ndarray[Any, Any]", near: float, far: float
    ) -> Tuple["np.ndarray[Any, Any]", "np.ndarray[Any, Any]"]:
        """Ray casting: `dirs` (N × 3, not normalised) from `origin`; returns the ray
        parameter `t` of the nearest hit in `(near, far]` (0 where nothing is hit) and the
        index of the box hit (−1 where nothing). Rays go in chunks to bound the memory."""
        n = dirs.shape[0]
        t_out = np.zeros(n)
        idx_out = np.full(n, -1, dtype=np.int64)
        if not self.boxes:
            return t_out, idx_out
        chunk = max(1, 2_000_000 // max(1, len(self.boxes)))
        for a in range(0, n, chunk):
            d = dirs[a : a + chunk]
            with np.errstate(divide="ignore", invalid="ignore"):
                inv = 1.0 / d  # k × 3
                t1 = (self.lo[None, :, :] - origin[None, None, :]) * inv[:, None, :]  # k × M × 3
                t2 = (self.hi[None, :, :] - origin[None, None, :]) * inv[:, None, :]
                tmin = np.nanmax(np.minimum(t1, t2), axis=2)
                tmax = np.nanmin(np.maximum(t1, t2), axis=2)
            hit = (tmax >= tmin) & (tmin > near) & (tmin <= far)
            t = np.where(hit, tmin, np.inf)
            idx = np.argmin(t, axis=1)
            best = t[np.arange(d.shape[0]), idx]
            found = np.isfinite(best)
            t_out[a : a + chunk] = np.where(found, best, 0.0)
            idx_out[a : a + chunk] = np.where(found, idx, -1)
        return t_out, idx_out


class NavGrid:
    """The navigability grid of a navmesh file and its geodesics."""

    SNAP_HALF_EXTENTS = (2.0, 4.0, 2.0)  # Detour's polyPickExt in habitat-sim's PathFinder

    def __init__(self, obj: Dict[str, Any]) -> None:
        if obj.get("format") != NAVMESH_FORMAT:
            raise ValueError(f"not a {NAVMESH_FORMAT} file")
        self.cell = float(obj["cell_m"])
        self.x0, self.z0 = (float(v) for v in obj["origin_xz"])
        self.floor_y = float(obj.get("floor_y", 0.0))
        rows = obj["rows"]
        self.free = np.array([[ch == "." for ch in row] for row in rows], dtype=bool)
        self.nz, self.nx = self.free.shape
        self._cache: Dict[Tuple[int, int], Tuple["np.ndarray[Any, Any]", "np.ndarray[Any, Any]"]] = {}

    @classmethod
    def load(cls, path: str) -> "NavGrid":
        with open(path, "r", encoding="utf-8") as fh:
            return cls(json.load(fh))

    # ---- cells -------------------------------------------------------------------------

    def cell_of(self, x: float, z: float) -> Optional[Tuple[int, int]]:
        c = int(math.floor((x - self.x0) / self.cell))
        r = int(math.floor((z - self.z0) / self.cell))
        if 0 <= r < self.nz and 0 <= c < self.nx:
            return r, c
        return None

    def center(self, r: int, c: int) -> "np.ndarray[Any, np.dtype[np.float32]]":
        return np.array(
            [self.x0 + (c + 0.5) * self.cell, self.floor_y, self.z0 + (r + 0.5) * self.cell],
            dtype=np.float32,
        )

    def is_free_xz(self, x: float, z: float) -> bool:
        rc = self.cell_of(x, z)
        return rc is not None and bool(self.free[rc])

    def area(self) -> float:
        return float(self.free.sum()) * self.cell * self.cell

    def bounds(self) -> Tuple["np.ndarray[Any, Any]", "np.ndarray[Any, Any]"]:
        rs, cs = np.nonzero(self.free)
        if rs.size == 0:
            z = np.zeros(3, dtype=np.float32)
            return z, z.copy()
        lo = np.array(
            [self.x0 + cs.min() * self.cell, self.floor_y, self.z0 + rs.min() * self.cell],
            dtype=np.float32,
        )
        hi = np.array(
            [self.x0 + (cs.max() + 1) * self.cell, self.floor_y, self.z0 + (rs.max() + 1) * self.cell],
            dtype=np.float32,
        )
        return lo, hi

    # ---- queries -----------------------------------------------------------------------

    def snap(self, p: "np.ndarray[Any, Any]") -> Optional["np.ndarray[Any, Any]"]:
        """The navigable point nearest to `p` within Detour's pick box, or None."""
        if not np.all(np.isfinite(p)):
            return None
        hx, hy, hz = self.SNAP_HALF_EXTENTS
        if abs(float(p[1]) - self.floor_y) > hy:
            return None
        if self.is_free_xz(float(p[0]), float(p[2])):
            return np.array([p[0], self.floor_y, p[2]], dtype=np.float32)
        rs, cs = np.nonzero(self.free)
        if rs.size == 0:
            return None
        cx = self.x0 + (cs + 0.5) * self.cell
        cz = self.z0 + (rs + 0.5) * self.cell
        dx = cx - float(p[0])
        dz = cz - float(p[2])
        ok = (np.abs(dx) <= hx) & (np.abs(dz) <= hz)
        if not np.any(ok):
            return None
        d2 = np.where(ok, dx * dx + dz * dz, np.inf)
        i = int(np.argmin(d2))
        return self.center(int(rs[i]), int(cs[i]))

    def is_navigable(self, p: "np.ndarray[Any, Any]", max_y_delta: float) -> bool:
        if not np.all(np.isfinite(p)):
            return False
        return self.is_free_xz(float(p[0]), float(p[2])) and abs(
            float(p[1]) - self.floor_y
        ) <= max_y_delta

    def _dijkstra(self, src: Tuple[int, int]) -> Tuple["np.ndarray[Any, Any]", "np.ndarray[Any, Any]"]:
        if src in self._cache:
            return self._cache[src]
        dist = np.full((self.nz, self.nx), np.inf)
        prev = np.full((self.nz, self.nx), -1, dtype=np.int64)
        dist[src] = 0.0
        heap: List[Tuple[float, int, int]] = [(0.0, src[0], src[1])]
        steps = [(-1, 0, 1.0), (1, 0, 1.0), (0, -1, 1.0), (0, 1, 1.0),
                 (-1, -1, math.sqrt(2)), (-1, 1, math.sqrt(2)), (1, -1, math.sqrt(2)),
                 (1, 1, math.sqrt(2))]
        free = self.free
        while heap:
            d, r, c = heapq.heappop(heap)
            if d > dist[r, c]:
                continue
            for dr, dc, w in steps:
                rr, cc = r + dr, c + dc
                if not (0 <= rr < self.nz and 0 <= cc < self.nx) or not free[rr, cc]:
                    continue
                if dr and dc and not (free[r + dr, c] and free[r, c + dc]):
                    continue  # no corner cutting
                nd = d + w * self.cell
                if nd < dist[rr, cc]:
                    dist[rr, cc] = nd
                    prev[rr, cc] = r * self.nx + c
                    heapq.heappush(heap, (nd, rr, cc))
        if len(self._cache) > 8:
            self._cache.clear()
        self._cache[src] = (dist, prev)
        return dist, prev

    def _visible(self, a: "np.ndarray[Any, Any]", b: "np.ndarray[Any, Any]") -> bool:
        """Whether the straight segment a–b stays on free cells (sampled every cell/4)."""
        length = float(np.hypot(b[0] - a[0], b[2] - a[2]))
        n = max(2, int(math.ceil(length / (self.cell * 0.25))) + 1)
        s = np.linspace(0.0, 1.0, n)
        cols = np.floor((a[0] + (b[0] - a[0]) * s - self.x0) / self.cell).astype(np.int64)
        rows = np.floor((a[2] + (b[2] - a[2]) * s - self.z0) / self.cell).astype(np.int64)
        inside = (rows >= 0) & (rows < self.nz) & (cols >= 0) & (cols < self.nx)
        if not np.all(inside):
            return False
        return bool(np.all(self.free[rows, cols]))

    def path(self, start: "np.ndarray[Any, Any]", end: "np.ndarray[Any, Any]") -> Optional[List["np.ndarray[Any, Any]"]]:
        """The shortened path (points on the floor) from `start` to `end`, or None."""
        s = self.snap(start)
        e = self.snap(end)
        if s is None or e is None:
            return None
        sc = self.cell_of(float(s[0]), float(s[2]))
        ec = self.cell_of(float(e[0]), float(e[2]))
        assert sc is not None and ec is not None
        dist, prev = self._dijkstra(sc)
        if not np.isfinite(dist[ec]):
            return None
        if self._visible(s, e):
            return [s, e]  # the straight segment is free: nothing is shorter
        cells = [ec]
        while cells[-1] != sc:
            k = int(prev[cells[-1]])
            cells.append((k // self.nx, k % self.nx))
        cells.reverse()
        raw = [s] + [self.center(r, c) for r, c in cells[1:-1]] + [e]
        out = [raw[0]]
        i = 0
        while i < len(raw) - 1:
            j = len(raw) - 1
            while j > i + 1 and not self._visible(raw[i], raw[j]):
                j -= 1
            out.append(raw[j])
            i = j
        return out
