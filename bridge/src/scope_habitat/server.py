"""The bridge server: one habitat session served over iceoryx2.

Start-up creates four services under the prefix `P` (see :mod:`scope_habitat.protocol`):
`P/frames`, `P/ctl/wake`, `P/ctl/done` and, last, `P/ctl`, so a client that can open `P/ctl`
finds everything else in place. Every service is *created* (not opened): a prefix already in
use by a live server is refused. A prefix left behind by a killed bridge is taken over after
iceoryx2's dead-node clean-up.

The loop waits on a `WaitSet` (the `P/ctl/wake` listener plus a poll timeout), answers every
pending request, and stops on a `shutdown` request or on SIGINT/SIGTERM (which iceoryx2's
signal handling turns into a termination result of the wait). Closing drops every port and
service, then the simulator, then the node, so iceoryx2 removes the shared memory.
"""

from __future__ import annotations

import ctypes
import gc
import logging
import math
import os
import signal
import sys
import time
import traceback
from types import ModuleType
from typing import Any, Dict, Optional, Tuple

import iceoryx2 as iox2
import numpy as np

from . import __version__
from .iox import make_config, make_node, service_name
from .protocol import (
    COLOR_CHANNELS,
    HABITAT_SIM_VERSION,
    PAYLOAD_ALIGNMENT,
    PROTOCOL_VERSION,
    BodyError,
    FrameFlags,
    FrameHeader,
    Kind,
    RequestHeader,
    ResponseHeader,
    Status,
    ctl_service,
    decode_body,
    iceoryx2_version,
    done_service,
    encode_body,
    frame_layout,
    frames_service,
    wake_service,
)
from .session import (
    COLOR_UUID,
    DEPTH_UUID,
    SEMANTIC_UUID,
    Failure,
    HabitatSession,
    Rendered,
    check_observation,
    habitat_version,
    is_standin,
)
from .settings import SceneRequest, ServerSettings, SettingsError

log = logging.getLogger("scope_habitat.server")

#: Per-client limits on the control service (the Rust side opens it without asking for more).
MAX_ACTIVE_REQUESTS_PER_CLIENT = 4
MAX_RESPONSE_BUFFER = 4
MAX_LOANED_REQUESTS = 2
MAX_BORROWED_RESPONSES = 2
#: How long a `shutdown` waits for its client to take the reply before the server exits.
SHUTDOWN_LINGER_S = 2.0
#: Initial size of the response samples (they grow by powers of two).
INITIAL_RESPONSE_BYTES = 64 * 1024


class StartupError(Exception):
    """The services could not be created (e.g. the prefix is served by a live bridge)."""


