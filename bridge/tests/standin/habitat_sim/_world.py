"""The stand-in's world: an HM3D scene folder read with trimesh, ray cast with Embree, and a
navigability grid.

Not part of habitat-sim's API: this is what the stand-in renders and plans on in place of
habitat-sim's renderer and Recast/Detour. The files are laid out and named as in HM3D v0.2
(`<split>/<NNNNN-ID>/ID.basis.glb`, …) so the bridge's path logic runs unchanged:

* `ID.basis.glb` — the RGB mesh (any glTF 2.0 binary; node transforms are applied). A
  surface's colour is its vertex colour (`COLOR_0`) when the primitive has one, else its
  material's `baseColorFactor` (linear, converted to sRGB bytes). The stand-in renders it
  unlit: a pixel shows its surface's colour.
* `ID.semantic.glb` — the same geometry with per-vertex colours (`COLOR_0`); a colour names
  the object whose `ID.semantic.txt` line carries it (a triangle takes its first vertex's
  colour, as flat interpolation does). Colours that no line names get ids past the largest
  annotated id, one per colour in order of first appearance (habitat-sim 0.2.5's
  `GenericSemanticMeshData::buildSemanticMeshData`).
* `ID.semantic.txt` — HM3D's annotations (habitat-sim 0.2.5 `HM3DSemanticScene.cpp`): a first
  line containing `HM3D Semantic Annotations`, then `<id>,<RRGGBB>,"<category>",<region>` per
  object (the category may hold commas; it is split on the double quotes first).
* `ID.basis.navmesh` — not a Recast navmesh (nothing here writes one) but a navigability
  grid, JSON::

      {"format": "scope-standin-navmesh/1", "cell_m": 0.05, "origin_xz": [x0, z0],
       "floor_y": 0.0, "rows": ["..##..", ...]}

  Row `r`, column `c` is the square cell `[x0 + c·cell, x0 + (c+1)·cell) × [z0 + r·cell, …)`;
  `.` is navigable; other keys are ignored. Paths run 8-connected over cell centres (no corner
  cutting), shortened by line of sight, so in open floor the geodesic distance is the
  straight-line distance. scope-sim's `hm3d_export` writes its navigable grid in this format;
  the real habitat-sim reads a Recast file at that path.

Ray casting uses trimesh's Embree intersector (`trimesh.ray.ray_pyembree`, which needs the
`embreex` package); without it loading a scene fails naming the package — there is no fallback
to trimesh's slow pure-Python caster.
"""

from __future__ import annotations

import heapq
import importlib
import json
import math
from typing import Any, Dict, List, Optional, Sequence, Tuple

import numpy as np

NAVMESH_FORMAT = "scope-standin-navmesh/1"
HM3D_HEADER = "HM3D Semantic Annotations"

#: An array of any shape and dtype (the annotations of this module).
Array = np.ndarray[Any, Any]


def _trimesh() -> Any:
    try:
        import trimesh
    except ImportError as e:  # pragma: no cover - the test extra installs it
        raise RuntimeError(
            "the habitat_sim stand-in needs trimesh to read glTF scenes: "
            "pip install -e './bridge[test]' (or pip install trimesh)"
        ) from e
    return trimesh


def _embree_intersector(mesh: Any) -> Any:
    try:
        ray_pyembree = importlib.import_module("trimesh.ray.ray_pyembree")
    except ImportError as e:
        raise RuntimeError(
            "the habitat_sim stand-in ray casts with Embree and needs the embreex package: "
            "pip install -e './bridge[test]' (or pip install embreex); it does not fall back "
            f"to trimesh's slow ray caster ({e})"
        ) from e
    return ray_pyembree.RayMeshIntersector(mesh)


def srgb_from_linear(linear: Array) -> Array:
    """Linear [0, 1] → sRGB bytes."""
    c = np.clip(np.asarray(linear, dtype=np.float64), 0.0, 1.0)
    s = np.where(c <= 0.0031308, 12.92 * c, 1.055 * np.power(c, 1.0 / 2.4) - 0.055)
    out: Array = np.round(s * 255.0).astype(np.uint8)
    return out


