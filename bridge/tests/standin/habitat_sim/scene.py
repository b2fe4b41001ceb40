"""Stand-in for `habitat_sim.scene` (habitat-sim 0.2.5 `src_python/habitat_sim/scene.py`, bound
in `src/esp/bindings/SceneBindings.cpp`): the semantic scene's read-only objects."""

from __future__ import annotations

from typing import Any, List, Optional

from .geo import OBB, BBox


class SemanticCategory:
    """`habitat_sim.scene.SemanticCategory`: `name(mapping="")`, `index(mapping="")`."""

    def __init__(self, name: str, index: int) -> None:
        self._name = name
        self._index = index

    def name(self, mapping: str = "") -> str:
        return self._name

    def index(self, mapping: str = "") -> int:
        return self._index


class SemanticRegion:
    """`habitat_sim.scene.SemanticRegion`: `id` (`<level>_<region>`), `category`, `aabb`,
    `objects`."""

    def __init__(self, id: str, category: Optional[SemanticCategory]) -> None:
        self._id = id
        self._category = category
        self._objects: List["SemanticObject"] = []

    @property
    def id(self) -> str:
        return self._id

    @property
    def category(self) -> Optional[SemanticCategory]:
        return self._category

    @property
    def objects(self) -> List["SemanticObject"]:
        return list(self._objects)

    @property
    def aabb(self) -> BBox:
        return BBox.empty()


class SemanticObject:
    """`habitat_sim.scene.SemanticObject`: `id`, `semantic_id`, `category`, `aabb`, `obb`,
    `region` (None when the object is in no region)."""

    def __init__(self, id: str, semantic_id: int, category: Optional[SemanticCategory],
                 box: BBox, region: Optional[SemanticRegion]) -> None:
        self._id = id
        self._semantic_id = semantic_id
        self._category = category
        self._box = box
        self._region = region

    @property
    def id(self) -> str:
        return self._id

    @property
    def semantic_id(self) -> int:
        return self._semantic_id

    @property
    def category(self) -> Optional[SemanticCategory]:
        return self._category

    @property
    def aabb(self) -> BBox:
        return self._box

    @property
    def obb(self) -> OBB:
        return OBB(self._box)

    @property
    def region(self) -> Optional[SemanticRegion]:
        return self._region


class SemanticScene:
    """`habitat_sim.scene.SemanticScene`: `objects`, `regions`, `categories`, `levels`."""

    def __init__(self) -> None:
        self._objects: List[Optional[SemanticObject]] = []
        self._regions: List[SemanticRegion] = []
        self._categories: List[SemanticCategory] = []

    @property
    def objects(self) -> List[Optional[SemanticObject]]:
        return list(self._objects)

    @property
    def regions(self) -> List[SemanticRegion]:
        return list(self._regions)

    @property
    def categories(self) -> List[SemanticCategory]:
        return list(self._categories)

    @property
    def levels(self) -> List[Any]:
        return []


__all__ = ["SemanticCategory", "SemanticObject", "SemanticRegion", "SemanticScene"]
