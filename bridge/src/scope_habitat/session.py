"""One `habitat_sim.Simulator` and the queries the bridge serves on it.

:class:`HabitatSession` is handed the `habitat_sim` module (the real one, or the tests'
stand-in) and touches only habitat-sim 0.2.5's public Python API, configured exactly as
3D-Mem's `make_semantic_cfg` / `make_simple_cfg` do:

* `SimulatorConfiguration`: `scene_id`, `scene_dataset_config_file`, `load_semantic_mesh`
  (only with the semantic sensor);
* `AgentConfiguration` (`height`, `radius`) with three `CameraSensorSpec`s, uuids
  `color_sensor`, `depth_sensor`, `semantic_sensor`, `resolution = [height, width]`,
  `position = geo.UP · sensor_height`, `orientation = [tilt, 0, 0]`, `hfov` in degrees; A-EQA's
  fallback drops the semantic sensor when `ID.semantic.glb` or `ID.semantic.txt` is missing;
* then `pathfinder.seed(seed)`, `pathfinder.load_nav_mesh(navmesh)`, `initialize_agent(0)`.

Rendering teleports the agent (`AgentState` with `position` a float32 array and `rotation` the
coefficient list `[x, y, z, w]`, which `Agent.set_state` turns into a quaternion with
`quat_from_coeffs`), then reads `get_sensor_observations()` and the camera pose from
`get_state().sensor_states["depth_sensor"]`.
"""

from __future__ import annotations

import logging
import math
import os
from dataclasses import dataclass, replace
from types import ModuleType
from typing import Any, Dict, List, Mapping, Optional, Sequence, Tuple

import numpy as np

from . import poses
from .protocol import Status, vec3
from .settings import SceneRequest, semantic_files

log = logging.getLogger("scope_habitat.session")

COLOR_UUID = "color_sensor"
DEPTH_UUID = "depth_sensor"
SEMANTIC_UUID = "semantic_sensor"


class Failure(Exception):
    """A request that failed with a status code; `details` go into the error body."""

    def __init__(self, status: Status, message: str, **details: Any) -> None:
        super().__init__(message)
        self.status = status
        self.message = message
        self.details = details


def _point(value: Any, what: str) -> "np.ndarray[Any, np.dtype[np.float32]]":
    if not isinstance(value, (list, tuple)) or len(value) != 3:
        raise Failure(Status.BAD_REQUEST, f"`{what}` must be a list of 3 numbers")
    if not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in value):
        raise Failure(Status.BAD_REQUEST, f"`{what}` must be a list of 3 numbers")
    arr = np.asarray(value, dtype=np.float32)
    if not np.all(np.isfinite(arr)):
        raise Failure(Status.BAD_REQUEST, f"`{what}` must be finite")
    return arr


def _points(value: Any, what: str) -> List["np.ndarray[Any, np.dtype[np.float32]]"]:
    if not isinstance(value, list) or not value:
        raise Failure(Status.BAD_REQUEST, f"`{what}` must be a non-empty list of points")
    return [_point(v, f"{what}[{i}]") for i, v in enumerate(value)]


def _finite_vec(v: Any) -> bool:
    try:
        arr = np.asarray(v, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError):
        return False
    return arr.size == 3 and bool(np.all(np.isfinite(arr)))


@dataclass
class Loaded:
    """The simulator of the loaded scene and what it was loaded with."""

    sim: Any
    agent: Any
    request: SceneRequest
    semantic: bool
    semantic_reason: str


@dataclass
class Rendered:
    """One render: the observations (habitat's views, valid until the next render) and poses."""

    observations: Mapping[str, Any]
    agent_position: List[float]
    agent_rotation_xyzw: List[float]
    camera_position: List[float]
    camera_rotation_xyzw: List[float]
    semantic: bool