def _face_colors(geom: Any) -> Array:
    """Per-face sRGB bytes (F × 3) of one trimesh geometry."""
    faces = np.asarray(geom.faces, dtype=np.int64)
    visual = getattr(geom, "visual", None)
    kind = getattr(visual, "kind", None)
    if kind == "vertex":
        vc = np.asarray(visual.vertex_colors, dtype=np.uint8)[:, :3]  # type: ignore[union-attr]
        out: Array = vc[faces[:, 0]]
        return out
    if kind == "face":
        fc: Array = np.asarray(visual.face_colors, dtype=np.uint8)[:, :3]  # type: ignore[union-attr]
        return fc
    material = getattr(visual, "material", None)
    factor = getattr(material, "baseColorFactor", None)
    if factor is None:
        factor = getattr(material, "main_color", None)
    rgb = np.full(3, 128, dtype=np.uint8)
    if factor is not None:
        rgb = srgb_from_linear(np.asarray(factor, dtype=np.float64)[:3] / 255.0)
    return np.tile(rgb, (faces.shape[0], 1))


class MeshScene:
    """All triangles of one glTF file in world coordinates, their colours, and an Embree
    intersector over them."""

    def __init__(self, vertices: Array, faces: Array, face_rgb: Array, path: str) -> None:
        self.path = path
        self.vertices = vertices
        self.faces = faces
        self.face_rgb = face_rgb
        self._intersector: Any = None
        if faces.shape[0]:
            trimesh = _trimesh()
            mesh = trimesh.Trimesh(vertices=vertices, faces=faces, process=False)
            self._intersector = _embree_intersector(mesh)

    @classmethod
    def load(cls, path: str) -> "MeshScene":
        """Reads a glTF file; raises RuntimeError naming the file when it cannot be read."""
        trimesh = _trimesh()
        try:
            scene = trimesh.load(path, force="scene", process=False)
        except Exception as e:
            raise RuntimeError(f"{path}: cannot read the glTF scene: {e}") from e
        verts: List[Array] = []
        faces: List[Array] = []
        colors: List[Array] = []
        base = 0
        for node in scene.graph.nodes_geometry:
            transform, geom_name = scene.graph[node]
            geom = scene.geometry.get(geom_name)
            if geom is None or not hasattr(geom, "faces") or len(geom.faces) == 0:
                continue
            v = trimesh.transform_points(np.asarray(geom.vertices, dtype=np.float64), transform)
            f = np.asarray(geom.faces, dtype=np.int64)
            verts.append(v)
            faces.append(f + base)
            colors.append(_face_colors(geom))
            base += v.shape[0]
        if not faces:
            return cls(np.zeros((0, 3)), np.zeros((0, 3), np.int64), np.zeros((0, 3), np.uint8), path)
        return cls(np.concatenate(verts), np.concatenate(faces), np.concatenate(colors), path)

    def cast(self, origin: Array, dirs: Array) -> Tuple[Array, Array]:
        """Casts rays `dirs` (N × 3, any length) from `origin`; returns the hit points (N × 3,
        NaN where nothing is hit) and the index of the face hit (−1 where nothing)."""
        n = dirs.shape[0]
        points = np.full((n, 3), np.nan)
        face = np.full(n, -1, dtype=np.int64)
        if self._intersector is None or n == 0:
            return points, face
        unit = dirs / np.linalg.norm(dirs, axis=1, keepdims=True)
        origins = np.broadcast_to(np.asarray(origin, dtype=np.float64), unit.shape)
        tri, ray, loc = self._intersector.intersects_id(
            origins, unit, multiple_hits=False, return_locations=True
        )
        points[ray] = loc
        face[ray] = tri
        return points, face


class SemanticAnnotation:
    """One line of `ID.semantic.txt`."""

    def __init__(self, instance_id: int, color: int, category: str, region: int) -> None:
        self.instance_id = instance_id
        self.color = color
        self.category = category
        self.region = region


