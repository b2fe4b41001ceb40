"""Stand-in for `habitat_sim.agent.agent` (habitat-sim 0.2.5
`src_python/habitat_sim/agent/agent.py` and its validators in `utils/validators.py`).

As in habitat-sim: `AgentState.position` is a float array, `rotation` a quaternion, a
coefficient list `[x, y, z, w]` or an array (validated to unit length, relative tolerance 1e-4);
`Agent.set_state` validates the state and turns a coefficient list into a quaternion with
`quat_from_coeffs`; `Agent.get_state` returns `position` as a float32 array, `rotation` as a
quaternion and `sensor_states[uuid]` as `SixDOFPose`s: position `agent + R_agent ·
spec.position`, rotation `R_agent · R_spec` with `R_spec` from `spec.orientation` (Euler x, y, z).
"""

from __future__ import annotations

from typing import Any, Dict, List, Optional, Union

import numpy as np

from .._quaternion import quaternion
from ..utils.common import quat_from_angle_axis, quat_from_coeffs, quat_rotate_vector


def _all_is_finite(what: str, value: Any) -> None:
    if not np.all(np.isfinite(value)):
        raise ValueError(f"{value} contains non-finite values which are forbidden in the {what}")


def _is_unit_length(what: str, value: Any, tol: float = 1e-4) -> None:
    if isinstance(value, quaternion):
        if not np.isclose(value.norm(), 1.0, rtol=tol, atol=0):
            raise ValueError(f"{value} is suppose to be a normalized quaternion but is not")
    else:
        arr = np.asarray(value)
        assert arr.ndim == 1
        if not np.isclose(np.linalg.norm(arr), 1.0, rtol=tol, atol=0):
            raise ValueError(f"{value} is not a unit length vector which is required for {what}")


class ActionSpec:
    """`habitat_sim.agent.ActionSpec` (name and actuation; the stand-in never acts)."""

    def __init__(self, name: str, actuation: Any = None) -> None:
        self.name = name
        self.actuation = actuation


class SixDOFPose:
    """`habitat_sim.agent.SixDOFPose`."""

    def __init__(self, position: Any = None, rotation: Any = None) -> None:
        self.position = np.zeros(3) if position is None else position
        self.rotation = quaternion(1, 0, 0, 0) if rotation is None else rotation
        _all_is_finite("position", self.position)
        _is_unit_length("rotation", self.rotation)


class AgentState:
    """`habitat_sim.AgentState` (an attrs class in habitat-sim: validators run at
    construction and in `Agent.set_state`, not on attribute assignment)."""

    def __init__(self, position: Any = None, rotation: Union[quaternion, List[float], Any] = None,
                 sensor_states: Optional[Dict[str, SixDOFPose]] = None) -> None:
        self.position = np.zeros(3) if position is None else position
        self.rotation = quaternion(1, 0, 0, 0) if rotation is None else rotation
        self.sensor_states: Dict[str, SixDOFPose] = {} if sensor_states is None else sensor_states
        self.validate()

    def validate(self) -> None:
        """What `attr.validate(state)` checks."""
        _all_is_finite("position of AgentState", self.position)
        _is_unit_length("rotation of AgentState", self.rotation)
        if not isinstance(self.sensor_states, dict):
            raise TypeError("sensor_states must be a dict")
        for k, v in self.sensor_states.items():
            if not isinstance(k, str):
                raise TypeError("sensor_states keys must be str")
            _all_is_finite("position", v.position)
            _is_unit_length("rotation", v.rotation)


def _default_action_space() -> Dict[str, ActionSpec]:
    return {
        "move_forward": ActionSpec("move_forward", {"amount": 0.25}),
        "turn_left": ActionSpec("turn_left", {"amount": 10.0}),
        "turn_right": ActionSpec("turn_right", {"amount": 10.0}),
    }


class AgentConfiguration:
    """`habitat_sim.agent.AgentConfiguration`: height 1.5, radius 0.1 by default."""

    def __init__(self, height: float = 1.5, radius: float = 0.1,
                 sensor_specifications: Optional[List[Any]] = None,
                 action_space: Optional[Dict[Any, ActionSpec]] = None,
                 body_type: str = "cylinder") -> None:
        self.height = height
        self.radius = radius
        self.sensor_specifications: List[Any] = list(sensor_specifications or [])
        self.action_space = action_space if action_space is not None else _default_action_space()
        self.body_type = body_type


def spec_rotation(orientation: Any) -> quaternion:
    """The sensor node's rotation from `spec.orientation` (`setTransformationFromSpec`:
    `rotateX`, then `rotateY`, then `rotateZ`, each about the parent's axes)."""
    ox, oy, oz = (float(v) for v in orientation)
    rx = quat_from_angle_axis(ox, np.array([1.0, 0.0, 0.0]))
    ry = quat_from_angle_axis(oy, np.array([0.0, 1.0, 0.0]))
    rz = quat_from_angle_axis(oz, np.array([0.0, 0.0, 1.0]))
    return rz * ry * rx


class Agent:
    """`habitat_sim.agent.Agent`: the body pose and its sensors' poses."""

    def __init__(self, agent_config: Optional[AgentConfiguration] = None) -> None:
        self.agent_config = agent_config if agent_config else AgentConfiguration()
        self._position = np.zeros(3, dtype=np.float32)
        self._rotation = quaternion(1, 0, 0, 0)
        self.initial_state: Optional[AgentState] = None

    def set_state(self, state: AgentState, reset_sensors: bool = True,
                  infer_sensor_states: bool = True, is_initial: bool = False) -> None:
        state.validate()
        if not isinstance(state.rotation, quaternion):
            state.rotation = quat_from_coeffs(state.rotation)
        if not infer_sensor_states:
            raise NotImplementedError("the stand-in places sensors from their specs only")
        self._position = np.asarray(state.position, dtype=np.float32).copy()
        self._rotation = quaternion(*state.rotation.components)
        if is_initial:
            self.initial_state = state

    def get_state(self) -> AgentState:
        state = AgentState.__new__(AgentState)
        state.position = self._position.copy()
        state.rotation = quaternion(*self._rotation.components)
        state.sensor_states = {}
        for spec in self.agent_config.sensor_specifications:
            off = quat_rotate_vector(self._rotation, np.asarray(spec.position, dtype=np.float64))
            state.sensor_states[spec.uuid] = SixDOFPose(
                (self._position.astype(np.float64) + off).astype(np.float32),
                self._rotation * spec_rotation(spec.orientation),
            )
        return state

    @property
    def state(self) -> AgentState:
        return self.get_state()

    @state.setter
    def state(self, new_state: AgentState) -> None:
        self.set_state(new_state)

    def close(self) -> None:
        pass
