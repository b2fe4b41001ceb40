"""The wire format: header layouts (what the Rust `#[repr(C)]` structs must match), type
names, frame layout and strict JSON bodies."""

from __future__ import annotations

import ctypes
import math
from typing import Any, Dict

import pytest

from scope_habitat import protocol
from scope_habitat.protocol import FrameHeader, RequestHeader, ResponseHeader


def offsets(cls: Any) -> Dict[str, int]:
    return {name: getattr(cls, name).offset for name, _ in cls._fields_}


def test_request_header_layout() -> None:
    assert ctypes.sizeof(RequestHeader) == 16
    assert ctypes.alignment(RequestHeader) == 8
    assert offsets(RequestHeader) == {"protocol": 0, "kind": 4, "request_id": 8}
    assert RequestHeader.type_name() == "ScopeHabitatRequestHeader"


def test_response_header_layout() -> None:
    assert ctypes.sizeof(ResponseHeader) == 24
    assert ctypes.alignment(ResponseHeader) == 8
    assert offsets(ResponseHeader) == {
        "protocol": 0,
        "kind": 4,
        "request_id": 8,
        "status": 16,
        "scene_epoch": 20,
    }
    assert ResponseHeader.type_name() == "ScopeHabitatResponseHeader"


def test_frame_header_layout() -> None:
    assert ctypes.sizeof(FrameHeader) == 160
    assert ctypes.alignment(FrameHeader) == 8
    assert offsets(FrameHeader) == {
        "request_id": 0,
        "seq": 8,
        "protocol": 16,
        "width": 20,
        "height": 24,
        "flags": 28,
        "depth_offset": 32,
        "depth_len": 40,
        "semantic_offset": 48,
        "semantic_len": 56,
        "rgb_offset": 64,
        "rgb_len": 72,
        "agent_position": 80,
        "agent_rotation_xyzw": 92,
        "camera_position": 108,
        "camera_rotation_xyzw": 120,
        "fx": 136,
        "fy": 140,
        "cx": 144,
        "cy": 148,
        "hfov_rad": 152,
        "scene_epoch": 156,
    }
    # No implicit padding: the fields' sizes add up to the struct's size.
    total = sum(ctypes.sizeof(t) for _, t in FrameHeader._fields_)
    assert total == ctypes.sizeof(FrameHeader)
    assert FrameHeader.type_name() == "ScopeHabitatFrameHeader"


def test_frame_layout_keeps_planes_aligned() -> None:
    for w, h in [(1, 1), (33, 25), (1280, 1280)]:
        lay = protocol.frame_layout(w, h)
        n = w * h
        assert lay["total"] == 12 * n
        assert lay["rgb_len"] == 4 * n, "colour travels as RGBA"
        assert lay["depth_offset"] % 4 == 0 and lay["semantic_offset"] % 4 == 0
        assert lay["depth_offset"] + lay["depth_len"] == lay["semantic_offset"]
        assert lay["semantic_offset"] + lay["semantic_len"] == lay["rgb_offset"]
        assert lay["rgb_offset"] + lay["rgb_len"] == lay["total"]
    assert protocol.frame_layout(1280, 1280)["total"] == 19_660_800


def test_service_names() -> None:
    assert protocol.service_names("a/b") == ["a/b/ctl", "a/b/frames", "a/b/ctl/wake", "a/b/ctl/done"]


def test_bodies_are_strict_json() -> None:
    data = protocol.encode_body({"d": math.inf, "p": [1.0, math.nan], "ok": 2})
    assert data == b'{"d":null,"p":[1.0,null],"ok":2}'
    assert protocol.decode_body(data) == {"d": None, "p": [1.0, None], "ok": 2}
    assert protocol.decode_body(b"") == {}
    for bad in (b"[1, 2]", b"{", b'{"a": NaN}', b"\xff\xfe"):
        with pytest.raises(protocol.BodyError):
            protocol.decode_body(bad)


def test_kinds_and_statuses_are_stable() -> None:
    # These numbers are the wire values the Rust side hard-codes.
    assert [k.value for k in protocol.Kind] == list(range(1, 12))
    assert [s.value for s in protocol.Status] == list(range(0, 11))
    assert protocol.FrameFlags.DEPTH == 1
    assert protocol.FrameFlags.SEMANTIC == 2
    assert protocol.FrameFlags.RGB == 4
