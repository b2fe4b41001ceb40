"""Stand-in for `habitat_sim.simulator` (habitat-sim 0.2.5
`src_python/habitat_sim/simulator.py`): `Configuration` and `Simulator`.

What the stand-in keeps of the real one:

* `Configuration(sim_cfg, agents)`; `Simulator(cfg)` sanitises the configuration as habitat
  does (`load_semantic_mesh` is turned on by any SEMANTIC sensor), builds one agent per
  `AgentConfiguration` and calls `initialize_agent` for each;
* `initialize_agent(agent_id, initial_state=None)`: without a state it places the agent at
  `pathfinder.get_random_navigable_point()` with a random yaw when a navmesh is loaded;
* `get_sensor_observations(agent_ids=0)` returns `{uuid: array}`: colour `uint8 H × W × 4`
  (RGBA, alpha 255), depth `float32 H × W` (metres along the camera's −z, 0 where nothing is
  hit), semantic `uint32 H × W` (0 = nothing). Like habitat's, each array is
  `np.flip(buffer, axis=0)` — a vertically flipped, negatively strided **view** of a
  per-sensor buffer that holds the image bottom row first (GL order) and that the next render
  overwrites; the arrays index top row first;
* pinhole cameras with the horizontal field of view `hfov`, square pixels and the principal
  point at the image centre; pixel `(row v, column u)` looks through `(u + 0.5, v + 0.5)`;
* the scene is an HM3D folder (`_world.py`): colour and depth are ray cast (Embree, through
  trimesh) into `ID.basis.glb`, unlit (a pixel shows its surface's colour); the semantic
  sensor casts into `ID.semantic.glb`, whose vertex colours `ID.semantic.txt` maps to ids;
* `pathfinder` (not loaded until `load_nav_mesh`), `semantic_scene` (HM3D's, built from
  `ID.semantic.txt` beside the scene and the semantic mesh's per-colour boxes; empty without
  the file), `random`, `seed`, `close`.

A semantic sensor needs `ID.semantic.glb` beside the scene, else construction raises
`RuntimeError` (the real one fails to load the semantic mesh).
"""

from __future__ import annotations

import math
import os
from typing import Any, Dict, List, Optional, Tuple, Union

import numpy as np

from ._quaternion import as_rotation_matrix
from ._world import MeshScene, SemanticAnnotation, SemanticMesh, read_semantic_txt
from .agent.agent import Agent, AgentConfiguration, AgentState
from .geo import BBox
from .nav import PathFinder
from .scene import SemanticCategory, SemanticObject, SemanticRegion, SemanticScene
from .sensor import SensorType
from .sim import SimulatorConfiguration
from .utils.common import quat_from_angle_axis


class Configuration:
    """`habitat_sim.Configuration`."""

    def __init__(self, sim_cfg: SimulatorConfiguration, agents: List[AgentConfiguration],
                 metadata_mediator: Any = None, enable_batch_renderer: bool = False) -> None:
        self.sim_cfg = sim_cfg
        self.agents = agents
        self.metadata_mediator = metadata_mediator
        self.enable_batch_renderer = enable_batch_renderer


def _stem(scene: str) -> str:
    for suffix in (".basis.glb", ".glb"):
        if scene.endswith(suffix):
            return scene[: -len(suffix)]
    return os.path.splitext(scene)[0]


class _Random:
    """`Simulator.random` (habitat's `esp::core::Random`)."""

    def __init__(self, seed: int) -> None:
        self._rng = np.random.RandomState(seed % (2**32))

    def seed(self, new_seed: int) -> None:
        self._rng = np.random.RandomState(int(new_seed) % (2**32))

    def uniform_float(self, a: float = 0.0, b: float = 1.0) -> float:
        return float(self._rng.uniform(a, b))

    def uniform_int(self) -> int:
        return int(self._rng.randint(0, 2**31 - 1))


