//! The cluster on loopback for `scope bench cluster`: a `nats-server` with JetStream
//! ([`LocalServer`]), `scope serve --cluster` and N `scope worker` processes started from this
//! binary ([`LocalCluster::start`]), a small blocking HTTP/1.1 client for the daemon's API
//! ([`http`]), and the cluster run itself ([`cluster_run`]: submit, poll until finished, read
//! the episodes and the timing events from the children's logs). Every process is a [`Proc`],
//! killed and reaped on drop, so an error anywhere leaves nothing running; the scratch
//! directory (logs, store, JetStream files) goes with the [`LocalCluster`].

use super::timing::{
    CommitTiming, WorkerTiming, commit_timing, grant_time, strip_ansi, worker_timing,
};
use anyhow::{Context as _, anyhow, bail};
use scope_cluster::local::LocalServer;
use scope_core::ScopeConfig;
use scope_runtime::record::EpisodeRecord;
use serde_json::Value;
use std::collections::HashMap;
use std::io::{BufRead as _, BufReader, Read as _, Write as _};
use std::net::TcpStream;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant, SystemTime};

/// What the children log: our cluster crate's timing events, warnings and errors elsewhere.
const CHILD_LOG: &str = "warn,scope_cluster=debug";

/// A child process of the bench, killed (SIGKILL) and reaped on drop; a worker's leftover
/// shared-memory files (prefix `scopew_<pid>_`) are removed after it.
struct Proc {
    /// Its worker id (`bench-w1`), or `coordinator`.
    id: String,
    name: String,
    child: Child,
    log: PathBuf,
    shm_prefix: Option<String>,
}

impl Proc {
    /// Seconds of CPU the process has used so far (user + system, `/proc/PID/stat`).
    fn cpu_s(&self) -> Option<f64> {
        proc_cpu_s(self.child.id())
    }

    /// Fails naming the process and its log's last lines when it has exited.
    fn check_alive(&mut self) -> anyhow::Result<()> {
        if let Ok(Some(status)) = self.child.try_wait() {
            bail!(
                "{} exited ({status}); the end of its log {}:\n{}",
                self.name,
                self.log.display(),
                log_tail(&self.log, 15)
            );
        }
        Ok(())
    }
}

impl Drop for Proc {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
        if let Some(p) = &self.shm_prefix
            && let Err(e) = scope_runtime::transport::remove_leftovers(p)
        {
            tracing::warn!(prefix = %p, error = %e, "cannot remove a worker's shared-memory files");
        }
    }
}

/// The cluster's directory (logs, the coordinator's store, the server's JetStream files),
/// removed on drop unless it is to be kept.
struct Scratch {
    path: PathBuf,
    keep: bool,
}

impl Drop for Scratch {
    fn drop(&mut self) {
        if !self.keep {
            let _ = std::fs::remove_dir_all(&self.path);
        }
    }
}

/// The cluster on loopback. Fields drop in order: workers, coordinator, server, directory.
pub(super) struct LocalCluster {
    workers: Vec<Proc>,
    coordinator: Proc,
    /// The coordinator's HTTP address (`127.0.0.1:PORT`).
    addr: String,
    /// Held for its drop (it stops the server).
    _server: LocalServer,
    /// Held for its drop (it removes the logs, the store and the server's JetStream files
    /// unless they are kept).
    _dir: Scratch,
}

/// CPU seconds of process `pid` (user + system) from `/proc/PID/stat`.
fn proc_cpu_s(pid: u32) -> Option<f64> {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    let f: Vec<&str> = stat.rsplit_once(')')?.1.split_whitespace().collect();
    let utime: f64 = f.get(11)?.parse().ok()?;
    let stime: f64 = f.get(12)?.parse().ok()?;
    Some((utime + stime) / 100.0)
}

