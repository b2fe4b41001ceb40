//! [`BridgeClient`]: the four services of a running bridge, requests with ids and timeouts,
//! typed errors for the status codes, the `hello` handshake and render frames.

use crate::protocol::{
    COLOR_CHANNELS, FLAG_SEMANTIC, FRAME_BYTES_PER_PIXEL, HABITAT_SIM_VERSION, HabitatFrameHeader,
    HabitatRequestHeader, HabitatResponseHeader, ICEORYX2_VERSION, Kind, PAYLOAD_ALIGNMENT,
    PROTOCOL_VERSION, Status, ctl_service, done_service, frames_service, wake_service,
};
use iceoryx2::config::Config;
use iceoryx2::node::{Node, NodeBuilder};
use iceoryx2::port::client::Client;
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::{
    Alignment, AllocationStrategy, FileName, Path as IoxPath, PortFactory, SemanticString,
    ServiceName, SignalHandlingMode, ipc_threadsafe,
};
use iceoryx2::sample::Sample;
use iceoryx2::service::builder::request_response::RequestResponseOpenError;
use iceoryx2::service::port_factory::request_response;
use scope_core::world::FrameBuffers;
use serde::Deserialize;
use serde::de::DeserializeOwned;
use std::path::PathBuf;
use std::time::{Duration, Instant};

mod error;
mod frame;
mod hello;
mod options;

pub use error::BridgeError;
use error::status_error;
pub use frame::{BridgeFrame, FrameInfo, FrameSample, RawReply};
pub use hello::{HelloInfo, check_versions};
pub use options::BridgeOptions;

/// The iceoryx2 service variant of every port: `ipc_threadsafe`, so the client is `Send`.
type Svc = ipc_threadsafe::Service;

type CtlFactory =
    request_response::PortFactory<Svc, [u8], HabitatRequestHeader, [u8], HabitatResponseHeader>;
type CtlClient = Client<Svc, [u8], HabitatRequestHeader, [u8], HabitatResponseHeader>;

/// How long one wait on `P/ctl/done` lasts before the client looks at the pending response,
/// the bridge's liveness and the deadline again.
const POLL: Duration = Duration::from_millis(20);

/// A connection to a running bridge (`python -m scope_habitat serve --service PREFIX`): the
/// client port of `P/ctl`, the subscriber of `P/frames`, the notifier of `P/ctl/wake` and the
/// listener of `P/ctl/done`. `Send`; one request at a time (`&mut self`).
#[derive(Debug)]
pub struct BridgeClient {
    prefix: String,
    request_timeout: Duration,
    next_id: u64,
    hello: Option<HelloInfo>,
    server_pid: Option<u32>,
    /// `P/frames`' `subscriber_max_borrowed_samples`: frames this client may hold at once.
    max_borrowed: usize,
    // Ports, then services, then the node: fields drop in this order.
    client: CtlClient,
    subscriber: Subscriber<Svc, [u8], HabitatFrameHeader>,
    notifier: Notifier<Svc>,
    listener: Listener<Svc>,
    ctl: CtlFactory,
    node: Node<Svc>,
}

fn iox(prefix: &str, what: impl Into<String>) -> impl FnOnce(&dyn std::fmt::Debug) -> BridgeError {
    let prefix = prefix.to_owned();
    let what = what.into();
    move |e| BridgeError::Iceoryx2 {
        prefix,
        what,
        detail: format!("{e:?}"),
    }
}

fn service_name(prefix: &str, name: &str) -> Result<ServiceName, BridgeError> {
    ServiceName::new(name).map_err(|e| iox(prefix, format!("accept the service name {name:?}"))(&e))
}

impl BridgeClient {
    /// Opens the services of the bridge under `prefix` in the documented order (`P/ctl`,
    /// retrying while it does not exist; its server port; then `P/frames`, `P/ctl/wake`,
    /// `P/ctl/done`), then sends `hello` and checks the versions.
    ///
    /// # Errors
    /// [`BridgeError::ConnectTimeout`] when the services or the server port do not appear within
    /// `options.connect_timeout`; [`BridgeError::Iceoryx2`] when a service exists but cannot be
    /// opened (e.g. other header types); [`BridgeError::Version`] on a protocol, iceoryx2,
    /// habitat-sim or header-type mismatch; any request error of the `hello`.
    pub fn connect(prefix: &str, options: &BridgeOptions) -> Result<Self, BridgeError> {
        let mut client = Self::open(prefix, options, &mut || None)?;
        client.handshake()?;
        Ok(client)
    }

