"""The stand-in itself: habitat-sim 0.2.5's names, dtypes and conventions, and the test room's
known answers (in-process, without the bridge)."""

from __future__ import annotations

import math
import sys
from pathlib import Path
from types import ModuleType
from typing import Dict, Iterator

import numpy as np
import pytest

import scenes

STANDIN = str(Path(__file__).resolve().parent / "standin")


@pytest.fixture(scope="module")
def hs() -> Iterator[ModuleType]:
    sys.path.insert(0, STANDIN)
    try:
        import habitat_sim

        assert habitat_sim.__file__ is not None and habitat_sim.__file__.startswith(STANDIN)
        yield habitat_sim
    finally:
        sys.path.remove(STANDIN)


def make_sim(hs: ModuleType, files: Dict[str, str], tilt: float = 0.0, semantic: bool = True):
    sim_cfg = hs.SimulatorConfiguration()
    sim_cfg.scene_id = files["scene"]
    agent_cfg = hs.agent.AgentConfiguration()
    specs = []
    kinds = [("color_sensor", hs.SensorType.COLOR), ("depth_sensor", hs.SensorType.DEPTH)]
    if semantic:
        kinds.append(("semantic_sensor", hs.SensorType.SEMANTIC))
    for uuid, kind in kinds:
        spec = hs.CameraSensorSpec()
        spec.uuid = uuid
        spec.sensor_type = kind
        spec.resolution = [25, 33]
        spec.position = hs.geo.UP * 1.5
        spec.orientation = [tilt, 0.0, 0.0]
        spec.hfov = 90
        specs.append(spec)
    agent_cfg.sensor_specifications = specs
    sim = hs.Simulator(hs.Configuration(sim_cfg, [agent_cfg]))
    sim.pathfinder.seed(3)
    assert sim.pathfinder.load_nav_mesh(files["navmesh"])
    agent = sim.initialize_agent(0)
    return sim, agent


def place(hs: ModuleType, agent, pos, yaw: float) -> None:
    s = hs.AgentState()
    s.position = np.array(pos, dtype=np.float32)
    s.rotation = [0.0, math.sin(yaw / 2), 0.0, math.cos(yaw / 2)]
    agent.set_state(s)


def test_defaults_mirror_habitat(hs: ModuleType) -> None:
    assert hs.__version__ == "0.2.5"
    spec = hs.CameraSensorSpec()
    assert list(spec.position) == [0.0, 1.5, 0.0]
    assert list(spec.resolution) == [128, 128]
    assert spec.hfov == 90.0 and spec.channels == 4
    cfg = hs.agent.AgentConfiguration()
    assert (cfg.height, cfg.radius) == (1.5, 0.1)
    assert list(hs.geo.UP) == [0.0, 1.0, 0.0]
    q = hs.utils.common.quat_from_coeffs([0.0, 1.0, 0.0, 0.0])
    assert (q.w, q.x, q.y, q.z) == (0.0, 0.0, 1.0, 0.0)
    assert list(hs.utils.common.quat_to_coeffs(q)) == [0.0, 1.0, 0.0, 0.0]


def test_observations_are_flipped_views_of_reused_buffers(hs: ModuleType, tmp_path: Path) -> None:
    sim, agent = make_sim(hs, scenes.write_scene(str(tmp_path)))
    place(hs, agent, [2.5, 0.0, 3.0], math.pi / 2)
    obs = sim.get_sensor_observations()
    color, depth, sem = obs["color_sensor"], obs["depth_sensor"], obs["semantic_sensor"]
    assert color.dtype == np.uint8 and color.shape == (25, 33, 4)
    assert depth.dtype == np.float32 and depth.shape == (25, 33)
    assert sem.dtype == np.uint32 and sem.shape == (25, 33)
    for a in (color, depth, sem):
        assert a.strides[0] < 0, "habitat returns np.flip(buffer, axis=0)"
    first = depth.copy()
    place(hs, agent, [1.0, 0.0, 3.0], math.pi / 2)
    again = sim.get_sensor_observations()["depth_sensor"]
    assert again.ctypes.data == depth.ctypes.data, "the next render reuses the buffer"
    assert not np.array_equal(first, depth), "…so the old view now shows the new frame"
    sim.close()


