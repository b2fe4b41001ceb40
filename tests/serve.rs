//! End-to-end tests of `scope serve` over real HTTP: submit → live events → finished with
//! metrics; cancel and resume; SIGKILL mid-run and restart (every episode exactly once, the store
//! intact); SIGTERM drains; the token policy off loopback; request limits and id checks;
//! `/metrics` as Prometheus text whose counters move; a VLM API key that never reaches logs,
//! traces, the store or responses; and a headless-Chromium look at the live dashboard.
#![allow(clippy::expect_used, clippy::unwrap_used)] // the harness fails loudly on a broken setup

use serde_json::Value;
use std::io::{BufRead, BufReader, Read, Write};
use std::net::TcpStream;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

const BIN: &str = env!("CARGO_BIN_EXE_scope");
const DAEMON_TOML: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/config/daemon.toml");

/// Small, quick runs: 96² views, 10 steps per subtask.
fn small(time_scale: f64) -> Vec<String> {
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

struct Daemon {
    child: Child,
    addr: String,
    stderr: PathBuf,
}

impl Daemon {
    fn start(dir: &Path, args: &[String], env: &[(&str, &str)]) -> Daemon {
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

    fn pid(&self) -> i32 {
        self.child.id() as i32
    }

    fn signal(&self, sig: &str) {
        let ok = Command::new("kill")
            .args([sig, &self.pid().to_string()])
            .status()
            .unwrap();
        assert!(ok.success());
    }

    fn wait(&mut self, limit: Duration) -> std::process::ExitStatus {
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

fn now_ms() -> u128 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .unwrap()
        .as_millis()
}

/// One HTTP/1.1 request over a fresh connection; returns the status and the (de-chunked) body.
fn http(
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

fn json(addr: &str, method: &str, path: &str, body: Option<&str>) -> (u16, Value) {
    let (status, b) = http(addr, method, path, body, &[]);
    let v = serde_json::from_slice(&b)
        .unwrap_or_else(|_| Value::String(String::from_utf8_lossy(&b).into_owned()));
    (status, v)
}

fn submit(addr: &str, body: &str) -> Vec<String> {
    let (status, v) = json(addr, "POST", "/api/runs", Some(body));
    assert_eq!(status, 201, "{v}");
    v["runs"]
        .as_array()
        .unwrap()
        .iter()
        .map(|r| r.as_str().unwrap().to_owned())
        .collect()
}

fn run_of(addr: &str, id: &str) -> Value {
    let (status, v) = json(addr, "GET", &format!("/api/runs/{id}"), None);
    assert_eq!(status, 200, "{v}");
    v
}

fn wait_for(limit: Duration, what: &str, mut f: impl FnMut() -> bool) {
    let t = Instant::now();
    while !f() {
        assert!(t.elapsed() < limit, "timed out waiting for {what}");
        std::thread::sleep(Duration::from_millis(150));
    }
}

fn status_of(addr: &str, id: &str) -> String {
    run_of(addr, id)["run"]["status"]
        .as_str()
        .unwrap()
        .to_owned()
}

/// Episode indices recorded for a run, as the API lists them.
fn recorded(addr: &str, id: &str) -> Vec<u64> {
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
fn sse(addr: &str, query: &str) -> Arc<Mutex<Vec<(String, Value)>>> {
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
fn prometheus(text: &str) -> Vec<(String, f64)> {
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

fn metric_sum(samples: &[(String, f64)], name: &str) -> f64 {
    samples
        .iter()
        .filter(|(s, _)| s == name || s.starts_with(&format!("{name}{{")))
        .map(|(_, v)| v)
        .sum()
}

/// The daemon's files in /dev/shm and iceoryx2's root path, searched recursively (its iceoryx2
/// prefix is `scoped_<pid>_`).
fn shm_files(pid: i32) -> Vec<String> {
    scope_runtime::transport::leftover_files(&format!("scoped_{pid}_"))
        .into_iter()
        .map(|p| p.display().to_string())
        .collect()
}

#[test]
fn submit_streams_events_and_finishes_with_metrics() {
    let dir = tempfile::tempdir().unwrap();
    let d = Daemon::start(dir.path(), &small(0.0005), &[]);
    let (status, v) = json(&d.addr, "GET", "/healthz", None);
    assert_eq!((status, v["ok"].as_bool()), (200, Some(true)));
    let before = {
        let (s, b) = http(&d.addr, "GET", "/metrics", None, &[]);
        assert_eq!(s, 200);
        prometheus(&String::from_utf8(b).unwrap())
    };
    let events = sse(&d.addr, "");
    std::thread::sleep(Duration::from_millis(300));
    let ids = submit(&d.addr, r#"{"variant":"scope","episodes":2,"seed":3}"#);
    assert_eq!(ids.len(), 1);
    let id = &ids[0];
    wait_for(Duration::from_secs(240), "the run to finish", || {
        status_of(&d.addr, id) == "finished"
    });
    let run = run_of(&d.addr, id);
    let m = &run["run"]["metrics"];
    assert!(m["summary"]["overall"]["sr"].is_number(), "{m}");
    assert_eq!(m["summary"]["episodes"].as_u64(), Some(2), "{m}");
    assert_eq!(recorded(&d.addr, id), [0, 1]);
    // The episode's detail: subtasks with trajectories and decisions, and the VLM transcript.
    let (status, ep) = json(&d.addr, "GET", &format!("/api/runs/{id}/episodes/0"), None);
    assert_eq!(status, 200);
    assert_eq!(ep["state"], "recorded");
    let subs = ep["episode"]["subtasks"].as_array().unwrap();
    assert!(!subs.is_empty());
    assert!(!subs[0]["trajectory"].as_array().unwrap().is_empty());
    assert!(!ep["transcript"].as_array().unwrap().is_empty());
    // The event stream saw the run from queue to finish.
    wait_for(Duration::from_secs(10), "the finished event", || {
        events
            .lock()
            .unwrap()
            .iter()
            .any(|(n, v)| n == "run_status" && v["status"] == "finished")
    });
    let names: Vec<String> = events
        .lock()
        .unwrap()
        .iter()
        .map(|(n, _)| n.clone())
        .collect();
    for want in [
        "run_status",
        "episode_started",
        "step",
        "subtask_finished",
        "episode_finished",
    ] {
        assert!(
            names.iter().any(|n| n == want),
            "no {want} event in {names:?}"
        );
    }
    assert_eq!(names.iter().filter(|n| *n == "episode_finished").count(), 2);
    // Prometheus text parses and the counters moved.
    let (s, b) = http(&d.addr, "GET", "/metrics", None, &[]);
    assert_eq!(s, 200);
    let after = prometheus(&String::from_utf8(b).unwrap());
    assert_eq!(metric_sum(&after, "scope_episodes_finished_total"), 2.0);
    assert!(metric_sum(&after, "scope_steps_total") > metric_sum(&before, "scope_steps_total"));
    assert!(metric_sum(&after, "scope_vlm_calls_total") > 0.0);
    assert!(
        after
            .iter()
            .any(|(s, _)| s.starts_with("scope_vlm_latency_seconds_bucket{")),
        "no latency histogram buckets"
    );
    // The OpenAPI document describes the routes.
    let (s, api) = json(&d.addr, "GET", "/openapi.json", None);
    assert_eq!(s, 200);
    assert!(api["paths"]["/api/runs"]["post"].is_object());
}

#[test]
fn bad_requests_get_clear_errors() {
    let dir = tempfile::tempdir().unwrap();
    let d = Daemon::start(dir.path(), &small(0.0005), &[]);
    let bad = |body: &str, field: &str| {
        let (status, v) = json(&d.addr, "POST", "/api/runs", Some(body));
        assert_eq!(status, 400, "{body}: {v}");
        assert!(v["error"].as_str().unwrap().contains(field), "{body}: {v}");
    };
    bad(r#"{"variant":"nope"}"#, "variant");
    bad(r#"{"episdoes":2}"#, "episdoes");
    bad(r#"{"episodes":0}"#, "episodes");
    bad(r#"{"set":["agent.hfov_deg=400"]}"#, "agent.hfov_deg");
    bad(r#"{"set":["vlm.openai.api_key_env=\"HOME\""]}"#, "set[0]");
    bad("{not json", "request body");
    let big = format!(r#"{{"set":["{}"]}}"#, "x".repeat(200_000));
    let (status, _) = json(&d.addr, "POST", "/api/runs", Some(&big));
    assert_eq!(status, 413);
    let (status, v) = json(&d.addr, "GET", "/api/runs/no-such-run", None);
    assert_eq!(status, 404, "{v}");
    for path in [
        "/api/runs/..%2F..%2Fetc%2Fpasswd",
        "/api/runs/a.b/episodes",
        "/api/runs/x/episodes/-1",
        "/api/runs/x/episodes/abc/map.png",
    ] {
        let (status, body) = http(&d.addr, "GET", path, None, &[]);
        assert!(status == 400 || status == 404, "{path}: {status}");
        assert!(!String::from_utf8_lossy(&body).contains("root:"), "{path}");
    }
    let (status, v) = json(&d.addr, "POST", "/api/runs/no-such-run/cancel", None);
    assert_eq!(status, 404, "{v}");
    let (status, _) = json(&d.addr, "GET", "/nowhere", None);
    assert_eq!(status, 404);
}

#[test]
fn cancel_then_resume_records_every_episode_once() {
    let dir = tempfile::tempdir().unwrap();
    let d = Daemon::start(dir.path(), &small(0.01), &[]);
    let id = submit(&d.addr, r#"{"episodes":4,"parallel":1,"seed":1}"#).remove(0);
    wait_for(Duration::from_secs(120), "the run to start", || {
        status_of(&d.addr, &id) == "running"
    });
    let (status, v) = json(&d.addr, "POST", &format!("/api/runs/{id}/cancel"), None);
    assert_eq!(status, 202, "{v}");
    wait_for(Duration::from_secs(60), "the cancel", || {
        status_of(&d.addr, &id) == "cancelled"
    });
    let partial = recorded(&d.addr, &id);
    assert!(
        partial.len() < 4,
        "cancelled after everything ran: {partial:?}"
    );
    // A finished or cancelled run cannot be cancelled again; a cancelled one resumes.
    let (status, _) = json(&d.addr, "POST", &format!("/api/runs/{id}/cancel"), None);
    assert_eq!(status, 409);
    let (status, v) = json(&d.addr, "POST", &format!("/api/runs/{id}/resume"), None);
    assert_eq!(status, 202, "{v}");
    wait_for(Duration::from_secs(300), "the resumed run", || {
        status_of(&d.addr, &id) == "finished"
    });
    assert_eq!(recorded(&d.addr, &id), [0, 1, 2, 3]);
}

#[test]
fn sigkill_mid_run_then_restart_completes_exactly_once_and_sigterm_drains() {
    let dir = tempfile::tempdir().unwrap();
    let args = small(0.003);
    let mut d = Daemon::start(dir.path(), &args, &[]);
    let id = submit(&d.addr, r#"{"episodes":4,"parallel":1,"seed":2}"#).remove(0);
    wait_for(Duration::from_secs(240), "a first recorded episode", || {
        !recorded(&d.addr, &id).is_empty()
    });
    let before = recorded(&d.addr, &id);
    d.signal("-KILL");
    d.wait(Duration::from_secs(10));
    assert!(
        before.len() < 4,
        "the run finished before the kill: {before:?}"
    );
    // The restarted daemon resumes the run by itself.
    let mut d2 = Daemon::start(dir.path(), &args, &[]);
    let mut seen = 0;
    wait_for(Duration::from_secs(300), "the resumed run", || {
        seen = seen.max(shm_files(d2.pid()).len());
        status_of(&d2.addr, &id) == "finished"
    });
    assert!(
        seen > 0,
        "the daemon's shared-memory files were seen while it ran: the leak check looks in the \
         right place"
    );
    assert_eq!(recorded(&d2.addr, &id), [0, 1, 2, 3]);
    let pid = d2.pid();
    d2.signal("-TERM");
    let st = d2.wait(Duration::from_secs(60));
    assert!(st.success(), "SIGTERM exit: {st:?}");
    assert!(shm_files(pid).is_empty(), "{:?}", shm_files(pid));
    let store = scope_eval::store::Store::open(dir.path().join("daemon.db")).unwrap();
    assert!(store.integrity_check().unwrap());
    let eps = store.episodes(&id).unwrap();
    assert_eq!(
        eps.iter().map(|e| e.index).collect::<Vec<_>>(),
        [0, 1, 2, 3]
    );
}

#[test]
fn sigterm_drains_in_flight_episodes_to_the_store() {
    let dir = tempfile::tempdir().unwrap();
    let args = small(0.003);
    let mut d = Daemon::start(dir.path(), &args, &[]);
    let id = submit(&d.addr, r#"{"episodes":6,"parallel":2,"seed":4}"#).remove(0);
    wait_for(Duration::from_secs(120), "episodes in flight", || {
        run_of(&d.addr, &id)["run"]["progress"]["episodes_running"]
            .as_u64()
            .unwrap_or(0)
            > 0
    });
    d.signal("-TERM");
    let st = d.wait(Duration::from_secs(120));
    assert!(st.success(), "{st:?}");
    let log = std::fs::read_to_string(&d.stderr).unwrap();
    assert!(log.contains("draining"), "{log}");
    // Every episode that ran is recorded whole; the run stays resumable and resumes on restart.
    let store = scope_eval::store::Store::open(dir.path().join("daemon.db")).unwrap();
    assert!(store.integrity_check().unwrap());
    let done = store.episodes(&id).unwrap().len();
    assert!(done >= 1, "the drained episodes were not recorded");
    drop(store);
    let d2 = Daemon::start(dir.path(), &args, &[]);
    wait_for(Duration::from_secs(300), "the resumed run", || {
        status_of(&d2.addr, &id) == "finished"
    });
    assert_eq!(recorded(&d2.addr, &id), [0, 1, 2, 3, 4, 5]);
}

#[test]
fn a_non_loopback_bind_needs_a_token_and_requests_must_carry_it() {
    let dir = tempfile::tempdir().unwrap();
    let out = Command::new(BIN)
        .args([
            "--config",
            DAEMON_TOML,
            "serve",
            "--bind",
            "0.0.0.0:0",
            "--db",
        ])
        .arg(dir.path().join("d.db"))
        .env_remove("SCOPE_DAEMON_TOKEN")
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("SCOPE_DAEMON_TOKEN") && err.contains("0.0.0.0"),
        "{err}"
    );
    // With a token in the environment it starts, and refuses requests without it.
    let mut cmd_args = small(0.0005);
    cmd_args.splice(0..0, ["--bind".to_owned(), "0.0.0.0:0".to_owned()]);
    let d = Daemon::start(dir.path(), &cmd_args, &[("SCOPE_DAEMON_TOKEN", "tok-123")]);
    let port = d.addr.rsplit(':').next().unwrap();
    let addr = format!("127.0.0.1:{port}");
    for path in ["/", "/api/runs", "/metrics", "/api/live", "/openapi.json"] {
        let (status, _) = http(&addr, "GET", path, None, &[]);
        assert_eq!(status, 401, "{path}");
        let (status, _) = http(
            &addr,
            "GET",
            path,
            None,
            &[("Authorization", "Bearer nope")],
        );
        assert_eq!(status, 401, "{path}");
        let (status, _) = http(
            &addr,
            "GET",
            path,
            None,
            &[("Authorization", "Bearer tok-123")],
        );
        assert_eq!(status, 200, "{path}");
    }
    let (status, _) = http(&addr, "POST", "/api/runs", Some("{}"), &[]);
    assert_eq!(status, 401);
    let (status, _) = http(&addr, "GET", "/?access_token=tok-123", None, &[]);
    assert_eq!(status, 200);
    let (status, _) = http(&addr, "GET", "/healthz", None, &[]);
    assert_eq!(status, 200);
}
