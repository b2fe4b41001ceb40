"""Pure pose conversions between the data files, the Rust side and habitat-sim.

Conventions (the same as `scope-core`'s `frame.rs`): the habitat frame is metres, right-handed,
y up; a body looks along its local −z with +x right and +y up; a yaw (heading) of 0 looks
along world −z and positive yaw turns left (a rotation about +y); a negative tilt pitches the
camera down (a rotation about the camera's +x).

Quaternions are plain 4-sequences and their order is always in the name: `xyzw` is what
GOAT-Bench files store and what habitat-sim's `quat_from_coeffs` reads (its "coeffs"); `wxyz`
is what A-EQA (OpenEQA) files store. Nothing here imports habitat_sim or numpy-quaternion.

habitat-sim 0.2.5 mounts every sensor at `agent_position + R_agent · spec.position` with the
rotation `R_agent · R_spec`, where `spec.orientation = [tilt, 0, 0]` is a rotation about x
(`Agent.get_state` builds `sensor_states` that way), so for the 3D-Mem sensor set-up
`camera = agent ⊗ tilt` and `camera_position = agent_position + R_agent · (0, h, 0)`.
"""

from __future__ import annotations

import math
from typing import Any, List, Sequence, Tuple

import numpy as np

Quat = List[float]
Vec3 = List[float]


class PoseError(ValueError):
    """A rotation or position that is not usable (zero norm, non-finite, wrong length)."""


def _check(values: Sequence[float], n: int, what: str) -> List[float]:
    try:
        out = [float(v) for v in values]
    except (TypeError, ValueError) as e:
        raise PoseError(f"{what} must be {n} numbers: {e}") from e
    if len(out) != n:
        raise PoseError(f"{what} must have {n} components, not {len(out)}")
    if not all(math.isfinite(v) for v in out):
        raise PoseError(f"{what} {out} has a non-finite component")
    return out


def normalize_xyzw(q: Sequence[float]) -> Quat:
    """The unit quaternion along `q` (order `[x, y, z, w]`), with w ≥ 0.

    Raises:
        PoseError: for a quaternion of (near) zero norm or with a non-finite component.
    """
    x, y, z, w = _check(q, 4, "quaternion")
    n = math.sqrt(x * x + y * y + z * z + w * w)
    if n < 1e-9:
        raise PoseError(f"quaternion {[x, y, z, w]} has zero norm")
    s = 1.0 / n if w >= 0.0 else -1.0 / n
    return [x * s, y * s, z * s, w * s]


def xyzw_from_wxyz(q: Sequence[float]) -> Quat:
    """Reorders an A-EQA `[w, x, y, z]` quaternion to `[x, y, z, w]` (no normalisation)."""
    w, x, y, z = _check(q, 4, "quaternion")
    return [x, y, z, w]


def wxyz_from_xyzw(q: Sequence[float]) -> Quat:
    """Reorders an `[x, y, z, w]` quaternion to `[w, x, y, z]` (no normalisation)."""
    x, y, z, w = _check(q, 4, "quaternion")
    return [w, x, y, z]


def quat_mul_xyzw(a: Sequence[float], b: Sequence[float]) -> Quat:
    """The Hamilton product `a ⊗ b` (apply `b` first, then `a`), both `[x, y, z, w]`."""
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return [
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
        aw * bw - ax * bx - ay * by - az * bz,
    ]


def conjugate_xyzw(q: Sequence[float]) -> Quat:
    """The conjugate (the inverse of a unit quaternion)."""
    x, y, z, w = q
    return [-x, -y, -z, w]


def rotate_xyzw(q: Sequence[float], v: Sequence[float]) -> Vec3:
    """Rotates the vector `v` by the unit quaternion `q` (`[x, y, z, w]`)."""
    x, y, z, w = q
    vx, vy, vz = v
    # t = 2 · (q.xyz × v); v' = v + w·t + q.xyz × t
    tx = 2.0 * (y * vz - z * vy)
    ty = 2.0 * (z * vx - x * vz)
    tz = 2.0 * (x * vy - y * vx)
    return [
        vx + w * tx + (y * tz - z * ty),
        vy + w * ty + (z * tx - x * tz),
        vz + w * tz + (x * ty - y * tx),
    ]