class HabitatSession:
    """Owns at most one `habitat_sim.Simulator` at a time."""

    def __init__(self, habitat_sim: ModuleType) -> None:
        self.hs = habitat_sim
        self.loaded: Optional[Loaded] = None
        #: Number of simulators created so far (the current scene's "epoch"; 0: none yet).
        self.epoch = 0

    # ---- scene -------------------------------------------------------------------------

    def _config(self, req: SceneRequest, semantic: bool) -> Any:
        hs = self.hs
        sim_cfg = hs.SimulatorConfiguration()
        sim_cfg.scene_id = req.scene
        if req.scene_dataset_config is not None:
            sim_cfg.scene_dataset_config_file = req.scene_dataset_config
        if semantic:
            sim_cfg.load_semantic_mesh = True
        agent_cfg = hs.agent.AgentConfiguration()
        agent_cfg.height = req.agent.height_m
        agent_cfg.radius = req.agent.radius_m
        sensors = [(COLOR_UUID, hs.SensorType.COLOR), (DEPTH_UUID, hs.SensorType.DEPTH)]
        if semantic:
            sensors.append((SEMANTIC_UUID, hs.SensorType.SEMANTIC))
        specs = []
        s = req.sensor
        for uuid, sensor_type in sensors:
            spec = hs.CameraSensorSpec()
            spec.uuid = uuid
            spec.sensor_type = sensor_type
            spec.resolution = [s.height, s.width]
            spec.position = hs.geo.UP * s.sensor_height_m
            spec.orientation = [s.tilt_rad, 0.0, 0.0]
            spec.hfov = s.hfov_deg
            specs.append(spec)
        agent_cfg.sensor_specifications = specs
        return hs.Configuration(sim_cfg, [agent_cfg])

    def _semantic_choice(self, req: SceneRequest) -> Tuple[bool, str]:
        files = semantic_files(req.scene)
        missing = [p for p in (files["glb"], files["txt"]) if not os.path.isfile(p)]
        if req.semantic == "off":
            return False, "the request turned the semantic sensor off"
        if req.semantic == "on":
            if missing:
                raise Failure(
                    Status.SCENE_LOAD_FAILED,
                    "the semantic sensor was requested but these semantic files are missing: "
                    + ", ".join(missing),
                    missing=missing,
                )
            return True, "requested"
        if missing:
            return False, "semantic files missing (A-EQA fallback): " + ", ".join(missing)
        return True, "semantic files present"

    def load_scene(self, req: SceneRequest) -> Dict[str, Any]:
        """Loads (or reuses) the scene; returns the `load_scene` reply body."""
        needed = [("scene", req.scene), ("navmesh", req.navmesh)]
        if req.scene_dataset_config is not None:
            needed.append(("scene_dataset_config", req.scene_dataset_config))
        missing = [p for _, p in needed if not os.path.isfile(p)]
        if missing:
            raise Failure(
                Status.SCENE_LOAD_FAILED,
                "missing scene file(s): " + ", ".join(missing),
                missing=missing,
            )
        semantic, reason = self._semantic_choice(req)
        reused = False
        if (
            self.loaded is not None
            and replace(self.loaded.request, seed=req.seed) == req
            and self.loaded.semantic == semantic
        ):
            reused = True
            self.loaded.sim.pathfinder.seed(req.seed)
            self.loaded.agent = self.loaded.sim.initialize_agent(0)
            self.loaded.request = req
        else:
            self.close()
            cfg = self._config(req, semantic)
            try:
                sim = self.hs.Simulator(cfg)
            except Exception as e:  # habitat raises RuntimeError/ValueError/AssertionError
                raise Failure(
                    Status.SCENE_LOAD_FAILED, f"habitat_sim could not load {req.scene}: {e}"
                ) from e
            self.epoch += 1
            try:
                pf = sim.pathfinder
                pf.seed(req.seed)
                ok = pf.load_nav_mesh(req.navmesh)
                if not ok or not pf.is_loaded:
                    raise Failure(
                        Status.SCENE_LOAD_FAILED,
                        f"habitat_sim could not load the navmesh {req.navmesh}",
                    )
                agent = sim.initialize_agent(0)
            except Exception:
                sim.close()
                raise
            self.loaded = Loaded(sim, agent, req, semantic, reason)
        log.info(
            "scene %s loaded (epoch %d, semantic %s: %s%s)",
            req.scene,
            self.epoch,
            semantic,
            reason,
            ", reused" if reused else "",
        )
        state = self._require().agent.get_state()
        body: Dict[str, Any] = {
            "scene": req.scene,
            "navmesh": req.navmesh,
            "scene_epoch": self.epoch,
            "reused": reused,
            "semantic": semantic,
            "semantic_reason": reason,
            "width": req.sensor.width,
            "height": req.sensor.height,
            "hfov_deg": req.sensor.hfov_deg,
            "sensor_height_m": req.sensor.sensor_height_m,
            "tilt_rad": req.sensor.tilt_rad,
            "agent_radius_m": req.agent.radius_m,
            "agent_height_m": req.agent.height_m,
            "seed": req.seed,
            "intrinsics": req.sensor.intrinsics(),
            "initial_agent": {
                "position": vec3(np.asarray(state.position)),
                "rotation_xyzw": poses.rotation_to_xyzw(state.rotation),
            },
        }
        body.update(self.bounds())
        return body

    def close(self) -> None:
        """Closes the simulator, if any."""
        if self.loaded is not None:
            loaded, self.loaded = self.loaded, None
            try:
                loaded.sim.close()
            except Exception as e:  # closing must not stop the caller
                log.warning("closing the simulator failed: %s", e)

    def _require(self) -> Loaded:
        if self.loaded is None:
            raise Failure(Status.NO_SCENE, "no scene is loaded: send load_scene first")
        return self.loaded

    # ---- rendering ---------------------------------------------------------------------

    def render(self, body: Mapping[str, Any]) -> Rendered:
        """Teleports the agent to the requested pose and renders every sensor.

        `body`: `position` (3 numbers), then either `rotation_xyzw` (4 numbers) or `yaw_rad`,
        and `pose_of`: `agent` (default; the agent's base on the floor) or `camera` (the
        camera's `world_from_camera`; the agent is placed so the configured sensor lands there).
        """
        loaded = self._require()
        pose_of = body.get("pose_of", "agent")
        if pose_of not in ("agent", "camera"):
            raise Failure(Status.BAD_REQUEST, "`pose_of` must be `agent` or `camera`")
        position = _point(body.get("position"), "position")
        has_rot = "rotation_xyzw" in body
        has_yaw = "yaw_rad" in body
        if has_rot == has_yaw:
            raise Failure(Status.BAD_REQUEST, "give exactly one of `rotation_xyzw` and `yaw_rad`")
        try:
            if has_rot:
                rot = body["rotation_xyzw"]
                if not isinstance(rot, list) or any(
                    isinstance(v, bool) or not isinstance(v, (int, float)) for v in rot
                ):
                    raise poses.PoseError("`rotation_xyzw` must be a list of 4 numbers")
                rotation = poses.normalize_xyzw(rot)
            else:
                yaw = body["yaw_rad"]
                if isinstance(yaw, bool) or not isinstance(yaw, (int, float)):
                    raise poses.PoseError("`yaw_rad` must be a number")
                rotation = poses.yaw_quat_xyzw(float(yaw))
            if pose_of == "camera":
                s = loaded.request.sensor
                agent_pos, agent_rot = poses.agent_from_camera(
                    position.tolist(), rotation, s.sensor_height_m, s.tilt_rad
                )
            else:
                agent_pos, agent_rot = position.tolist(), rotation
        except poses.PoseError as e:
            raise Failure(Status.BAD_REQUEST, str(e)) from e
        state = self.hs.AgentState()
        state.position = poses.position_array(agent_pos)
        state.rotation = [float(v) for v in agent_rot]
        try:
            loaded.agent.set_state(state)
            observations = loaded.sim.get_sensor_observations()
            after = loaded.agent.get_state()
            camera = after.sensor_states[DEPTH_UUID]
        except Exception as e:
            raise Failure(Status.RENDER_FAILED, f"habitat_sim could not render: {e}") from e
        return Rendered(
            observations=observations,
            agent_position=vec3(np.asarray(after.position)),
            agent_rotation_xyzw=poses.rotation_to_xyzw(after.rotation),
            camera_position=vec3(np.asarray(camera.position)),
            camera_rotation_xyzw=poses.rotation_to_xyzw(camera.rotation),
            semantic=loaded.semantic,
        )

    # ---- navigation --------------------------------------------------------------------

    def _find_path(self, start: Any, end: Any) -> Tuple[bool, Any]:
        loaded = self._require()
        path = self.hs.ShortestPath()
        path.requested_start = start
        path.requested_end = end
        found = bool(loaded.sim.pathfinder.find_path(path))
        return found, path

    def geodesic_distance(self, body: Mapping[str, Any]) -> Dict[str, Any]:
        """Geodesic distance from `start` to the nearest of `ends`: the minimum over one
        `find_path` per end point (as the SCOPE reference computes success), with every
        per-point value (`null` where no path exists)."""
        self._require()
        start = _point(body.get("start"), "start")
        ends = _points(body.get("ends"), "ends")
        per_point: List[Optional[float]] = []
        best: Optional[float] = None
        best_index = -1
        for i, end in enumerate(ends):
            found, path = self._find_path(start, end)
            d = float(path.geodesic_distance) if found else math.inf
            if found and math.isfinite(d):
                per_point.append(d)
                if best is None or d < best:
                    best, best_index = d, i
            else:
                per_point.append(None)
        if best is None:
            raise Failure(
                Status.UNREACHABLE,
                f"no navigable path from {vec3(start)} to any of the {len(ends)} end point(s)",
                per_point=per_point,
            )
        return {"distance": best, "closest_index": best_index, "per_point": per_point}

    def find_path(self, body: Mapping[str, Any]) -> Dict[str, Any]:
        """The shortest navigable path from `start` to `end` (`ShortestPath.points`)."""
        self._require()
        start = _point(body.get("start"), "start")
        end = _point(body.get("end"), "end")
        found, path = self._find_path(start, end)
        d = float(path.geodesic_distance) if found else math.inf
        if not found or not math.isfinite(d):
            raise Failure(
                Status.UNREACHABLE, f"no navigable path from {vec3(start)} to {vec3(end)}"
            )
        return {"points": [vec3(np.asarray(p)) for p in path.points], "geodesic_distance": d}

    def is_navigable(self, body: Mapping[str, Any]) -> Dict[str, Any]:
        """`PathFinder.is_navigable` of `point` (one answer) or of each of `points`."""
        loaded = self._require()
        max_y_delta = body.get("max_y_delta", 0.5)
        if isinstance(max_y_delta, bool) or not isinstance(max_y_delta, (int, float)):
            raise Failure(Status.BAD_REQUEST, "`max_y_delta` must be a number")
        pf = loaded.sim.pathfinder
        if ("point" in body) == ("points" in body):
            raise Failure(Status.BAD_REQUEST, "give exactly one of `point` and `points`")
        if "point" in body:
            p = _point(body["point"], "point")
            return {"navigable": bool(pf.is_navigable(p, float(max_y_delta)))}
        pts = _points(body["points"], "points")
        return {"navigable": [bool(pf.is_navigable(p, float(max_y_delta))) for p in pts]}

    def snap_point(self, body: Mapping[str, Any]) -> Dict[str, Any]:
        """`PathFinder.snap_point`; habitat's NaN answer is the status OFF_NAVMESH."""
        loaded = self._require()
        p = _point(body.get("point"), "point")
        snapped = loaded.sim.pathfinder.snap_point(p)
        if not _finite_vec(snapped):
            raise Failure(Status.OFF_NAVMESH, f"no navigable point near {vec3(p)}")
        return {"point": vec3(np.asarray(snapped))}

    def random_navigable_point(self, body: Mapping[str, Any]) -> Dict[str, Any]:
        """`get_random_navigable_point()` or, with `near` and `radius`,
        `get_random_navigable_point_near(near, radius)`; NaN is the status SAMPLE_FAILED."""
        loaded = self._require()
        pf = loaded.sim.pathfinder
        kwargs: Dict[str, Any] = {}
        if "max_tries" in body:
            tries = body["max_tries"]
            if isinstance(tries, bool) or not isinstance(tries, int) or tries < 1:
                raise Failure(Status.BAD_REQUEST, "`max_tries` must be a positive integer")
            kwargs["max_tries"] = tries
        if "near" in body and body["near"] is not None:
            near = _point(body["near"], "near")
            radius = body.get("radius")
            if (
                isinstance(radius, bool)
                or not isinstance(radius, (int, float))
                or not math.isfinite(radius)
                or radius <= 0
            ):
                raise Failure(Status.BAD_REQUEST, "`radius` must be a positive number with `near`")
            p = pf.get_random_navigable_point_near(near, float(radius), **kwargs)
        else:
            p = pf.get_random_navigable_point(**kwargs)
        if not _finite_vec(p):
            raise Failure(Status.SAMPLE_FAILED, "habitat_sim found no random navigable point")
        return {"point": vec3(np.asarray(p))}

    def bounds(self) -> Dict[str, Any]:
        """The navmesh's axis-aligned bounds and navigable area."""
        loaded = self._require()
        pf = loaded.sim.pathfinder
        lower, upper = pf.get_bounds()
        area = getattr(pf, "navigable_area", None)
        return {
            "lower": vec3(np.asarray(lower)),
            "upper": vec3(np.asarray(upper)),
            "navigable_area_m2": float(area) if area is not None else None,
        }

    # ---- semantics ---------------------------------------------------------------------

    def semantic_objects(self) -> Dict[str, Any]:
        """Every object of `sim.semantic_scene.objects` (empty without a semantic scene)."""
        loaded = self._require()
        scene = getattr(loaded.sim, "semantic_scene", None)
        objects: List[Dict[str, Any]] = []
        skipped = 0
        for obj in list(getattr(scene, "objects", None) or []):
            if obj is None:
                skipped += 1
                continue
            try:
                objects.append(_describe(obj))
            except Exception as e:  # one broken annotation must not hide the others
                skipped += 1
                log.warning("skipping a semantic object: %s", e)
        return {"objects": objects, "skipped": skipped, "semantic": loaded.semantic}


