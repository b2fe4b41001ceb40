"""Settings: the server's configuration file and the fields of a `load_scene` request.

The defaults are 3D-Mem's (and the SCOPE reference's) for both benchmarks: three sensors at
1280 × 1280, hfov 120°, mounted 1.5 m up, tilted −30°; `AgentConfiguration` defaults (height 1.5,
radius 0.1). The Rust side sends every value from its own config in each `load_scene`; the
defaults only serve requests that leave a field out.
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass, field
from typing import Any, Dict, Mapping, Optional

from .protocol import FRAME_BYTES_PER_PIXEL

#: 3D-Mem's camera tilt: −30° in radians.
DEFAULT_TILT_RAD = -math.pi / 6.0


class SettingsError(ValueError):
    """A configuration file or request field that is missing, mistyped or out of range."""


def _number(obj: Mapping[str, Any], key: str, default: float, *, positive: bool = False) -> float:
    value = obj.get(key, default)
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise SettingsError(f"`{key}` must be a number, not {json.dumps(value)}")
    value = float(value)
    if not math.isfinite(value):
        raise SettingsError(f"`{key}` must be finite")
    if positive and value <= 0.0:
        raise SettingsError(f"`{key}` must be > 0, not {value}")
    return value


def _int(obj: Mapping[str, Any], key: str, default: int, *, minimum: int = 0) -> int:
    value = obj.get(key, default)
    if isinstance(value, bool) or not isinstance(value, int):
        raise SettingsError(f"`{key}` must be an integer, not {json.dumps(value)}")
    if value < minimum:
        raise SettingsError(f"`{key}` must be ≥ {minimum}, not {value}")
    return value


def _str_or_none(obj: Mapping[str, Any], key: str, default: Optional[str]) -> Optional[str]:
    value = obj.get(key, default)
    if value is not None and not isinstance(value, str):
        raise SettingsError(f"`{key}` must be a string or null, not {json.dumps(value)}")
    return value


def _no_unknown(obj: Mapping[str, Any], known: Any, where: str) -> None:
    unknown = sorted(set(obj) - set(known))
    if unknown:
        raise SettingsError(f"{where}: unknown field(s) {', '.join(unknown)}")


@dataclass(frozen=True)
class SensorSettings:
    """The three camera sensors (3D-Mem's `make_semantic_cfg` / `make_simple_cfg`)."""

    width: int = 1280
    height: int = 1280
    hfov_deg: float = 120.0
    sensor_height_m: float = 1.5
    tilt_rad: float = DEFAULT_TILT_RAD

    KEYS = ("width", "height", "hfov_deg", "sensor_height_m", "tilt_rad")

    @classmethod
    def from_json(cls, obj: Mapping[str, Any], base: "SensorSettings") -> "SensorSettings":
        """Fields of `obj` over `base`."""
        s = cls(
            width=_int(obj, "width", base.width, minimum=1),
            height=_int(obj, "height", base.height, minimum=1),
            hfov_deg=_number(obj, "hfov_deg", base.hfov_deg, positive=True),
            sensor_height_m=_number(obj, "sensor_height_m", base.sensor_height_m),
            tilt_rad=_number(obj, "tilt_rad", base.tilt_rad),
        )
        if s.hfov_deg >= 180.0:
            raise SettingsError(f"`hfov_deg` must be < 180, not {s.hfov_deg}")
        return s

    def intrinsics(self) -> Dict[str, float]:
        """Pinhole intrinsics of habitat's camera (square pixels, principal point at the
        image centre, horizontal field of view `hfov_deg`), in pixels."""
        fx = 0.5 * self.width / math.tan(0.5 * math.radians(self.hfov_deg))
        return {"fx": fx, "fy": fx, "cx": 0.5 * self.width, "cy": 0.5 * self.height}


@dataclass(frozen=True)
class AgentSettings:
    """The agent body (`habitat_sim.AgentConfiguration`)."""

    radius_m: float = 0.1
    height_m: float = 1.5

    KEYS = ("radius_m", "height_m")

    @classmethod
    def from_json(cls, obj: Mapping[str, Any], base: "AgentSettings") -> "AgentSettings":
        """Fields of `obj` over `base`."""
        return cls(
            radius_m=_number(obj, "radius_m", base.radius_m, positive=True),
            height_m=_number(obj, "height_m", base.height_m, positive=True),
        )


SEMANTIC_MODES = ("on", "off", "auto")


@dataclass(frozen=True)
class SceneDefaults:
    """Defaults for the fields a `load_scene` request may leave out."""

    sensor: SensorSettings = field(default_factory=SensorSettings)
    agent: AgentSettings = field(default_factory=AgentSettings)
    seed: int = 0
    semantic: str = "auto"
    scene_dataset_config: Optional[str] = None


@dataclass(frozen=True)
class SceneRequest:
    """A validated `load_scene` request."""

    scene: str
    navmesh: str
    scene_dataset_config: Optional[str]
    seed: int
    #: `on` (GOAT-Bench: the semantic files must exist), `off`, or `auto` (A-EQA: the
    #: semantic sensor only when `<ID>.semantic.glb` and `<ID>.semantic.txt` both exist).
    semantic: str
    sensor: SensorSettings
    agent: AgentSettings

    KEYS = ("scene", "navmesh", "scene_dataset_config", "seed", "semantic", "sensor", "agent")

    @classmethod
    def from_json(cls, obj: Mapping[str, Any], defaults: SceneDefaults) -> "SceneRequest":
        """Validates a request body against `defaults`."""
        _no_unknown(obj, cls.KEYS, "load_scene")
        scene = obj.get("scene")
        if not isinstance(scene, str) or not scene:
            raise SettingsError("`scene` (the scene's .glb path) is required and must be a string")
        navmesh = _str_or_none(obj, "navmesh", None) or default_navmesh(scene)
        dataset = _str_or_none(obj, "scene_dataset_config", defaults.scene_dataset_config)
        seed = _int(obj, "seed", defaults.seed)
        semantic_value = obj.get("semantic", defaults.semantic)
        if semantic_value is True:
            semantic_value = "on"
        elif semantic_value is False:
            semantic_value = "off"
        if semantic_value not in SEMANTIC_MODES:
            raise SettingsError(
                f"`semantic` must be one of {', '.join(SEMANTIC_MODES)} (or a boolean), "
                f"not {json.dumps(semantic_value)}"
            )
        sensor_obj = obj.get("sensor", {})
        agent_obj = obj.get("agent", {})
        if not isinstance(sensor_obj, dict) or not isinstance(agent_obj, dict):
            raise SettingsError("`sensor` and `agent` must be JSON objects")
        _no_unknown(sensor_obj, SensorSettings.KEYS, "load_scene.sensor")
        _no_unknown(agent_obj, AgentSettings.KEYS, "load_scene.agent")
        return cls(
            scene=scene,
            navmesh=navmesh,
            scene_dataset_config=dataset,
            seed=seed,
            semantic=str(semantic_value),
            sensor=SensorSettings.from_json(sensor_obj, defaults.sensor),
            agent=AgentSettings.from_json(agent_obj, defaults.agent),
        )


def _stem(scene: str) -> str:
    """`…/ID.basis.glb` → `…/ID`; any other `…/X.glb` → `…/X`."""
    for suffix in (".basis.glb", ".glb"):
        if scene.endswith(suffix):
            return scene[: -len(suffix)]
    return os.path.splitext(scene)[0]


def default_navmesh(scene: str) -> str:
    """The navmesh 3D-Mem loads for a scene: `ID.basis.navmesh` beside `ID.basis.glb`."""
    return _stem(scene) + ".basis.navmesh"


def semantic_files(scene: str) -> Dict[str, str]:
    """The semantic files 3D-Mem checks for a scene: `ID.semantic.glb` and `ID.semantic.txt`."""
    stem = _stem(scene)
    return {"glb": stem + ".semantic.glb", "txt": stem + ".semantic.txt"}


@dataclass(frozen=True)
class FramesSettings:
    """Sizing of the `P/frames` publish-subscribe service."""

    #: The publisher's samples are sized for this frame at start-up (they grow, by powers of
    #: two, when a bigger frame is rendered).
    max_width: int = 1280
    max_height: int = 1280
    max_subscribers: int = 1
    #: Samples a subscriber's queue holds (the oldest is overwritten when full).
    buffer: int = 2
    #: Samples a subscriber may hold at once. The Rust runtime hands each frame to perception
    #: in place and holds up to `runtime.transport.frame_buffer` + 2 of them (the one being
    #: integrated, those queued, the one the renderer waits to queue): 3 with the default
    #: buffer of 1, and one more to spare.
    borrowed: int = 4

    KEYS = ("max_width", "max_height", "max_subscribers", "buffer", "borrowed")

    def max_frame_bytes(self) -> int:
        """Payload bytes of the largest frame the samples are sized for."""
        return FRAME_BYTES_PER_PIXEL * self.max_width * self.max_height


@dataclass(frozen=True)
class CtlSettings:
    """Sizing and polling of the `P/ctl` request-response service."""

    max_clients: int = 4
    #: How long the server sleeps between polls when no client notifies `P/ctl/wake`.
    poll_interval_ms: float = 5.0

    KEYS = ("max_clients", "poll_interval_ms")


@dataclass(frozen=True)
class Iceoryx2Settings:
    """Where iceoryx2 keeps its files; both sides must agree (null: iceoryx2's defaults,
    `/tmp/iceoryx2/` and the prefix `iox2_`)."""

    root_path: Optional[str] = None
    prefix: Optional[str] = None

    KEYS = ("root_path", "prefix")


@dataclass(frozen=True)
class ServerSettings:
    """The whole server configuration (`serve --config FILE`, all fields optional)."""

    defaults: SceneDefaults = field(default_factory=SceneDefaults)
    frames: FramesSettings = field(default_factory=FramesSettings)
    ctl: CtlSettings = field(default_factory=CtlSettings)
    iceoryx2: Iceoryx2Settings = field(default_factory=Iceoryx2Settings)
    log_level: str = "info"

    KEYS = ("defaults", "frames", "ctl", "iceoryx2", "log_level")

    @classmethod
    def from_json(cls, obj: Mapping[str, Any]) -> "ServerSettings":
        """Validates a configuration object (unknown fields are errors)."""
        if not isinstance(obj, dict):
            raise SettingsError("the configuration must be a JSON object")
        _no_unknown(obj, cls.KEYS, "configuration")
        base = cls()

        def section(name: str, keys: Any) -> Mapping[str, Any]:
            value = obj.get(name, {})
            if not isinstance(value, dict):
                raise SettingsError(f"`{name}` must be a JSON object")
            _no_unknown(value, keys, name)
            return value

        d = section(
            "defaults", ("sensor", "agent", "seed", "semantic", "scene_dataset_config")
        )
        sensor_obj = d.get("sensor", {})
        agent_obj = d.get("agent", {})
        if not isinstance(sensor_obj, dict) or not isinstance(agent_obj, dict):
            raise SettingsError("`defaults.sensor` and `defaults.agent` must be JSON objects")
        _no_unknown(sensor_obj, SensorSettings.KEYS, "defaults.sensor")
        _no_unknown(agent_obj, AgentSettings.KEYS, "defaults.agent")
        semantic = d.get("semantic", base.defaults.semantic)
        if semantic not in SEMANTIC_MODES:
            raise SettingsError(f"`defaults.semantic` must be one of {', '.join(SEMANTIC_MODES)}")
        defaults = SceneDefaults(
            sensor=SensorSettings.from_json(sensor_obj, base.defaults.sensor),
            agent=AgentSettings.from_json(agent_obj, base.defaults.agent),
            seed=_int(d, "seed", base.defaults.seed),
            semantic=semantic,
            scene_dataset_config=_str_or_none(d, "scene_dataset_config", None),
        )
        f = section("frames", FramesSettings.KEYS)
        frames = FramesSettings(
            max_width=_int(f, "max_width", base.frames.max_width, minimum=1),
            max_height=_int(f, "max_height", base.frames.max_height, minimum=1),
            max_subscribers=_int(f, "max_subscribers", base.frames.max_subscribers, minimum=1),
            buffer=_int(f, "buffer", base.frames.buffer, minimum=1),
            borrowed=_int(f, "borrowed", base.frames.borrowed, minimum=1),
        )
        c = section("ctl", CtlSettings.KEYS)
        ctl = CtlSettings(
            max_clients=_int(c, "max_clients", base.ctl.max_clients, minimum=1),
            poll_interval_ms=_number(
                c, "poll_interval_ms", base.ctl.poll_interval_ms, positive=True
            ),
        )
        i = section("iceoryx2", Iceoryx2Settings.KEYS)
        iox = Iceoryx2Settings(
            root_path=_str_or_none(i, "root_path", None), prefix=_str_or_none(i, "prefix", None)
        )
        level = obj.get("log_level", base.log_level)
        if level not in ("debug", "info", "warning", "error"):
            raise SettingsError("`log_level` must be one of debug, info, warning, error")
        return cls(defaults=defaults, frames=frames, ctl=ctl, iceoryx2=iox, log_level=level)

    @classmethod
    def load(cls, path: Optional[str]) -> "ServerSettings":
        """Reads a configuration file (None: the defaults)."""
        if path is None:
            return cls()
        try:
            with open(path, "r", encoding="utf-8") as fh:
                obj = json.load(fh)
        except OSError as e:
            raise SettingsError(f"cannot read the configuration file {path}: {e}") from e
        except json.JSONDecodeError as e:
            raise SettingsError(f"the configuration file {path} is not JSON: {e}") from e
        try:
            return cls.from_json(obj)
        except SettingsError as e:
            raise SettingsError(f"{path}: {e}") from e


__all__ = [
    "AgentSettings",
    "CtlSettings",
    "FramesSettings",
    "Iceoryx2Settings",
    "SceneDefaults",
    "SceneRequest",
    "SensorSettings",
    "ServerSettings",
    "SettingsError",
    "default_navmesh",
    "semantic_files",
]
