//! The harness of the daemon tests (`tests/serve.rs`, `tests/serve_fuzz/`, `tests/soak.rs`, and
//! parts of `tests/dashboard/` and `tests/report_pages.rs`):
//! a `scope serve` child process on a free loopback port ([`Daemon`]), plain HTTP/1.1 over a
//! fresh TCP connection per request ([`http`], [`json`]), the API calls the tests repeat
//! ([`submit`], [`run_of`], [`status_of`], [`recorded`]), an SSE reader ([`sse`]), a Prometheus
//! text parser ([`prometheus`], [`metric_sum`]) and the daemon's shared-memory files
//! ([`shm_files`]), the process's resident memory ([`rss_kb`]), a seeded generator ([`Rng`]);
//! `--set` pairs ([`sets`]), a child process killed on drop ([`Proc`]), and
//! [`catcher::Catcher`], a loopback HTTP server that records what it is sent.
//! Each test binary includes it with `mod support;`.
// Not every test binary uses every helper; each binary compiles this module on its own.
#![allow(dead_code)]
#![allow(clippy::expect_used, clippy::unwrap_used)] // the harness fails loudly on a broken setup

pub mod catcher;
pub mod chromium;
pub mod cluster;

use serde_json::Value;
use std::io::{BufRead, BufReader, Read, Write};
use std::net::TcpStream;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// The `scope` binary under test.
pub const BIN: &str = env!("CARGO_BIN_EXE_scope");
/// The daemon's shipped configuration (`config/daemon.toml`).
pub const DAEMON_TOML: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/config/daemon.toml");

/// `--set` pairs for every `key=value` in `kv`.
pub fn sets(kv: &[&str]) -> Vec<String> {
    kv.iter()
        .flat_map(|s| ["--set".to_owned(), (*s).to_owned()])
        .collect()
}

/// A loopback port that was free a moment ago.
pub fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

/// A child process killed (and reaped) on drop.
pub struct Proc(pub Child);

impl Drop for Proc {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// Small, quick runs: 96² views, 10 steps per subtask.
pub fn small(time_scale: f64) -> Vec<String> {
    [
        "agent.image_width=96".to_owned(),
        "agent.image_height=96".to_owned(),
        "map.frontier.snapshot_size_px=96".to_owned(),
        format!("vlm.surrogate.time_scale={time_scale}"),
        "runtime.step_budget_min=10".to_owned(),
        "runtime.step_budget_area_factor=0.0".to_owned(),
        "runtime.parallel_episodes=2".to_owned(),
    ]
    .into_iter()
    .flat_map(|s| ["--set".to_owned(), s])
    .collect()
}

/// A running `scope serve` (killed when dropped).
pub struct Daemon {
    /// The `scope serve` process.
    pub child: Child,
    /// The address it listens on (`127.0.0.1:PORT`).
    pub addr: String,
    /// Its stderr log file.
    pub stderr: PathBuf,
}

impl Daemon {
    /// Starts `scope --config config/daemon.toml serve --db DIR/daemon.db ARGS` (on
    /// `127.0.0.1:0` unless `args` has `--bind`) with `RUST_LOG=info` and `env`, stderr to
    /// `DIR/daemon-<ms>.log`, and returns once it printed the address it listens on.
    pub fn start(dir: &Path, args: &[String], env: &[(&str, &str)]) -> Daemon {
        let stderr = dir.join(format!("daemon-{}.log", now_ms()));
        let mut cmd = Command::new(BIN);
        cmd.args(["--config", DAEMON_TOML, "serve", "--db"])
            .arg(dir.join("daemon.db"))
            .args(args)
            .env("RUST_LOG", "info")
            .stdout(Stdio::piped())
            .stderr(std::fs::File::create(&stderr).unwrap());
        if !args.iter().any(|a| a == "--bind") {
            cmd.args(["--bind", "127.0.0.1:0"]);
        }
        for (k, v) in env {
            cmd.env(k, v);
        }
        let mut child = cmd.spawn().unwrap();
        let out = child.stdout.take().unwrap();
        let mut lines = BufReader::new(out).lines();
        let addr = loop {
            let Some(Ok(line)) = lines.next() else {
                let _ = child.kill();
                panic!(
                    "daemon exited before listening: {}",
                    std::fs::read_to_string(&stderr).unwrap_or_default()
                );
            };
            if let Some(rest) = line.split("http://").nth(1) {
                break rest.split('/').next().unwrap().to_owned();
            }
        };
        std::thread::spawn(move || for _ in lines {});
        Daemon {
            child,
            addr,
            stderr,
        }
    }

    /// Its process id.
    pub fn pid(&self) -> i32 {
        self.child.id() as i32
    }

    /// Sends it a signal with `kill SIG PID` (`sig` like `-KILL`, `-TERM`).
    pub fn signal(&self, sig: &str) {
        let ok = Command::new("kill")
            .args([sig, &self.pid().to_string()])
            .status()
            .unwrap();
        assert!(ok.success());
    }