class BridgeServer:
    """Serves one :class:`HabitatSession` under a service prefix."""

    def __init__(
        self,
        prefix: str,
        settings: ServerSettings,
        habitat_sim: ModuleType,
        parent_pid: Optional[int] = None,
    ) -> None:
        self.prefix = prefix
        self.parent_pid = parent_pid
        self.settings = settings
        self.habitat_sim = habitat_sim
        self.session = HabitatSession(habitat_sim)
        self.seq = 0
        self.stop = False
        self.node: Any = None
        self._ports: Dict[str, Any] = {}
        self._services: Dict[str, Any] = {}
        self._waitset: Any = None
        self._guard: Any = None

    # ---- start-up ----------------------------------------------------------------------

    def _create(self, builder_fn: Any, what: str) -> Any:
        """Creates a service; on failure cleans up dead nodes once and retries, so a prefix
        left by a killed bridge can be reused, and otherwise fails naming the service."""
        try:
            return builder_fn().create()
        except Exception as first:
            log.info("creating %s failed (%s); cleaning up dead iceoryx2 nodes", what, first)
            try:
                self.node.try_cleanup_dead_nodes()
            except Exception as e:  # clean-up is best effort
                log.debug("dead-node clean-up failed: %s", e)
            try:
                return builder_fn().create()
            except Exception as second:
                raise StartupError(
                    f"cannot create the iceoryx2 service {what}: {second} (is another bridge "
                    f"serving the prefix {self.prefix!r}?)"
                ) from second

    def open(self) -> None:
        """Creates the node, the services and the ports."""
        iox = self.settings.iceoryx2
        try:
            config = make_config(iox.root_path, iox.prefix)
            self.node = make_node(config, f"scope_habitat/{self.prefix}")
        except Exception as e:
            raise StartupError(
                f"cannot create the iceoryx2 node (root {iox.root_path or 'default'}, prefix "
                f"{iox.prefix or 'default'}): {e}"
            ) from e
        try:
            service_name(ctl_service(self.prefix))
        except Exception as e:
            raise StartupError(f"{self.prefix!r} is not a valid service prefix: {e}") from e
        fs = self.settings.frames
        max_clients = self.settings.ctl.max_clients
        max_nodes = max(max_clients, fs.max_subscribers) + 1
        align = iox2.Alignment.new(PAYLOAD_ALIGNMENT)

        def frames_builder() -> Any:
            return (
                self.node.service_builder(service_name(frames_service(self.prefix)))
                .publish_subscribe(iox2.Slice[ctypes.c_uint8])
                .user_header(FrameHeader)
                .payload_alignment(align)
                .max_publishers(1)
                .max_subscribers(fs.max_subscribers)
                .max_nodes(max_nodes)
                .subscriber_max_buffer_size(fs.buffer)
                .subscriber_max_borrowed_samples(fs.borrowed)
                .history_size(0)
                .enable_safe_overflow(True)
            )

        def wake_builder() -> Any:
            return (
                self.node.service_builder(service_name(wake_service(self.prefix)))
                .event()
                .max_notifiers(max_clients)
                .max_listeners(1)
                .max_nodes(max_nodes)
            )

        def done_builder() -> Any:
            return (
                self.node.service_builder(service_name(done_service(self.prefix)))
                .event()
                .max_notifiers(1)
                .max_listeners(max_clients)
                .max_nodes(max_nodes)
            )

        def ctl_builder() -> Any:
            return (
                self.node.service_builder(service_name(ctl_service(self.prefix)))
                .request_response(iox2.Slice[ctypes.c_uint8], iox2.Slice[ctypes.c_uint8])
                .request_header(RequestHeader)
                .response_header(ResponseHeader)
                .request_payload_alignment(align)
                .response_payload_alignment(align)
                .max_servers(1)
                .max_clients(max_clients)
                .max_nodes(max_nodes)
                .max_active_requests_per_client(MAX_ACTIVE_REQUESTS_PER_CLIENT)
                .max_response_buffer_size(MAX_RESPONSE_BUFFER)
                .max_loaned_requests(MAX_LOANED_REQUESTS)
                .max_borrowed_responses_per_pending_response(MAX_BORROWED_RESPONSES)
            )

        frames = self._create(frames_builder, frames_service(self.prefix))
        self._services["frames"] = frames
        self._ports["publisher"] = (
            frames.publisher_builder()
            .initial_max_slice_len(fs.max_frame_bytes())
            .allocation_strategy(iox2.AllocationStrategy.PowerOfTwo)
            .max_loaned_samples(1)
            .create()
        )
        wake = self._create(wake_builder, wake_service(self.prefix))
        self._services["wake"] = wake
        self._ports["listener"] = wake.listener_builder().create()
        done = self._create(done_builder, done_service(self.prefix))
        self._services["done"] = done
        self._ports["notifier"] = done.notifier_builder().create()
        ctl = self._create(ctl_builder, ctl_service(self.prefix))
        self._services["ctl"] = ctl
        self._ports["server"] = (
            ctl.server_builder()
            .initial_max_slice_len(INITIAL_RESPONSE_BYTES)
            .allocation_strategy(iox2.AllocationStrategy.PowerOfTwo)
            .create()
        )
        self._waitset = (
            iox2.WaitSetBuilder.new()
            .signal_handling_mode(iox2.SignalHandlingMode.HandleTerminationRequests)
            .create(iox2.ServiceType.Ipc)
        )
        self._guard = self._waitset.attach_notification(self._ports["listener"])
        log.info(
            "serving %s (pid %d, habitat_sim %s from %s)",
            self.prefix,
            os.getpid(),
            habitat_version(self.habitat_sim),
            getattr(self.habitat_sim, "__file__", "?"),
        )

    # ---- the loop ----------------------------------------------------------------------

    def serve(self) -> None:
        """Answers requests until a `shutdown` request or SIGINT/SIGTERM."""
        timeout = iox2.Duration.from_secs_f64(self.settings.ctl.poll_interval_ms / 1000.0)
        server = self._ports["server"]
        listener = self._ports["listener"]
        # SIGINT/SIGTERM set `self.stop` through Python handlers: a wait interrupted by any other
        # signal (SIGCONT after a SIGSTOP, SIGCHLD, ...) also returns `Interrupt`, and must not
        # shut the bridge down.
        def request_stop(signum: int, frame: Any) -> None:
            self.stop = True

        previous = {
            sig: signal.signal(sig, request_stop) for sig in (signal.SIGINT, signal.SIGTERM)
        }
        try:
            self._serve_until_stopped(server, listener, timeout)
        finally:
            for sig, handler in previous.items():
                signal.signal(sig, handler)

    def parent_gone(self) -> bool:
        """Whether the process that started the bridge (`--parent-pid`) has exited: this
        process was re-parented (to init or a subreaper) and nobody will ever stop it."""
        return self.parent_pid is not None and os.getppid() != self.parent_pid

    def _serve_until_stopped(self, server: Any, listener: Any, timeout: Any) -> None:
        while not self.stop:
            _, result = self._waitset.wait_and_process_with_timeout(timeout)
            if self.stop or result == iox2.WaitSetRunResult.TerminationRequest:
                log.info("termination signal received; shutting down")
                break
            if self.parent_gone():
                log.warning(
                    "the process that started this bridge (pid %s) is gone; shutting down",
                    self.parent_pid,
                )
                break
            listener.try_wait()  # consume the wake-ups; the requests are drained below
            while not self.stop:
                active = server.receive()
                if active is None:
                    break
                self._handle(active)
                del active

    def _handle(self, active: Any) -> None:
        header = active.user_header().contents
        kind = int(header.kind)
        request_id = int(header.request_id)
        protocol = int(header.protocol)
        n = int(active.payload().len())
        data = ctypes.string_at(active.payload_ptr, n) if n > 0 else b""
        status, body = self._dispatch(kind, protocol, request_id, data)
        self._respond(active, kind, request_id, status, body)
        try:
            self._ports["notifier"].notify()
        except Exception as e:  # a missing listener is not an error
            log.debug("notifying %s failed: %s", done_service(self.prefix), e)
        if self.stop:
            # The response lives in this process's shared memory: leaving now could take it
            # away before the client has read it. Wait (briefly) until the client lets go.
            deadline = time.monotonic() + SHUTDOWN_LINGER_S
            while active.is_connected and time.monotonic() < deadline:
                time.sleep(0.001)

    def _respond(
        self, active: Any, kind: int, request_id: int, status: Status, body: Dict[str, Any]
    ) -> None:
        payload = encode_body(body)
        for attempt in range(2):
            try:
                response = active.loan_slice_uninit(len(payload))
                h = response.user_header().contents
                h.protocol = PROTOCOL_VERSION
                h.kind = kind
                h.request_id = request_id
                h.status = int(status)
                h.scene_epoch = self.session.epoch
                ctypes.memmove(response.payload_ptr, payload, len(payload))
                response.assume_init().send()
                return
            except Exception as e:
                if attempt == 1:
                    log.error("cannot send the response to request %d: %s", request_id, e)
                    return
                log.error("cannot send the response to request %d: %s", request_id, e)
                status = Status.INTERNAL
                payload = encode_body({"error": f"the server could not send its response: {e}"})

    def _dispatch(
        self, kind: int, protocol: int, request_id: int, data: bytes
    ) -> Tuple[Status, Dict[str, Any]]:
        try:
            try:
                k = Kind(kind)
            except ValueError:
                known = ", ".join(f"{x.value} ({x.name.lower()})" for x in Kind)
                raise Failure(
                    Status.UNKNOWN_KIND, f"unknown request kind {kind}; known kinds: {known}"
                )
            if k != Kind.HELLO and protocol != PROTOCOL_VERSION:
                raise Failure(
                    Status.PROTOCOL_MISMATCH,
                    f"the request speaks protocol {protocol}, this server speaks "
                    f"{PROTOCOL_VERSION}",
                    server_protocol=PROTOCOL_VERSION,
                )
            try:
                body = decode_body(data)
            except BodyError as e:
                raise Failure(Status.BAD_REQUEST, str(e))
            return Status.OK, self._call(k, request_id, body)
        except Failure as f:
            log.info("request %d (kind %d) failed: %s", request_id, kind, f.message)
            out: Dict[str, Any] = {"error": f.message}
            out.update(f.details)
            return f.status, out
        except SettingsError as e:
            return Status.BAD_REQUEST, {"error": str(e)}
        except Exception as e:
            log.error("request %d (kind %d) failed:\n%s", request_id, kind, traceback.format_exc())
            return Status.INTERNAL, {"error": f"{type(e).__name__}: {e}"}

    def _call(self, kind: Kind, request_id: int, body: Dict[str, Any]) -> Dict[str, Any]:
        s = self.session
        if kind == Kind.HELLO:
            return self.hello()
        if kind == Kind.LOAD_SCENE:
            return s.load_scene(SceneRequest.from_json(body, self.settings.defaults))
        if kind == Kind.RENDER:
            return self.render(request_id, body)
        if kind == Kind.GEODESIC_DISTANCE:
            return s.geodesic_distance(body)
        if kind == Kind.FIND_PATH:
            return s.find_path(body)
        if kind == Kind.IS_NAVIGABLE:
            return s.is_navigable(body)
        if kind == Kind.SNAP_POINT:
            return s.snap_point(body)
        if kind == Kind.RANDOM_NAVIGABLE_POINT:
            return s.random_navigable_point(body)
        if kind == Kind.BOUNDS:
            return s.bounds()
        if kind == Kind.SEMANTIC_OBJECTS:
            return s.semantic_objects()
        if kind == Kind.SHUTDOWN:
            self.stop = True
            log.info("shutdown requested")
            return {"stopping": True}
        raise Failure(Status.UNKNOWN_KIND, f"request kind {int(kind)} is not served")

    # ---- requests ----------------------------------------------------------------------

    def hello(self) -> Dict[str, Any]:
        """Versions and layout facts the Rust side checks before anything else."""
        hs = self.habitat_sim
        return {
            "protocol": PROTOCOL_VERSION,
            "iceoryx2": iceoryx2_version() or "unknown",
            "habitat_sim": habitat_version(hs),
            "habitat_sim_expected": HABITAT_SIM_VERSION,
            "habitat_sim_file": getattr(hs, "__file__", None),
            "standin": is_standin(hs),
            "scope_habitat": __version__,
            "python": sys.version.split()[0],
            "executable": sys.executable,
            "pid": os.getpid(),
            "node_id": str(self.node.id.value) if self.node is not None else None,
            "services": {
                "ctl": ctl_service(self.prefix),
                "frames": frames_service(self.prefix),
                "wake": wake_service(self.prefix),
                "done": done_service(self.prefix),
            },
            "types": {
                "request_header": [RequestHeader.type_name(), ctypes.sizeof(RequestHeader)],
                "response_header": [ResponseHeader.type_name(), ctypes.sizeof(ResponseHeader)],
                "frame_header": [FrameHeader.type_name(), ctypes.sizeof(FrameHeader)],
            },
            "max_frame_bytes": self.settings.frames.max_frame_bytes(),
            "scene_loaded": self.session.loaded is not None,
            "scene_epoch": self.session.epoch,
        }

    def render(self, request_id: int, body: Dict[str, Any]) -> Dict[str, Any]:
        """Renders and publishes one frame; the reply names its sequence number."""
        r = self.session.render(body)
        loaded = self.session.loaded
        assert loaded is not None
        sensor = loaded.request.sensor
        w, h = sensor.width, sensor.height
        obs = r.observations
        try:
            color_raw = obs[COLOR_UUID]
            depth_raw = obs[DEPTH_UUID]
        except KeyError as e:
            raise Failure(Status.RENDER_FAILED, f"habitat returned no observation {e}") from e
        channels = int(np.asarray(color_raw).shape[-1]) if np.ndim(color_raw) == 3 else 0
        if channels not in (3, 4):
            raise Failure(
                Status.RENDER_FAILED,
                f"observation {COLOR_UUID} has shape {np.shape(color_raw)}, expected "
                f"({h}, {w}, 4)",
            )
        color = check_observation(COLOR_UUID, color_raw, (h, w, channels), [np.uint8])
        depth = check_observation(DEPTH_UUID, depth_raw, (h, w), [np.float32])
        semantic: Optional[np.ndarray[Any, Any]] = None
        if r.semantic:
            if SEMANTIC_UUID not in obs:
                raise Failure(Status.RENDER_FAILED, f"habitat returned no {SEMANTIC_UUID}")
            semantic = check_observation(
                SEMANTIC_UUID, obs[SEMANTIC_UUID], (h, w), [np.uint32, np.int32]
            )
        layout = frame_layout(w, h)
        n = w * h
        publisher = self._ports["publisher"]
        try:
            publisher.update_connections()
            sample = publisher.loan_slice_uninit(layout["total"])
        except Exception as e:
            raise Failure(Status.RENDER_FAILED, f"cannot loan a frame sample: {e}") from e
        try:
            buf = np.frombuffer(sample.payload().as_memory_view(), dtype=np.uint8)
            o = layout
            depth_v = buf[o["depth_offset"] : o["depth_offset"] + 4 * n].view(np.float32)
            sem_v = buf[o["semantic_offset"] : o["semantic_offset"] + 4 * n].view(np.uint32)
            rgb_v = buf[o["rgb_offset"] : o["rgb_offset"] + COLOR_CHANNELS * n]
            # One copy per plane, out of habitat's flipped views into the loaned sample.
            np.copyto(depth_v.reshape(h, w), depth)
            if semantic is not None:
                np.copyto(sem_v.reshape(h, w), semantic, casting="unsafe")
            else:
                sem_v.fill(0)
            rgba = rgb_v.reshape(h, w, COLOR_CHANNELS)
            if channels == COLOR_CHANNELS:
                np.copyto(rgba, color)
            else:  # an RGB observation: alpha set opaque
                np.copyto(rgba[:, :, :3], color)
                rgba[:, :, 3] = 255
            del rgba
            del buf, depth_v, sem_v, rgb_v
            self.seq += 1
            flags = FrameFlags.DEPTH | FrameFlags.RGB
            if semantic is not None:
                flags |= FrameFlags.SEMANTIC
            hdr = sample.user_header().contents
            self._fill_header(hdr, request_id, r, w, h, int(flags), layout, sensor)
            sample.assume_init().send()
        except Failure:
            raise
        except Exception as e:
            raise Failure(Status.RENDER_FAILED, f"cannot publish the frame: {e}") from e
        return {
            "seq": self.seq,
            "request_id": request_id,
            "width": w,
            "height": h,
            "flags": int(flags),
            "semantic": semantic is not None,
            "frame_bytes": layout["total"],
            "scene_epoch": self.session.epoch,
            "agent": {"position": r.agent_position, "rotation_xyzw": r.agent_rotation_xyzw},
            "camera": {"position": r.camera_position, "rotation_xyzw": r.camera_rotation_xyzw},
        }

    def _fill_header(
        self,
        hdr: FrameHeader,
        request_id: int,
        r: Rendered,
        w: int,
        h: int,
        flags: int,
        layout: Dict[str, int],
        sensor: Any,
    ) -> None:
        hdr.request_id = request_id
        hdr.seq = self.seq
        hdr.protocol = PROTOCOL_VERSION
        hdr.width = w
        hdr.height = h
        hdr.flags = flags
        for key in (
            "depth_offset",
            "depth_len",
            "semantic_offset",
            "semantic_len",
            "rgb_offset",
            "rgb_len",
        ):
            setattr(hdr, key, layout[key])
        for i in range(3):
            hdr.agent_position[i] = r.agent_position[i]
            hdr.camera_position[i] = r.camera_position[i]
        for i in range(4):
            hdr.agent_rotation_xyzw[i] = r.agent_rotation_xyzw[i]
            hdr.camera_rotation_xyzw[i] = r.camera_rotation_xyzw[i]
        k = sensor.intrinsics()
        hdr.fx = k["fx"]
        hdr.fy = k["fy"]
        hdr.cx = k["cx"]
        hdr.cy = k["cy"]
        hdr.hfov_rad = math.radians(sensor.hfov_deg)
        hdr.scene_epoch = self.session.epoch

    # ---- shutdown ----------------------------------------------------------------------

    def close(self) -> None:
        """Drops every port and service, closes the simulator, then drops the node."""
        self._guard = None
        self._waitset = None
        for name in ("server", "publisher", "notifier", "listener"):
            port = self._ports.pop(name, None)
            if port is not None:
                try:
                    port.delete()
                except Exception as e:
                    log.debug("deleting the %s port failed: %s", name, e)
        self._ports.clear()
        self._services.clear()
        self.session.close()
        gc.collect()
        self.node = None
        gc.collect()
        log.info("stopped serving %s", self.prefix)
