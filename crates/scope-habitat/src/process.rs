//! [`BridgeProcess`]: a `python -m scope_habitat serve` child owned by this process, connected
//! through a [`BridgeClient`], stopped (SIGTERM, then SIGKILL after a grace period) on drop.
//!
//! # Shared memory of dead bridges
//!
//! A SIGKILLed bridge never drops its iceoryx2 node, so its files stay in `/dev/shm` and under
//! iceoryx2's root path. They are the files of a *dead node* of the bridge's iceoryx2
//! configuration (root path and global prefix): [`cleanup_dead_nodes`] creates a short-lived
//! node of that configuration and asks iceoryx2 to remove every dead node's resources
//! (`Node::try_cleanup_dead_nodes`, which tells dead nodes from live ones by their monitor
//! lock, so nothing of a live process is touched). [`BridgeProcess::start`] calls it before
//! spawning and [`BridgeProcess`]'s drop after a SIGKILL. `scope-runtime`'s
//! `remove_dead_process_files` (per-pid file stems) is above this crate's layer and not used.

use crate::client::{BridgeClient, BridgeError, BridgeOptions, HelloInfo};
use iceoryx2::node::NodeBuilder;
use iceoryx2::prelude::{SignalHandlingMode, ipc_threadsafe};
use scope_core::config::HabitatConfig;
use std::collections::VecDeque;
use std::io::{BufRead, BufReader};
use std::path::PathBuf;
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

/// Exit code of `serve` when `habitat_sim` cannot be imported (`docs/bridge.md`).
pub const EXIT_HABITAT_SIM_MISSING: i32 = 3;

/// Exit code of `serve` when the interpreter's iceoryx2 is missing or not exactly
/// [`crate::protocol::ICEORYX2_VERSION`] (`docs/bridge.md`).
pub const EXIT_ICEORYX2_MISMATCH: i32 = 5;

/// Lines of the bridge's stderr kept for error reports.
const STDERR_TAIL_LINES: usize = 40;

/// How to start a bridge.
#[derive(Clone, Debug, PartialEq)]
pub struct BridgeSpawn {
    /// The Python interpreter (`world.habitat.python`).
    pub python: String,
    /// The service prefix `P` (`--service`); one per bridge process is simplest.
    pub service_prefix: String,
    /// iceoryx2 root path and prefix (passed as `--iceoryx2-root` / `--iceoryx2-prefix`) and
    /// the connect (start) and request timeouts.
    pub options: BridgeOptions,
    /// A bridge configuration file (`--config`, JSON, `docs/bridge.md`).
    pub config_file: Option<PathBuf>,
    /// The bridge's log level (`--log-level`: debug, info, warning, error).
    pub log_level: Option<String>,
    /// Environment variables set for the child (e.g. `PYTHONPATH`), on top of ours.
    pub env: Vec<(String, String)>,
    /// After SIGTERM the child has this long to exit before SIGKILL.
    pub stop_grace: Duration,
}

impl BridgeSpawn {
    /// The spawn settings of `[world.habitat]` for `service_prefix` (iceoryx2 defaults, no
    /// configuration file). A time that is not a valid duration (an unvalidated config) falls
    /// back to the default's.
    pub fn from_config(cfg: &HabitatConfig, service_prefix: &str) -> Self {
        let d = HabitatConfig::default();
        let secs = |v: f32, default: f32| {
            Duration::try_from_secs_f32(v).unwrap_or(Duration::from_secs_f32(default))
        };
        Self {
            python: cfg.python.clone(),
            service_prefix: service_prefix.to_owned(),
            options: BridgeOptions {
                connect_timeout: secs(cfg.start_timeout_s, d.start_timeout_s),
                request_timeout: secs(cfg.request_timeout_s, d.request_timeout_s),
                ..BridgeOptions::default()
            },
            config_file: None,
            log_level: None,
            env: Vec::new(),
            stop_grace: secs(cfg.stop_grace_s, d.stop_grace_s),
        }
    }