/// CPU seconds of this process's children called `comm` (the nats-server), from `/proc`.
fn children_cpu_s(comm: &str) -> f64 {
    let me = std::process::id().to_string();
    let Ok(dir) = std::fs::read_dir("/proc") else {
        return 0.0;
    };
    dir.filter_map(Result::ok)
        .filter_map(|e| e.file_name().to_str()?.parse::<u32>().ok())
        .filter_map(|pid| {
            let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
            let (head, rest) = stat.rsplit_once(')')?;
            let ppid = rest.split_whitespace().nth(1)?;
            (head.ends_with(&format!("({comm}")) && ppid == me).then(|| proc_cpu_s(pid))?
        })
        .sum()
}

/// The last `n` lines of a log file.
fn log_tail(path: &Path, n: usize) -> String {
    let text = std::fs::read_to_string(path).unwrap_or_default();
    let lines: Vec<String> = text.lines().map(strip_ansi).collect();
    lines[lines.len().saturating_sub(n)..].join("\n")
}

/// `scope [--config FILE] [--set KV]... ARGS` with stderr to `log`.
fn scope_command(
    exe: &Path,
    file: Option<&Path>,
    sets: &[String],
    cfg: &ScopeConfig,
    log: &Path,
) -> anyhow::Result<Command> {
    let mut cmd = Command::new(exe);
    if let Some(f) = file {
        cmd.arg("--config").arg(f);
    }
    for s in sets {
        cmd.args(["--set", s]);
    }
    let stderr = std::fs::File::create(log)
        .with_context(|| format!("cannot create the log file {}", log.display()))?;
    // The daemon binds loopback and the local server takes no token: none is needed, and one
    // in the environment would make the daemon ask for it.
    cmd.env("RUST_LOG", CHILD_LOG)
        .env("NO_COLOR", "1")
        .env_remove(&cfg.daemon.token_env)
        .env_remove(&cfg.cluster.token_env)
        .stdin(Stdio::null())
        .stderr(stderr);
    Ok(cmd)
}

impl LocalCluster {
    /// Starts the server, the coordinator and one worker per entry of `parallel`, and returns
    /// once the coordinator listens and every worker has started pulling. Their files go to
    /// `keep` (kept at the end) or to a temporary directory (removed).
    pub(super) fn start(
        file: Option<&Path>,
        sets: &[String],
        cfg: &ScopeConfig,
        parallel: &[u32],
        keep: Option<&Path>,
    ) -> anyhow::Result<Self> {
        let exe = std::env::current_exe().context("cannot find this binary")?;
        let stamp = SystemTime::now()
            .duration_since(SystemTime::UNIX_EPOCH)
            .map_or(0, |d| d.as_millis());
        let dir = match keep {
            Some(d) => d.to_owned(),
            None => std::env::temp_dir().join(format!(
                "scope-bench-cluster-{}-{stamp}",
                std::process::id()
            )),
        };
        std::fs::create_dir_all(&dir)
            .with_context(|| format!("cannot create {}", dir.display()))?;
        let mut dir = Scratch {
            path: dir,
            keep: keep.is_some(),
        };
        match Self::start_in(&exe, &dir.path, file, sets, cfg, parallel) {
            Ok((server, coordinator, addr, workers)) => Ok(Self {
                workers,
                coordinator,
                addr,
                _server: server,
                _dir: dir,
            }),
            Err(e) => {
                // The processes are gone; their logs stay for a look.
                dir.keep = true;
                Err(e.context(format!(
                    "the cluster's logs are kept in {}",
                    dir.path.display()
                )))
            }
        }
    }