    /// As [`BridgeClient::connect`], calling `gone` while waiting for the services: when it
    /// returns a reason (e.g. the bridge process exited) the wait stops with
    /// [`BridgeError::Exited`] carrying it. No handshake is done.
    pub(crate) fn open(
        prefix: &str,
        options: &BridgeOptions,
        gone: &mut dyn FnMut() -> Option<String>,
    ) -> Result<Self, BridgeError> {
        let config = options.iceoryx2_config()?;
        let node = NodeBuilder::new()
            .config(&config)
            .signal_handling_mode(SignalHandlingMode::Disabled)
            .create::<Svc>()
            .map_err(|e| iox(prefix, "create the node")(&e))?;
        let deadline = Instant::now() + options.connect_timeout;
        let timeout = |detail: String| BridgeError::ConnectTimeout {
            prefix: prefix.to_owned(),
            seconds: options.connect_timeout.as_secs_f64(),
            detail,
        };
        let align = Alignment::new(PAYLOAD_ALIGNMENT).ok_or_else(|| BridgeError::Iceoryx2 {
            prefix: prefix.to_owned(),
            what: "make the payload alignment".to_owned(),
            detail: PAYLOAD_ALIGNMENT.to_string(),
        })?;
        let ctl_name = ctl_service(prefix);
        let ctl_service_name = service_name(prefix, &ctl_name)?;
        let ctl: CtlFactory = loop {
            let opened = node
                .service_builder(&ctl_service_name)
                .request_response::<[u8], [u8]>()
                .request_user_header::<HabitatRequestHeader>()
                .response_user_header::<HabitatResponseHeader>()
                .request_payload_alignment(align)
                .response_payload_alignment(align)
                .open();
            match opened {
                Ok(s) => break s,
                Err(
                    e @ (RequestResponseOpenError::DoesNotExist
                    | RequestResponseOpenError::HangsInCreation
                    | RequestResponseOpenError::InternalFailure
                    | RequestResponseOpenError::Interrupt),
                ) => {
                    if let Some(reason) = gone() {
                        return Err(BridgeError::Exited {
                            prefix: prefix.to_owned(),
                            detail: reason,
                        });
                    }
                    if Instant::now() >= deadline {
                        return Err(timeout(format!("{ctl_name} cannot be opened: {e:?}")));
                    }
                    std::thread::sleep(Duration::from_millis(20));
                }
                Err(e) => return Err(iox(prefix, format!("open {ctl_name}"))(&e)),
            }
        };
        while ctl.dynamic_config().number_of_servers() < 1 {
            if let Some(reason) = gone() {
                return Err(BridgeError::Exited {
                    prefix: prefix.to_owned(),
                    detail: reason,
                });
            }
            if Instant::now() >= deadline {
                return Err(timeout(format!("{ctl_name} has no server")));
            }
            std::thread::sleep(Duration::from_millis(5));
        }
        let frames_name = frames_service(prefix);
        let frames = node
            .service_builder(&service_name(prefix, &frames_name)?)
            .publish_subscribe::<[u8]>()
            .user_header::<HabitatFrameHeader>()
            .payload_alignment(align)
            .open()
            .map_err(|e| iox(prefix, format!("open {frames_name}"))(&e))?;
        let wake_name = wake_service(prefix);
        let wake = node
            .service_builder(&service_name(prefix, &wake_name)?)
            .event()
            .open()
            .map_err(|e| iox(prefix, format!("open {wake_name}"))(&e))?;
        let done_name = done_service(prefix);
        let done = node
            .service_builder(&service_name(prefix, &done_name)?)
            .event()
            .open()
            .map_err(|e| iox(prefix, format!("open {done_name}"))(&e))?;
        let max_borrowed = frames.static_config().subscriber_max_borrowed_samples();
        let subscriber = frames
            .subscriber_builder()
            .create()
            .map_err(|e| iox(prefix, "create the frame subscriber")(&e))?;
        let notifier = wake
            .notifier_builder()
            .create()
            .map_err(|e| iox(prefix, "create the wake notifier")(&e))?;
        let listener = done
            .listener_builder()
            .create()
            .map_err(|e| iox(prefix, "create the done listener")(&e))?;
        let client = ctl
            .client_builder()
            .initial_max_slice_len(4096)
            .allocation_strategy(AllocationStrategy::PowerOfTwo)
            .create()
            .map_err(|e| iox(prefix, "create the control client")(&e))?;
        tracing::debug!(prefix, "bridge services opened");
        Ok(Self {
            prefix: prefix.to_owned(),
            request_timeout: options.request_timeout,
            next_id: 1,
            hello: None,
            server_pid: None,
            max_borrowed,
            client,
            subscriber,
            notifier,
            listener,
            ctl,
            node,
        })
    }

