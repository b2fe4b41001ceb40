"""Test scenes for the stand-in: one room, laid out with HM3D's file names.

The room is 6 m (x) × 4 m (z) × 2.5 m, floor at y = 0. A partition wall runs from the north
wall (z = 0) to z = 2.5 at x = 3.0–3.1, so the two halves join only through the gap
z ∈ [2.5, 4]. A closed closet (x > 4.9, z < 1.1) is a navmesh island. A chair and a table
stand in the room. Semantic ids: floor 1, ceiling 2, walls 3 (west), 4 (east), 5 (north),
6 (south), chair 7, table 8, partition 9, closet walls 10.

`write_scene(folder, semantic=True)` writes an HM3D-style folder: `00800-TEST/TEST.basis.glb`
(the boxes as a binary glTF built with trimesh, vertex colours `COLORS`), `TEST.basis.navmesh`
(the grid, cell 0.1 m, obstacles grown by the agent radius 0.1 m) and, with `semantic`,
`TEST.semantic.glb` (the same boxes coloured `semantic_color(id)`) and `TEST.semantic.txt`
(HM3D's annotations: every id above, plus `PICTURE`, annotated but without geometry).
"""

from __future__ import annotations

import json
import math
import os
from typing import Any, Dict, List, Tuple

ROOM_X = 6.0
ROOM_Z = 4.0
ROOM_Y = 2.5
CELL = 0.1
RADIUS = 0.1

FLOOR, CEILING, WEST, EAST, NORTH, SOUTH, CHAIR, TABLE, PARTITION, CLOSET = range(1, 11)

COLORS = {
    FLOOR: [100, 100, 100],
    CEILING: [200, 200, 200],
    WEST: [180, 30, 30],
    EAST: [30, 180, 30],
    NORTH: [30, 30, 180],
    SOUTH: [180, 180, 30],
    CHAIR: [0, 200, 0],
    TABLE: [120, 60, 0],
    PARTITION: [60, 60, 60],
    CLOSET: [90, 0, 90],
}

Box = Tuple[List[float], List[float], int]

#: Footprints (x0, z0, x1, z1) of the obstacles standing on the floor.
OBSTACLES = {
    PARTITION: (3.0, 0.0, 3.1, 2.5),
    CHAIR: (2.0, 0.5, 2.6, 1.1),
    TABLE: (4.0, 2.5, 5.0, 3.5),
}
CLOSET_WALLS = [(4.8, 0.0, 4.9, 1.2), (4.8, 1.1, 6.0, 1.2)]
HEIGHTS = {PARTITION: ROOM_Y, CHAIR: 0.9, TABLE: 0.8, CLOSET: ROOM_Y}


def boxes() -> List[Box]:
    """Every box of the room: (min, max, semantic id)."""
    t = 0.1
    out: List[Box] = [
        ([0.0, -t, 0.0], [ROOM_X, 0.0, ROOM_Z], FLOOR),
        ([0.0, ROOM_Y, 0.0], [ROOM_X, ROOM_Y + t, ROOM_Z], CEILING),
        ([-t, -t, -t], [0.0, ROOM_Y + t, ROOM_Z + t], WEST),
        ([ROOM_X, -t, -t], [ROOM_X + t, ROOM_Y + t, ROOM_Z + t], EAST),
        ([0.0, -t, -t], [ROOM_X, ROOM_Y + t, 0.0], NORTH),
        ([0.0, -t, ROOM_Z], [ROOM_X, ROOM_Y + t, ROOM_Z + t], SOUTH),
    ]
    for sid, (x0, z0, x1, z1) in OBSTACLES.items():
        out.append(([x0, 0.0, z0], [x1, HEIGHTS[sid], z1], sid))
    for x0, z0, x1, z1 in CLOSET_WALLS:
        out.append(([x0, 0.0, z0], [x1, ROOM_Y, z1], CLOSET))
    return out


def _dist_to_rect(x: float, z: float, r: Tuple[float, float, float, float]) -> float:
    x0, z0, x1, z1 = r
    dx = max(x0 - x, 0.0, x - x1)
    dz = max(z0 - z, 0.0, z - z1)
    return math.hypot(dx, dz)


def navmesh_rows() -> List[str]:
    """The grid: a cell is free when its centre keeps the agent radius from every wall."""
    rects = list(OBSTACLES.values()) + CLOSET_WALLS
    rows: List[str] = []
    for r in range(int(round(ROOM_Z / CELL))):
        z = (r + 0.5) * CELL
        row = []
        for c in range(int(round(ROOM_X / CELL))):
            x = (c + 0.5) * CELL
            inside = RADIUS < x < ROOM_X - RADIUS and RADIUS < z < ROOM_Z - RADIUS
            clear = all(_dist_to_rect(x, z, rect) > RADIUS for rect in rects)
            row.append("." if inside and clear else "#")
        rows.append("".join(row))
    return rows


