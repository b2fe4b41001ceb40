//! [`BridgeClient`]: the four services of a running bridge, requests with ids and timeouts,
//! typed errors for the status codes, the `hello` handshake and render frames.

use crate::protocol::{
    FLAG_SEMANTIC, FRAME_BYTES_PER_PIXEL, HABITAT_SIM_VERSION, HabitatFrameHeader,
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

/// The iceoryx2 service variant of every port: `ipc_threadsafe`, so the client is `Send`.
type Svc = ipc_threadsafe::Service;

type CtlFactory =
    request_response::PortFactory<Svc, [u8], HabitatRequestHeader, [u8], HabitatResponseHeader>;
type CtlClient = Client<Svc, [u8], HabitatRequestHeader, [u8], HabitatResponseHeader>;

/// How long one wait on `P/ctl/done` lasts before the client looks at the pending response,
/// the bridge's liveness and the deadline again.
const POLL: Duration = Duration::from_millis(20);

/// Errors of the bridge client and process. Server-side failures carry the request kind and
/// the server's message (the reply body's `error`).
#[derive(Debug, thiserror::Error)]
pub enum BridgeError {
    /// iceoryx2 refused a step (node, service, port, loan, send, receive).
    #[error("bridge {prefix}: iceoryx2 failed to {what}: {detail}")]
    Iceoryx2 {
        /// The service prefix.
        prefix: String,
        /// The step (`create the node`, `open P/frames`, ...).
        what: String,
        /// iceoryx2's error.
        detail: String,
    },
    /// The bridge's services or its server port did not appear in time.
    #[error("bridge {prefix}: not ready after {seconds:.1} s: {detail}")]
    ConnectTimeout {
        /// The service prefix.
        prefix: String,
        /// The connect timeout (seconds).
        seconds: f64,
        /// What was missing.
        detail: String,
    },
    /// A request got no answer in time (a hung or overloaded bridge).
    #[error("bridge request {kind} timed out after {seconds:.1} s")]
    Timeout {
        /// The request kind.
        kind: Kind,
        /// The timeout (seconds).
        seconds: f64,
    },
    /// The bridge went away (its process is gone, or the request reached no server).
    #[error("bridge request {kind}: the bridge is gone: {detail}")]
    Disconnected {
        /// The request kind.
        kind: Kind,
        /// What shows it.
        detail: String,
    },
    /// The bridge speaks another protocol, runs another iceoryx2, another habitat-sim, or
    /// uses other header types.
    #[error("bridge version mismatch: {what} is {found:?}, this client needs {expected:?}")]
    Version {
        /// What differs (`protocol`, `iceoryx2`, `habitat_sim`, a header type).
        what: String,
        /// What this crate needs.
        expected: String,
        /// What the bridge reported.
        found: String,
    },
    /// A reply or frame that does not follow `docs/bridge.md`.
    #[error("bridge request {kind}: malformed reply: {detail}")]
    BadReply {
        /// The request kind.
        kind: Kind,
        /// What is wrong.
        detail: String,
    },
    /// Status 1: the server rejected the request's body.
    #[error("bridge request {kind}: bad request: {message}")]
    BadRequest {
        /// The request kind.
        kind: Kind,
        /// The server's message.
        message: String,
    },
    /// Status 2: the server does not know the kind.
    #[error("bridge request {kind}: unknown kind: {message}")]
    UnknownKind {
        /// The request kind.
        kind: Kind,
        /// The server's message.
        message: String,
    },
    /// Status 3: the server speaks another protocol.
    #[error("bridge request {kind}: protocol mismatch: {message}")]
    ProtocolMismatch {
        /// The request kind.
        kind: Kind,
        /// The server's message.
        message: String,
    },
    /// Status 4: a scene query before any `load_scene`.
    #[error("bridge request {kind}: no scene loaded: {message}")]
    NoScene {
        /// The request kind.
        kind: Kind,
        /// The server's message.
        message: String,
    },
    /// Status 5: the scene could not be loaded.
    #[error("bridge request {kind}: scene load failed: {message} (missing: {missing:?})")]
    SceneLoadFailed {
        /// The request kind.
        kind: Kind,
        /// The server's message.
        message: String,
        /// Files the server found missing.
        missing: Vec<String>,
    },
    /// Status 6: no navigable path.
    #[error("bridge request {kind}: unreachable: {message}")]
    Unreachable {
        /// The request kind.
        kind: Kind,
        /// The server's message.
        message: String,
    },
    /// Status 7: nothing navigable near the point.
    #[error("bridge request {kind}: off the navmesh: {message}")]
    OffNavmesh {
        /// The request kind.
        kind: Kind,
        /// The server's message.
        message: String,
    },
    /// Status 8: random sampling failed.
    #[error("bridge request {kind}: sampling failed: {message}")]
    SampleFailed {
        /// The request kind.
        kind: Kind,
        /// The server's message.
        message: String,
    },
    /// Status 9: habitat failed to render.
    #[error("bridge request {kind}: render failed: {message}")]
    RenderFailed {
        /// The request kind.
        kind: Kind,
        /// The server's message.
        message: String,
    },
    /// Status 10 (or an unknown code): any other server failure.
    #[error("bridge request {kind}: server error (status {code}): {message}")]
    Internal {
        /// The request kind.
        kind: Kind,
        /// The status code.
        code: u32,
        /// The server's message.
        message: String,
    },
    /// The bridge process went away while the client waited for its services.
    #[error("bridge {prefix}: {detail}")]
    Exited {
        /// The service prefix.
        prefix: String,
        /// What happened (e.g. its exit status).
        detail: String,
    },
    /// The interpreter could not be run (or waited on).
    #[error("cannot run the bridge interpreter {python:?}: {source}")]
    Spawn {
        /// The interpreter (`world.habitat.python`).
        python: String,
        /// The OS error.
        source: std::io::Error,
    },
    /// The bridge exited 3: `habitat_sim` cannot be imported by the interpreter.
    #[error(
        "habitat_sim cannot be imported by {python:?} (the bridge exited 3): install habitat-sim \
         0.2.5 into that interpreter or point world.habitat.python at one that has it; its \
         stderr:\n{stderr_tail}"
    )]
    HabitatSimMissing {
        /// The interpreter (`world.habitat.python`).
        python: String,
        /// The last lines of the bridge's stderr.
        stderr_tail: String,
    },
    /// The bridge exited before serving.
    #[error("the bridge ({python:?}) exited before serving ({status}); its stderr:\n{stderr_tail}")]
    StartFailed {
        /// The interpreter (`world.habitat.python`).
        python: String,
        /// The exit status, printed.
        status: String,
        /// The exit code (`None`: killed by a signal).
        code: Option<i32>,
        /// The last lines of the bridge's stderr.
        stderr_tail: String,
    },
}