def yaw_quat_xyzw(yaw_rad: float) -> Quat:
    """The rotation about +y by `yaw_rad` (0 looks along −z, positive turns left)."""
    h = 0.5 * float(yaw_rad)
    return [0.0, math.sin(h), 0.0, math.cos(h)]


def tilt_quat_xyzw(tilt_rad: float) -> Quat:
    """The rotation about +x by `tilt_rad` (negative looks down), as `orientation=[tilt,0,0]`."""
    h = 0.5 * float(tilt_rad)
    return [math.sin(h), 0.0, 0.0, math.cos(h)]


def yaw_of_xyzw(q: Sequence[float]) -> float:
    """The heading (radians, in (−π, π]) of a rotation: the yaw of its forward (−z) axis
    projected onto the floor; 0 when the forward axis is vertical."""
    fx, _, fz = rotate_xyzw(normalize_xyzw(q), (0.0, 0.0, -1.0))
    if abs(fx) < 1e-9 and abs(fz) < 1e-9:
        return 0.0
    return math.atan2(-fx, -fz)


def yaw_of_wxyz(q: Sequence[float]) -> float:
    """The heading of an A-EQA `[w, x, y, z]` rotation."""
    return yaw_of_xyzw(xyzw_from_wxyz(q))


def camera_from_agent(
    position: Sequence[float],
    rotation_xyzw: Sequence[float],
    sensor_height_m: float,
    tilt_rad: float,
) -> Tuple[Vec3, Quat]:
    """The camera pose habitat-sim gives a sensor at `UP · sensor_height_m`, orientation
    `[tilt_rad, 0, 0]`, on an agent at (`position`, `rotation_xyzw`)."""
    p = _check(position, 3, "position")
    r = normalize_xyzw(rotation_xyzw)
    off = rotate_xyzw(r, (0.0, float(sensor_height_m), 0.0))
    cam_rot = normalize_xyzw(quat_mul_xyzw(r, tilt_quat_xyzw(tilt_rad)))
    return [p[0] + off[0], p[1] + off[1], p[2] + off[2]], cam_rot


def agent_from_camera(
    position: Sequence[float],
    rotation_xyzw: Sequence[float],
    sensor_height_m: float,
    tilt_rad: float,
) -> Tuple[Vec3, Quat]:
    """The agent pose that puts the configured sensor exactly at the camera pose
    `world_from_camera` = (`position`, `rotation_xyzw`): the inverse of
    :func:`camera_from_agent`. For an upright camera pitched by `tilt_rad` the agent rotation is
    the pure yaw and its position the floor point `position − UP · sensor_height_m`."""
    c = _check(position, 3, "position")
    cam = normalize_xyzw(rotation_xyzw)
    r = normalize_xyzw(quat_mul_xyzw(cam, conjugate_xyzw(tilt_quat_xyzw(tilt_rad))))
    off = rotate_xyzw(r, (0.0, float(sensor_height_m), 0.0))
    return [c[0] - off[0], c[1] - off[1], c[2] - off[2]], r


def rotation_to_xyzw(rotation: Any) -> Quat:
    """The `[x, y, z, w]` coefficients of a rotation as habitat-sim hands it out.

    Accepts what habitat-sim 0.2.5 uses: a numpy-quaternion `quaternion` (attributes `w`, `x`,
    `y`, `z`; `AgentState.rotation` and `SixDOFPose.rotation` after `get_state`), a magnum
    `Quaternion` (attributes `scalar`, `vector`) and a coefficient sequence `[x, y, z, w]`
    (what `quat_to_coeffs` returns and `set_state` accepts).
    """
    if all(hasattr(rotation, a) for a in ("w", "x", "y", "z")) and not isinstance(
        rotation, np.ndarray
    ):
        return normalize_xyzw([rotation.x, rotation.y, rotation.z, rotation.w])
    if hasattr(rotation, "scalar") and hasattr(rotation, "vector"):
        v = rotation.vector
        return normalize_xyzw([v[0], v[1], v[2], rotation.scalar])
    return normalize_xyzw(list(np.asarray(rotation, dtype=np.float64).reshape(-1)))


def position_array(position: Sequence[float]) -> "np.ndarray[Any, np.dtype[np.float32]]":
    """A habitat position (`np.float32` array of 3), as `AgentState.position` holds it."""
    return np.asarray(_check(position, 3, "position"), dtype=np.float32)
