"""The configuration file and the `load_scene` fields: 3D-Mem's defaults, strict validation."""

from __future__ import annotations

import math

import pytest

from scope_habitat.settings import (
    SceneDefaults,
    SceneRequest,
    ServerSettings,
    SettingsError,
    default_navmesh,
    semantic_files,
)


def test_defaults_are_3d_mems() -> None:
    s = ServerSettings()
    sensor = s.defaults.sensor
    assert (sensor.width, sensor.height, sensor.hfov_deg, sensor.sensor_height_m) == (1280, 1280, 120.0, 1.5)
    assert math.isclose(sensor.tilt_rad, math.radians(-30.0))
    assert (s.defaults.agent.radius_m, s.defaults.agent.height_m) == (0.1, 1.5)
    assert s.frames.max_frame_bytes() == 12 * 1280 * 1280
    k = sensor.intrinsics()
    assert math.isclose(k["fx"], 640.0 / math.tan(math.radians(60.0)))
    assert (k["cx"], k["cy"]) == (640.0, 640.0) and k["fy"] == k["fx"]


def test_hm3d_file_names() -> None:
    scene = "/hm3d/val/00800-TEEsavR23oF/TEEsavR23oF.basis.glb"
    assert default_navmesh(scene) == "/hm3d/val/00800-TEEsavR23oF/TEEsavR23oF.basis.navmesh"
    assert semantic_files(scene) == {
        "glb": "/hm3d/val/00800-TEEsavR23oF/TEEsavR23oF.semantic.glb",
        "txt": "/hm3d/val/00800-TEEsavR23oF/TEEsavR23oF.semantic.txt",
    }


def test_scene_request_fields() -> None:
    d = SceneDefaults()
    r = SceneRequest.from_json({"scene": "/x/A.basis.glb", "semantic": True, "sensor": {"width": 64}}, d)
    assert r.navmesh == "/x/A.basis.navmesh" and r.semantic == "on"
    assert r.sensor.width == 64 and r.sensor.height == 1280
    assert SceneRequest.from_json({"scene": "/x/A.basis.glb", "semantic": False}, d).semantic == "off"
    for bad in (
        {},
        {"scene": 3},
        {"scene": "/x/A.basis.glb", "semantic": "maybe"},
        {"scene": "/x/A.basis.glb", "seed": 1.5},
        {"scene": "/x/A.basis.glb", "seed": True},
        {"scene": "/x/A.basis.glb", "sensor": {"width": 0}},
        {"scene": "/x/A.basis.glb", "sensor": {"hfov_deg": 180}},
        {"scene": "/x/A.basis.glb", "sensor": {"fov": 90}},
        {"scene": "/x/A.basis.glb", "agent": {"radius_m": -1}},
        {"scene": "/x/A.basis.glb", "extra": 1},
    ):
        with pytest.raises(SettingsError):
            SceneRequest.from_json(bad, d)


def test_configuration_file_is_strict() -> None:
    s = ServerSettings.from_json(
        {"defaults": {"sensor": {"width": 320}, "semantic": "on"}, "frames": {"max_width": 320},
         "iceoryx2": {"prefix": "p_"}, "log_level": "warning"}
    )
    assert s.defaults.sensor.width == 320 and s.defaults.semantic == "on"
    assert s.frames.max_width == 320 and s.iceoryx2.prefix == "p_"
    for bad in (
        [],
        {"nope": 1},
        {"frames": {"max_width": "big"}},
        {"frames": []},
        {"ctl": {"poll_interval_ms": 0}},
        {"defaults": {"sensor": {"tilt": 0}}},
        {"log_level": "loud"},
    ):
        with pytest.raises(SettingsError):
            ServerSettings.from_json(bad)  # type: ignore[arg-type]
