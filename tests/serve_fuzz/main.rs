//! Fuzzing `scope serve` over loopback: thousands of malformed, oversized and wrong-typed
//! requests over every route of the daemon (the routes of `crates/scope-serve/src/api/`, checked
//! against `/openapi.json`), from a fixed seed. Bodies of random bytes, truncated and duplicated
//! JSON, every `RunRequest` field with wrong types and out-of-range values, huge numbers, deep
//! nesting, unknown fields, bad run ids (path traversal, unicode, 10 kB), bad episode indices,
//! wrong methods, bad or missing content types, bodies over `daemon.max_body_bytes` (declared and
//! chunked), broken HTTP framing, raw TCP garbage and half-closed connections.
//!
//! What must hold: every well-formed HTTP request gets an answer, and that answer is a 4xx (never
//! a 5xx, never a dropped connection); garbage that is not HTTP gets a 4xx or a closed connection,
//! never a 5xx and never a hang; `/healthz` answers throughout and after; a submission that was
//! rejected created no run (the store holds none at the end) and the store passes SQLite's
//! integrity check after a clean SIGTERM exit.
#![allow(clippy::expect_used, clippy::unwrap_used)] // the harness fails loudly on a broken setup

#[path = "../support/mod.rs"]
mod support;

mod cases;

use cases::*;
use std::collections::BTreeMap;
use std::io::{Read, Write};
use std::net::{Shutdown, TcpStream};
use std::sync::Mutex;
use std::time::Duration;
use support::*;

/// Requests fuzzed in all (over all threads), besides the `/healthz` probes.
const REQUESTS: usize = 6_000;
/// Client threads sending at once.
const THREADS: usize = 3;
/// A `/healthz` probe after this many requests of a thread.
const PROBE_EVERY: usize = 100;
/// The daemon's body limit (`daemon.max_body_bytes`), set explicitly on its command line.
const MAX_BODY: usize = 16 * 1024;

/// What an answer must be.
#[derive(Clone, Copy, Debug, PartialEq)]
enum Expect {
    /// A well-formed HTTP request the daemon must refuse: an answer, and a 4xx.
    Refused,
    /// Not HTTP (or broken framing): a 4xx or a closed connection, never a 5xx or a hang.
    RefusedOrClosed,
}

/// One fuzz case: the raw bytes sent on a fresh connection.
struct Case {
    kind: &'static str,
    bytes: Vec<u8>,
    expect: Expect,
    /// Half-close (shutdown the write side) after sending.
    half_close: bool,
}

/// How a connection ended.
#[derive(Debug)]
enum Outcome {
    Status(u16),
    /// Closed (EOF or reset) before any response byte.
    Closed,
    /// No answer within the read timeout.
    Hung,
    /// Bytes that are not an HTTP response.
    Garbled,
}

fn request(method: &str, target: &str, headers: &[(&str, String)], body: &[u8]) -> Vec<u8> {
    let mut out =
        format!("{method} {target} HTTP/1.1\r\nHost: fuzz\r\nConnection: close\r\n").into_bytes();
    for (k, v) in headers {
        out.extend_from_slice(format!("{k}: {v}\r\n").as_bytes());
    }
    out.extend_from_slice(b"\r\n");
    out.extend_from_slice(body);
    out
}

/// A POST with a body and the given content type (`None`: no `Content-Type` header).
fn post(target: &str, ctype: Option<&str>, body: &[u8]) -> Vec<u8> {
    let mut h = vec![("Content-Length", body.len().to_string())];
    if let Some(c) = ctype {
        h.push(("Content-Type", c.to_owned()));
    }
    request("POST", target, &h, body)
}

fn post_json(body: &[u8]) -> Vec<u8> {
    post("/api/runs", Some("application/json"), body)
}

/// Sends `c` on a fresh connection and reads until the server closes it.
fn exchange(addr: &str, c: &Case) -> Outcome {
    let mut s = TcpStream::connect(addr).unwrap();
    s.set_read_timeout(Some(Duration::from_secs(30))).unwrap();
    s.set_write_timeout(Some(Duration::from_secs(30))).unwrap();
    // A server may answer (413) and close before reading a whole oversized body; what it
    // answered is still read below.
    let _ = s.write_all(&c.bytes);
    if c.half_close {
        let _ = s.shutdown(Shutdown::Write);
    }
    let mut raw = Vec::new();
    let mut buf = [0u8; 8192];
    loop {
        match s.read(&mut buf) {
            Ok(0) => break,
            Ok(n) => raw.extend_from_slice(&buf[..n]),
            Err(e)
                if matches!(
                    e.kind(),
                    std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                ) =>
            {
                if raw.is_empty() {
                    return Outcome::Hung;
                }
                break;
            }
            Err(_) => break, // reset: judged by what arrived before it
        }
    }
    if raw.is_empty() {
        return Outcome::Closed;
    }
    let line = String::from_utf8_lossy(&raw[..raw.len().min(64)]).into_owned();
    match line
        .strip_prefix("HTTP/1.1 ")
        .or_else(|| line.strip_prefix("HTTP/1.0 "))
        .and_then(|r| r.get(..3))
        .and_then(|c| c.parse().ok())
    {
        Some(code) => Outcome::Status(code),
        None => Outcome::Garbled,
    }
}

