"""Stand-in for `habitat_sim.utils.common` (habitat-sim 0.2.5
`src_python/habitat_sim/utils/common.py`): the quaternion helpers, with the same coefficient
order — "coeffs" are `[x, y, z, w]` (`[b, c, d, a]` for `q = a + bi + cj + dk`)."""

from __future__ import annotations

from typing import Any, Sequence, Union

import numpy as np

from .._quaternion import quaternion


def quat_from_coeffs(coeffs: Union[Sequence[float], "np.ndarray[Any, Any]"]) -> quaternion:
    """`[x, y, z, w]` → quaternion."""
    q = quaternion(1, 0, 0, 0)
    q.real = coeffs[3]
    q.imag = coeffs[0:3]
    return q


def quat_to_coeffs(quat: quaternion) -> "np.ndarray[Any, np.dtype[np.float64]]":
    """quaternion → `[x, y, z, w]`."""
    coeffs = np.empty(4)
    coeffs[0:3] = quat.imag
    coeffs[3] = quat.real
    return coeffs


def quat_from_angle_axis(theta: float, axis: "np.ndarray[Any, Any]") -> quaternion:
    """The rotation by `theta` radians about `axis`."""
    a = np.asarray(axis, dtype=np.float64)
    a = a / np.linalg.norm(a)
    s = np.sin(0.5 * theta)
    return quaternion(np.cos(0.5 * theta), *(a * s))


def quat_rotate_vector(q: quaternion, v: "np.ndarray[Any, Any]") -> "np.ndarray[Any, Any]":
    """`(q * (0, v) * q⁻¹).imag`."""
    vq = quaternion(0, 0, 0, 0)
    vq.imag = v
    return (q * vq * q.inverse()).imag
