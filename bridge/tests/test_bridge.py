"""End-to-end: a bridge server process on the stand-in, driven over real iceoryx2."""

from __future__ import annotations

import ctypes
import json
import math
import types
from pathlib import Path
from typing import Any, Dict

import numpy as np
import pytest

import scenes
from conftest import Bridge
from scope_habitat import poses
from scope_habitat.client import BridgeError
from scope_habitat.session import HabitatSession
from scope_habitat.protocol import (
    PROTOCOL_VERSION,
    FrameFlags,
    FrameHeader,
    Kind,
    RequestHeader,
    ResponseHeader,
    Status,
    encode_body,
)

TILT_30 = -math.pi / 6
A = [1.0, 0.0, 3.0]  # open floor, west half
B = [1.0, 0.0, 1.8]  # 1.2 m from A in a straight line
C = [4.5, 0.0, 1.0]  # east of the partition
D = [5.5, 0.0, 0.5]  # inside the closed closet: an island


def load(bridge: Bridge, files: Dict[str, str], **extra: Any) -> Dict[str, Any]:
    body: Dict[str, Any] = {"scene": files["scene"], "seed": 7, "semantic": "on"}
    body.update(extra)
    return bridge.client.load_scene(body)


def test_hello_reports_versions(bridge: Bridge) -> None:
    reply = bridge.client.request_raw(Kind.HELLO, b"{}")
    assert reply.status == Status.OK
    assert (reply.kind, reply.request_id, reply.protocol) == (Kind.HELLO, 1, PROTOCOL_VERSION)
    h = reply.body
    assert h["protocol"] == PROTOCOL_VERSION
    assert h["iceoryx2"] == "0.10.0"
    assert h["habitat_sim"] == "0.2.5" and h["standin"] is True
    assert h["pid"] == bridge.proc.pid
    assert h["services"]["ctl"] == f"{bridge.prefix}/ctl"
    assert h["services"]["frames"] == f"{bridge.prefix}/frames"
    assert h["types"]["frame_header"] == ["ScopeHabitatFrameHeader", ctypes.sizeof(FrameHeader)]
    assert h["types"]["request_header"] == ["ScopeHabitatRequestHeader", ctypes.sizeof(RequestHeader)]
    assert h["types"]["response_header"] == ["ScopeHabitatResponseHeader", ctypes.sizeof(ResponseHeader)]
    assert h["scene_loaded"] is False
    # A hello is answered whatever protocol the header claims, so a client can learn ours.
    other = bridge.client.request_raw(Kind.HELLO, b"{}", protocol=PROTOCOL_VERSION + 1)
    assert other.status == Status.OK and other.body["protocol"] == PROTOCOL_VERSION


def test_load_scene_and_render_into_the_shared_sample(bridge: Bridge, scene_files: Dict[str, str]) -> None:
    info = load(bridge, scene_files, sensor={"tilt_rad": 0.0})
    assert info["semantic"] is True and info["scene_epoch"] == 1 and info["reused"] is False
    assert info["navmesh"] == scene_files["navmesh"], "the navmesh defaults to ID.basis.navmesh"
    assert (info["width"], info["height"], info["hfov_deg"]) == (33, 25, 90.0)
    assert info["navigable_area_m2"] > 10.0
    with bridge.client.render([2.5, 0.0, 3.0], yaw_rad=math.pi / 2) as f:
        h = f.header
        n = 33 * 25
        assert (h.width, h.height, h.protocol, h.scene_epoch) == (33, 25, PROTOCOL_VERSION, 1)
        assert h.seq == f.reply["seq"] == 1
        assert h.request_id == f.reply["request_id"]
        assert h.flags == int(FrameFlags.DEPTH | FrameFlags.SEMANTIC | FrameFlags.RGB)
        assert (h.depth_offset, h.depth_len) == (0, 4 * n)
        assert (h.semantic_offset, h.semantic_len) == (4 * n, 4 * n)
        assert (h.rgb_offset, h.rgb_len) == (8 * n, 4 * n)
        assert f.payload_len == 12 * n
        assert f.payload_ptr % 8 == 0
        assert f.depth.shape == (25, 33) and f.depth.dtype == np.float32
        assert f.semantic.shape == (25, 33) and f.semantic.dtype == np.uint32
        assert f.rgba.shape == (25, 33, 4) and f.rgba.dtype == np.uint8
        assert f.rgb.shape == (25, 33, 3) and np.shares_memory(f.rgb, f.rgba)
        assert int(f.rgba[12, 16, 3]) == 255, "habitat's alpha travels as it is"
        # Known answers: the west wall 2.5 m ahead, ceiling in the top row, floor in the bottom.
        assert math.isclose(float(f.depth[12, 16]), 2.5, abs_tol=1e-5)
        assert f.semantic[12, 16] == scenes.WEST
        assert list(f.rgb[12, 16]) == scenes.COLORS[scenes.WEST]
        assert f.semantic[0, 16] == scenes.CEILING, "rows are sent top row first"
        assert f.semantic[24, 16] == scenes.FLOOR
        assert np.allclose(list(h.agent_position), [2.5, 0.0, 3.0])
        assert np.allclose(list(h.camera_position), [2.5, 1.5, 3.0])
        yaw = poses.yaw_quat_xyzw(math.pi / 2)
        assert np.allclose(list(h.agent_rotation_xyzw), yaw, atol=1e-6)
        assert np.allclose(list(h.camera_rotation_xyzw), yaw, atol=1e-6)
        assert math.isclose(h.fx, 16.5, rel_tol=1e-6) and math.isclose(h.fy, 16.5, rel_tol=1e-6)
        assert (h.cx, h.cy) == (16.5, 12.5)
        assert math.isclose(h.hfov_rad, math.pi / 2, rel_tol=1e-6)


