//! The iceoryx2 zero-copy transport: frame, grid and image channels between the actors of an
//! episode, in one process or across processes.
//!
//! # Shape
//!
//! One [`TransportNode`] per process (or per episode) owns an iceoryx2 node of the
//! `ipc_threadsafe` service variant (its ports and samples are `Send`, so a received sample can
//! move into an actor message or a tokio task without a copy). Every channel is one
//! publish-subscribe service with a `[u8]` slice payload (aligned to 8 bytes) and a `repr(C)`
//! user header, paired with one event service of the same name that wakes the subscriber:
//!
//! - [`TransportNode::frame_channel`]: camera frames; the renderer writes RGB, depth and
//!   instance ids straight into the loaned sample ([`FrameLoan::buffers`]); layout on
//!   [`FrameHeader`].
//! - [`TransportNode::blob_channel`]: bytes behind any [`BlobHeader`] ([`GridHeader`] for
//!   occupancy/explored grids, [`ImageHeader`] for RGB snapshots).
//!
//! Each service is sized explicitly (one publisher, one subscriber, two nodes, history 0, the
//! subscriber buffer and the loan count from [`TransportConfig`], a static data segment of
//! exactly the channel's maximum payload), because iceoryx2's defaults reserve ~34 samples per
//! topic.
//!
//! # Async bridge
//!
//! iceoryx2 has no async API. A subscriber's `recv()` first tries to take a sample; if none is
//! there it waits on the paired event listener's file descriptor (a unix datagram socket)
//! through tokio's [`AsyncFd`](tokio::io::unix::AsyncFd), clears the readiness, drains the
//! listener and tries again. Readiness is cleared *before* draining, and a sample is always
//! looked for before waiting, so a notification can cause a spurious loop but never a lost
//! wake-up; the only `.await` holds no sample, so dropping a `recv()` future (e.g. in
//! `tokio::select!`) loses nothing.
//!
//! # Files, prefixes and shutdown
//!
//! iceoryx2 names every file it creates (in `/dev/shm` and under its root path) with the node's
//! global prefix; [`TransportNode::new`] sets it, so parallel tests and episodes
//! never collide and [`leftover_files`] can list what a run left behind. iceoryx2's signal
//! handling is disabled (we own shutdown), and its log goes to `tracing` (target `iceoryx2`,
//! level from `IOX2_LOG_LEVEL`, warn by default).
//!
//! What iceoryx2 0.10 leaves after every port and the node are dropped (asserted by a test):
//! nothing besides one `/dev/shm/<prefix><hash>_node.0_10_0.global_mgmt` segment per prefix
//! (a few bytes: iceoryx2's global node management counter, which it keeps by design so that
//! later nodes of the same prefix, in any process, keep getting fresh ids). [`remove_leftovers`]
//! removes it once no node of the prefix is alive any more.
//!
//! The root path — where iceoryx2 keeps each service's static description, node files and event
//! sockets — is [`ROOT_PATH`] on tmpfs, not iceoryx2's default `/tmp/iceoryx2/`: iceoryx2
//! `fsync`s every static file it creates, twice per service, and an episode opens six services.
//! On this machine's ext4 disk that held each of 32 episodes starting together for 120–220 ms
//! before its first view (the syncs queue behind one journal); on tmpfs a sync returns at
//! once and the same set-up takes 5–136 ms. The files live as long as the node anyway.
//!
//! # Figures (this machine, `cargo bench --bench transport`)
//!
//! See `benches/transport.rs`; an 11.5 MB frame handed over in place costs ~0.1 ms, a memcpy
//! into the loan ~1.4 ms.

mod channel;
mod frame;

pub use channel::{
    BlobHeader, BlobLoan, BlobPublisher, BlobSubscriber, GridHeader, ImageHeader, ReceivedBlob,
};
pub use frame::{FrameHeader, FrameLoan, FramePublisher, FrameSubscriber, ReceivedFrame};

use iceoryx2::config::Config;
use iceoryx2::node::{Node, NodeBuilder};
use iceoryx2::prelude::{
    FileName, Path as IoxPath, SemanticString, SignalHandlingMode, ipc_threadsafe,
};
use scope_core::config::TransportConfig;
use std::path::{Path, PathBuf};
use std::sync::Once;