def _box(box: Any) -> Tuple[Optional[List[float]], Optional[List[float]]]:
    """Centre and sizes of a habitat `BBox`/`OBB`, or (None, None) when it is empty or absent
    (HM3D annotations sometimes carry empty AABBs: min > max or non-finite), or when it is the
    zero box habitat-sim 0.2.5 leaves an HM3D annotation that no vertex of the semantic mesh
    carries (its default `OBB()`: centre 0, sizes 0 — e.g. the "Unknown" object 0)."""
    if box is None:
        return None, None
    try:
        center = np.asarray(box.center, dtype=np.float64).reshape(-1)
        sizes = np.asarray(box.sizes, dtype=np.float64).reshape(-1)
    except Exception:
        return None, None
    if center.size != 3 or sizes.size != 3:
        return None, None
    if not (np.all(np.isfinite(center)) and np.all(np.isfinite(sizes))):
        return None, None
    if np.any(sizes < 0.0) or np.any(np.abs(sizes) > 1e6):
        return None, None
    if not np.any(sizes) and not np.any(center):
        return None, None
    return vec3(center), vec3(sizes)


def _category(cat: Any) -> Tuple[Optional[str], Optional[int]]:
    if cat is None:
        return None, None
    name: Optional[str]
    index: Optional[int]
    try:
        name = str(cat.name())
    except Exception:
        name = None
    try:
        index = int(cat.index())
    except Exception:
        index = None
    return name, index