    /// Sends `hello` and refuses a bridge of another protocol, iceoryx2, habitat-sim or header
    /// types; remembers the server's pid so later waits notice a dead bridge.
    ///
    /// # Errors
    /// [`BridgeError::Version`], or the request's errors.
    pub fn handshake(&mut self) -> Result<HelloInfo, BridgeError> {
        let info: HelloInfo = self.request(Kind::Hello, &serde_json::json!({}))?;
        check_versions(&info)?;
        tracing::info!(
            prefix = %self.prefix,
            pid = info.pid,
            habitat_sim = %info.habitat_sim,
            standin = info.standin,
            python = %info.executable,
            "connected to the habitat bridge"
        );
        self.server_pid = Some(info.pid);
        self.hello = Some(info.clone());
        Ok(info)
    }

    /// The service prefix.
    pub fn prefix(&self) -> &str {
        &self.prefix
    }

    /// The `hello` reply of the handshake (`None` before it).
    pub fn hello(&self) -> Option<&HelloInfo> {
        self.hello.as_ref()
    }

    /// The default timeout of one request.
    pub fn request_timeout(&self) -> Duration {
        self.request_timeout
    }

    /// Sends `body` under a header of `kind` with a fresh request id and `protocol`, and waits
    /// up to `timeout` for the reply, whatever its status.
    ///
    /// # Errors
    /// [`BridgeError::Timeout`] (naming the kind and the seconds), [`BridgeError::Disconnected`]
    /// when the request reached no server or the bridge process is gone,
    /// [`BridgeError::Iceoryx2`] when loaning, sending or receiving fails,
    /// [`BridgeError::BadReply`] when the reply's id or kind do not match.
    pub fn request_raw(
        &mut self,
        kind: Kind,
        body: &[u8],
        protocol: u32,
        timeout: Duration,
    ) -> Result<RawReply, BridgeError> {
        let request_id = self.next_id;
        self.next_id += 1;
        let payload: &[u8] = if body.is_empty() { b" " } else { body };
        let start = Instant::now();
        // A request can transiently reach no server (seen right after a stopped bridge is
        // continued): while the server's process runs it is sent again, up to the timeout.
        let mut attempt = 0u32;
        let pending = loop {
            attempt += 1;
            let mut loan = self
                .client
                .loan_slice_uninit(payload.len())
                .map_err(|e| iox(&self.prefix, format!("loan a {kind} request"))(&e))?;
            *loan.user_header_mut() = HabitatRequestHeader {
                protocol,
                kind: kind as u32,
                request_id,
            };
            let pending = loan
                .write_from_slice(payload)
                .send()
                .map_err(|e| iox(&self.prefix, format!("send a {kind} request"))(&e))?;
            if pending.number_of_server_connections() > 0 {
                break pending;
            }
            drop(pending);
            // With a known server pid its liveness decides (the service's server count can
            // read 0 for a moment too); before the handshake the server count does.
            let alive = match self.server_pid {
                Some(pid) => process_alive(pid),
                None => self.has_server(),
            };
            if !alive || start.elapsed() >= timeout {
                return Err(BridgeError::Disconnected {
                    kind,
                    detail: format!(
                        "request {request_id} reached no server (after {attempt} attempts)"
                    ),
                });
            }
            tracing::debug!(prefix = %self.prefix, request_id, attempt, "request reached no server; resending");
            std::thread::sleep(Duration::from_millis(10));
        };
        if let Err(e) = self.notifier.notify() {
            tracing::debug!(prefix = %self.prefix, error = ?e, "wake notification failed");
        }
        loop {
            // The state is read before looking for the reply: a server answers and then lets
            // go of the request, so a state read after an empty look could find the request
            // dropped while its reply already waits in the buffer.
            let connected = pending.is_connected();
            let dead = self.server_pid.filter(|&pid| !process_alive(pid));
            let received = pending
                .receive()
                .map_err(|e| iox(&self.prefix, format!("receive a {kind} reply"))(&e))?;
            if let Some(response) = received {
                let header = *response.user_header();
                let body = response.payload().to_vec();
                drop(response);
                if header.request_id != request_id || header.kind != kind as u32 {
                    return Err(BridgeError::BadReply {
                        kind,
                        detail: format!(
                            "reply to request {} of kind {}, expected {request_id} of kind {}",
                            header.request_id, header.kind, kind as u32
                        ),
                    });
                }
                return Ok(RawReply { header, body });
            }
            if let Some(pid) = dead {
                return Err(BridgeError::Disconnected {
                    kind,
                    detail: format!("bridge process {pid} is no longer running"),
                });
            }
            if !connected {
                return Err(BridgeError::Disconnected {
                    kind,
                    detail: format!("the server dropped request {request_id}"),
                });
            }
            let elapsed = start.elapsed();
            if elapsed >= timeout {
                return Err(BridgeError::Timeout {
                    kind,
                    seconds: timeout.as_secs_f64(),
                });
            }
            let wait = (timeout - elapsed).min(POLL);
            if let Err(e) = self.listener.timed_wait(|_| {}, wait) {
                tracing::debug!(prefix = %self.prefix, error = ?e, "waiting on P/ctl/done failed");
                std::thread::sleep(wait);
            }
        }
    }