/// The iceoryx2 service variant of every port: `ipc_threadsafe` (ports and samples are `Send`).
type Svc = ipc_threadsafe::Service;

/// Longest accepted prefix (characters); iceoryx2 appends hashes and suffixes to it in file
/// names of at most 255 bytes.
const MAX_PREFIX_LEN: usize = 64;

/// Errors of the transport; every variant names the node prefix or the channel it concerns.
#[derive(Debug, thiserror::Error)]
pub enum TransportError {
    /// A prefix that is empty, too long or has characters outside `[A-Za-z0-9_-]`.
    #[error("invalid transport prefix {prefix:?}: {reason}")]
    InvalidPrefix {
        /// The prefix given.
        prefix: String,
        /// What is wrong with it.
        reason: &'static str,
    },
    /// iceoryx2 refused to create the node.
    #[error("cannot create the iceoryx2 node with prefix {prefix:?}: {detail}")]
    Node {
        /// The node's prefix.
        prefix: String,
        /// iceoryx2's error.
        detail: String,
    },
    /// A channel name iceoryx2 does not accept as a service name.
    #[error("invalid channel name {channel:?}: {detail}")]
    InvalidName {
        /// The channel.
        channel: String,
        /// iceoryx2's error.
        detail: String,
    },
    /// A channel with a zero maximum size.
    #[error("channel {channel:?} needs a maximum payload of at least 1 byte")]
    ZeroSize {
        /// The channel.
        channel: String,
    },
    /// Creating or opening a service, or one of its ports, failed (e.g. the name is in use by a
    /// channel of another shape, or the process is out of file descriptors).
    #[error("cannot set up channel {channel:?} ({what}): {detail}")]
    Setup {
        /// The channel.
        channel: String,
        /// Which step failed (`service`, `publisher`, `event notifier`, ...).
        what: &'static str,
        /// iceoryx2's error.
        detail: String,
    },
    /// A loan larger than the channel's maximum payload.
    #[error("channel {channel:?}: a loan of {requested} bytes exceeds the maximum of {max} bytes")]
    TooLarge {
        /// The channel.
        channel: String,
        /// Bytes asked for.
        requested: usize,
        /// The channel's maximum payload (bytes).
        max: usize,
    },
    /// iceoryx2 could not loan a sample (e.g. all `max_loaned` samples are already out).
    #[error("channel {channel:?}: cannot loan a sample: {detail}")]
    Loan {
        /// The channel.
        channel: String,
        /// iceoryx2's error.
        detail: String,
    },
    /// Sending the sample failed.
    #[error("channel {channel:?}: send failed: {detail}")]
    Send {
        /// The channel.
        channel: String,
        /// iceoryx2's error.
        detail: String,
    },
    /// A sample was sent but reached no subscriber (the subscriber is gone, or past the fd limit
    /// iceoryx2 could not connect it).
    #[error("channel {channel:?}: the sample reached no subscriber")]
    NoSubscriber {
        /// The channel.
        channel: String,
    },
    /// The sample was delivered but the paired event could not be notified.
    #[error("channel {channel:?}: notifying the subscriber failed: {detail}")]
    Notify {
        /// The channel.
        channel: String,
        /// iceoryx2's error.
        detail: String,
    },
    /// Receiving a sample or waiting for its event failed.
    #[error("channel {channel:?}: receive failed: {detail}")]
    Receive {
        /// The channel.
        channel: String,
        /// The underlying error.
        detail: String,
    },
    /// A received frame whose header does not match its payload (a foreign or broken publisher).
    #[error("channel {channel:?}: malformed frame: {detail}")]
    BadFrame {
        /// The channel.
        channel: String,
        /// What does not match.
        detail: String,
    },
    /// Reading or raising RLIMIT_NOFILE failed.
    #[error("cannot raise the open-file limit to {want}: {source}")]
    FdLimit {
        /// The limit asked for.
        want: u64,
        /// The OS error.
        source: std::io::Error,
    },
}

