"""Stand-in for `habitat_sim.sensor` (habitat-sim 0.2.5 `src_python/habitat_sim/sensor.py`,
bound in `src/esp/bindings/SensorBindings.cpp`; defaults from `src/esp/sensor/Sensor.h`,
`VisualSensor.h`, `CameraSensor.h`)."""

from __future__ import annotations

import enum
from typing import Any, Sequence

import numpy as np


class SensorType(enum.Enum):
    """`habitat_sim.SensorType`."""

    NONE = 0
    COLOR = 1
    DEPTH = 2
    SEMANTIC = 4
    AUDIO = 6


class SensorSubType(enum.Enum):
    """`habitat_sim.SensorSubType`."""

    NONE = 0
    PINHOLE = 1
    ORTHOGRAPHIC = 2
    FISHEYE = 3
    EQUIRECTANGULAR = 4
    IMPULSERESPONSE = 5


def _vec(value: Sequence[float], n: int, dtype: Any) -> "np.ndarray[Any, Any]":
    arr = np.asarray(value, dtype=dtype).reshape(-1)
    if arr.size != n:
        raise TypeError(f"expected {n} components, got {arr.size}")
    return arr


class SensorSpec:
    """`habitat_sim.SensorSpec`: `uuid`, `sensor_type`, `sensor_subtype`, `position` (default
    `(0, 1.5, 0)`), `orientation` (Euler angles, radians, default zeros), `noise_model`."""

    def __init__(self) -> None:
        self.uuid = ""
        self.sensor_type = SensorType.NONE
        self.sensor_subtype = SensorSubType.NONE
        self._position = np.array([0.0, 1.5, 0.0], dtype=np.float32)
        self._orientation = np.zeros(3, dtype=np.float32)
        self.noise_model = "None"

    @property
    def position(self) -> "np.ndarray[Any, np.dtype[np.float32]]":
        return self._position

    @position.setter
    def position(self, value: Sequence[float]) -> None:
        self._position = _vec(value, 3, np.float32)

    @property
    def orientation(self) -> "np.ndarray[Any, np.dtype[np.float32]]":
        return self._orientation

    @orientation.setter
    def orientation(self, value: Sequence[float]) -> None:
        self._orientation = _vec(value, 3, np.float32)

    def is_visual_sensor_spec(self) -> bool:
        return False


class VisualSensorSpec(SensorSpec):
    """`habitat_sim.VisualSensorSpec`: `resolution` `[height, width]` (default 128 × 128),
    `channels` (4), `near` (0.01), `far` (1000), `gpu2gpu_transfer`, `clear_color`."""

    def __init__(self) -> None:
        super().__init__()
        self._resolution = np.array([128, 128], dtype=np.int32)
        self.channels = 4
        self.near = 0.01
        self.far = 1000.0
        self.gpu2gpu_transfer = False
        self.clear_color = (0.0, 0.0, 0.0, 1.0)

    @property
    def resolution(self) -> "np.ndarray[Any, np.dtype[np.int32]]":
        return self._resolution

    @resolution.setter
    def resolution(self, value: Sequence[int]) -> None:
        self._resolution = _vec(value, 2, np.int32)

    def is_visual_sensor_spec(self) -> bool:
        return True


class CameraSensorSpec(VisualSensorSpec):
    """`habitat_sim.CameraSensorSpec`: `hfov` in degrees (default 90; the real binding
    converts through `magnum.Deg`), `ortho_scale`; subtype PINHOLE by default."""

    def __init__(self) -> None:
        super().__init__()
        self.sensor_subtype = SensorSubType.PINHOLE
        self._hfov = 90.0
        self.ortho_scale = 0.1

    @property
    def hfov(self) -> float:
        return self._hfov

    @hfov.setter
    def hfov(self, value: Any) -> None:
        self._hfov = float(value)