    /// The child's command line after the interpreter; it ends with `--parent-pid` and this
    /// process's id, so a bridge whose supervisor died stops by itself.
    pub fn args(&self) -> Vec<String> {
        let mut args = vec![
            "-m".to_owned(),
            "scope_habitat".to_owned(),
            "serve".to_owned(),
            "--service".to_owned(),
            self.service_prefix.clone(),
        ];
        if let Some(f) = &self.config_file {
            args.push("--config".to_owned());
            args.push(f.to_string_lossy().into_owned());
        }
        if let Some(p) = &self.options.iceoryx2_prefix {
            args.push("--iceoryx2-prefix".to_owned());
            args.push(p.clone());
        }
        if let Some(r) = &self.options.iceoryx2_root {
            let mut s = r.to_string_lossy().into_owned();
            if !s.ends_with('/') {
                s.push('/');
            }
            args.push("--iceoryx2-root".to_owned());
            args.push(s);
        }
        if let Some(l) = &self.log_level {
            args.push("--log-level".to_owned());
            args.push(l.clone());
        }
        // The bridge shuts itself down when this process is gone (even after a SIGKILL).
        args.push("--parent-pid".to_owned());
        args.push(std::process::id().to_string());
        args
    }
}

/// Removes the iceoryx2 resources of every dead node of `options`' iceoryx2 configuration
/// (e.g. a SIGKILLed bridge) and returns how many dead nodes were cleaned up.
///
/// # Errors
/// [`BridgeError::Iceoryx2`] when the configuration is invalid or the node cannot be created.
pub fn cleanup_dead_nodes(options: &BridgeOptions) -> Result<u64, BridgeError> {
    let config = options.iceoryx2_config()?;
    let node = NodeBuilder::new()
        .config(&config)
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<ipc_threadsafe::Service>()
        .map_err(|e| BridgeError::Iceoryx2 {
            prefix: String::new(),
            what: "create a clean-up node".to_owned(),
            detail: format!("{e:?}"),
        })?;
    let state = node.try_cleanup_dead_nodes();
    if state.cleanups > 0 || state.failed_cleanups > 0 {
        tracing::info!(
            cleaned = state.cleanups,
            failed = state.failed_cleanups,
            "removed the iceoryx2 resources of dead nodes"
        );
    }
    Ok(state.cleanups)
}

/// A running bridge child and the client connected to it. Dropping it drops the client, sends
/// SIGTERM, waits up to the grace period, then SIGKILLs and cleans the dead node's files up.
#[derive(Debug)]
pub struct BridgeProcess {
    client: Option<BridgeClient>,
    child: Child,
    spawn: BridgeSpawn,
    stderr: Arc<Mutex<VecDeque<String>>>,
    stderr_thread: Option<JoinHandle<()>>,
    hello: HelloInfo,
}

impl BridgeProcess {
    /// Cleans dead nodes of the iceoryx2 configuration up, spawns
    /// `$python -m scope_habitat serve --service P ...` (stdout discarded, stderr kept and logged
    /// through `tracing` at debug, target `scope_habitat::bridge`), waits up to
    /// `options.connect_timeout` for its services and does the `hello` handshake.
    ///
    /// # Errors
    /// [`BridgeError::Spawn`] when the interpreter cannot be run; [`BridgeError::Iceoryx2Mismatch`]
    /// when it exits 5 (another iceoryx2); [`BridgeError::HabitatSimMissing`]
    /// when the child exits 3 (naming the interpreter); [`BridgeError::StartFailed`] when it exits
    /// otherwise before serving (with its exit code and stderr tail); the errors of
    /// [`BridgeClient::connect`] (the child is killed then).
    pub fn start(spawn: &BridgeSpawn) -> Result<Self, BridgeError> {
        if let Err(e) = cleanup_dead_nodes(&spawn.options) {
            tracing::warn!(error = %e, "could not clean dead iceoryx2 nodes up");
        }
        let mut cmd = Command::new(&spawn.python);
        cmd.args(spawn.args())
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(Stdio::piped());
        for (k, v) in &spawn.env {
            cmd.env(k, v);
        }
        let mut child = cmd.spawn().map_err(|source| BridgeError::Spawn {
            python: spawn.python.clone(),
            source,
        })?;
        let stderr = Arc::new(Mutex::new(VecDeque::with_capacity(STDERR_TAIL_LINES)));
        let stderr_thread = child.stderr.take().and_then(|pipe| {
            let tail = Arc::clone(&stderr);
            let prefix = spawn.service_prefix.clone();
            std::thread::Builder::new()
                .name("habitat-bridge-stderr".to_owned())
                .spawn(move || {
                    for line in BufReader::new(pipe).lines() {
                        let Ok(line) = line else { break };
                        tracing::debug!(target: "scope_habitat::bridge", prefix = %prefix, "{line}");
                        if let Ok(mut t) = tail.lock() {
                            if t.len() == STDERR_TAIL_LINES {
                                t.pop_front();
                            }
                            t.push_back(line);
                        }
                    }
                })
                .ok()
        });
        tracing::info!(
            python = %spawn.python,
            prefix = %spawn.service_prefix,
            pid = child.id(),
            "started a habitat bridge"
        );
        let mut exited: Option<ExitStatus> = None;
        let opened = {
            let mut gone = || match child.try_wait() {
                Ok(Some(status)) => {
                    exited = Some(status);
                    Some(format!("the bridge exited ({status})"))
                }
                Ok(None) => None,
                Err(e) => Some(format!("cannot query the bridge process: {e}")),
            };
            BridgeClient::open(&spawn.service_prefix, &spawn.options, &mut gone)
        };
        let mut process = Self {
            client: None,
            child,
            spawn: spawn.clone(),
            stderr,
            stderr_thread,
            hello: HelloInfo::default(),
        };
        let mut client = match opened {
            Ok(c) => c,
            Err(e) => return Err(process.start_error(e, exited)),
        };
        match client.handshake() {
            Ok(hello) => process.hello = hello,
            Err(e) => {
                drop(client);
                return Err(process.start_error(e, None));
            }
        }
        process.client = Some(client);
        Ok(process)
    }