/// One iceoryx2 node (`ipc_threadsafe`) for a process or an episode; every channel is made from
/// it. All files it creates start with its prefix. `Send`, not `Sync`: channels are made by its
/// owner, the ports then travel freely.
#[derive(Debug)]
pub struct TransportNode {
    prefix: String,
    node: Node<Svc>,
}

impl TransportNode {
    /// Creates the node with iceoryx2's global prefix set to `prefix` and its root path to
    /// [`root_path`] (the rest of iceoryx2's configuration is its built-in default), signal
    /// handling disabled, and iceoryx2's log routed to `tracing`.
    ///
    /// # Errors
    /// [`TransportError::InvalidPrefix`] unless `prefix` is 1..=64 characters of `[A-Za-z0-9_-]`;
    /// [`TransportError::Node`] when iceoryx2 cannot create the node.
    pub fn new(prefix: &str) -> Result<Self, TransportError> {
        validate_prefix(prefix)?;
        install_logger();
        let config = config_for(prefix)?;
        let node = NodeBuilder::new()
            .config(&config)
            .signal_handling_mode(SignalHandlingMode::Disabled)
            .create::<Svc>()
            .map_err(|e| TransportError::Node {
                prefix: prefix.to_owned(),
                detail: e.to_string(),
            })?;
        tracing::debug!(prefix, "iceoryx2 node created");
        Ok(Self {
            prefix: prefix.to_owned(),
            node,
        })
    }

    /// The prefix every file of this node starts with.
    pub fn prefix(&self) -> &str {
        &self.prefix
    }

    /// A frame channel `name` (unique within the node, e.g. `ep3/frames`) for frames of up to
    /// `max_width × max_height` pixels (11 bytes per pixel: depth f32, instance u32, RGB8). One
    /// publisher and one subscriber, both returned; the subscriber buffers
    /// `cfg.frame_buffer` frames (while it is full, a loan waits: no frame is ever dropped, and
    /// no sample is drawn ahead of room for it), the publisher lends at most `cfg.max_loaned`
    /// at once.
    ///
    /// # Errors
    /// [`TransportError::ZeroSize`] for a zero dimension, [`TransportError::InvalidName`],
    /// [`TransportError::Setup`] when iceoryx2 cannot create the services or ports.
    pub fn frame_channel(
        &self,
        name: &str,
        max_width: u32,
        max_height: u32,
        cfg: &TransportConfig,
    ) -> Result<(FramePublisher, FrameSubscriber), TransportError> {
        let max_bytes = (max_width as usize)
            .checked_mul(max_height as usize)
            .and_then(|n| n.checked_mul(FrameHeader::BYTES_PER_PIXEL))
            .ok_or_else(|| TransportError::TooLarge {
                channel: name.to_owned(),
                requested: usize::MAX,
                max: isize::MAX as usize,
            })?;
        let (publisher, subscriber) = channel::open::<FrameHeader>(
            &self.node,
            name,
            max_bytes,
            cfg.frame_buffer as usize,
            cfg.max_loaned as usize,
        )?;
        let (held_tx, held_rx) = frame::held_queue(cfg.frame_buffer as usize);
        Ok((
            FramePublisher::new(publisher, held_tx, max_width, max_height),
            FrameSubscriber::new(subscriber, held_rx),
        ))
    }

    /// A byte channel `name` with user header `H` (grids, images) for payloads of up to
    /// `max_bytes`; the subscriber buffers `cfg.small_buffer` samples, the publisher lends at
    /// most `cfg.max_loaned` at once.
    ///
    /// # Errors
    /// As [`TransportNode::frame_channel`].
    pub fn blob_channel<H: BlobHeader>(
        &self,
        name: &str,
        max_bytes: usize,
        cfg: &TransportConfig,
    ) -> Result<(BlobPublisher<H>, BlobSubscriber<H>), TransportError> {
        channel::open::<H>(
            &self.node,
            name,
            max_bytes,
            cfg.small_buffer as usize,
            cfg.max_loaned as usize,
        )
    }
}