    /// [`LocalCluster::start`] in `dir`: the server, the coordinator, its address, the workers.
    fn start_in(
        exe: &Path,
        dir: &Path,
        file: Option<&Path>,
        sets: &[String],
        cfg: &ScopeConfig,
        parallel: &[u32],
    ) -> anyhow::Result<(LocalServer, Proc, String, Vec<Proc>)> {
        let server = LocalServer::start(&dir.join("nats"), None)
            .context("cannot start the local nats-server")?;
        let url = server.url();

        let log = dir.join("coordinator.log");
        let mut cmd = scope_command(exe, file, sets, cfg, &log)?;
        cmd.arg("serve")
            .args(["--cluster", &url, "--bind", "127.0.0.1:0", "--db"])
            .arg(dir.join("coordinator.db"))
            .stdout(Stdio::piped());
        let mut child = cmd
            .spawn()
            .context("cannot start `scope serve --cluster`")?;
        let stdout = child.stdout.take();
        let mut coordinator = Proc {
            id: "coordinator".into(),
            name: "the coordinator (scope serve --cluster)".into(),
            child,
            log,
            shm_prefix: None,
        };
        let (tx, rx) = std::sync::mpsc::channel::<String>();
        if let Some(out) = stdout {
            std::thread::spawn(move || {
                for line in BufReader::new(out).lines().map_while(Result::ok) {
                    let _ = tx.send(line);
                }
            });
        }
        let t0 = Instant::now();
        let addr = loop {
            match rx.recv_timeout(Duration::from_millis(200)) {
                Ok(line) => {
                    if let Some(rest) = line.split("http://").nth(1)
                        && let Some(a) = rest.split('/').next()
                    {
                        break a.to_owned();
                    }
                }
                Err(std::sync::mpsc::RecvTimeoutError::Timeout) => {}
                Err(std::sync::mpsc::RecvTimeoutError::Disconnected) => {
                    coordinator.check_alive()?;
                    std::thread::sleep(Duration::from_millis(100));
                }
            }
            coordinator.check_alive()?;
            if t0.elapsed() > Duration::from_secs(60) {
                bail!(
                    "the coordinator did not listen within 60 s; its log {}:\n{}",
                    coordinator.log.display(),
                    log_tail(&coordinator.log, 15)
                );
            }
        };

        let mut workers = Vec::with_capacity(parallel.len());
        for (i, k) in parallel.iter().enumerate() {
            let id = format!("bench-w{}", i + 1);
            let log = dir.join(format!("worker-{}.log", i + 1));
            let mut cmd = scope_command(exe, file, sets, cfg, &log)?;
            cmd.args(["worker", "--nats", &url, "--parallel", &k.to_string()])
                .args(["--id", &id])
                .stdout(Stdio::null());
            let child = cmd
                .spawn()
                .with_context(|| format!("cannot start worker {id}"))?;
            let pid = child.id();
            workers.push(Proc {
                name: format!("worker {id}"),
                id,
                child,
                log,
                shm_prefix: Some(format!("scopew_{pid}_")),
            });
        }
        let t0 = Instant::now();
        for w in &mut workers {
            loop {
                w.check_alive()?;
                let text = std::fs::read_to_string(&w.log).unwrap_or_default();
                if text.contains("worker started") {
                    break;
                }
                if t0.elapsed() > Duration::from_secs(60) {
                    bail!(
                        "{} did not start within 60 s; its log {}:\n{}",
                        w.name,
                        w.log.display(),
                        log_tail(&w.log, 15)
                    );
                }
                std::thread::sleep(Duration::from_millis(50));
            }
        }
        Ok((server, coordinator, addr, workers))
    }

    /// Keeps the cluster's files when it is dropped (after a failed run); returns where.
    pub(super) fn keep_files(&mut self) -> PathBuf {
        self._dir.keep = true;
        self._dir.path.clone()
    }

    /// Every process's log tail, for an error message.
    fn logs(&self) -> String {
        std::iter::once(&self.coordinator)
            .chain(&self.workers)
            .map(|p| {
                format!(
                    "--- {} ({}):\n{}",
                    p.name,
                    p.log.display(),
                    log_tail(&p.log, 8)
                )
            })
            .collect::<Vec<_>>()
            .join("\n")
    }
}

