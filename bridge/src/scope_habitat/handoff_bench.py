"""The Python side of the frame-handoff benchmark (`crates/scope-habitat/benches/handoff.rs`).

`python -m scope_habitat handoff-bench --transport iceoryx2|pickle ...` hands `--frames`
frames of `--width × --height` pixels to the Rust process that started it, one at a time, in
one of two ways:

* `iceoryx2` — exactly as the bridge server publishes a render (`server.py`): the service
  `P/frames` is created with the server's settings, and each frame is one
  `loan_slice_uninit` of the whole payload, one `np.copyto` per plane out of habitat-like
  observations (vertically flipped views of reused buffers: depth `f32`, semantic `u32`,
  colour RGBA `u8`) into the loan, the 160-byte `FrameHeader` filled in, and `send()`. Then
  the benchmark-only event service `P/handoff/sent` is notified, as the server answers the
  render after publishing its frame. The payload is the protocol frame (`12·n` bytes: depth,
  semantic, RGBA; :func:`scope_habitat.protocol.frame_layout`).
* `pickle` — the baseline: the same observations as a dict of numpy arrays
  (`{"depth", "semantic", "rgb"}`, `rgb` the RGBA array), `pickle.dumps` (highest protocol, in-band) and `sendall` over the Unix socket
  `--socket`, prefixed by 24 bytes: message length, send stamp, sequence number (three
  little-endian `u64`).

Every frame carries its send stamp: `time.monotonic_ns()` (CLOCK_MONOTONIC, which every process
on the machine shares) taken when the frame is in hand, before the loan or the pickling. In
`iceoryx2` mode it travels in the header's `request_id` field (there is no render request in
this benchmark), so the documented 160-byte layout is unchanged; `seq` counts frames from 1.

The handshake with the Rust side, over this process's stdin and stdout: once the services exist
(or the socket is connected) one JSON line `{"ready": true, ...}` goes to stdout; then each
byte read from stdin releases the next frame (the Rust side writes one after it has taken a
frame, so frames never queue); one more byte after the last frame makes this process print a
JSON summary line (per-frame preparation times: loan + copies, or `pickle.dumps`; and the cost
of `pickle.loads` of the last message, which a Python receiver would pay on top) and exit 0.
End of input stops it early (exit 1). Logs go to stderr.
"""

from __future__ import annotations

import argparse
import ctypes
import gc
import json
import logging
import math
import os
import pickle
import socket
import struct
import sys
import time
from dataclasses import dataclass
from typing import Any, Dict, List, Optional

import iceoryx2 as iox2
import numpy as np

from .iox import make_config, make_node, service_name
from .protocol import (
    COLOR_CHANNELS,
    PAYLOAD_ALIGNMENT,
    PROTOCOL_VERSION,
    FrameFlags,
    FrameHeader,
    frame_layout,
    frames_service,
)

log = logging.getLogger("scope_habitat.handoff_bench")

#: The benchmark-only event service notified after each published frame.
SENT_SUFFIX = "/handoff/sent"

#: The pickle stream's prefix: message length, send stamp (ns), sequence number.
PICKLE_PREFIX = struct.Struct("<QQQ")

#: How many times the last pickled message is unpickled to time `pickle.loads`.
LOADS_REPEATS = 10


def sent_service(prefix: str) -> str:
    """Name of the benchmark-only event service notified after each frame of `prefix`."""
    return prefix + SENT_SUFFIX


@dataclass
class Observations:
    """Habitat-like observations: vertically flipped views of buffers every frame reuses."""

    depth: np.ndarray[Any, Any]
    semantic: np.ndarray[Any, Any]
    color: np.ndarray[Any, Any]
    _buffers: List[np.ndarray[Any, Any]]

    @staticmethod
    def make(width: int, height: int) -> "Observations":
        """Buffers with varied content (so no page is a shared zero page), viewed flipped."""
        n = width * height
        depth = (np.arange(n, dtype=np.float32) % 1000.0 / 100.0).reshape(height, width)
        semantic = (np.arange(n, dtype=np.uint32) % 97).reshape(height, width)
        color = (np.arange(4 * n, dtype=np.uint32) % 251).astype(np.uint8).reshape(height, width, 4)
        return Observations(
            depth=np.flip(depth, axis=0),
            semantic=np.flip(semantic, axis=0),
            color=np.flip(color, axis=0),
            _buffers=[depth, semantic, color],
        )

    def render(self, seq: int) -> None:
        """Changes one pixel of every buffer, as a new render rewrites them."""
        d, s, c = self._buffers
        d[0, 0] = float(seq)
        s[0, 0] = seq & 0xFFFFFFFF
        c[0, 0, 0] = seq & 0xFF