fn validate_prefix(prefix: &str) -> Result<(), TransportError> {
    let reason = if prefix.is_empty() {
        Some("it is empty")
    } else if prefix.len() > MAX_PREFIX_LEN {
        Some("it is longer than 64 characters")
    } else if !prefix
        .bytes()
        .all(|b| b.is_ascii_alphanumeric() || b == b'_' || b == b'-')
    {
        Some("only A-Z, a-z, 0-9, '_' and '-' are allowed")
    } else {
        None
    };
    match reason {
        Some(reason) => Err(TransportError::InvalidPrefix {
            prefix: prefix.to_owned(),
            reason,
        }),
        None => Ok(()),
    }
}

/// iceoryx2's default configuration with the global prefix and the root path set.
fn config_for(prefix: &str) -> Result<Config, TransportError> {
    let mut config = Config::default();
    config.global.prefix =
        FileName::new(prefix.as_bytes()).map_err(|_| TransportError::InvalidPrefix {
            prefix: prefix.to_owned(),
            reason: "iceoryx2 does not accept it as a file name",
        })?;
    let root = root_path();
    let root =
        IoxPath::new(root.to_string_lossy().as_bytes()).map_err(|e| TransportError::Node {
            prefix: prefix.to_owned(),
            detail: format!("iceoryx2 does not accept the root path {root:?}: {e:?}"),
        })?;
    config.global.set_root_path(&root);
    Ok(config)
}

/// The root path of every [`TransportNode`] where tmpfs is mounted at `/dev/shm` (Linux).
pub const ROOT_PATH: &str = "/dev/shm/iceoryx2/";

/// The directory under which iceoryx2 keeps a [`TransportNode`]'s non-shm files (service, node
/// and event-socket files): [`ROOT_PATH`] when `/dev/shm` is a directory, else iceoryx2's
/// default root path (`/tmp/iceoryx2/`). iceoryx2 creates it when missing.
pub fn root_path() -> PathBuf {
    if Path::new(SHM_DIR).is_dir() {
        PathBuf::from(ROOT_PATH)
    } else {
        PathBuf::from(Config::default().global.root_path().to_string())
    }
}

/// The directory where POSIX shared memory objects live on Linux.
const SHM_DIR: &str = "/dev/shm";

/// Raises the soft RLIMIT_NOFILE to at least `want` (capped at the hard limit) and returns the
/// new soft limit (unchanged if it was already ≥ `want`). Each iceoryx2 port costs ~4 file
/// descriptors.
///
/// # Errors
/// [`TransportError::FdLimit`] when the limit cannot be read or set.
pub fn raise_fd_limit(want: u64) -> Result<u64, TransportError> {
    let nofile = rlimit::Resource::NOFILE;
    let (soft, hard) = nofile
        .get()
        .map_err(|source| TransportError::FdLimit { want, source })?;
    if soft >= want {
        return Ok(soft);
    }
    let new_soft = want.min(hard);
    if new_soft > soft {
        nofile
            .set(new_soft, hard)
            .map_err(|source| TransportError::FdLimit { want, source })?;
        tracing::debug!(from = soft, to = new_soft, "raised RLIMIT_NOFILE");
    }
    Ok(new_soft.max(soft))
}

/// Files of ours left by iceoryx2: every entry of `/dev/shm` and of the root path
/// ([`root_path`], searched recursively) whose name starts with `prefix`. A matching
/// directory is listed itself, not its contents. Unreadable directories are skipped.
pub fn leftover_files(prefix: &str) -> Vec<PathBuf> {
    let mut out = Vec::new();
    if prefix.is_empty() {
        return out; // an empty prefix would match everything of everybody
    }
    collect_prefixed(Path::new(SHM_DIR), prefix, &mut out, 0);
    let root = root_path();
    if !root.starts_with(SHM_DIR) {
        // Under /dev/shm it was searched with it.
        collect_prefixed(&root, prefix, &mut out, 0);
    }
    out.sort();
    out
}

fn collect_prefixed(dir: &Path, prefix: &str, out: &mut Vec<PathBuf>, depth: usize) {
    const MAX_DEPTH: usize = 8;
    let Ok(entries) = std::fs::read_dir(dir) else {
        return;
    };
    for entry in entries.flatten() {
        let path = entry.path();
        let matches = entry.file_name().to_string_lossy().starts_with(prefix);
        if matches {
            out.push(path);
        } else if depth < MAX_DEPTH && entry.file_type().is_ok_and(|t| t.is_dir()) {
            collect_prefixed(&path, prefix, out, depth + 1);
        }
    }
}