/// One HTTP/1.1 request over a fresh connection; the status and the (de-chunked) body.
fn http(
    addr: &str,
    method: &str,
    path: &str,
    body: Option<&str>,
) -> anyhow::Result<(u16, Vec<u8>)> {
    let sock: std::net::SocketAddr = addr.parse().with_context(|| format!("address {addr}"))?;
    let mut s = TcpStream::connect_timeout(&sock, Duration::from_secs(5))
        .with_context(|| format!("cannot connect to http://{addr}"))?;
    s.set_read_timeout(Some(Duration::from_secs(60)))?;
    let mut req = format!("{method} {path} HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\n");
    if let Some(b) = body {
        req.push_str(&format!(
            "Content-Type: application/json\r\nContent-Length: {}\r\n",
            b.len()
        ));
    }
    req.push_str("\r\n");
    req.push_str(body.unwrap_or(""));
    s.write_all(req.as_bytes())
        .with_context(|| format!("{method} http://{addr}{path}"))?;
    let mut raw = Vec::new();
    s.read_to_end(&mut raw)
        .with_context(|| format!("{method} http://{addr}{path}: reading the response"))?;
    let split = raw
        .windows(4)
        .position(|w| w == b"\r\n\r\n")
        .ok_or_else(|| anyhow!("{method} http://{addr}{path}: not an HTTP response"))?;
    let head = String::from_utf8_lossy(&raw[..split]).to_lowercase();
    let status: u16 = head
        .split_whitespace()
        .nth(1)
        .and_then(|c| c.parse().ok())
        .ok_or_else(|| anyhow!("{method} http://{addr}{path}: no status in `{head}`"))?;
    let rest = &raw[split + 4..];
    let body = if head.contains("transfer-encoding: chunked") {
        dechunk(rest)
    } else {
        rest.to_vec()
    };
    Ok((status, body))
}

/// The body of a chunked transfer.
fn dechunk(mut rest: &[u8]) -> Vec<u8> {
    let mut out = Vec::new();
    while let Some(eol) = rest.windows(2).position(|w| w == b"\r\n") {
        let size = std::str::from_utf8(&rest[..eol])
            .ok()
            .and_then(|s| usize::from_str_radix(s.split(';').next().unwrap_or("").trim(), 16).ok())
            .unwrap_or(0);
        let start = eol + 2;
        if size == 0 || start + size > rest.len() {
            break;
        }
        out.extend_from_slice(&rest[start..start + size]);
        rest = &rest[(start + size + 2).min(rest.len())..];
    }
    out
}

/// [`http`] expecting `want` and a JSON body.
fn http_json(
    addr: &str,
    method: &str,
    path: &str,
    body: Option<&str>,
    want: u16,
) -> anyhow::Result<Value> {
    let (status, b) = http(addr, method, path, body)?;
    if status != want {
        bail!(
            "{method} {path}: HTTP {status}: {}",
            String::from_utf8_lossy(&b)
        );
    }
    serde_json::from_slice(&b).with_context(|| format!("{method} {path}: the body is not JSON"))
}

/// What the cluster run gave.
pub(super) struct ClusterRun {
    /// From the submission to the run's `finished` status, as the poll saw it (s).
    pub(super) wall_s: f64,
    /// The run's episodes from the store, by index.
    pub(super) records: Vec<EpisodeRecord>,
    /// The run's configuration hash in the store.
    pub(super) config_hash: String,
    /// The workers' `queue timing` events of the run.
    pub(super) workers: Vec<WorkerTiming>,
    /// The coordinator's `result timing` events of the run.
    pub(super) commits: Vec<CommitTiming>,
    /// From the submission to the first item on the queue (s).
    pub(super) to_first_item_s: Option<f64>,
    /// Each worker's first VLM share grant that lets it call (Unix time, ms), by worker id.
    pub(super) first_grant_unix_ms: HashMap<String, f64>,
    /// CPU of the coordinator, the workers and the nats-server over their lives (s).
    pub(super) cpu_s: f64,
}