def _wait_release(stdin: Any) -> bool:
    """Blocks until the Rust side releases the next step; False at end of input."""
    return len(stdin.read(1)) == 1


def _ready(**fields: Any) -> None:
    sys.stdout.write(json.dumps({"ready": True, **fields}) + "\n")
    sys.stdout.flush()


def _summary(fields: Dict[str, Any]) -> None:
    sys.stdout.write(json.dumps(fields) + "\n")
    sys.stdout.flush()


def _fill_header(hdr: FrameHeader, stamp_ns: int, seq: int, width: int, height: int) -> None:
    """The header the server writes, with the send stamp in `request_id`."""
    hdr.request_id = stamp_ns
    hdr.seq = seq
    hdr.protocol = PROTOCOL_VERSION
    hdr.width = width
    hdr.height = height
    hdr.flags = int(FrameFlags.DEPTH | FrameFlags.SEMANTIC | FrameFlags.RGB)
    layout = frame_layout(width, height)
    for key in ("depth_offset", "depth_len", "semantic_offset", "semantic_len"):
        setattr(hdr, key, layout[key])
    hdr.rgb_offset = layout["rgb_offset"]
    hdr.rgb_len = layout["rgb_len"]
    for i in range(3):
        hdr.agent_position[i] = 0.0
        hdr.camera_position[i] = 0.0
    for i in range(4):
        hdr.agent_rotation_xyzw[i] = 1.0 if i == 3 else 0.0
        hdr.camera_rotation_xyzw[i] = 1.0 if i == 3 else 0.0
    hfov = math.radians(120.0)
    fx = (width / 2.0) / math.tan(hfov / 2.0)
    hdr.fx = fx
    hdr.fy = fx
    hdr.cx = width / 2.0
    hdr.cy = height / 2.0
    hdr.hfov_rad = hfov
    hdr.scene_epoch = 1


def run_iceoryx2(args: argparse.Namespace) -> int:
    """Publishes the frames on `P/frames` as the server does; see the module doc."""
    w, h, c = args.width, args.height, COLOR_CHANNELS
    n = w * h
    total = frame_layout(w, h)["total"]
    node = make_node(make_config(args.iceoryx2_root, args.iceoryx2_prefix), "handoff-bench")
    ports: Dict[str, Any] = {}
    try:
        frames = (
            node.service_builder(service_name(frames_service(args.service)))
            .publish_subscribe(iox2.Slice[ctypes.c_uint8])
            .user_header(FrameHeader)
            .payload_alignment(iox2.Alignment.new(PAYLOAD_ALIGNMENT))
            .max_publishers(1)
            .max_subscribers(1)
            .max_nodes(2)
            .subscriber_max_buffer_size(2)
            .subscriber_max_borrowed_samples(2)
            .history_size(0)
            .enable_safe_overflow(True)
            .create()
        )
        ports["publisher"] = (
            frames.publisher_builder()
            .initial_max_slice_len(total)
            .allocation_strategy(iox2.AllocationStrategy.PowerOfTwo)
            .max_loaned_samples(1)
            .create()
        )
        sent = (
            node.service_builder(service_name(sent_service(args.service)))
            .event()
            .max_notifiers(1)
            .max_listeners(1)
            .max_nodes(2)
            .create()
        )
        ports["notifier"] = sent.notifier_builder().create()
        del frames, sent
        obs = Observations.make(w, h)
        publisher = ports["publisher"]
        notifier = ports["notifier"]
        stdin = sys.stdin.buffer
        prepare_ns: List[int] = []
        _ready(frame_bytes=total, pid=os.getpid())
        for seq in range(1, args.frames + 1):
            if not _wait_release(stdin):
                log.error("stdin closed after %d frames", seq - 1)
                return 1
            obs.render(seq)
            # The frame is in hand: from here on it is the handoff.
            t0 = time.monotonic_ns()
            publisher.update_connections()
            sample = publisher.loan_slice_uninit(total)
            buf = np.frombuffer(sample.payload().as_memory_view(), dtype=np.uint8)
            depth_v = buf[0 : 4 * n].view(np.float32)
            sem_v = buf[4 * n : 8 * n].view(np.uint32)
            rgb_v = buf[8 * n : (8 + c) * n]
            np.copyto(depth_v.reshape(h, w), obs.depth)
            np.copyto(sem_v.reshape(h, w), obs.semantic, casting="unsafe")
            np.copyto(rgb_v.reshape(h, w, c), obs.color)
            del buf, depth_v, sem_v, rgb_v
            _fill_header(sample.user_header().contents, t0, seq, w, h)
            t1 = time.monotonic_ns()
            reached = sample.assume_init().send()
            notifier.notify()
            prepare_ns.append(t1 - t0)
            if isinstance(reached, int) and reached == 0:
                log.error("frame %d reached no subscriber", seq)
                return 1
        if not _wait_release(stdin):
            return 1
        _summary(
            {
                "transport": "iceoryx2",
                "frames": args.frames,
                "frame_bytes": total,
                "prepare_ns": prepare_ns,
            }
        )
        return 0
    finally:
        for name in ("publisher", "notifier"):
            port = ports.pop(name, None)
            if port is not None:
                port.delete()
        gc.collect()
        node = None
        gc.collect()