class Simulator:
    """`habitat_sim.Simulator`."""

    def __init__(self, config: Configuration) -> None:
        if len(config.agents) == 0:
            raise RuntimeError("Config has not agents specified.  Must specify at least 1 agent")
        self.config = config
        sim_cfg = config.sim_cfg
        sim_cfg.load_semantic_mesh |= any(
            s.sensor_type == SensorType.SEMANTIC for a in config.agents for s in a.sensor_specifications
        )
        scene_id = sim_cfg.scene_id
        if not os.path.isfile(scene_id):
            raise RuntimeError(f"scene {scene_id} not found")
        self._scene = MeshScene.load(scene_id)
        stem = _stem(scene_id)
        txt = stem + ".semantic.txt"
        annotations = read_semantic_txt(txt) if os.path.isfile(txt) else None
        self._semantic_mesh: Optional[SemanticMesh] = None
        if sim_cfg.load_semantic_mesh:
            if not os.path.isfile(stem + ".semantic.glb"):
                raise RuntimeError(f"semantic mesh {stem}.semantic.glb not found")
            self._semantic_mesh = SemanticMesh(
                MeshScene.load(stem + ".semantic.glb"), annotations or []
            )
        self._semantic_scene = self._build_semantic_scene(stem + ".semantic.txt")
        self.random = _Random(sim_cfg.random_seed)
        self.pathfinder = PathFinder()
        self.pathfinder.seed(sim_cfg.random_seed)
        self.agents = [Agent(cfg) for cfg in config.agents]
        self._buffers: List[Dict[str, "np.ndarray[Any, Any]"]] = []
        for cfg in config.agents:
            bufs: Dict[str, "np.ndarray[Any, Any]"] = {}
            for spec in cfg.sensor_specifications:
                h, w = (int(v) for v in spec.resolution)
                if spec.sensor_type == SensorType.SEMANTIC:
                    bufs[spec.uuid] = np.empty((h, w), dtype=np.uint32)
                elif spec.sensor_type == SensorType.DEPTH:
                    bufs[spec.uuid] = np.empty((h, w), dtype=np.float32)
                else:
                    bufs[spec.uuid] = np.empty((h, w, spec.channels), dtype=np.uint8)
            self._buffers.append(bufs)
        self._closed = False
        for i in range(len(self.agents)):
            self.initialize_agent(i)

    def _build_semantic_scene(self, txt: str) -> SemanticScene:
        """HM3D's semantic scene (habitat-sim 0.2.5 `SemanticScene::buildHM3DHouse`): an
        "Unknown" object 0 in region −1, then one object per line of `ID.semantic.txt`, in
        increasing id order; `id` is `<category>_<id>`; categories are indexed in order of
        first appearance (Unknown is 0); regions are `_<region>` with no category; an object's
        box is the AABB of the semantic-mesh vertices of its colour, and a zero box at the
        origin (habitat's default OBB) when no vertex has it."""
        scene = SemanticScene()
        if not os.path.isfile(txt):
            return scene
        annotations = read_semantic_txt(txt)
        if annotations is None:
            return scene  # habitat logs "Unsupported HM3D House format header" and goes on
        by_id: Dict[int, SemanticAnnotation] = {0: SemanticAnnotation(0, 0, "Unknown", -1)}
        for a in annotations:
            by_id[a.instance_id] = a  # a repeated id: the last line wins, as in std::map
        cats: Dict[str, SemanticCategory] = {}
        for a in [by_id[0]] + annotations:
            if a.category not in cats:
                cats[a.category] = SemanticCategory(a.category, len(cats))
        regions: Dict[int, SemanticRegion] = {}
        for rid in sorted({a.region for a in by_id.values()}):
            regions[rid] = SemanticRegion(f"_{rid}", None)
        boxes = self._semantic_mesh.aabbs() if self._semantic_mesh is not None else {}
        for sid in sorted(by_id):
            a = by_id[sid]
            box = boxes.get(sid)
            bbox = BBox(box[0], box[1]) if box is not None else BBox.zero()
            region = regions[a.region]
            obj = SemanticObject(f"{a.category}_{sid}", sid, cats[a.category], bbox, region)
            region._objects.append(obj)
            scene._objects.append(obj)
        scene._regions = list(regions.values())
        scene._categories = list(cats.values())
        return scene

    # ---- agents ------------------------------------------------------------------------

    def get_agent(self, agent_id: int) -> Agent:
        return self.agents[agent_id]

    def initialize_agent(self, agent_id: int, initial_state: Optional[AgentState] = None) -> Agent:
        agent = self.get_agent(agent_id)
        if initial_state is None:
            initial_state = AgentState()
            if self.pathfinder.is_loaded:
                initial_state.position = self.pathfinder.get_random_navigable_point()
                initial_state.rotation = quat_from_angle_axis(
                    self.random.uniform_float(0, 2.0 * np.pi), np.array([0, 1, 0])
                )
        agent.set_state(initial_state, is_initial=True)
        return agent

    def seed(self, new_seed: int) -> None:
        self.random.seed(new_seed)
        self.pathfinder.seed(new_seed)

    @property
    def semantic_scene(self) -> SemanticScene:
        return self._semantic_scene

    # ---- rendering ---------------------------------------------------------------------

    @staticmethod
    def _rays(rotation: Any, h: int, w: int, hfov_deg: float) -> Tuple["np.ndarray[Any, Any]", "np.ndarray[Any, Any]"]:
        """World-frame ray directions (h·w × 3) through the pixel centres, and the camera's
        forward axis (its −z) in the world."""
        f = 0.5 * w / math.tan(0.5 * math.radians(hfov_deg))
        xs = (np.arange(w) + 0.5 - 0.5 * w) / f
        ys = -(np.arange(h) + 0.5 - 0.5 * h) / f
        dirs = np.empty((h, w, 3))
        dirs[:, :, 0] = xs[None, :]
        dirs[:, :, 1] = ys[:, None]
        dirs[:, :, 2] = -1.0
        rot = as_rotation_matrix(rotation)
        return dirs.reshape(-1, 3) @ rot.T, rot @ np.array([0.0, 0.0, -1.0])

    def _cast(self, mesh: MeshScene, position: "np.ndarray[Any, Any]", rotation: Any, h: int,
              w: int, hfov_deg: float, near: float, far: float) -> Tuple["np.ndarray[Any, Any]", "np.ndarray[Any, Any]"]:
        """Planar depth (h × w, metres along the camera's −z; 0 outside `(near, far]` or where
        nothing is hit) and the face hit (−1 where none) of `mesh` from a camera pose."""
        dirs, forward = self._rays(rotation, h, w, hfov_deg)
        origin = np.asarray(position, dtype=np.float64)
        points, face = mesh.cast(origin, dirs)
        with np.errstate(invalid="ignore"):
            depth = (points - origin[None, :]) @ forward
            hit = (face >= 0) & (depth > near) & (depth <= far)
        depth = np.where(hit, depth, 0.0)
        face = np.where(hit, face, -1)
        return depth.reshape(h, w), face.reshape(h, w)

    def get_sensor_observations(self, agent_ids: Union[int, List[int]] = 0) -> Any:
        if self._closed:
            raise RuntimeError("the simulator is closed")
        single = isinstance(agent_ids, int)
        ids = [agent_ids] if isinstance(agent_ids, int) else list(agent_ids)
        out: Dict[int, Dict[str, "np.ndarray[Any, Any]"]] = {}
        for aid in ids:
            agent = self.agents[aid]
            state = agent.get_state()
            obs: Dict[str, "np.ndarray[Any, Any]"] = {}
            casts: Dict[Tuple[Any, ...], Tuple["np.ndarray[Any, Any]", "np.ndarray[Any, Any]"]] = {}
            for spec in agent.agent_config.sensor_specifications:
                pose = state.sensor_states[spec.uuid]
                h, w = (int(v) for v in spec.resolution)
                semantic = spec.sensor_type == SensorType.SEMANTIC
                mesh = self._semantic_mesh.mesh if semantic and self._semantic_mesh else self._scene
                key = (semantic, tuple(np.asarray(pose.position).tolist()),
                       tuple(pose.rotation.components.tolist()),
                       h, w, float(spec.hfov), float(spec.near), float(spec.far))
                if key not in casts:
                    casts[key] = self._cast(mesh, pose.position, pose.rotation, h, w,
                                            float(spec.hfov), float(spec.near), float(spec.far))
                t, idx = casts[key]
                buf = self._buffers[aid][spec.uuid]
                if spec.sensor_type == SensorType.DEPTH:
                    img: "np.ndarray[Any, Any]" = t.astype(np.float32)
                elif semantic:
                    img = np.zeros((h, w), dtype=np.uint32)
                    if self._semantic_mesh is not None:
                        face_ids = self._semantic_mesh.face_ids
                        img = np.where(idx >= 0, face_ids[np.maximum(idx, 0)], 0).astype(np.uint32)
                else:
                    img = np.zeros((h, w, spec.channels), dtype=np.uint8)
                    if mesh.faces.shape[0]:
                        rgb = mesh.face_rgb[np.maximum(idx, 0)]
                        img[..., :3] = np.where((idx >= 0)[..., None], rgb, 0)
                    if spec.channels == 4:
                        img[..., 3] = 255
                buf[...] = np.flip(img, axis=0)  # the render target holds the bottom row first
                obs[spec.uuid] = np.flip(buf, axis=0)
            out[aid] = obs
        return out[ids[0]] if single else out

    def close(self, destroy: bool = True) -> None:
        self._closed = True
        self.agents = []

    def __enter__(self) -> "Simulator":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close(destroy=True)