    /// Waits up to `limit` for it to exit (panics past it).
    pub fn wait(&mut self, limit: Duration) -> std::process::ExitStatus {
        let t = Instant::now();
        loop {
            if let Some(s) = self.child.try_wait().unwrap() {
                return s;
            }
            assert!(t.elapsed() < limit, "daemon did not exit within {limit:?}");
            std::thread::sleep(Duration::from_millis(100));
        }
    }
}

impl Drop for Daemon {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// Milliseconds since the Unix epoch.
pub fn now_ms() -> u128 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .unwrap()
        .as_millis()
}

/// One HTTP/1.1 request over a fresh connection; returns the status and the (de-chunked) body.
pub fn http(
    addr: &str,
    method: &str,
    path: &str,
    body: Option<&str>,
    headers: &[(&str, &str)],
) -> (u16, Vec<u8>) {
    let mut s = TcpStream::connect(addr).unwrap();
    s.set_read_timeout(Some(Duration::from_secs(60))).unwrap();
    let mut req = format!("{method} {path} HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\n");
    for (k, v) in headers {
        req.push_str(&format!("{k}: {v}\r\n"));
    }
    if let Some(b) = body {
        req.push_str(&format!(
            "Content-Type: application/json\r\nContent-Length: {}\r\n",
            b.len()
        ));
    }
    req.push_str("\r\n");
    s.write_all(req.as_bytes()).unwrap();
    if let Some(b) = body {
        s.write_all(b.as_bytes()).unwrap();
    }
    let mut raw = Vec::new();
    let _ = s.read_to_end(&mut raw);
    let split = raw
        .windows(4)
        .position(|w| w == b"\r\n\r\n")
        .expect("an HTTP response");
    let head = String::from_utf8_lossy(&raw[..split]).to_lowercase();
    let status: u16 = head.split_whitespace().nth(1).unwrap().parse().unwrap();
    let mut rest = raw[split + 4..].to_vec();
    if head.contains("transfer-encoding: chunked") {
        let mut out = Vec::new();
        let mut i = 0;
        while let Some(eol) = rest[i..].windows(2).position(|w| w == b"\r\n") {
            let size = usize::from_str_radix(String::from_utf8_lossy(&rest[i..i + eol]).trim(), 16)
                .unwrap_or(0);
            if size == 0 {
                break;
            }
            let start = i + eol + 2;
            out.extend_from_slice(&rest[start..start + size]);
            i = start + size + 2;
        }
        rest = out;
    }
    (status, rest)
}

/// [`http`] with the body read as JSON (a JSON string of the text when it is not JSON).
pub fn json(addr: &str, method: &str, path: &str, body: Option<&str>) -> (u16, Value) {
    let (status, b) = http(addr, method, path, body, &[]);
    let v = serde_json::from_slice(&b)
        .unwrap_or_else(|_| Value::String(String::from_utf8_lossy(&b).into_owned()));
    (status, v)
}

/// `POST /api/runs` with `body`; asserts 201 and returns the run ids.
pub fn submit(addr: &str, body: &str) -> Vec<String> {
    let (status, v) = json(addr, "POST", "/api/runs", Some(body));
    assert_eq!(status, 201, "{v}");
    v["runs"]
        .as_array()
        .unwrap()
        .iter()
        .map(|r| r.as_str().unwrap().to_owned())
        .collect()
}

/// `GET /api/runs/ID`; asserts 200.
pub fn run_of(addr: &str, id: &str) -> Value {
    let (status, v) = json(addr, "GET", &format!("/api/runs/{id}"), None);
    assert_eq!(status, 200, "{v}");
    v
}

/// Polls `f` every 150 ms until it holds; panics naming `what` after `limit`.
pub fn wait_for(limit: Duration, what: &str, mut f: impl FnMut() -> bool) {
    let t = Instant::now();
    while !f() {
        assert!(t.elapsed() < limit, "timed out waiting for {what}");
        std::thread::sleep(Duration::from_millis(150));
    }
}

/// A run's status (`queued`, `running`, `finished`, ...).
pub fn status_of(addr: &str, id: &str) -> String {
    run_of(addr, id)["run"]["status"]
        .as_str()
        .unwrap()
        .to_owned()
}

/// Episode indices recorded for a run, as the API lists them.
pub fn recorded(addr: &str, id: &str) -> Vec<u64> {
    let (status, v) = json(addr, "GET", &format!("/api/runs/{id}/episodes"), None);
    assert_eq!(status, 200, "{v}");
    let mut ix: Vec<u64> = v
        .as_array()
        .unwrap()
        .iter()
        .map(|e| e["index"].as_u64().unwrap())
        .collect();
    ix.sort_unstable();
    ix
}

/// A reader of the SSE stream collecting `event:` names and `data:` payloads.
pub fn sse(addr: &str, query: &str) -> Arc<Mutex<Vec<(String, Value)>>> {
    let got = Arc::new(Mutex::new(Vec::new()));
    let mut s = TcpStream::connect(addr).unwrap();
    write!(
        s,
        "GET /api/events{query} HTTP/1.1\r\nHost: {addr}\r\nAccept: text/event-stream\r\n\r\n"
    )
    .unwrap();
    let g = got.clone();
    std::thread::spawn(move || {
        let mut name = String::new();
        for line in BufReader::new(s).lines() {
            let Ok(line) = line else { break };
            if let Some(n) = line.strip_prefix("event: ") {
                name = n.to_owned();
            } else if let Some(d) = line.strip_prefix("data: ") {
                let v: Value = serde_json::from_str(d).unwrap_or(Value::Null);
                g.lock().unwrap().push((name.clone(), v));
            }
        }
    });
    got
}

/// `name value` lines of Prometheus text, checked for the format.
pub fn prometheus(text: &str) -> Vec<(String, f64)> {
    let mut out = Vec::new();
    for line in text.lines() {
        if line.is_empty() || line.starts_with('#') {
            if let Some(rest) = line.strip_prefix("# TYPE ") {
                let kind = rest.split_whitespace().nth(1).unwrap();
                assert!(
                    ["counter", "gauge", "histogram", "summary", "untyped"].contains(&kind),
                    "{line}"
                );
            }
            continue;
        }
        let (series, value) = line
            .rsplit_once(' ')
            .unwrap_or_else(|| panic!("bad line {line}"));
        let name = series.split('{').next().unwrap();
        assert!(
            !name.is_empty()
                && name
                    .chars()
                    .all(|c| c.is_ascii_alphanumeric() || c == '_' || c == ':'),
            "bad metric name in {line}"
        );
        if series.contains('{') {
            assert!(series.ends_with('}'), "bad labels in {line}");
        }
        let v: f64 = match value {
            "+Inf" => f64::INFINITY,
            "-Inf" => f64::NEG_INFINITY,
            v => v.parse().unwrap_or_else(|_| panic!("bad value in {line}")),
        };
        out.push((series.to_owned(), v));
    }
    out
}

/// The sum of every series of metric `name` (any labels).
pub fn metric_sum(samples: &[(String, f64)], name: &str) -> f64 {
    samples
        .iter()
        .filter(|(s, _)| s == name || s.starts_with(&format!("{name}{{")))
        .map(|(_, v)| v)
        .sum()
}

/// The daemon's files in /dev/shm and iceoryx2's root path, searched recursively (its iceoryx2
/// prefix is `scoped_<pid>_`).
pub fn shm_files(pid: i32) -> Vec<String> {
    scope_runtime::transport::leftover_files(&format!("scoped_{pid}_"))
        .into_iter()
        .map(|p| p.display().to_string())
        .collect()
}

/// A small xorshift64* generator: deterministic per seed, no dependency.
pub struct Rng(u64);

impl Rng {
    /// A generator for `seed` (any value, 0 included).
    pub fn new(seed: u64) -> Self {
        Self(seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1)
    }
    /// The next 64 random bits.
    pub fn next(&mut self) -> u64 {
        let mut x = self.0;
        x ^= x >> 12;
        x ^= x << 25;
        x ^= x >> 27;
        self.0 = x;
        x.wrapping_mul(0x2545_F491_4F6C_DD1D)
    }
    /// Uniform in `0..n` (`n > 0`).
    pub fn below(&mut self, n: usize) -> usize {
        (self.next() % n as u64) as usize
    }
    /// One of `xs`.
    pub fn pick<'a, T: ?Sized>(&mut self, xs: &[&'a T]) -> &'a T {
        xs[self.below(xs.len())]
    }
    /// True with probability `p`.
    pub fn chance(&mut self, p: f64) -> bool {
        (self.next() >> 11) as f64 / (1u64 << 53) as f64 <= p
    }
    /// `n` random bytes.
    pub fn bytes(&mut self, n: usize) -> Vec<u8> {
        (0..n).map(|_| self.next() as u8).collect()
    }
    /// A string of `n` characters from a mix of ASCII, punctuation and multi-byte unicode.
    pub fn text(&mut self, n: usize) -> String {
        const CH: &str =
            "aZ0_-./\\ %\"'{}[]:,=\u{e9}\u{416}\u{4e2d}\u{1f600}\u{202e}\u{feff}\u{0}\u{7f}\n\t";
        let ch: Vec<char> = CH.chars().collect();
        (0..n).map(|_| ch[self.below(ch.len())]).collect()
    }
}

/// The resident set size of process `pid` (kB, `VmRSS` of `/proc/PID/status`).
pub fn rss_kb(pid: i32) -> u64 {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).unwrap();
    status
        .lines()
        .find_map(|l| l.strip_prefix("VmRSS:"))
        .and_then(|v| v.split_whitespace().next())
        .and_then(|v| v.parse().ok())
        .unwrap_or_else(|| panic!("no VmRSS for {pid}"))
}