/// Where the bridge lives and how long to wait for it.
#[derive(Clone, Debug, PartialEq)]
pub struct BridgeOptions {
    /// iceoryx2 root path (`None`: iceoryx2's default `/tmp/iceoryx2/`); must match the bridge's.
    pub iceoryx2_root: Option<PathBuf>,
    /// iceoryx2 global file prefix (`None`: iceoryx2's default `iox2_`); must match the bridge's.
    pub iceoryx2_prefix: Option<String>,
    /// Longest wait for the services and the server port to appear.
    pub connect_timeout: Duration,
    /// Longest wait for one reply.
    pub request_timeout: Duration,
}

impl Default for BridgeOptions {
    fn default() -> Self {
        Self {
            iceoryx2_root: None,
            iceoryx2_prefix: None,
            connect_timeout: Duration::from_secs(30),
            request_timeout: Duration::from_secs(120),
        }
    }
}

impl BridgeOptions {
    /// iceoryx2's default configuration with the root path and global prefix replaced.
    ///
    /// # Errors
    /// [`BridgeError::Iceoryx2`] when iceoryx2 does not accept the path or the prefix.
    pub fn iceoryx2_config(&self) -> Result<Config, BridgeError> {
        let mut config = Config::default();
        let bad = |what: &str, detail: String| BridgeError::Iceoryx2 {
            prefix: String::new(),
            what: what.to_owned(),
            detail,
        };
        if let Some(root) = &self.iceoryx2_root {
            let mut s = root.to_string_lossy().into_owned();
            if !s.ends_with('/') {
                s.push('/');
            }
            let path = IoxPath::new(s.as_bytes())
                .map_err(|e| bad("accept the root path", format!("{s:?}: {e:?}")))?;
            config.global.set_root_path(&path);
        }
        if let Some(prefix) = &self.iceoryx2_prefix {
            config.global.prefix = FileName::new(prefix.as_bytes())
                .map_err(|e| bad("accept the file prefix", format!("{prefix:?}: {e:?}")))?;
        }
        Ok(config)
    }
}