def test_default_tilt_sees_the_chair(bridge: Bridge, scene_files: Dict[str, str]) -> None:
    info = load(bridge, scene_files)
    assert math.isclose(info["tilt_rad"], TILT_30)
    with bridge.client.render([2.3, 0.0, 3.0], yaw_rad=0.0) as f:
        assert f.semantic[12, 16] == scenes.CHAIR
        assert math.isclose(float(f.depth[12, 16]), 1.9 / math.cos(math.pi / 6), abs_tol=1e-4)
        cam_r = list(f.header.camera_rotation_xyzw)
        assert np.allclose(cam_r, poses.tilt_quat_xyzw(TILT_30), atol=1e-6)


def test_render_at_a_camera_pose(bridge: Bridge, scene_files: Dict[str, str]) -> None:
    load(bridge, scene_files)
    cam_r = poses.quat_mul_xyzw(poses.yaw_quat_xyzw(0.4), poses.tilt_quat_xyzw(TILT_30))
    with bridge.client.render([1.5, 1.5, 2.0], rotation_xyzw=cam_r, pose_of="camera") as f:
        assert np.allclose(list(f.header.camera_position), [1.5, 1.5, 2.0], atol=1e-5)
        assert np.allclose(list(f.header.camera_rotation_xyzw), cam_r, atol=1e-5)
        assert np.allclose(list(f.header.agent_position), [1.5, 0.0, 2.0], atol=1e-5)
        assert math.isclose(poses.yaw_of_xyzw(list(f.header.agent_rotation_xyzw)), 0.4, abs_tol=1e-5)


def test_frames_are_copies_not_views_of_habitat_buffers(bridge: Bridge, scene_files: Dict[str, str]) -> None:
    load(bridge, scene_files)
    first = bridge.client.render(A, yaw_rad=0.0)
    kept = first.depth.copy()
    with bridge.client.render([5.0, 0.0, 2.0], yaw_rad=math.pi) as second:
        assert second.header.seq == first.header.seq + 1
        assert not np.array_equal(second.depth, kept)
        assert np.array_equal(first.depth, kept), "a held frame is not overwritten by the next"
    first.release()


def test_geodesic_to_many_is_the_minimum_of_per_point_paths(bridge: Bridge, scene_files: Dict[str, str]) -> None:
    load(bridge, scene_files)
    c = bridge.client
    ends = [C, B, D]
    g = c.geodesic_distance(A, ends)
    per = g["per_point"]
    assert per[2] is None, "the closet is unreachable"
    assert math.isclose(per[1], 1.2, abs_tol=1e-5)
    for end, d in zip(ends[:2], per[:2]):
        assert math.isclose(c.find_path(A, end)["geodesic_distance"], d, rel_tol=1e-9)
    assert g["distance"] == min(d for d in per if d is not None)
    assert g["closest_index"] == 1
    path = c.find_path(A, C)
    assert path["points"][0] == pytest.approx(A, abs=1e-5)
    assert path["points"][-1] == pytest.approx(C, abs=1e-5)
    length = sum(math.dist(p, q) for p, q in zip(path["points"][:-1], path["points"][1:]))
    assert math.isclose(length, path["geodesic_distance"], rel_tol=1e-5)


def test_unreachable_is_an_error_status(bridge: Bridge, scene_files: Dict[str, str]) -> None:
    load(bridge, scene_files)
    with pytest.raises(BridgeError) as e:
        bridge.client.geodesic_distance(A, [D])
    assert e.value.status == Status.UNREACHABLE
    assert e.value.body["per_point"] == [None]
    with pytest.raises(BridgeError) as e:
        bridge.client.find_path(A, D)
    assert e.value.status == Status.UNREACHABLE


