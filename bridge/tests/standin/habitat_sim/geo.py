"""Stand-in for `habitat_sim.geo` (habitat-sim 0.2.5 `src_python/habitat_sim/geo.py`, the
constants bound in `src/esp/bindings/GeoBindings.cpp` and `BBox`/`OBB` of `Bindings.cpp` /
`GeoBindings.cpp`): the axis constants are numpy float32 arrays as the bindings return them."""

from __future__ import annotations

from typing import Any

import numpy as np

UP = np.array([0.0, 1.0, 0.0], dtype=np.float32)
GRAVITY = np.array([0.0, -1.0, 0.0], dtype=np.float32)
FRONT = np.array([0.0, 0.0, -1.0], dtype=np.float32)
BACK = np.array([0.0, 0.0, 1.0], dtype=np.float32)
LEFT = np.array([-1.0, 0.0, 0.0], dtype=np.float32)
RIGHT = np.array([1.0, 0.0, 0.0], dtype=np.float32)


class BBox:
    """An axis-aligned box (`box3f`): read-only `center` and `sizes`. An empty box (as HM3D
    annotations sometimes hold) has `min = +FLT_MAX`, `max = −FLT_MAX`, like Eigen's."""

    def __init__(self, lo: Any, hi: Any) -> None:
        self._lo = np.asarray(lo, dtype=np.float32)
        self._hi = np.asarray(hi, dtype=np.float32)

    @classmethod
    def empty(cls) -> "BBox":
        big = np.finfo(np.float32).max
        return cls([big] * 3, [-big] * 3)

    @classmethod
    def zero(cls) -> "BBox":
        """The box of habitat's default `OBB()` (centre 0, zero half-extents): what an HM3D
        annotation whose colour no vertex of the semantic mesh has keeps."""
        return cls([0.0] * 3, [0.0] * 3)

    @property
    def center(self) -> "np.ndarray[Any, np.dtype[np.float32]]":
        return ((self._lo.astype(np.float64) + self._hi) / 2.0).astype(np.float32)

    @property
    def sizes(self) -> "np.ndarray[Any, np.dtype[np.float32]]":
        with np.errstate(over="ignore"):  # an empty box: −FLT_MAX − FLT_MAX = −inf, as in Eigen
            return self._hi - self._lo


class OBB:
    """An oriented box: `center`, `sizes`, `half_extents`, `rotation` (coeffs `[x, y, z, w]`).
    The stand-in's boxes are axis-aligned (identity rotation)."""

    def __init__(self, box: BBox) -> None:
        self._box = box

    @property
    def center(self) -> "np.ndarray[Any, np.dtype[np.float32]]":
        return self._box.center

    @property
    def sizes(self) -> "np.ndarray[Any, np.dtype[np.float32]]":
        return self._box.sizes

    @property
    def half_extents(self) -> "np.ndarray[Any, np.dtype[np.float32]]":
        return self._box.sizes / 2.0

    @property
    def rotation(self) -> "np.ndarray[Any, np.dtype[np.float32]]":
        return np.array([0.0, 0.0, 0.0, 1.0], dtype=np.float32)

    def to_aabb(self) -> BBox:
        return self._box