#[derive(Default)]
struct Tally {
    sent: usize,
    by_status: BTreeMap<String, usize>,
    /// Answers per kind of case, and the seconds spent on them (printed, never asserted).
    by_kind: BTreeMap<&'static str, (BTreeMap<String, usize>, f64)>,
    failures: Vec<String>,
}

fn fuzz_thread(addr: &str, seed: u64, n: usize, tally: &Mutex<Tally>) {
    let mut rng = Rng::new(seed);
    for i in 0..n {
        let c = case(&mut rng);
        let t0 = std::time::Instant::now();
        let out = exchange(addr, &c);
        let secs = t0.elapsed().as_secs_f64();
        let label = match &out {
            Outcome::Status(s) => s.to_string(),
            other => format!("{other:?}").to_lowercase(),
        };
        let ok = match (&out, c.expect) {
            (Outcome::Status(s), _) => (400..500).contains(s),
            (Outcome::Closed, Expect::RefusedOrClosed) => true,
            _ => false,
        };
        let mut t = tally.lock().unwrap();
        t.sent += 1;
        *t.by_status.entry(label.clone()).or_default() += 1;
        let k = t.by_kind.entry(c.kind).or_default();
        *k.0.entry(label.clone()).or_default() += 1;
        k.1 += secs;
        if !ok && t.failures.len() < 50 {
            let head = String::from_utf8_lossy(&c.bytes[..c.bytes.len().min(300)]).into_owned();
            t.failures.push(format!(
                "[{}] {label} (seed {seed}, #{i}): {head:?}",
                c.kind
            ));
        }
        drop(t);
        if i % PROBE_EVERY == PROBE_EVERY - 1 {
            let (s, _) = json(addr, "GET", "/healthz", None);
            assert_eq!(s, 200, "/healthz after {} requests of thread {seed}", i + 1);
        }
    }
}

#[test]
fn malformed_requests_get_4xx_and_leave_the_daemon_and_store_intact() {
    let dir = tempfile::tempdir().unwrap();
    let mut args = small(0.0005);
    args.extend([
        "--set".to_owned(),
        format!("daemon.max_body_bytes={MAX_BODY}"),
    ]);
    let mut d = Daemon::start(dir.path(), &args, &[]);

    // Every route of the OpenAPI document is in the fuzzed table, with the same methods.
    let (s, api) = json(&d.addr, "GET", "/openapi.json", None);
    assert_eq!(s, 200);
    let documented: BTreeMap<String, Vec<String>> = api["paths"]
        .as_object()
        .unwrap()
        .iter()
        .map(|(p, v)| {
            let mut m: Vec<String> = v
                .as_object()
                .unwrap()
                .keys()
                .map(|k| k.to_uppercase())
                .collect();
            m.sort();
            (p.clone(), m)
        })
        .collect();
    let fuzzed: BTreeMap<String, Vec<String>> = ROUTES
        .iter()
        .map(|(p, m)| {
            let mut m: Vec<String> = m.iter().map(|s| (*s).to_owned()).collect();
            m.sort();
            ((*p).to_owned(), m)
        })
        .collect();
    assert_eq!(
        documented, fuzzed,
        "the fuzzed routes are the documented ones"
    );

    let tally = Mutex::new(Tally::default());
    std::thread::scope(|s| {
        for t in 0..THREADS {
            let (addr, tally) = (&d.addr, &tally);
            s.spawn(move || fuzz_thread(addr, 0x5c0e_f022 + t as u64, REQUESTS / THREADS, tally));
        }
    });
    let t = tally.into_inner().unwrap();
    println!("serve_fuzz: {} requests sent", t.sent);
    println!("  by answer: {:?}", t.by_status);
    for (k, (answers, secs)) in &t.by_kind {
        let n: usize = answers.values().sum();
        println!("  {n:>5}  {k:<45} {answers:?} ({secs:.1} s)");
    }

    // Still up, and still answering real requests.
    let (s, v) = json(&d.addr, "GET", "/healthz", None);
    assert_eq!((s, v["ok"].as_bool()), (200, Some(true)));
    let (s, runs) = json(&d.addr, "GET", "/api/runs", None);
    assert_eq!(s, 200);
    assert_eq!(
        runs,
        serde_json::json!([]),
        "a rejected submission created a run"
    );
    assert!(
        t.failures.is_empty(),
        "{} answers were not a 4xx (or a close for garbage):\n{}\nlog tail:\n{}",
        t.failures.len(),
        t.failures.join("\n"),
        log_tail(&d.stderr)
    );
    assert!(t.sent >= 5_000);

    let pid = d.pid();
    d.signal("-TERM");
    let st = d.wait(Duration::from_secs(60));
    assert!(st.success(), "SIGTERM exit: {st:?}");
    let log = std::fs::read_to_string(&d.stderr).unwrap();
    assert!(!log.contains("panicked"), "{log}");
    assert!(shm_files(pid).is_empty(), "{:?}", shm_files(pid));
    let store = scope_eval::store::Store::open(dir.path().join("daemon.db")).unwrap();
    assert!(store.integrity_check().unwrap());
    assert!(store.list_runs().unwrap().is_empty());
}

fn log_tail(path: &std::path::Path) -> String {
    let log = std::fs::read_to_string(path).unwrap_or_default();
    let lines: Vec<&str> = log.lines().collect();
    lines[lines.len().saturating_sub(40)..].join("\n")
}