def test_snap_point_impossible_is_an_error_status(bridge: Bridge, scene_files: Dict[str, str]) -> None:
    load(bridge, scene_files)
    assert bridge.client.snap_point([1.0, 0.4, 1.0]) == pytest.approx([1.0, 0.0, 1.0])
    with pytest.raises(BridgeError) as e:
        bridge.client.snap_point([30.0, 0.0, 30.0])
    assert e.value.status == Status.OFF_NAVMESH


def test_navigability_random_points_and_bounds(bridge: Bridge, scene_files: Dict[str, str]) -> None:
    load(bridge, scene_files)
    c = bridge.client
    assert c.is_navigable(A) is True
    assert c.is_navigable([3.05, 0.0, 1.0]) is False
    assert c.request(Kind.IS_NAVIGABLE, {"points": [A, [3.05, 0.0, 1.0]]})["navigable"] == [True, False]
    for _ in range(5):
        assert c.is_navigable(c.random_navigable_point())
    p = c.random_navigable_point(near=[1.0, 0.0, 1.0], radius=0.5)
    assert math.hypot(p[0] - 1.0, p[2] - 1.0) <= 0.5 + 1e-6
    with pytest.raises(BridgeError) as e:
        c.random_navigable_point(near=[30.0, 0.0, 30.0], radius=0.5)
    assert e.value.status == Status.SAMPLE_FAILED
    b = c.bounds()
    assert b["lower"][0] >= 0.0 and b["upper"][0] <= 6.0
    assert b["navigable_area_m2"] > 10.0


def test_seeded_sampling_is_reproducible(bridge: Bridge, scene_files: Dict[str, str]) -> None:
    load(bridge, scene_files, seed=11)
    first = [bridge.client.random_navigable_point() for _ in range(3)]
    again = load(bridge, scene_files, seed=11)
    assert again["reused"] is True and again["scene_epoch"] == 1
    assert [bridge.client.random_navigable_point() for _ in range(3)] == first


def test_semantic_objects(bridge: Bridge, scene_files: Dict[str, str]) -> None:
    load(bridge, scene_files)
    body = bridge.client.request(Kind.SEMANTIC_OBJECTS)
    assert body["skipped"] == 0
    objs = {o["semantic_id"]: o for o in body["objects"]}
    assert sorted(objs) == list(range(0, 12)), "HM3D's Unknown object 0, then every line"
    chair = objs[scenes.CHAIR]
    assert chair["id"] == "chair_7" and chair["category"] == "chair"
    assert chair["category_index"] == scenes.category_index("chair")
    assert chair["aabb_valid"] is True
    assert chair["center"] == pytest.approx([2.3, 0.45, 0.8], abs=1e-5)
    assert chair["sizes"] == pytest.approx([0.6, 0.9, 0.6], abs=1e-5)
    assert chair["region_id"] == "_1" and chair["region_category"] is None
    picture = objs[scenes.PICTURE]  # annotated, but no vertex has its colour
    assert picture["aabb_valid"] is False and picture["center"] is None and picture["sizes"] is None
    assert objs[0]["aabb_valid"] is False and objs[0]["category"] == "Unknown"
    assert objs[scenes.PARTITION]["region_id"] == "_-1"


def test_semantic_objects_skip_none_and_broken_entries() -> None:
    """Other datasets' semantic scenes may hold None entries or objects that cannot be read;
    the listing skips them and counts them."""

    class Broken:
        @property
        def id(self) -> str:
            raise RuntimeError("unreadable annotation")

    good = types.SimpleNamespace(
        id="chair_3", semantic_id=3, category=None, region=None,
        aabb=types.SimpleNamespace(center=[1.0, 2.0, 3.0], sizes=[0.5, 0.5, 0.5]), obb=None,
    )
    scene = types.SimpleNamespace(objects=[None, good, Broken()])
    session = HabitatSession.__new__(HabitatSession)
    loaded = types.SimpleNamespace(sim=types.SimpleNamespace(semantic_scene=scene), semantic=True)
    session._require = lambda: loaded
    body = session.semantic_objects()
    assert body["skipped"] == 2
    assert [o["semantic_id"] for o in body["objects"]] == [3]
    assert body["objects"][0]["center"] == [1.0, 2.0, 3.0]


