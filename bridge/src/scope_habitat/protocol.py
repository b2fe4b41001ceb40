"""The bridge's wire protocol: service names, `#[repr(C)]` headers, request kinds, status codes.

Everything the Rust side must agree on lives here, and `docs/bridge.md` restates it with byte
offsets. Four iceoryx2 services hang off one service prefix `P`:

* `P/ctl` — request-response, request and response payloads `[u8]` (Python
  `Slice[ctypes.c_uint8]`) holding one UTF-8 JSON object each, with the fixed user headers
  :class:`RequestHeader` and :class:`ResponseHeader`. The header carries the request kind, the
  request id and (in responses) the status code, so a reply can be matched and judged without
  parsing its body.
* `P/frames` — publish-subscribe, payload `[u8]` aligned to 8 bytes, user header
  :class:`FrameHeader`; one sample per rendered frame holding the depth, semantic and RGB planes.
* `P/ctl/wake` — event; a client may notify it after sending a request so the server wakes at
  once (without it the server still polls every `poll_interval_ms`).
* `P/ctl/done` — event; the server notifies it after every response it sends.

JSON bodies never contain NaN or infinities: a value that is not finite is sent as `null`.
"""

from __future__ import annotations

import ctypes
import enum
import json
import math
from typing import Any, Dict, List, Mapping, Optional

#: Version of this protocol. A `hello` reply reports it; every other request whose header
#: carries a different value is refused with :attr:`Status.PROTOCOL_MISMATCH`.
PROTOCOL_VERSION = 2

#: The iceoryx2 version both sides must run (its shared memory checks the exact version).
ICEORYX2_VERSION = "0.10.0"


def iceoryx2_version() -> Optional[str]:
    """The installed iceoryx2 Python package's version from its metadata (without importing
    it), `None` when it is not installed."""
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("iceoryx2")
    except PackageNotFoundError:
        return None

#: The habitat-sim version the bridge is written against.
HABITAT_SIM_VERSION = "0.2.5"

#: Alignment (bytes) of every `[u8]` payload, so `f32`/`u32` planes can be viewed in place.
PAYLOAD_ALIGNMENT = 8

#: Bytes per pixel of a frame payload: depth f32 + semantic u32 + colour RGBA 4 × u8 (habitat's
#: colour sensor output as it is, so the copy into the sample is contiguous).
FRAME_BYTES_PER_PIXEL = 12

#: Bytes per pixel of the colour plane (RGBA).
COLOR_CHANNELS = 4


class Kind(enum.IntEnum):
    """Request kinds (`RequestHeader.kind`, echoed in `ResponseHeader.kind`)."""

    HELLO = 1
    LOAD_SCENE = 2
    RENDER = 3
    GEODESIC_DISTANCE = 4
    FIND_PATH = 5
    IS_NAVIGABLE = 6
    SNAP_POINT = 7
    RANDOM_NAVIGABLE_POINT = 8
    BOUNDS = 9
    SEMANTIC_OBJECTS = 10
    SHUTDOWN = 11


class Status(enum.IntEnum):
    """Response status codes (`ResponseHeader.status`); every non-zero status comes with a
    JSON body `{"error": "<message>", ...}`."""

    OK = 0
    #: The body is not a JSON object, or a field is missing, of the wrong type or out of range.
    BAD_REQUEST = 1
    #: The header's kind is not one of :class:`Kind`.
    UNKNOWN_KIND = 2
    #: The header's protocol version differs from :data:`PROTOCOL_VERSION`.
    PROTOCOL_MISMATCH = 3
    #: The request needs a scene and none is loaded.
    NO_SCENE = 4
    #: A scene file is missing, or habitat_sim failed to load the scene or its navmesh.
    SCENE_LOAD_FAILED = 5
    #: No navigable path joins the points.
    UNREACHABLE = 6
    #: `snap_point` found no navigable point near the query (habitat returned NaN).
    OFF_NAVMESH = 7
    #: Sampling a random navigable point failed (habitat returned NaN).
    SAMPLE_FAILED = 8
    #: Rendering or publishing the frame failed.
    RENDER_FAILED = 9
    #: Any other failure inside the server (the server keeps serving).
    INTERNAL = 10


class FrameFlags(enum.IntFlag):
    """Bits of `FrameHeader.flags`: which planes hold sensor data."""

    DEPTH = 1
    #: Clear when the scene was loaded without the semantic sensor: the plane is then all zeros.
    SEMANTIC = 2
    RGB = 4


class RequestHeader(ctypes.Structure):
    """User header of every `P/ctl` request. 16 bytes, 8-aligned, no implicit padding.

    | offset | type | field            |
    |--------|------|------------------|
    | 0      | u32  | protocol         |
    | 4      | u32  | kind             |
    | 8      | u64  | request_id       |
    """

    _fields_ = [
        ("protocol", ctypes.c_uint32),
        ("kind", ctypes.c_uint32),
        ("request_id", ctypes.c_uint64),
    ]

    @staticmethod
    def type_name() -> str:
        """The iceoryx2 type name (the Rust side's `#[type_name(...)]`)."""
        return "ScopeHabitatRequestHeader"


class ResponseHeader(ctypes.Structure):
    """User header of every `P/ctl` response. 24 bytes, 8-aligned, no implicit padding.

    | offset | type | field            |
    |--------|------|------------------|
    | 0      | u32  | protocol         |
    | 4      | u32  | kind (echoed)    |
    | 8      | u64  | request_id (echoed) |
    | 16     | u32  | status           |
    | 20     | u32  | scene_epoch      |
    """

    _fields_ = [
        ("protocol", ctypes.c_uint32),
        ("kind", ctypes.c_uint32),
        ("request_id", ctypes.c_uint64),
        ("status", ctypes.c_uint32),
        ("scene_epoch", ctypes.c_uint32),
    ]

    @staticmethod
    def type_name() -> str:
        """The iceoryx2 type name (the Rust side's `#[type_name(...)]`)."""
        return "ScopeHabitatResponseHeader"


