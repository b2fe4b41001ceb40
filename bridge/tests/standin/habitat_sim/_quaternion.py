"""A stand-in for numpy-quaternion's `quaternion.quaternion`, the rotation type habitat-sim 0.2.5
hands out (`AgentState.rotation`, `SixDOFPose.rotation` after `Agent.get_state`).

Only what code written against habitat-sim touches: the constructor `quaternion(w, x, y, z)`,
the attributes `w`, `x`, `y`, `z`, `real`, `imag` (settable, as `quat_from_coeffs` uses them),
`components`, `norm()` (numpy-quaternion's Cayley norm, the *squared* magnitude), `absolute()`,
`conjugate()`, `inverse()`, `normalized()` and the Hamilton product `*`.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np


class quaternion:  # noqa: N801 - the name numpy-quaternion uses
    """`w + x·i + y·j + z·k`."""

    __slots__ = ("w", "x", "y", "z")

    def __init__(self, w: float = 0.0, x: float = 0.0, y: float = 0.0, z: float = 0.0) -> None:
        self.w = float(w)
        self.x = float(x)
        self.y = float(y)
        self.z = float(z)

    @property
    def real(self) -> float:
        return self.w

    @real.setter
    def real(self, value: float) -> None:
        self.w = float(value)

    @property
    def imag(self) -> "np.ndarray[Any, np.dtype[np.float64]]":
        return np.array([self.x, self.y, self.z], dtype=np.float64)

    @imag.setter
    def imag(self, value: Any) -> None:
        self.x, self.y, self.z = (float(v) for v in value)

    @property
    def components(self) -> "np.ndarray[Any, np.dtype[np.float64]]":
        return np.array([self.w, self.x, self.y, self.z], dtype=np.float64)

    def norm(self) -> float:
        """The Cayley norm `w² + x² + y² + z²` (numpy-quaternion's `norm`)."""
        return self.w * self.w + self.x * self.x + self.y * self.y + self.z * self.z

    def absolute(self) -> float:
        return math.sqrt(self.norm())

    def conjugate(self) -> "quaternion":
        return quaternion(self.w, -self.x, -self.y, -self.z)

    def inverse(self) -> "quaternion":
        n = self.norm()
        c = self.conjugate()
        return quaternion(c.w / n, c.x / n, c.y / n, c.z / n)

    def normalized(self) -> "quaternion":
        a = self.absolute()
        return quaternion(self.w / a, self.x / a, self.y / a, self.z / a)

    def __mul__(self, o: Any) -> "quaternion":
        if isinstance(o, quaternion):
            return quaternion(
                self.w * o.w - self.x * o.x - self.y * o.y - self.z * o.z,
                self.w * o.x + self.x * o.w + self.y * o.z - self.z * o.y,
                self.w * o.y - self.x * o.z + self.y * o.w + self.z * o.x,
                self.w * o.z + self.x * o.y - self.y * o.x + self.z * o.w,
            )
        s = float(o)
        return quaternion(self.w * s, self.x * s, self.y * s, self.z * s)

    def __rmul__(self, o: Any) -> "quaternion":
        return self * float(o)

    def __eq__(self, o: object) -> bool:
        return isinstance(o, quaternion) and bool(np.all(self.components == o.components))

    def __repr__(self) -> str:
        return f"quaternion({self.w}, {self.x}, {self.y}, {self.z})"


def as_rotation_matrix(q: quaternion) -> "np.ndarray[Any, np.dtype[np.float64]]":
    """The 3 × 3 rotation matrix of a unit quaternion (numpy-quaternion's helper)."""
    u = q.normalized()
    w, x, y, z = u.w, u.x, u.y, u.z
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )
