"""A Python client of the bridge, over the same iceoryx2 services the Rust side uses.

    with BridgeClient("scope/run1/bridge0") as c:
        print(c.hello())
        c.load_scene({"scene": ".../TEE2wJGK6eF.basis.glb", "semantic": "on"})
        with c.render([1.0, 0.0, 2.0], yaw_rad=0.5) as frame:
            depth = frame.depth          # (H, W) float32 view of the shared-memory sample
        d = c.geodesic_distance([1.0, 0.0, 2.0], [[4.0, 0.0, 1.0], [0.0, 0.0, 0.0]])

Every call raises :class:`BridgeError` (with the reply's status and body) when the server
answers with an error status, :class:`BridgeTimeout` when it does not answer in time and
:class:`BridgeDisconnected` when it goes away.
"""

from __future__ import annotations

import ctypes
import gc
import itertools
import os
import time
from dataclasses import dataclass
from types import TracebackType
from typing import Any, Dict, List, Optional, Sequence, Type

import iceoryx2 as iox2
import numpy as np

from .iox import make_config, make_node, service_name
from .protocol import (
    COLOR_CHANNELS,
    PROTOCOL_VERSION,
    FrameHeader,
    Kind,
    RequestHeader,
    ResponseHeader,
    Status,
    ctl_service,
    decode_body,
    done_service,
    encode_body,
    frames_service,
    wake_service,
)


class BridgeError(Exception):
    """The server answered with an error status."""

    def __init__(self, status: int, message: str, body: Optional[Dict[str, Any]] = None) -> None:
        try:
            name = Status(status).name
        except ValueError:
            name = str(status)
        super().__init__(f"{name}: {message}")
        self.status = status
        self.message = message
        self.body = body or {}


class BridgeTimeout(BridgeError):
    """No answer (or no service) within the timeout."""


class BridgeDisconnected(BridgeError):
    """The server went away while a request was pending."""


@dataclass
class Reply:
    """A response: its header fields and decoded JSON body."""

    status: int
    kind: int
    request_id: int
    protocol: int
    scene_epoch: int
    body: Dict[str, Any]


class Frame:
    """A received frame: the header and read-only numpy views of the planes, all in the
    shared-memory sample, which stays borrowed until :meth:`release` (or the end of a `with`)."""

    def __init__(self, sample: Any, reply: Dict[str, Any]) -> None:
        self._sample: Any = sample
        self.reply = reply
        h = sample.user_header().contents
        self.header = FrameHeader.from_buffer_copy(h)
        n_bytes = int(sample.payload().len())
        buf = np.frombuffer(sample.payload().as_memory_view(), dtype=np.uint8)
        hdr = self.header
        w, hgt = int(hdr.width), int(hdr.height)
        for off, ln in (
            (hdr.depth_offset, hdr.depth_len),
            (hdr.semantic_offset, hdr.semantic_len),
            (hdr.rgb_offset, hdr.rgb_len),
        ):
            if off + ln > n_bytes:
                raise ValueError(f"frame plane {off}+{ln} exceeds the payload of {n_bytes} bytes")
        self.payload_len = n_bytes
        self.depth: "np.ndarray[Any, Any]" = buf[hdr.depth_offset : hdr.depth_offset + hdr.depth_len].view(
            np.float32
        ).reshape(hgt, w)
        self.semantic: "np.ndarray[Any, Any]" = buf[hdr.semantic_offset : hdr.semantic_offset + hdr.semantic_len].view(
            np.uint32
        ).reshape(hgt, w)
        self.rgba: "np.ndarray[Any, Any]" = buf[hdr.rgb_offset : hdr.rgb_offset + hdr.rgb_len].reshape(
            hgt, w, COLOR_CHANNELS
        )
        for a in (self.depth, self.semantic, self.rgba):
            a.flags.writeable = False
        #: The colour without its alpha: a view of :attr:`rgba`, not a copy.
        self.rgb: "np.ndarray[Any, Any]" = self.rgba[:, :, :3]
        self.payload_ptr = int(sample.payload_ptr)

    def release(self) -> None:
        """Returns the sample to the publisher; the views must not be used afterwards."""
        self.depth = self.semantic = self.rgba = self.rgb = np.empty(0)
        self._sample = None

    def __enter__(self) -> "Frame":
        return self

    def __exit__(
        self,
        exc_type: Optional[Type[BaseException]],
        exc: Optional[BaseException],
        tb: Optional[TracebackType],
    ) -> None:
        self.release()


def _vec(p: Sequence[float]) -> List[float]:
    return [float(v) for v in p]


class BridgeClient:
    """Opens the bridge's services under `prefix` (waiting up to `connect_timeout` seconds
    for the server to create them) and sends requests."""

    def __init__(
        self,
        prefix: str,
        *,
        connect_timeout: float = 30.0,
        request_timeout: float = 120.0,
        iceoryx2_root: Optional[str] = None,
        iceoryx2_prefix: Optional[str] = None,
        node_name: Optional[str] = None,
    ) -> None:
        self.prefix = prefix
        self.request_timeout = request_timeout
        self._ids = itertools.count(1)
        self.node: Any = make_node(
            make_config(iceoryx2_root, iceoryx2_prefix),
            node_name or f"scope_habitat_client/{os.getpid()}/{prefix}",
        )
        self._services: Dict[str, Any] = {}
        self._ports: Dict[str, Any] = {}
        deadline = time.monotonic() + connect_timeout
        ctl = self._open_retry(
            deadline,
            lambda: self.node.service_builder(service_name(ctl_service(prefix)))
            .request_response(iox2.Slice[ctypes.c_uint8], iox2.Slice[ctypes.c_uint8])
            .request_header(RequestHeader)
            .response_header(ResponseHeader)
            .request_payload_alignment(iox2.Alignment.new(8))
            .response_payload_alignment(iox2.Alignment.new(8))
            .open(),
        )
        self._services["ctl"] = ctl
        # The service exists a moment before the server's port does, and a request sent in
        # between reaches nobody: wait for the server port too.
        while int(ctl.dynamic_config.number_of_servers) < 1:
            if time.monotonic() >= deadline:
                raise BridgeTimeout(int(Status.INTERNAL), f"{ctl_service(prefix)} has no server")
            time.sleep(0.005)
        frames = (
            self.node.service_builder(service_name(frames_service(prefix)))
            .publish_subscribe(iox2.Slice[ctypes.c_uint8])
            .user_header(FrameHeader)
            .payload_alignment(iox2.Alignment.new(8))
            .open()
        )
        self._services["frames"] = frames
        wake = self.node.service_builder(service_name(wake_service(prefix))).event().open()
        done = self.node.service_builder(service_name(done_service(prefix))).event().open()
        self._services["wake"] = wake
        self._services["done"] = done
        self._ports["subscriber"] = frames.subscriber_builder().create()
        self._ports["notifier"] = wake.notifier_builder().create()
        self._ports["listener"] = done.listener_builder().create()
        self._ports["client"] = (
            ctl.client_builder()
            .initial_max_slice_len(4096)
            .allocation_strategy(iox2.AllocationStrategy.PowerOfTwo)
            .create()
        )

    @staticmethod
    def _open_retry(deadline: float, fn: Any) -> Any:
        last = ""
        while True:
            try:
                return fn()
            except Exception as e:  # DoesNotExist until the server has created it
                last = f"{type(e).__name__}: {e}"  # not the exception: its frames hold ports
            if time.monotonic() >= deadline:
                raise BridgeTimeout(
                    int(Status.INTERNAL), f"the bridge's services did not appear in time: {last}"
                )
            time.sleep(0.02)

    def service_hashes(self) -> Dict[str, str]:
        """The iceoryx2 service hash of each service (names of their files)."""
        return {k: str(v.service_hash.as_str) for k, v in self._services.items()}

    # ---- requests ----------------------------------------------------------------------

    def request_raw(
        self,
        kind: int,
        payload: bytes,
        *,
        protocol: int = PROTOCOL_VERSION,
        timeout: Optional[float] = None,
        notify: bool = True,
    ) -> Reply:
        """Sends raw payload bytes under a header; returns the reply whatever its status.
        With `notify` (the default) it wakes the server through `P/ctl/wake`; without, the
        server finds the request at its next poll."""
        client = self._ports["client"]
        request_id = next(self._ids)
        req = client.loan_slice_uninit(max(1, len(payload)))
        h = req.user_header().contents
        h.protocol = protocol
        h.kind = kind
        h.request_id = request_id
        if payload:
            ctypes.memmove(req.payload_ptr, payload, len(payload))
        else:
            ctypes.memset(req.payload_ptr, 0x20, 1)  # one space: an empty JSON body
        pending = req.assume_init().send()
        if int(pending.number_of_server_connections) == 0:
            raise BridgeDisconnected(
                int(Status.INTERNAL), f"request {request_id} reached no server (is the bridge gone?)"
            )
        if notify:
            self._ports["notifier"].notify()
        listener = self._ports["listener"]
        deadline = time.monotonic() + (self.request_timeout if timeout is None else timeout)
        while True:
            # The state is read before looking for the reply: the server answers and then lets go
            # of the request, so a state read after an empty look could find the request dropped
            # while its reply already waits in the buffer.
            connected = pending.is_connected
            response = pending.receive()
            if response is not None:
                rh = response.user_header().contents
                n = int(response.payload().len())
                data = ctypes.string_at(response.payload_ptr, n) if n > 0 else b""
                reply = Reply(
                    status=int(rh.status),
                    kind=int(rh.kind),
                    request_id=int(rh.request_id),
                    protocol=int(rh.protocol),
                    scene_epoch=int(rh.scene_epoch),
                    body=decode_body(data),
                )
                del response
                return reply
            if not connected:
                raise BridgeDisconnected(
                    int(Status.INTERNAL), f"the bridge went away during request {request_id}"
                )
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                raise BridgeTimeout(
                    int(Status.INTERNAL), f"no answer to request {request_id} (kind {kind})"
                )
            listener.timed_wait(iox2.Duration.from_secs_f64(min(remaining, 0.05)))

    def request(
        self, kind: int, body: Optional[Dict[str, Any]] = None, *, timeout: Optional[float] = None
    ) -> Dict[str, Any]:
        """Sends a request; returns the body of an OK reply, raises :class:`BridgeError`."""
        reply = self.request_raw(kind, encode_body(body or {}), timeout=timeout)
        if reply.status != Status.OK:
            raise BridgeError(reply.status, str(reply.body.get("error", "")), reply.body)
        return reply.body

    def hello(self) -> Dict[str, Any]:
        """Versions: protocol, iceoryx2, habitat_sim (see docs/bridge.md)."""
        return self.request(Kind.HELLO)

    def load_scene(self, body: Dict[str, Any], *, timeout: Optional[float] = None) -> Dict[str, Any]:
        """Loads a scene (`scene`, `navmesh`, `scene_dataset_config`, `seed`, `semantic`,
        `sensor`, `agent`; see docs/bridge.md)."""
        return self.request(Kind.LOAD_SCENE, body, timeout=timeout)

    def render(
        self,
        position: Sequence[float],
        *,
        rotation_xyzw: Optional[Sequence[float]] = None,
        yaw_rad: Optional[float] = None,
        pose_of: str = "agent",
        timeout: Optional[float] = None,
    ) -> Frame:
        """Renders at a pose and returns the frame sample (borrowed until released)."""
        body: Dict[str, Any] = {"position": _vec(position), "pose_of": pose_of}
        if rotation_xyzw is not None:
            body["rotation_xyzw"] = _vec(rotation_xyzw)
        if yaw_rad is not None:
            body["yaw_rad"] = float(yaw_rad)
        reply = self.request(Kind.RENDER, body, timeout=timeout)
        return self.receive_frame(int(reply["seq"]), reply)

    def receive_frame(
        self, seq: int, reply: Dict[str, Any], timeout: float = 5.0
    ) -> Frame:
        """Takes the frame with sequence number `seq` off the subscriber (older ones are
        dropped)."""
        sub = self._ports["subscriber"]
        deadline = time.monotonic() + timeout
        while True:
            sample = sub.receive()
            if sample is not None:
                got = int(sample.user_header().contents.seq)
                if got == seq:
                    return Frame(sample, reply)
                del sample
                continue
            if time.monotonic() >= deadline:
                raise BridgeTimeout(int(Status.INTERNAL), f"frame {seq} did not arrive")
            time.sleep(0.001)

    def geodesic_distance(
        self, start: Sequence[float], ends: Sequence[Sequence[float]]
    ) -> Dict[str, Any]:
        """`{"distance", "closest_index", "per_point"}`: the minimum geodesic over the ends."""
        return self.request(
            Kind.GEODESIC_DISTANCE, {"start": _vec(start), "ends": [_vec(e) for e in ends]}
        )

    def find_path(self, start: Sequence[float], end: Sequence[float]) -> Dict[str, Any]:
        """`{"points", "geodesic_distance"}`."""
        return self.request(Kind.FIND_PATH, {"start": _vec(start), "end": _vec(end)})

    def is_navigable(self, point: Sequence[float], max_y_delta: float = 0.5) -> bool:
        """`PathFinder.is_navigable`."""
        body = self.request(Kind.IS_NAVIGABLE, {"point": _vec(point), "max_y_delta": max_y_delta})
        return bool(body["navigable"])

    def snap_point(self, point: Sequence[float]) -> List[float]:
        """`PathFinder.snap_point`; raises with OFF_NAVMESH when nothing is near."""
        return list(self.request(Kind.SNAP_POINT, {"point": _vec(point)})["point"])

    def random_navigable_point(
        self, near: Optional[Sequence[float]] = None, radius: Optional[float] = None
    ) -> List[float]:
        """A random navigable point (near `near` within `radius` when given)."""
        body: Dict[str, Any] = {}
        if near is not None:
            body["near"] = _vec(near)
            body["radius"] = radius
        return list(self.request(Kind.RANDOM_NAVIGABLE_POINT, body)["point"])

    def bounds(self) -> Dict[str, Any]:
        """`{"lower", "upper", "navigable_area_m2"}`."""
        return self.request(Kind.BOUNDS)

    def semantic_objects(self) -> List[Dict[str, Any]]:
        """The semantic scene's objects."""
        return list(self.request(Kind.SEMANTIC_OBJECTS)["objects"])

    def shutdown(self) -> None:
        """Asks the server to stop (it answers first)."""
        self.request(Kind.SHUTDOWN)

    # ---- teardown ----------------------------------------------------------------------

    def close(self) -> None:
        """Drops every port, service and the node."""
        for name in ("client", "subscriber", "notifier", "listener"):
            port = self._ports.pop(name, None)
            if port is not None:
                try:
                    port.delete()
                except Exception:
                    pass
        self._services.clear()
        self.node = None
        gc.collect()  # ports caught in reference cycles go now, not at some later collection

    def __enter__(self) -> "BridgeClient":
        return self

    def __exit__(
        self,
        exc_type: Optional[Type[BaseException]],
        exc: Optional[BaseException],
        tb: Optional[TracebackType],
    ) -> None:
        self.close()
