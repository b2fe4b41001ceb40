//! The cluster's test harness: `scope worker` processes with their logs, and waits that show
//! the logs when they time out. The NATS server is `scope_cluster::local::LocalServer`.

use super::{BIN, DAEMON_TOML, Proc};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

/// `scope --config config/daemon.toml worker --nats URL --parallel K --id ID ARGS` with
/// `RUST_LOG=info` (unless `env` sets it) and `env`, stderr to `dir/worker-ID.log`.
pub fn worker(
    dir: &Path,
    url: &str,
    args: &[String],
    id: &str,
    parallel: u32,
    env: &[(&str, &str)],
) -> Proc {
    let child = Command::new(BIN)
        .args(["--config", DAEMON_TOML, "worker", "--nats", url])
        .args(["--parallel", &parallel.to_string(), "--id", id])
        .args(args)
        .env("RUST_LOG", "info")
        .envs(env.iter().copied())
        .stdout(Stdio::null())
        .stderr(std::fs::File::create(dir.join(format!("worker-{id}.log"))).unwrap())
        .spawn()
        .unwrap();
    Proc(child)
}

/// Worker `id`'s log in `dir`, without its colour codes.
pub fn worker_log(dir: &Path, id: &str) -> String {
    let raw = std::fs::read_to_string(dir.join(format!("worker-{id}.log"))).unwrap_or_default();
    let mut out = String::with_capacity(raw.len());
    let mut chars = raw.chars();
    while let Some(c) = chars.next() {
        if c == '\u{1b}' {
            for d in chars.by_ref() {
                if d == 'm' {
                    break;
                }
            }
        } else {
            out.push(c);
        }
    }
    out
}

/// The last lines of every `*.log` in `dir` (the daemon's and the workers', for a failure's
/// message).
pub fn logs(dir: &Path) -> String {
    let mut out = String::new();
    let mut files: Vec<PathBuf> = std::fs::read_dir(dir)
        .unwrap()
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|x| x == "log"))
        .collect();
    files.sort();
    for f in files {
        let text = std::fs::read_to_string(&f).unwrap_or_default();
        let lines: Vec<&str> = text.lines().collect();
        out.push_str(&format!("--- {}\n", f.display()));
        out.push_str(&lines[lines.len().saturating_sub(15)..].join("\n"));
        out.push('\n');
    }
    out
}

/// [`super::wait_for`] that shows the logs of `dir` when it times out.
pub fn wait_logged(dir: &Path, limit: Duration, what: &str, mut f: impl FnMut() -> bool) {
    let t = Instant::now();
    while !f() {
        assert!(
            t.elapsed() < limit,
            "timed out after {limit:?} waiting for {what}\n{}",
            logs(dir)
        );
        std::thread::sleep(Duration::from_millis(100));
    }
}