    /// Sends `body` (serialised to JSON) as a request of `kind` with the default timeout and
    /// decodes an OK reply into `T`.
    ///
    /// # Errors
    /// As [`BridgeClient::request_raw`], plus the status errors ([`BridgeError::Unreachable`],
    /// [`BridgeError::NoScene`], ...) with the server's message, and [`BridgeError::BadReply`]
    /// for a body that is not the expected JSON.
    pub fn request<T: DeserializeOwned>(
        &mut self,
        kind: Kind,
        body: &serde_json::Value,
    ) -> Result<T, BridgeError> {
        let timeout = self.request_timeout;
        self.request_with_timeout(kind, body, timeout)
    }

    /// As [`BridgeClient::request`] with an explicit timeout.
    ///
    /// # Errors
    /// As [`BridgeClient::request`].
    pub fn request_with_timeout<T: DeserializeOwned>(
        &mut self,
        kind: Kind,
        body: &serde_json::Value,
        timeout: Duration,
    ) -> Result<T, BridgeError> {
        let bytes = serde_json::to_vec(body).map_err(|e| BridgeError::BadReply {
            kind,
            detail: format!("cannot encode the request: {e}"),
        })?;
        let reply = self.request_raw(kind, &bytes, PROTOCOL_VERSION, timeout)?;
        let value: serde_json::Value = if reply.body.iter().all(u8::is_ascii_whitespace) {
            serde_json::json!({})
        } else {
            serde_json::from_slice(&reply.body).map_err(|e| BridgeError::BadReply {
                kind,
                detail: format!("the body is not JSON: {e}"),
            })?
        };
        let status = Status::from_code(reply.header.status);
        if status != Status::Ok {
            return Err(status_error(kind, reply.header.status, &value));
        }
        serde_json::from_value(value).map_err(|e| BridgeError::BadReply {
            kind,
            detail: e.to_string(),
        })
    }