def test_known_depths_ids_and_row_order(hs: ModuleType, tmp_path: Path) -> None:
    sim, agent = make_sim(hs, scenes.write_scene(str(tmp_path)))
    place(hs, agent, [2.5, 0.0, 3.0], math.pi / 2)  # yaw +90°: looking along −x
    obs = sim.get_sensor_observations()
    assert math.isclose(float(obs["depth_sensor"][12, 16]), 2.5, abs_tol=1e-5)
    assert obs["semantic_sensor"][12, 16] == scenes.WEST
    assert list(obs["color_sensor"][12, 16]) == scenes.COLORS[scenes.WEST] + [255]
    assert obs["semantic_sensor"][0, 16] == scenes.CEILING, "row 0 is the top row"
    assert obs["semantic_sensor"][24, 16] == scenes.FLOOR
    # Planar depth: a wall facing the camera has the same depth across the image row.
    assert np.allclose(obs["depth_sensor"][12, 10:23], 2.5, atol=1e-5)
    cam = agent.get_state().sensor_states["depth_sensor"]
    assert np.allclose(cam.position, [2.5, 1.5, 3.0])
    sim.close()


def test_tilted_camera_sees_the_chair(hs: ModuleType, tmp_path: Path) -> None:
    sim, agent = make_sim(hs, scenes.write_scene(str(tmp_path)), tilt=-math.pi / 6)
    place(hs, agent, [2.3, 0.0, 3.0], 0.0)  # looking along −z, pitched down 30°
    obs = sim.get_sensor_observations()
    # The optical axis meets the chair's front face (z = 1.1) 1.9 m ahead horizontally.
    assert obs["semantic_sensor"][12, 16] == scenes.CHAIR
    assert math.isclose(float(obs["depth_sensor"][12, 16]), 1.9 / math.cos(math.pi / 6), abs_tol=1e-4)
    sim.close()


def test_pathfinder_known_answers(hs: ModuleType, tmp_path: Path) -> None:
    sim, _ = make_sim(hs, scenes.write_scene(str(tmp_path)))
    pf = sim.pathfinder
    assert pf.is_loaded
    path = hs.ShortestPath()
    path.requested_start = np.array([1.0, 0.0, 3.0], dtype=np.float32)
    path.requested_end = np.array([1.0, 0.0, 1.8], dtype=np.float32)
    assert pf.find_path(path)
    assert math.isclose(path.geodesic_distance, 1.2, abs_tol=1e-5)
    assert len(path.points) == 2
    # Around the partition: longer than the straight line.
    path.requested_start = np.array([1.5, 0.0, 1.0], dtype=np.float32)
    path.requested_end = np.array([4.5, 0.0, 1.0], dtype=np.float32)
    assert pf.find_path(path)
    around = 2 * math.hypot(1.55, 1.65)  # via the partition's end, kept 0.1 m clear
    assert abs(path.geodesic_distance - around) < 0.1, path.geodesic_distance
    path.requested_start = np.array([1.0, 0.0, 3.0], dtype=np.float32)
    # The closet is an island.
    path.requested_end = np.array([5.5, 0.0, 0.5], dtype=np.float32)
    assert not pf.find_path(path)
    assert math.isinf(path.geodesic_distance) and path.points == []
    assert np.all(np.isnan(pf.snap_point([30.0, 0.0, 30.0])))
    assert np.allclose(pf.snap_point([1.0, 0.3, 1.0]), [1.0, 0.0, 1.0])
    assert pf.is_navigable([1.0, 0.0, 1.0]) and not pf.is_navigable([3.05, 0.0, 1.0])
    assert not pf.is_navigable([1.0, 0.8, 1.0])
    lo, hi = pf.get_bounds()
    assert lo[0] >= 0.0 and hi[0] <= 6.0 and lo[2] >= 0.0 and hi[2] <= 4.0
    p = pf.get_random_navigable_point()
    assert pf.is_navigable(p)
    near = pf.get_random_navigable_point_near([1.0, 0.0, 1.0], 0.5)
    assert math.hypot(near[0] - 1.0, near[2] - 1.0) <= 0.5 + 1e-6
    assert np.all(np.isnan(pf.get_random_navigable_point_near([30.0, 0.0, 30.0], 0.5)))
    sim.close()


