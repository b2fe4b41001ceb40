"""A stand-in for habitat-sim 0.2.5, for the bridge's tests only.

It shadows `habitat_sim` when `bridge/tests/standin` is on `sys.path` (the tests put it on the
bridge server's `PYTHONPATH`); it is never installed. It mirrors, by name, type, signature,
dtype and convention, exactly the subset of habitat-sim 0.2.5's Python API the bridge touches,
so the real package drops in unchanged. What each name mirrors (paths in the habitat-sim
v0.2.5 tree):

| stand-in                     | habitat-sim 0.2.5                                              |
|------------------------------|----------------------------------------------------------------|
| `__version__ = "0.2.5"`      | `src_python/habitat_sim/__init__.py`                           |
| `SimulatorConfiguration`     | `src_python/habitat_sim/sim.py`, `src/esp/bindings/SimBindings.cpp` |
| `Configuration`, `Simulator` | `src_python/habitat_sim/simulator.py`                          |
| `agent.AgentConfiguration`, `AgentState`, `SixDOFPose`, `Agent` | `src_python/habitat_sim/agent/agent.py`, `utils/validators.py` |
| `CameraSensorSpec`, `SensorType`, `SensorSubType`, `SensorSpec`, `VisualSensorSpec` | `src_python/habitat_sim/sensor.py`, `src/esp/bindings/SensorBindings.cpp`, `src/esp/sensor/{Sensor,VisualSensor,CameraSensor}.h` |
| `PathFinder`, `ShortestPath`, `MultiGoalShortestPath` | `src_python/habitat_sim/nav/__init__.py`, `src/esp/bindings/ShortestPathBindings.cpp`, `src/esp/nav/PathFinder.cpp` |
| `scene.SemanticScene`, `SemanticObject`, `SemanticRegion`, `SemanticCategory` | `src_python/habitat_sim/scene.py`, `src/esp/bindings/SceneBindings.cpp` |
| `geo.UP` (and the other axes), `geo.BBox`, `geo.OBB` | `src_python/habitat_sim/geo.py`, `src/esp/bindings/{Bindings,GeoBindings}.cpp` |
| `utils.common.quat_from_coeffs`, `quat_to_coeffs`, `quat_from_angle_axis`, `quat_rotate_vector` | `src_python/habitat_sim/utils/common.py` |
| `_quaternion.quaternion`     | numpy-quaternion's `quaternion.quaternion` (habitat's rotation type) |
| `_world` (scene and grid readers) | `src/esp/scene/HM3DSemanticScene.cpp` (`ID.semantic.txt`), `src/esp/assets/GenericSemanticMeshData.cpp` (vertex colour → id), `src/esp/nav/PathFinder.cpp` (what the grid stands in for) |

It reads an HM3D v0.2 scene folder as habitat does — `ID.basis.glb` for colour and depth,
`ID.semantic.glb` + `ID.semantic.txt` for semantic ids and `semantic_scene` — with `trimesh`,
and renders by ray casting with Embree (`trimesh.ray.ray_pyembree`, package `embreex`; no
fallback to a slow caster). Instead of a Recast navmesh it plans on a navigability grid stored
at `ID.basis.navmesh` (the formats are in `_world.py`; scope-sim's `hm3d_export` writes such
folders from generated houses, `tests/scenes.py` the test room). It sets
`__scope_standin__ = True`, which the bridge reports in its `hello` reply.
"""

from __future__ import annotations

__version__ = "0.2.5"
__scope_standin__ = True

from . import agent, geo, nav, scene, sensor, sim, simulator, utils  # noqa: E402
from .agent import Agent, AgentConfiguration, AgentState, SixDOFPose  # noqa: E402
from .nav import MultiGoalShortestPath, PathFinder, ShortestPath  # noqa: E402
from .sensor import (  # noqa: E402
    CameraSensorSpec,
    SensorSpec,
    SensorSubType,
    SensorType,
    VisualSensorSpec,
)
from .sim import SimulatorConfiguration  # noqa: E402
from .simulator import Configuration, Simulator  # noqa: E402

__all__ = [
    "Agent",
    "AgentConfiguration",
    "AgentState",
    "CameraSensorSpec",
    "Configuration",
    "MultiGoalShortestPath",
    "PathFinder",
    "SensorSpec",
    "SensorSubType",
    "SensorType",
    "ShortestPath",
    "Simulator",
    "SimulatorConfiguration",
    "SixDOFPose",
    "VisualSensorSpec",
    "agent",
    "geo",
    "nav",
    "scene",
    "sensor",
    "sim",
    "simulator",
    "utils",
]