/// Removes what [`leftover_files`] lists for `prefix` (files and whole directories) and returns
/// how many entries were removed. Call it only after every node of the prefix is gone, e.g. to
/// drop the `*.global_mgmt` segment iceoryx2 keeps per prefix.
///
/// # Errors
/// The first I/O error other than "not found" (an entry that vanished meanwhile is fine).
pub fn remove_leftovers(prefix: &str) -> std::io::Result<usize> {
    let mut removed = 0;
    for path in leftover_files(prefix) {
        let result = match std::fs::symlink_metadata(&path) {
            Ok(meta) if meta.is_dir() => std::fs::remove_dir_all(&path),
            Ok(_) => std::fs::remove_file(&path),
            Err(e) => Err(e),
        };
        match result {
            Ok(()) => removed += 1,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
            Err(e) => return Err(e),
        }
    }
    Ok(removed)
}

/// Removes the iceoryx2 files that processes which are gone left behind: every entry of
/// `/dev/shm` and iceoryx2's root path named `<stem><pid>_...` whose `pid` is not a running
/// process (`/proc/<pid>` is missing). A process killed with SIGKILL never drops its nodes, and
/// iceoryx2 only cleans dead nodes of the prefix a new node uses — ours are per process — so
/// each process calls this at start for its own stem (`scope_`, `scoped_`). Returns how many
/// entries were removed. Nothing of a live process is touched.
///
/// # Errors
/// The first I/O error other than "not found".
pub fn remove_dead_process_files(stem: &str) -> std::io::Result<usize> {
    if stem.is_empty() {
        return Ok(0);
    }
    let mut pids = std::collections::BTreeSet::new();
    for path in leftover_files(stem) {
        let name = path.file_name().map(|n| n.to_string_lossy().into_owned());
        let pid = name
            .as_deref()
            .and_then(|n| n.strip_prefix(stem))
            .and_then(|rest| rest.split('_').next())
            .and_then(|p| p.parse::<u32>().ok());
        if let Some(pid) = pid {
            pids.insert(pid);
        }
    }
    let mut removed = 0;
    for pid in pids {
        if pid == std::process::id() || Path::new(&format!("/proc/{pid}")).exists() {
            continue;
        }
        removed += remove_leftovers(&format!("{stem}{pid}_"))?;
    }
    if removed > 0 {
        tracing::info!(
            stem,
            removed,
            "removed shared-memory files of processes that are gone"
        );
    }
    Ok(removed)
}

/// Forwards iceoryx2's log to `tracing` under the target `iceoryx2`.
struct TracingLogger;

impl iceoryx2_log::Log for TracingLogger {
    fn log(
        &self,
        log_level: iceoryx2_log::LogLevel,
        origin: std::fmt::Arguments,
        formatted_message: std::fmt::Arguments,
    ) {
        use iceoryx2_log::LogLevel;
        match log_level {
            LogLevel::Trace => {
                tracing::trace!(target: "iceoryx2", origin = %origin, "{formatted_message}")
            }
            LogLevel::Debug => {
                tracing::debug!(target: "iceoryx2", origin = %origin, "{formatted_message}")
            }
            LogLevel::Info => {
                tracing::info!(target: "iceoryx2", origin = %origin, "{formatted_message}")
            }
            LogLevel::Warn => {
                tracing::warn!(target: "iceoryx2", origin = %origin, "{formatted_message}")
            }
            LogLevel::Error | LogLevel::Fatal => {
                tracing::error!(target: "iceoryx2", origin = %origin, "{formatted_message}")
            }
        }
    }
}

static TRACING_LOGGER: TracingLogger = TracingLogger;

/// Routes iceoryx2's log to `tracing` (once per process) and sets its level from
/// `IOX2_LOG_LEVEL`, warn by default. If something logged through iceoryx2 before, its console
/// logger stays installed; the level still applies.
fn install_logger() {
    static ONCE: Once = Once::new();
    ONCE.call_once(|| {
        if !iceoryx2_log::set_logger(&TRACING_LOGGER) {
            tracing::debug!("iceoryx2 logger was already set; its output is not routed to tracing");
        }
        iceoryx2_log::set_log_level_from_env_or(iceoryx2_log::LogLevel::Warn);
    });
}