#: Category and region (room) of each semantic id, as `ID.semantic.txt` lists them.
CATEGORIES = {
    FLOOR: ("floor", 1),
    CEILING: ("ceiling", 1),
    WEST: ("wall", 1),
    EAST: ("wall", 1),
    NORTH: ("wall", 1),
    SOUTH: ("wall", 1),
    CHAIR: ("chair", 1),
    TABLE: ("table", 1),
    PARTITION: ("wall", -1),
    CLOSET: ("wall", 2),
}
#: An annotation without geometry: no vertex of the semantic mesh has its colour, so habitat
#: leaves it the default (zero) box, as some HM3D annotations are.
PICTURE = 11
ANNOTATED_ONLY = {PICTURE: ("picture", 1)}


def semantic_color(sid: int) -> Tuple[int, int, int]:
    """The semantic-mesh colour of an id (scope-sim's `hm3d_export::semantic_color`)."""
    v = (sid * 0x5BD1E9) & 0xFFFFFF
    return (v >> 16) & 0xFF, (v >> 8) & 0xFF, v & 0xFF


def category_index(category: str) -> int:
    """habitat's HM3D category index: order of first appearance in `ID.semantic.txt`, after
    "Unknown" (0)."""
    seen = ["Unknown"]
    for _, (cat, _) in sorted({**CATEGORIES, **ANNOTATED_ONLY}.items()):
        if cat not in seen:
            seen.append(cat)
    return seen.index(category)


def semantic_txt() -> str:
    """The content of `TEST.semantic.txt` (HM3D's format)."""
    lines = ["HM3D Semantic Annotations"]
    for sid, (cat, region) in sorted({**CATEGORIES, **ANNOTATED_ONLY}.items()):
        r, g, b = semantic_color(sid)
        lines.append(f'{sid},{r:02X}{g:02X}{b:02X},"{cat}",{region}')
    return "\n".join(lines) + "\n"


def _glb(colors: Dict[int, Tuple[int, int, int]]) -> bytes:
    """The room as a binary glTF: one node per box (`<category>_<id>`), vertex colours
    `colors[id]`."""
    import numpy as np
    import trimesh

    scene = trimesh.Scene()
    for k, (lo, hi, sid) in enumerate(boxes()):
        lo_a, hi_a = np.asarray(lo, dtype=np.float64), np.asarray(hi, dtype=np.float64)
        transform = np.eye(4)
        transform[:3, 3] = (lo_a + hi_a) / 2
        box = trimesh.creation.box(extents=hi_a - lo_a, transform=transform)
        rgba = np.array([*colors[sid], 255], dtype=np.uint8)
        box.visual = trimesh.visual.ColorVisuals(box, vertex_colors=np.tile(rgba, (len(box.vertices), 1)))
        name = f"{CATEGORIES[sid][0]}_{sid}_{k}"
        scene.add_geometry(box, node_name=name, geom_name=name)
    data: bytes = scene.export(file_type="glb")  # type: ignore[no-untyped-call]  # trimesh's
    return data


def write_scene(folder: str, semantic: bool = True) -> Dict[str, str]:
    """Writes the scene files; returns their paths (`scene`, `navmesh`, and with `semantic`
    `semantic_glb`, `semantic_txt`)."""
    d = os.path.join(folder, "00800-TEST")
    os.makedirs(d, exist_ok=True)
    paths = {
        "scene": os.path.join(d, "TEST.basis.glb"),
        "navmesh": os.path.join(d, "TEST.basis.navmesh"),
    }
    with open(paths["scene"], "wb") as fh:
        fh.write(_glb({sid: (c[0], c[1], c[2]) for sid, c in COLORS.items()}))
    with open(paths["navmesh"], "w", encoding="utf-8") as fh:
        json.dump(
            {
                "format": "scope-standin-navmesh/1",
                "cell_m": CELL,
                "origin_xz": [0.0, 0.0],
                "floor_y": 0.0,
                "rows": navmesh_rows(),
            },
            fh,
        )
    if semantic:
        paths["semantic_glb"] = os.path.join(d, "TEST.semantic.glb")
        paths["semantic_txt"] = os.path.join(d, "TEST.semantic.txt")
        with open(paths["semantic_glb"], "wb") as fh:
            fh.write(_glb({sid: semantic_color(sid) for sid in COLORS}))
        with open(paths["semantic_txt"], "w", encoding="utf-8") as fh:
            fh.write(semantic_txt())
    return paths