    /// The error of a failed start: the child's exit (its code and stderr tail) when it has
    /// exited, else `e`; a child still running is stopped.
    fn start_error(&mut self, e: BridgeError, exited: Option<ExitStatus>) -> BridgeError {
        let status = match exited {
            Some(s) => Some(s),
            None => {
                self.terminate();
                None
            }
        };
        let Some(status) = status else {
            return e;
        };
        if let Some(t) = self.stderr_thread.take() {
            // The pipe closes with the child, so the reader ends; its tail is then complete.
            let _ = t.join();
        }
        let stderr_tail = self.stderr_tail();
        if status.code() == Some(EXIT_HABITAT_SIM_MISSING) {
            BridgeError::HabitatSimMissing {
                python: self.spawn.python.clone(),
                stderr_tail,
            }
        } else if status.code() == Some(EXIT_ICEORYX2_MISMATCH) {
            BridgeError::Iceoryx2Mismatch {
                python: self.spawn.python.clone(),
                expected: crate::protocol::ICEORYX2_VERSION,
                stderr_tail,
            }
        } else {
            BridgeError::StartFailed {
                python: self.spawn.python.clone(),
                status: status.to_string(),
                code: status.code(),
                stderr_tail,
            }
        }
    }

    /// The client of the bridge.
    pub fn client(&mut self) -> &mut BridgeClient {
        // `client` is only `None` during `start` and in `drop`.
        match self.client.as_mut() {
            Some(c) => c,
            None => unreachable!("a started BridgeProcess always has its client"),
        }
    }

    /// The bridge's `hello` reply.
    pub fn hello(&self) -> &HelloInfo {
        &self.hello
    }

    /// The child's process id.
    pub fn pid(&self) -> u32 {
        self.child.id()
    }

    /// How the bridge was started.
    pub fn spawn_settings(&self) -> &BridgeSpawn {
        &self.spawn
    }

    /// The last lines (at most 40) the bridge wrote to stderr.
    pub fn stderr_tail(&self) -> String {
        match self.stderr.lock() {
            Ok(t) => t.iter().cloned().collect::<Vec<_>>().join("\n"),
            Err(_) => String::new(),
        }
    }

    /// The child's exit status if it has exited (`None` while it runs or when it cannot be
    /// queried).
    pub fn try_exit_status(&mut self) -> Option<ExitStatus> {
        self.child.try_wait().ok().flatten()
    }

    /// Asks the bridge to stop (a `shutdown` request), drops the client and waits for the exit;
    /// falls back to SIGTERM/SIGKILL. Returns the exit status.
    ///
    /// # Errors
    /// [`BridgeError::Spawn`] only when waiting on the child fails.
    pub fn stop(mut self) -> Result<ExitStatus, BridgeError> {
        if let Some(mut c) = self.client.take() {
            let asked: Result<serde_json::Value, _> =
                c.request(crate::protocol::Kind::Shutdown, &serde_json::json!({}));
            if let Err(e) = asked {
                tracing::debug!(error = %e, "shutdown request failed; terminating");
            }
        }
        self.wait_or_kill()
    }