#[cfg(test)]
pub(crate) mod test_support {
    //! Helpers shared by the transport tests.

    /// A prefix unique to a test and this process.
    pub fn prefix(test: &str) -> String {
        format!("scopetest_{test}_{}", std::process::id())
    }

    /// A small multi-thread tokio runtime.
    pub fn runtime() -> tokio::runtime::Runtime {
        tokio::runtime::Builder::new_multi_thread()
            .worker_threads(2)
            .enable_all()
            .build()
            .unwrap()
    }
}

#[cfg(test)]
mod tests {
    use super::test_support::prefix;
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn files_of_dead_processes_are_removed_and_live_ones_kept() {
        // A stem of this test only; a pid no process has (pid_max is at most 2^22).
        let stem = format!("scopedeadtest{}x_", std::process::id());
        let dead = (4_194_000u32..4_194_304)
            .find(|p| !Path::new(&format!("/proc/{p}")).exists())
            .unwrap();
        let me = std::process::id();
        let shm = Path::new(SHM_DIR);
        let dead_file = shm.join(format!("{stem}{dead}_0_node.global_mgmt"));
        let live_file = shm.join(format!("{stem}{me}_0_node.global_mgmt"));
        let other = shm.join(format!("{stem}notapid_x"));
        for f in [&dead_file, &live_file, &other] {
            std::fs::write(f, b"x").unwrap();
        }
        assert_eq!(remove_dead_process_files(&stem).unwrap(), 1);
        assert!(!dead_file.exists(), "the dead process's file is gone");
        assert!(
            live_file.exists() && other.exists(),
            "nothing else is touched"
        );
        for f in [&live_file, &other] {
            std::fs::remove_file(f).unwrap();
        }
        assert_eq!(remove_dead_process_files("").unwrap(), 0);
    }

    #[test]
    fn prefixes_are_validated() {
        assert!(validate_prefix("scope_run-1").is_ok());
        for bad in ["", "a/b", "a b", "ä", &"x".repeat(65)] {
            let err = validate_prefix(bad).unwrap_err();
            assert!(
                matches!(err, TransportError::InvalidPrefix { .. }),
                "{bad:?}"
            );
        }
        assert!(TransportNode::new("no/slash").is_err());
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(64))]
        #[test]
        fn valid_prefixes_are_accepted_by_iceoryx2(p in "[A-Za-z0-9_-]{1,64}") {
            prop_assert!(validate_prefix(&p).is_ok());
            prop_assert!(config_for(&p).is_ok());
        }
    }

    #[test]
    fn fd_limit_is_raised_up_to_the_hard_limit() {
        let (soft, hard) = rlimit::Resource::NOFILE.get().unwrap();
        let got = raise_fd_limit(soft).unwrap();
        assert_eq!(got, soft, "asking for the current limit changes nothing");
        let got = raise_fd_limit(u64::MAX).unwrap();
        assert_eq!(got, hard.max(soft), "capped at the hard limit");
        assert_eq!(rlimit::Resource::NOFILE.get_soft().unwrap(), got);
    }

    #[test]
    fn a_node_carries_its_prefix_into_the_file_names() {
        let p = prefix("nodefiles");
        let node = TransportNode::new(&p).unwrap();
        assert_eq!(node.prefix(), p);
        assert_eq!(
            node.node.signal_handling_mode(),
            SignalHandlingMode::Disabled,
            "we own shutdown"
        );
        let files = leftover_files(&p);
        assert!(!files.is_empty(), "a live node has files with its prefix");
        assert!(
            files.iter().any(|f| f.starts_with(root_path())),
            "its node files are under the root path: {files:?}"
        );
        drop(node);
        remove_leftovers(&p).unwrap();
        assert_eq!(leftover_files(&p), Vec::<PathBuf>::new());
    }

    #[test]
    fn leftovers_of_an_empty_prefix_are_never_listed() {
        assert!(leftover_files("").is_empty());
    }
}