def run_pickle(args: argparse.Namespace) -> int:
    """Sends the frames as pickled dicts over the Unix socket; see the module doc."""
    w, h = args.width, args.height
    obs = Observations.make(w, h)
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    try:
        sock.connect(args.socket)
        stdin = sys.stdin.buffer
        prepare_ns: List[int] = []
        data = b""
        _ready(pid=os.getpid())
        for seq in range(1, args.frames + 1):
            if not _wait_release(stdin):
                log.error("stdin closed after %d frames", seq - 1)
                return 1
            obs.render(seq)
            t0 = time.monotonic_ns()
            data = pickle.dumps(
                {"depth": obs.depth, "semantic": obs.semantic, "rgb": obs.color},
                protocol=pickle.HIGHEST_PROTOCOL,
            )
            t1 = time.monotonic_ns()
            sock.sendall(PICKLE_PREFIX.pack(len(data), t0, seq))
            sock.sendall(data)
            prepare_ns.append(t1 - t0)
        if not _wait_release(stdin):
            return 1
        loads_ns: List[int] = []
        for _ in range(LOADS_REPEATS):
            t0 = time.monotonic_ns()
            frame = pickle.loads(data)
            loads_ns.append(time.monotonic_ns() - t0)
            del frame
        _summary(
            {
                "transport": "pickle",
                "frames": args.frames,
                "frame_bytes": len(data),
                "prepare_ns": prepare_ns,
                "loads_ns": loads_ns,
                "pickle_protocol": pickle.HIGHEST_PROTOCOL,
            }
        )
        return 0
    finally:
        sock.close()


def parser() -> argparse.ArgumentParser:
    """The benchmark's command line (`python -m scope_habitat handoff-bench ...`)."""
    p = argparse.ArgumentParser(
        prog="python -m scope_habitat handoff-bench",
        description="The Python side of the frame-handoff benchmark (started by "
        "crates/scope-habitat/benches/handoff.rs).",
    )
    p.add_argument("--transport", choices=["iceoryx2", "pickle"], required=True)
    p.add_argument("--width", type=int, required=True)
    p.add_argument("--height", type=int, required=True)
    p.add_argument("--frames", type=int, required=True, help="frames to send, warm-up included")
    p.add_argument("--service", help="service prefix P (iceoryx2)")
    p.add_argument("--iceoryx2-prefix", help="iceoryx2's global file prefix")
    p.add_argument("--iceoryx2-root", help="iceoryx2's root folder")
    p.add_argument("--socket", help="the Unix socket to connect to (pickle)")
    p.add_argument("--log-level", choices=["debug", "info", "warning", "error"], default="info")
    return p


def main(argv: Optional[List[str]] = None) -> int:
    """Runs the benchmark's Python side; returns the exit code (2: bad command line)."""
    args = parser().parse_args(argv)
    logging.basicConfig(
        stream=sys.stderr,
        level=getattr(logging, args.log_level.upper()),
        format="handoff_bench[%(process)d] %(levelname)s: %(message)s",
    )
    if args.width <= 0 or args.height <= 0 or args.frames <= 0:
        log.error("--width, --height and --frames must be positive")
        return 2
    if args.transport == "iceoryx2":
        if not args.service:
            log.error("--transport iceoryx2 needs --service")
            return 2
        return run_iceoryx2(args)
    if not args.socket:
        log.error("--transport pickle needs --socket")
        return 2
    return run_pickle(args)


if __name__ == "__main__":
    sys.exit(main())