def _describe(obj: Any) -> Dict[str, Any]:
    center, sizes = _box(getattr(obj, "aabb", None))
    obb_center, obb_sizes = _box(getattr(obj, "obb", None))
    name, index = _category(getattr(obj, "category", None))
    region = getattr(obj, "region", None)
    region_id: Optional[str] = None
    region_category: Optional[str] = None
    if region is not None:
        try:
            region_id = str(region.id)
        except Exception:
            region_id = None
        region_category, _ = _category(getattr(region, "category", None))
    return {
        "id": str(obj.id),
        "semantic_id": int(obj.semantic_id),
        "category": name,
        "category_index": index,
        "aabb_valid": center is not None,
        "center": center,
        "sizes": sizes,
        "obb_center": obb_center,
        "obb_sizes": obb_sizes,
        "region_id": region_id,
        "region_category": region_category,
    }


def habitat_version(habitat_sim: ModuleType) -> str:
    """`habitat_sim.__version__`, or `unknown`."""
    return str(getattr(habitat_sim, "__version__", "unknown"))


def is_standin(habitat_sim: ModuleType) -> bool:
    """Whether the imported module is the tests' stand-in (it says so itself)."""
    return bool(getattr(habitat_sim, "__scope_standin__", False))


def check_observation(
    name: str, arr: Any, shape: Sequence[int], dtypes: Sequence[Any]
) -> "np.ndarray[Any, Any]":
    """Checks one observation's shape and dtype before it is copied into a frame."""
    a = np.asarray(arr)
    if tuple(a.shape) != tuple(shape):
        raise Failure(
            Status.RENDER_FAILED,
            f"observation {name} has shape {tuple(a.shape)}, expected {tuple(shape)}",
        )
    if a.dtype not in [np.dtype(d) for d in dtypes]:
        raise Failure(
            Status.RENDER_FAILED,
            f"observation {name} has dtype {a.dtype}, expected {' or '.join(map(str, dtypes))}",
        )
    return a