def read_semantic_txt(path: str) -> Optional[List[SemanticAnnotation]]:
    """The annotations of an HM3D `ID.semantic.txt`, or None when its first line lacks
    HM3D's header (habitat then loads no semantic scene). Malformed lines raise ValueError."""
    with open(path, "r", encoding="utf-8") as fh:
        header = fh.readline()
        if HM3D_HEADER not in header:
            return None
        out: List[SemanticAnnotation] = []
        for lineno, line in enumerate(fh, start=2):
            line = line.rstrip("\r\n")
            if not line:
                continue
            tokens = [t for t in line.split('"') if t]
            sub = [t for t in tokens[0].split(",") if t] if tokens else []
            if len(tokens) < 3 or len(sub) < 2:
                raise ValueError(f"{path}:{lineno}: not `id,RRGGBB,\"category\",region`: {line}")
            out.append(
                SemanticAnnotation(
                    int(sub[0].strip()),
                    int(sub[1].strip(), 16),
                    tokens[1],
                    int(tokens[-1].strip(" ,")),
                )
            )
    return out


class SemanticMesh:
    """The semantic mesh with each face's semantic id (from its vertex colour)."""

    def __init__(self, mesh: MeshScene, annotations: Sequence[SemanticAnnotation]) -> None:
        self.mesh = mesh
        color_ints = (
            (mesh.face_rgb[:, 0].astype(np.uint32) << 16)
            | (mesh.face_rgb[:, 1].astype(np.uint32) << 8)
            | mesh.face_rgb[:, 2].astype(np.uint32)
        )
        to_id: Dict[int, int] = {0: 0}  # the "Unknown" object
        for a in annotations:
            to_id[a.color] = a.instance_id
        next_id = max(to_id.values()) + 1
        ids = np.zeros(color_ints.shape[0], dtype=np.uint32)
        uniq, first, inverse = np.unique(color_ints, return_index=True, return_inverse=True)
        uniq_ids = np.zeros(uniq.shape[0], dtype=np.uint32)
        for k in np.argsort(first):  # unknown colours get new ids in order of appearance
            c = int(uniq[k])
            if c not in to_id:
                to_id[c] = next_id
                next_id += 1
            uniq_ids[k] = to_id[c]
        ids = uniq_ids[inverse.reshape(-1)]
        self.face_ids = ids

    def aabbs(self) -> Dict[int, Tuple[Array, Array]]:
        """Per semantic id, the AABB of every vertex of its faces (metres)."""
        out: Dict[int, Tuple[Array, Array]] = {}
        faces = self.mesh.faces
        if faces.shape[0] == 0:
            return out
        order = np.argsort(self.face_ids, kind="stable")
        sorted_ids = self.face_ids[order]
        bounds = np.flatnonzero(np.diff(sorted_ids)) + 1
        for chunk in np.split(order, bounds):
            pts = self.mesh.vertices[faces[chunk].reshape(-1)]
            out[int(self.face_ids[chunk[0]])] = (pts.min(axis=0), pts.max(axis=0))
        return out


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
        if rows:
            self.free = np.array([[ch == "." for ch in row] for row in rows], dtype=bool)
        else:
            self.free = np.zeros((0, 0), dtype=bool)
        self.nz, self.nx = self.free.shape
        self._cache: Dict[Tuple[int, int], Tuple[Array, Array]] = {}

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

    def bounds(self) -> Tuple[Array, Array]:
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

    def snap(self, p: Array) -> Optional[Array]:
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

    def is_navigable(self, p: Array, max_y_delta: float) -> bool:
        if not np.all(np.isfinite(p)):
            return False
        return self.is_free_xz(float(p[0]), float(p[2])) and abs(
            float(p[1]) - self.floor_y
        ) <= max_y_delta

    def _dijkstra(self, src: Tuple[int, int]) -> Tuple[Array, Array]:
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

    def _visible(self, a: Array, b: Array) -> bool:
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

    def path(self, start: Array, end: Array) -> Optional[List[Array]]:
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