class FrameHeader(ctypes.Structure):
    """User header of a `P/frames` sample. 160 bytes, 8-aligned, no implicit padding.

    The payload holds three planes, each row-major with the **top row first** (habitat's
    observations are already top-row-first views; the server copies them as they are):
    depth `f32` metres along the camera's −z (0 where habitat saw nothing), semantic `u32`
    instance ids (0 = unknown; all zeros when :attr:`FrameFlags.SEMANTIC` is clear) and colour
    RGBA `4 × u8` (habitat's colour observation as it is; the fields keep protocol 1's name
    `rgb`). With `n = width · height` the server lays them out as depth at 0, semantic at `4n`,
    colour at `8n` (`12n` bytes in all), and states each plane's byte offset and length in the
    header; readers should use the header's values.

    Poses are in the habitat frame (metres, y up); rotations are unit quaternions `[x, y, z, w]`
    mapping body to world; the camera looks along its −z.
    """

    _fields_ = [
        ("request_id", ctypes.c_uint64),  # 0
        ("seq", ctypes.c_uint64),  # 8
        ("protocol", ctypes.c_uint32),  # 16
        ("width", ctypes.c_uint32),  # 20
        ("height", ctypes.c_uint32),  # 24
        ("flags", ctypes.c_uint32),  # 28
        ("depth_offset", ctypes.c_uint64),  # 32
        ("depth_len", ctypes.c_uint64),  # 40
        ("semantic_offset", ctypes.c_uint64),  # 48
        ("semantic_len", ctypes.c_uint64),  # 56
        ("rgb_offset", ctypes.c_uint64),  # 64
        ("rgb_len", ctypes.c_uint64),  # 72
        ("agent_position", ctypes.c_float * 3),  # 80
        ("agent_rotation_xyzw", ctypes.c_float * 4),  # 92
        ("camera_position", ctypes.c_float * 3),  # 108
        ("camera_rotation_xyzw", ctypes.c_float * 4),  # 120
        ("fx", ctypes.c_float),  # 136
        ("fy", ctypes.c_float),  # 140
        ("cx", ctypes.c_float),  # 144
        ("cy", ctypes.c_float),  # 148
        ("hfov_rad", ctypes.c_float),  # 152
        ("scene_epoch", ctypes.c_uint32),  # 156
    ]

    @staticmethod
    def type_name() -> str:
        """The iceoryx2 type name (the Rust side's `#[type_name(...)]`)."""
        return "ScopeHabitatFrameHeader"


def frame_layout(width: int, height: int) -> Dict[str, int]:
    """Byte offsets and lengths of the three planes of a `width × height` frame."""
    n = width * height
    return {
        "depth_offset": 0,
        "depth_len": 4 * n,
        "semantic_offset": 4 * n,
        "semantic_len": 4 * n,
        "rgb_offset": 8 * n,
        "rgb_len": COLOR_CHANNELS * n,
        "total": FRAME_BYTES_PER_PIXEL * n,
    }


def ctl_service(prefix: str) -> str:
    """Name of the control (request-response) service."""
    return f"{prefix}/ctl"


def frames_service(prefix: str) -> str:
    """Name of the frame (publish-subscribe) service."""
    return f"{prefix}/frames"


def wake_service(prefix: str) -> str:
    """Name of the event service clients notify after sending a request."""
    return f"{prefix}/ctl/wake"


def done_service(prefix: str) -> str:
    """Name of the event service the server notifies after sending a response."""
    return f"{prefix}/ctl/done"


def service_names(prefix: str) -> List[str]:
    """Every service name the server creates for `prefix`."""
    return [ctl_service(prefix), frames_service(prefix), wake_service(prefix), done_service(prefix)]


def _finite_or_none(value: Any) -> Any:
    """Replaces non-finite floats by None, recursively, so the JSON stays strict."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, Mapping):
        return {str(k): _finite_or_none(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_finite_or_none(v) for v in value]
    return value


def encode_body(body: Mapping[str, Any]) -> bytes:
    """Encodes a request or response body as strict UTF-8 JSON (non-finite numbers → null)."""
    return json.dumps(_finite_or_none(body), allow_nan=False, separators=(",", ":")).encode(
        "utf-8"
    )


class BodyError(ValueError):
    """A body that is not a JSON object."""


def decode_body(data: bytes) -> Dict[str, Any]:
    """Decodes a body; an empty payload is the empty object.

    Raises:
        BodyError: when the bytes are not UTF-8 JSON holding an object, or hold NaN/Infinity.
    """
    if not data:
        return {}

    def no_constants(name: str) -> Any:
        raise BodyError(f"the body holds {name}, which strict JSON does not allow")

    try:
        value = json.loads(data.decode("utf-8"), parse_constant=no_constants)
    except UnicodeDecodeError as e:
        raise BodyError(f"the body is not UTF-8: {e}") from e
    except json.JSONDecodeError as e:
        raise BodyError(f"the body is not JSON: {e}") from e
    if not isinstance(value, dict):
        raise BodyError(f"the body must be a JSON object, not {type(value).__name__}")
    return value


def vec3(value: Any) -> List[float]:
    """A 3-vector (a sequence or numpy array of 3 numbers) as a JSON list of floats."""
    return [float(value[0]), float(value[1]), float(value[2])]