def test_bad_requests_get_error_replies_and_the_server_keeps_serving(
    bridge: Bridge, scene_files: Dict[str, str]
) -> None:
    c = bridge.client

    def status(kind: int, payload: bytes, **kw: Any) -> int:
        reply = c.request_raw(kind, payload, **kw)
        assert reply.status == Status.OK or reply.body.get("error"), reply
        return reply.status

    assert status(99, b"{}") == Status.UNKNOWN_KIND
    assert status(Kind.RENDER, b"{}", protocol=PROTOCOL_VERSION + 1) == Status.PROTOCOL_MISMATCH
    assert status(Kind.RENDER, encode_body({"position": A, "yaw_rad": 0.0})) == Status.NO_SCENE
    assert status(Kind.BOUNDS, b"{}") == Status.NO_SCENE
    assert status(Kind.LOAD_SCENE, b"{not json") == Status.BAD_REQUEST
    assert status(Kind.LOAD_SCENE, b"[1, 2]") == Status.BAD_REQUEST
    assert status(Kind.LOAD_SCENE, b"{}") == Status.BAD_REQUEST
    assert status(Kind.LOAD_SCENE, encode_body({"scene": scene_files["scene"], "colour": 1})) == Status.BAD_REQUEST
    missing = c.request_raw(Kind.LOAD_SCENE, encode_body({"scene": "/nonexistent/X.basis.glb"}))
    assert missing.status == Status.SCENE_LOAD_FAILED
    assert "/nonexistent/X.basis.glb" in missing.body["error"]
    assert "/nonexistent/X.basis.navmesh" in missing.body["missing"]
    load(bridge, scene_files)
    for body in (
        {"position": A},
        {"position": A, "yaw_rad": 0.0, "rotation_xyzw": [0, 0, 0, 1]},
        {"position": A, "rotation_xyzw": [0, 0, 0, 0]},
        {"position": [1.0, None, 2.0], "yaw_rad": 0.0},
        {"position": A, "yaw_rad": 0.0, "pose_of": "sensor"},
    ):
        assert status(Kind.RENDER, encode_body(body)) == Status.BAD_REQUEST, body
    assert status(Kind.GEODESIC_DISTANCE, encode_body({"start": A, "ends": []})) == Status.BAD_REQUEST
    assert status(Kind.SNAP_POINT, encode_body({"point": "here"})) == Status.BAD_REQUEST
    # Still serving, and without a wake-up notification too (the server polls).
    assert c.request_raw(Kind.HELLO, b"{}", notify=False).status == Status.OK
    with c.render(A, yaw_rad=0.0) as f:
        assert f.header.width == 33
    assert bridge.proc.poll() is None


def test_aeqa_fallback_without_semantic_files(bridge: Bridge, tmp_path: Path) -> None:
    files = scenes.write_scene(str(tmp_path / "plain"), semantic=False)
    c = bridge.client
    with pytest.raises(BridgeError) as e:
        c.load_scene({"scene": files["scene"], "semantic": "on"})
    assert e.value.status == Status.SCENE_LOAD_FAILED
    assert any(p.endswith("TEST.semantic.txt") for p in e.value.body["missing"])
    info = c.load_scene({"scene": files["scene"], "semantic": "auto"})
    assert info["semantic"] is False and "semantic files missing" in info["semantic_reason"]
    with c.render([2.5, 0.0, 3.0], yaw_rad=math.pi / 2) as f:
        assert f.header.flags == int(FrameFlags.DEPTH | FrameFlags.RGB)
        assert f.reply["semantic"] is False
        assert not np.any(f.semantic), "the semantic plane is all zeros"
        assert float(f.depth.max()) > 0.0
    assert c.semantic_objects() == []


def test_a_new_sensor_size_reloads_and_resizes_frames(bridge: Bridge, scene_files: Dict[str, str]) -> None:
    load(bridge, scene_files)
    info = load(bridge, scene_files, sensor={"width": 17, "height": 13})
    assert info["reused"] is False and info["scene_epoch"] == 2
    with bridge.client.render(A, yaw_rad=0.0) as f:
        assert (f.header.width, f.header.height, f.payload_len) == (17, 13, 12 * 17 * 13)
        assert f.header.scene_epoch == 2
    # A frame bigger than the samples were sized for (64 × 64) grows them.
    load(bridge, scene_files, sensor={"width": 90, "height": 70})
    with bridge.client.render(A, yaw_rad=0.0) as f:
        assert (f.header.width, f.header.height, f.payload_len) == (90, 70, 12 * 90 * 70)


def test_large_requests_and_replies_grow_their_samples(bridge: Bridge, scene_files: Dict[str, str]) -> None:
    load(bridge, scene_files)
    ends = [[0.5 + 0.001 * i, 0.0, 3.0] for i in range(5000)]
    assert len(json.dumps(ends)) > 64 * 1024, "more than both initial sample sizes"
    g = bridge.client.geodesic_distance(A, ends)
    assert len(g["per_point"]) == 5000 and all(d is not None for d in g["per_point"])
    assert g["closest_index"] == 500 and math.isclose(g["distance"], 0.0, abs_tol=1e-5)