    fn wait_or_kill(&mut self) -> Result<ExitStatus, BridgeError> {
        let deadline = Instant::now() + self.spawn.stop_grace;
        loop {
            match self.child.try_wait() {
                Ok(Some(s)) => {
                    self.cleanup_after(s);
                    return Ok(s);
                }
                Ok(None) if Instant::now() < deadline => {
                    std::thread::sleep(Duration::from_millis(10));
                }
                Ok(None) => return Ok(self.terminate()),
                Err(source) => {
                    return Err(BridgeError::Spawn {
                        python: self.spawn.python.clone(),
                        source,
                    });
                }
            }
        }
    }

    /// SIGTERM, up to the grace period, SIGKILL; reaps the child, cleans a killed bridge's
    /// iceoryx2 files up and returns the exit status (a default status when it cannot be had).
    fn terminate(&mut self) -> ExitStatus {
        self.client = None; // our ports go before the bridge's
        if let Ok(Some(s)) = self.child.try_wait() {
            self.cleanup_after(s);
            return s;
        }
        match i32::try_from(self.child.id()) {
            // SAFETY: kill(2) with a pid of our own unreaped child and a valid signal number.
            Ok(pid) => unsafe {
                libc::kill(pid, libc::SIGTERM);
            },
            Err(_) => tracing::warn!(pid = self.child.id(), "pid does not fit i32"),
        }
        let deadline = Instant::now() + self.spawn.stop_grace;
        while Instant::now() < deadline {
            if let Ok(Some(s)) = self.child.try_wait() {
                self.cleanup_after(s);
                return s;
            }
            std::thread::sleep(Duration::from_millis(10));
        }
        tracing::warn!(
            pid = self.child.id(),
            grace_s = self.spawn.stop_grace.as_secs_f64(),
            "the bridge ignored SIGTERM; killing it"
        );
        if let Err(e) = self.child.kill() {
            tracing::warn!(error = %e, "SIGKILL failed");
        }
        let status = self.child.wait().unwrap_or_default();
        self.cleanup_after(status);
        status
    }

    /// Removes a dead bridge's iceoryx2 files unless it exited cleanly (which removes them).
    fn cleanup_after(&self, status: ExitStatus) {
        if status.success() {
            return;
        }
        if let Err(e) = cleanup_dead_nodes(&self.spawn.options) {
            tracing::warn!(error = %e, "could not clean the dead bridge's files up");
        }
    }
}

impl Drop for BridgeProcess {
    fn drop(&mut self) {
        let status = self.terminate();
        if let Some(t) = self.stderr_thread.take() {
            let _ = t.join();
        }
        if !status.success() {
            tracing::debug!(
                prefix = %self.spawn.service_prefix,
                %status,
                "habitat bridge stopped"
            );
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn spawn_settings_follow_the_config() {
        let mut cfg = HabitatConfig {
            python: "/opt/hab/bin/python".to_owned(),
            request_timeout_s: 7.5,
            ..HabitatConfig::default()
        };
        let s = BridgeSpawn::from_config(&cfg, "scope/run/b0");
        assert_eq!(s.python, "/opt/hab/bin/python");
        assert_eq!(s.options.request_timeout, Duration::from_millis(7500));
        let pid = std::process::id().to_string();
        assert_eq!(
            s.args(),
            [
                "-m",
                "scope_habitat",
                "serve",
                "--service",
                "scope/run/b0",
                "--parent-pid",
                pid.as_str()
            ]
        );
        cfg.start_timeout_s = f32::NAN;
        let s = BridgeSpawn::from_config(&cfg, "p");
        assert_eq!(s.options.connect_timeout, Duration::from_secs(60));
        let mut s = s;
        s.options.iceoryx2_prefix = Some("scoped_1_0".to_owned());
        s.options.iceoryx2_root = Some(PathBuf::from("/tmp/iox"));
        let args = s.args();
        assert!(
            args.windows(2)
                .any(|w| w == ["--iceoryx2-prefix", "scoped_1_0"])
        );
        assert!(
            args.windows(2)
                .any(|w| w == ["--iceoryx2-root", "/tmp/iox/"])
        );
    }
}