/// What the bridge reported in its `hello` reply.
#[derive(Clone, Debug, Default, PartialEq, Deserialize)]
pub struct HelloInfo {
    /// Its protocol version.
    pub protocol: u32,
    /// Its iceoryx2 version.
    pub iceoryx2: String,
    /// Its habitat-sim version.
    pub habitat_sim: String,
    /// Whether it runs the tests' stand-in `habitat_sim`.
    #[serde(default)]
    pub standin: bool,
    /// Its Python version.
    #[serde(default)]
    pub python: String,
    /// Its interpreter (`sys.executable`).
    #[serde(default)]
    pub executable: String,
    /// Its process id.
    pub pid: u32,
    /// Header type names and sizes: `request_header`, `response_header`, `frame_header`.
    #[serde(default)]
    pub types: std::collections::BTreeMap<String, (String, usize)>,
    /// Whether a scene is loaded.
    #[serde(default)]
    pub scene_loaded: bool,
}

/// A reply's header fields and raw body.
#[derive(Clone, Debug, PartialEq)]
pub struct RawReply {
    /// The response header.
    pub header: HabitatResponseHeader,
    /// The body bytes (UTF-8 JSON).
    pub body: Vec<u8>,
}

/// What a render left in the caller's buffers besides the pixels: the poses the bridge used.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FrameInfo {
    /// The frame's header (poses in the habitat frame, metres; intrinsics in pixels).
    pub header: HabitatFrameHeader,
    /// Whether the semantic plane holds sensor data (else the instance buffer is zeroed).
    pub semantic: bool,
}

/// A received frame: the shared-memory sample of `P/frames`, read in place. It stays valid
/// whatever the bridge renders next, until dropped (at most `frames.borrowed` may be held).
/// The planes were checked by [`BridgeClient::take_frame`] (length, bounds, alignment).
#[derive(Debug)]
pub struct HeldFrame {
    header: HabitatFrameHeader,
    depth: std::ops::Range<usize>,
    semantic: std::ops::Range<usize>,
    rgb: std::ops::Range<usize>,
    sample: Sample<Svc, [u8], HabitatFrameHeader>,
}

impl HeldFrame {
    /// The frame header (poses in the habitat frame, metres; intrinsics in pixels).
    pub fn header(&self) -> &HabitatFrameHeader {
        &self.header
    }

    /// Whether the semantic plane holds sensor data (else it is all zeros).
    pub fn has_semantic(&self) -> bool {
        self.header.flags & FLAG_SEMANTIC != 0
    }

    /// Planar depth (metres along the camera's −z; 0 where nothing was rendered), row-major,
    /// top row first.
    pub fn depth_m(&self) -> &[f32] {
        // Length and alignment were checked when the frame was taken; empty never happens.
        bytemuck::try_cast_slice(&self.sample.payload()[self.depth.clone()]).unwrap_or(&[])
    }

    /// Instance (semantic) ids, 0 = unknown, row-major, top row first.
    pub fn instance(&self) -> &[u32] {
        bytemuck::try_cast_slice(&self.sample.payload()[self.semantic.clone()]).unwrap_or(&[])
    }

