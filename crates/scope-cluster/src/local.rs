//! A `nats-server` with JetStream on a loopback port and a store directory of its own, started
//! as a child process and stopped when dropped: what `scope bench cluster` and the cluster's
//! tests run against. The binary is `$SCOPE_NATS_SERVER` or `nats-server` on `PATH` (Debian's
//! package `nats-server`, 2.9.10, which `.ci/run` installs).

use std::io::{BufRead as _, BufReader};
use std::net::{SocketAddr, TcpListener, TcpStream};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

/// Errors starting the server.
#[derive(Debug, thiserror::Error)]
pub enum LocalServerError {
    /// The binary cannot be started.
    #[error(
        "cannot start `{binary}`: {message} (install Debian's package nats-server, or set \
         SCOPE_NATS_SERVER to the binary)"
    )]
    Spawn {
        /// The binary tried.
        binary: String,
        /// Why.
        message: String,
    },
    /// It started but never accepted connections.
    #[error("nats-server on {addr} did not become ready in {waited_s:.0} s: {log}")]
    NotReady {
        /// Where it should listen.
        addr: SocketAddr,
        /// How long we waited.
        waited_s: f64,
        /// The end of its log.
        log: String,
    },
    /// No free port or no store directory.
    #[error("cannot prepare nats-server: {0}")]
    Io(#[from] std::io::Error),
}

/// A running local server.
#[derive(Debug)]
pub struct LocalServer {
    child: Option<Child>,
    addr: SocketAddr,
    store: PathBuf,
    log: PathBuf,
    token: Option<String>,
}

impl LocalServer {
    /// Starts a server with JetStream, its store below `dir`, on a free loopback port, requiring
    /// `token` from clients when given.
    ///
    /// # Errors
    /// [`LocalServerError`].
    pub fn start(dir: &Path, token: Option<&str>) -> Result<Self, LocalServerError> {
        let port = TcpListener::bind("127.0.0.1:0")?.local_addr()?.port();
        Self::start_on(dir, port, token)
    }

    /// As [`LocalServer::start`] on a given port (a restarted server keeps its address).
    ///
    /// # Errors
    /// [`LocalServerError`].
    pub fn start_on(dir: &Path, port: u16, token: Option<&str>) -> Result<Self, LocalServerError> {
        let store = dir.join("jetstream");
        std::fs::create_dir_all(&store)?;
        let log = dir.join(format!("nats-server-{port}.log"));
        let binary = std::env::var("SCOPE_NATS_SERVER").unwrap_or_else(|_| "nats-server".into());
        let mut cmd = Command::new(&binary);
        cmd.args(["-js", "-a", "127.0.0.1", "-p", &port.to_string(), "-sd"])
            .arg(&store)
            .arg("-l")
            .arg(&log)
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(Stdio::null());
        if let Some(t) = token {
            cmd.args(["--auth", t]);
        }
        let child = cmd.spawn().map_err(|e| LocalServerError::Spawn {
            binary: binary.clone(),
            message: e.to_string(),
        })?;
        let addr = SocketAddr::from(([127, 0, 0, 1], port));
        let mut server = Self {
            child: Some(child),
            addr,
            store,
            log,
            token: token.map(str::to_owned),
        };
        server.wait_ready(Duration::from_secs(20))?;
        Ok(server)
    }

    fn wait_ready(&mut self, limit: Duration) -> Result<(), LocalServerError> {
        let t0 = Instant::now();
        while t0.elapsed() < limit {
            if let Some(c) = self.child.as_mut()
                && let Ok(Some(status)) = c.try_wait()
            {
                return Err(LocalServerError::NotReady {
                    addr: self.addr,
                    waited_s: t0.elapsed().as_secs_f64(),
                    log: format!("it exited ({status}); {}", self.log_tail()),
                });
            }
            if let Ok(s) = TcpStream::connect_timeout(&self.addr, Duration::from_millis(200)) {
                // The server greets with INFO once it serves clients.
                let _ = s.set_read_timeout(Some(Duration::from_millis(500)));
                let mut line = String::new();
                if BufReader::new(s).read_line(&mut line).is_ok() && line.starts_with("INFO") {
                    return Ok(());
                }
            }
            std::thread::sleep(Duration::from_millis(50));
        }
        Err(LocalServerError::NotReady {
            addr: self.addr,
            waited_s: t0.elapsed().as_secs_f64(),
            log: self.log_tail(),
        })
    }

    fn log_tail(&self) -> String {
        let text = std::fs::read_to_string(&self.log).unwrap_or_default();
        let lines: Vec<&str> = text.lines().collect();
        lines[lines.len().saturating_sub(5)..].join(" | ")
    }

    /// The client URL (`nats://127.0.0.1:PORT`).
    pub fn url(&self) -> String {
        format!("nats://{}", self.addr)
    }

    /// The port.
    pub fn port(&self) -> u16 {
        self.addr.port()
    }

    /// The JetStream store directory.
    pub fn store(&self) -> &Path {
        &self.store
    }

    /// The token clients must present, if any.
    pub fn token(&self) -> Option<&str> {
        self.token.as_deref()
    }

    /// Stops the server (SIGKILL, then waits for it).
    pub fn stop(&mut self) {
        if let Some(mut c) = self.child.take() {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

impl Drop for LocalServer {
    fn drop(&mut self) {
        self.stop();
    }
}