    /// Takes the frame of render request `request_id` with sequence number `seq` off
    /// `P/frames` (older frames are dropped) and checks its header: the request id, the size
    /// `width × height`, and that each plane has its length, lies inside the payload and is
    /// aligned for its element type. The returned frame holds the shared-memory sample and
    /// reads the planes in place, without a copy.
    ///
    /// # Errors
    /// [`BridgeError::Timeout`] when the frame does not arrive within `timeout`;
    /// [`BridgeError::BadReply`] when the header does not match the request or the payload.
    pub fn take_frame(
        &mut self,
        request_id: u64,
        seq: u64,
        width: u32,
        height: u32,
        timeout: Duration,
    ) -> Result<BridgeFrame, BridgeError> {
        let kind = Kind::Render;
        let start = Instant::now();
        let sample = loop {
            let got = self
                .subscriber
                .receive()
                .map_err(|e| iox(&self.prefix, "receive a frame")(&e))?;
            match got {
                Some(s) if s.user_header().seq == seq => break s,
                Some(s) => {
                    tracing::debug!(
                        seq = s.user_header().seq,
                        want = seq,
                        "dropping an old frame"
                    );
                }
                None => {
                    if start.elapsed() >= timeout {
                        return Err(BridgeError::Timeout {
                            kind,
                            seconds: timeout.as_secs_f64(),
                        });
                    }
                    std::thread::sleep(Duration::from_millis(1));
                }
            }
        };
        let found = sample.user_header().request_id;
        if found != request_id {
            return Err(BridgeError::BadReply {
                kind,
                detail: format!("frame {seq} belongs to request {found}, not {request_id}"),
            });
        }
        BridgeFrame::from_sample(sample, width, height)
    }

    /// As [`BridgeClient::take_frame`], then copies the planes into `out`: depth (metres,
    /// planar, 0 where nothing was rendered), instance ids (zeroed when the frame has no
    /// semantic data) and RGB (the alpha dropped), all top row first. This is the copy
    /// `World::render` makes into a caller's buffers; the runtime's frames take
    /// `World::render_held` instead and are not copied.
    ///
    /// # Errors
    /// As [`BridgeClient::take_frame`], and [`BridgeError::BadReply`] when `out` does not hold
    /// `width × height` pixels.
    pub fn receive_frame(
        &mut self,
        request_id: u64,
        seq: u64,
        width: u32,
        height: u32,
        out: FrameBuffers<'_>,
        timeout: Duration,
    ) -> Result<FrameInfo, BridgeError> {
        let n = width as usize * height as usize;
        if out.depth_m.len() != n || out.instance.len() != n || out.rgb.len() != 3 * n {
            return Err(BridgeError::BadReply {
                kind: Kind::Render,
                detail: format!(
                    "the caller's buffers ({}, {}, {}) do not fit {width}x{height}",
                    out.depth_m.len(),
                    out.instance.len(),
                    out.rgb.len()
                ),
            });
        }
        let frame = self.take_frame(request_id, seq, width, height, timeout)?;
        frame.copy_into(out);
        Ok(FrameInfo {
            header: frame.header,
            semantic: frame.has_semantic(),
        })
    }

    /// How many frames this client may hold at once (the bridge's `frames.borrowed`, as
    /// `P/frames` was created with).
    pub fn max_borrowed_frames(&self) -> usize {
        self.max_borrowed
    }

    /// Whether `P/ctl` still has a server port (a SIGKILLed bridge's port stays registered
    /// until iceoryx2 cleans the dead node up, so this is a hint, not proof of life).
    pub fn has_server(&self) -> bool {
        self.ctl.dynamic_config().number_of_servers() >= 1
    }

    /// The node's iceoryx2 configuration.
    pub fn iceoryx2_config(&self) -> &Config {
        self.node.config()
    }
}

/// Whether process `pid` runs (exists and is not a zombie), from `/proc/<pid>/stat`.
pub(crate) fn process_alive(pid: u32) -> bool {
    let Ok(stat) = std::fs::read_to_string(format!("/proc/{pid}/stat")) else {
        return false;
    };
    // The state is the first field after the parenthesised command name.
    let state = stat
        .rfind(')')
        .and_then(|i| stat[i + 1..].trim_start().chars().next());
    !matches!(state, Some('Z' | 'X' | 'x'))
}

#[cfg(test)]
mod tests;