def test_semantic_scene_mirrors_hm3d(hs: ModuleType, tmp_path: Path) -> None:
    sim, _ = make_sim(hs, scenes.write_scene(str(tmp_path)))
    objs = sim.semantic_scene.objects
    assert None not in objs
    assert [o.semantic_id for o in objs] == [0] + list(range(1, 12)), "Unknown first, by id"
    unknown = objs[0]
    assert unknown.id == "Unknown_0" and unknown.category.name() == "Unknown"
    assert unknown.category.index() == 0 and unknown.region.id == "_-1"
    chair = next(o for o in objs if o.semantic_id == scenes.CHAIR)
    assert chair.id == "chair_7"
    assert np.allclose(chair.aabb.center, [2.3, 0.45, 0.8])
    assert np.allclose(chair.aabb.sizes, [0.6, 0.9, 0.6])
    assert chair.category.name() == "chair"
    assert chair.category.index() == scenes.category_index("chair")
    assert chair.region.id == "_1" and chair.region.category is None
    assert chair in chair.region.objects
    closet = next(o for o in objs if o.semantic_id == scenes.CLOSET)
    assert np.allclose(closet.aabb.center, [5.4, 1.25, 0.6]), "both closet walls"
    picture = next(o for o in objs if o.semantic_id == scenes.PICTURE)
    assert np.all(picture.aabb.sizes == 0) and np.all(picture.aabb.center == 0), (
        "no vertex has its colour: habitat's default box"
    )
    assert sorted(r.id for r in sim.semantic_scene.regions) == ["_-1", "_1", "_2"]
    sim.close()


def test_semantic_ids_come_from_vertex_colours(hs: ModuleType, tmp_path: Path) -> None:
    files = scenes.write_scene(str(tmp_path))
    with open(files["semantic_txt"], "w", encoding="utf-8") as fh:  # the chair's line dropped
        fh.write("\n".join(l for l in scenes.semantic_txt().splitlines() if not l.startswith("7,")))
    sim, agent = make_sim(hs, files, tilt=-math.pi / 6)
    place(hs, agent, [2.3, 0.0, 3.0], 0.0)
    sem = sim.get_sensor_observations()["semantic_sensor"]
    assert sem[12, 16] == 12, "an unannotated colour gets the next id past the largest (11)"
    assert sem[24, 16] == scenes.FLOOR
    sim.close()


def test_a_missing_embree_is_a_clear_error(hs: ModuleType, tmp_path: Path,
                                           monkeypatch: pytest.MonkeyPatch) -> None:
    files = scenes.write_scene(str(tmp_path))
    monkeypatch.setitem(sys.modules, "trimesh.ray.ray_pyembree", None)
    with pytest.raises(RuntimeError, match="embreex"):
        make_sim(hs, files)


def test_semantic_sensor_needs_the_semantic_mesh(hs: ModuleType, tmp_path: Path) -> None:
    files = scenes.write_scene(str(tmp_path), semantic=False)
    with pytest.raises(RuntimeError):
        make_sim(hs, files, semantic=True)
    sim, _ = make_sim(hs, files, semantic=False)
    assert sim.semantic_scene.objects == []
    sim.close()