    /// RGB, 3 bytes per pixel, row-major, top row first.
    pub fn rgb(&self) -> &[u8] {
        &self.sample.payload()[self.rgb.clone()]
    }
}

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
            if !pending.is_connected() {
                return Err(BridgeError::Disconnected {
                    kind,
                    detail: format!("the server dropped request {request_id}"),
                });
            }
            if let Some(pid) = self.server_pid
                && !process_alive(pid)
            {
                return Err(BridgeError::Disconnected {
                    kind,
                    detail: format!("bridge process {pid} is no longer running"),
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
    ) -> Result<HeldFrame, BridgeError> {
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
        let h = *sample.user_header();
        let bad = |detail: String| BridgeError::BadReply { kind, detail };
        if h.request_id != request_id {
            return Err(bad(format!(
                "frame {seq} belongs to request {}, not {request_id}",
                h.request_id
            )));
        }
        if (h.width, h.height) != (width, height) {
            return Err(bad(format!(
                "frame is {}x{}, expected {width}x{height}",
                h.width, h.height
            )));
        }
        let n = width as usize * height as usize;
        let payload: &[u8] = sample.payload();
        let plane = |name: &str, off: u64, len: u64, want: usize, align: usize| {
            let (off, len) = (off as usize, len as usize);
            if len != want {
                return Err(bad(format!("{name} plane is {len} bytes, expected {want}")));
            }
            let bytes = payload.get(off..off.saturating_add(len)).ok_or_else(|| {
                bad(format!(
                    "{name} plane {off}+{len} exceeds the payload of {} bytes",
                    payload.len()
                ))
            })?;
            if !(bytes.as_ptr() as usize).is_multiple_of(align) {
                return Err(bad(format!(
                    "{name} plane at {off} is not {align}-byte aligned"
                )));
            }
            Ok(off..off + len)
        };
        let depth = plane("depth", h.depth_offset, h.depth_len, 4 * n, 4)?;
        let semantic = plane("semantic", h.semantic_offset, h.semantic_len, 4 * n, 4)?;
        let rgb = plane("rgb", h.rgb_offset, h.rgb_len, 3 * n, 1)?;
        debug_assert!(payload.len() >= FRAME_BYTES_PER_PIXEL * n);
        Ok(HeldFrame {
            header: h,
            depth,
            semantic,
            rgb,
            sample,
        })
    }

    /// As [`BridgeClient::take_frame`], then copies the planes into `out`: depth (metres,
    /// planar, 0 where nothing was rendered), instance ids (zeroed when the frame has no
    /// semantic data) and RGB, all top row first. This is the one copy `World::render` makes.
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
        out.depth_m.copy_from_slice(frame.depth_m());
        if frame.has_semantic() {
            out.instance.copy_from_slice(frame.instance());
        } else {
            out.instance.fill(0);
        }
        out.rgb.copy_from_slice(frame.rgb());
        Ok(FrameInfo {
            header: frame.header,
            semantic: frame.has_semantic(),
        })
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

/// Refuses a `hello` of another protocol, iceoryx2 or habitat-sim version, or of other header
/// types (name or size).
///
/// # Errors
/// [`BridgeError::Version`] naming what differs.
pub fn check_versions(info: &HelloInfo) -> Result<(), BridgeError> {
    let mismatch = |what: &str, expected: String, found: String| BridgeError::Version {
        what: what.to_owned(),
        expected,
        found,
    };
    if info.protocol != PROTOCOL_VERSION {
        return Err(mismatch(
            "protocol",
            PROTOCOL_VERSION.to_string(),
            info.protocol.to_string(),
        ));
    }
    if info.iceoryx2 != ICEORYX2_VERSION {
        return Err(mismatch(
            "iceoryx2",
            ICEORYX2_VERSION.to_owned(),
            info.iceoryx2.clone(),
        ));
    }
    if info.habitat_sim != HABITAT_SIM_VERSION {
        return Err(mismatch(
            "habitat_sim",
            HABITAT_SIM_VERSION.to_owned(),
            info.habitat_sim.clone(),
        ));
    }
    let expected = [
        (
            "request_header",
            "ScopeHabitatRequestHeader",
            size_of::<HabitatRequestHeader>(),
        ),
        (
            "response_header",
            "ScopeHabitatResponseHeader",
            size_of::<HabitatResponseHeader>(),
        ),
        (
            "frame_header",
            "ScopeHabitatFrameHeader",
            size_of::<HabitatFrameHeader>(),
        ),
    ];
    for (key, name, size) in expected {
        if let Some((got_name, got_size)) = info.types.get(key)
            && (got_name != name || *got_size != size)
        {
            return Err(mismatch(
                key,
                format!("{name} ({size} bytes)"),
                format!("{got_name} ({got_size} bytes)"),
            ));
        }
    }
    Ok(())
}

/// The typed error of a non-OK reply.
fn status_error(kind: Kind, code: u32, body: &serde_json::Value) -> BridgeError {
    let message = body
        .get("error")
        .and_then(|m| m.as_str())
        .unwrap_or("")
        .to_owned();
    match Status::from_code(code) {
        Status::BadRequest => BridgeError::BadRequest { kind, message },
        Status::UnknownKind => BridgeError::UnknownKind { kind, message },
        Status::ProtocolMismatch => BridgeError::ProtocolMismatch { kind, message },
        Status::NoScene => BridgeError::NoScene { kind, message },
        Status::SceneLoadFailed => BridgeError::SceneLoadFailed {
            kind,
            message,
            missing: body
                .get("missing")
                .and_then(|m| m.as_array())
                .map(|a| {
                    a.iter()
                        .filter_map(|v| v.as_str().map(str::to_owned))
                        .collect()
                })
                .unwrap_or_default(),
        },
        Status::Unreachable => BridgeError::Unreachable { kind, message },
        Status::OffNavmesh => BridgeError::OffNavmesh { kind, message },
        Status::SampleFailed => BridgeError::SampleFailed { kind, message },
        Status::RenderFailed => BridgeError::RenderFailed { kind, message },
        Status::Ok | Status::Internal | Status::Other(_) => BridgeError::Internal {
            kind,
            code,
            message,
        },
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
mod tests {
    use super::*;

    #[test]
    fn statuses_become_typed_errors_with_the_message() {
        let body = serde_json::json!({"error": "no path", "per_point": [null]});
        let e = status_error(Kind::FindPath, 6, &body);
        assert!(
            matches!(e, BridgeError::Unreachable { kind: Kind::FindPath, ref message } if message == "no path")
        );
        let body = serde_json::json!({"error": "missing files", "missing": ["/x.glb"]});
        let e = status_error(Kind::LoadScene, 5, &body);
        assert!(
            matches!(e, BridgeError::SceneLoadFailed { ref missing, .. } if missing == &["/x.glb"])
        );
        assert!(matches!(
            status_error(Kind::Hello, 77, &body),
            BridgeError::Internal { code: 77, .. }
        ));
    }

    #[test]
    fn a_version_mismatch_is_refused() {
        let good = HelloInfo {
            protocol: PROTOCOL_VERSION,
            iceoryx2: ICEORYX2_VERSION.to_owned(),
            habitat_sim: HABITAT_SIM_VERSION.to_owned(),
            ..HelloInfo::default()
        };
        assert!(check_versions(&good).is_ok());
        let mut bad = good.clone();
        bad.protocol = 2;
        assert!(
            matches!(check_versions(&bad), Err(BridgeError::Version { ref what, .. }) if what == "protocol")
        );
        let mut bad = good.clone();
        bad.iceoryx2 = "0.9.0".to_owned();
        let e = check_versions(&bad).unwrap_err();
        assert!(e.to_string().contains("iceoryx2 is \"0.9.0\""), "{e}");
        let mut bad = good.clone();
        bad.habitat_sim = "0.3.0".to_owned();
        assert!(check_versions(&bad).is_err());
        let mut bad = good;
        bad.types.insert(
            "frame_header".to_owned(),
            ("ScopeHabitatFrameHeader".to_owned(), 152),
        );
        assert!(
            matches!(check_versions(&bad), Err(BridgeError::Version { ref what, .. }) if what == "frame_header")
        );
    }

    #[test]
    fn this_process_is_alive_and_a_free_pid_is_not() {
        assert!(process_alive(std::process::id()));
        assert!(!process_alive(u32::MAX));
    }
}