/// Submits the run to the cluster, waits for it and reads the timing events.
pub(super) fn cluster_run(
    cluster: &mut LocalCluster,
    body: &str,
    episodes: u32,
) -> anyhow::Result<ClusterRun> {
    let addr = cluster.addr.clone();
    let bar = crate::cmd::episodes::progress(u64::from(episodes));
    bar.set_message("episodes recorded by the coordinator");
    let t_unix = SystemTime::now()
        .duration_since(SystemTime::UNIX_EPOCH)
        .map_or(0.0, |d| d.as_secs_f64() * 1e3);
    let t0 = Instant::now();
    let sub = http_json(&addr, "POST", "/api/runs", Some(body), 201)?;
    let id = sub["runs"][0]
        .as_str()
        .ok_or_else(|| anyhow!("POST /api/runs answered no run id: {sub}"))?
        .to_owned();
    let (wall_s, config_hash) = loop {
        let v = http_json(&addr, "GET", &format!("/api/runs/{id}"), None, 200)?;
        let run = &v["run"];
        bar.set_position(run["episodes_recorded"].as_u64().unwrap_or(0));
        match run["status"].as_str().unwrap_or("") {
            "finished" => {
                break (
                    t0.elapsed().as_secs_f64(),
                    run["config_hash"].as_str().unwrap_or("").to_owned(),
                );
            }
            s @ ("failed" | "cancelled") => bail!(
                "the cluster run {id} {s}: {}\n{}",
                run["failure"].as_str().unwrap_or("no reason given"),
                cluster.logs()
            ),
            _ => {}
        }
        cluster.coordinator.check_alive()?;
        for w in &mut cluster.workers {
            w.check_alive()?;
        }
        if t0.elapsed() > Duration::from_secs(1800) {
            bail!(
                "the cluster run {id} did not finish in 30 min\n{}",
                cluster.logs()
            );
        }
        std::thread::sleep(Duration::from_millis(100));
    };
    bar.finish_and_clear();
    let v = http_json(&addr, "GET", &format!("/api/runs/{id}/episodes"), None, 200)?;
    let mut records: Vec<EpisodeRecord> =
        serde_json::from_value(v).context("the run's episodes cannot be read")?;
    records.sort_by_key(|r| r.index);

    // A worker logs its delivery just after its item's ack, which can come after the
    // coordinator's commit: wait a little for the last ones.
    let read = |p: &Path| std::fs::read_to_string(p).unwrap_or_default();
    let t_logs = Instant::now();
    let workers = loop {
        let w: Vec<WorkerTiming> = cluster
            .workers
            .iter()
            .flat_map(|p| {
                read(&p.log)
                    .lines()
                    .filter_map(|l| worker_timing(l, &id))
                    .collect::<Vec<_>>()
            })
            .collect();
        if w.len() >= episodes as usize || t_logs.elapsed() > Duration::from_secs(5) {
            break w;
        }
        std::thread::sleep(Duration::from_millis(100));
    };
    let commits: Vec<CommitTiming> = read(&cluster.coordinator.log)
        .lines()
        .filter_map(|l| commit_timing(l, &id))
        .collect();
    let first_grant_unix_ms = cluster
        .workers
        .iter()
        .filter_map(|p| {
            let t = read(&p.log).lines().find_map(grant_time)?;
            Some((p.id.clone(), t))
        })
        .collect();
    let to_first_item_s = workers
        .iter()
        .map(|w| w.queued_unix_ms)
        .min_by(f64::total_cmp)
        .map(|q| (q - t_unix) / 1e3);
    let cpu_s = std::iter::once(&cluster.coordinator)
        .chain(&cluster.workers)
        .filter_map(Proc::cpu_s)
        .sum::<f64>()
        + children_cpu_s("nats-server");
    Ok(ClusterRun {
        wall_s,
        records,
        config_hash,
        workers,
        commits,
        to_first_item_s,
        first_grant_unix_ms,
        cpu_s,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn chunked_bodies_are_joined() {
        assert_eq!(
            dechunk(b"4\r\nWiki\r\n5;x=y\r\npedia\r\n0\r\n\r\n"),
            b"Wikipedia"
        );
        assert_eq!(dechunk(b"ff\r\nshort"), b"");
    }
}
