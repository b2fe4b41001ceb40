//! Fuzzing `scope serve` over loopback: thousands of malformed, oversized and wrong-typed
//! requests over every route of the daemon (the routes of `crates/scope-serve/src/api.rs`, checked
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

mod support;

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

/// A valid submission: every field of `RunRequest` with a value of the right type.
const TEMPLATE: &[(&str, &str)] = &[
    ("variant", r#""scope""#),
    ("benchmark", r#""goat""#),
    ("episodes", "1"),
    ("seed", "7"),
    ("seeds", "1"),
    ("vlm", r#""surrogate""#),
    ("parallel", "1"),
    ("schedule", r#""concurrent""#),
    ("set", r#"["agent.image_width=64","agent.image_height=64"]"#),
];

fn object(fields: &[(String, String)]) -> String {
    let inner: Vec<String> = fields.iter().map(|(k, v)| format!("\"{k}\":{v}")).collect();
    format!("{{{}}}", inner.join(","))
}

fn template() -> Vec<(String, String)> {
    TEMPLATE
        .iter()
        .map(|(k, v)| ((*k).to_owned(), (*v).to_owned()))
        .collect()
}

/// Values of the wrong JSON type for a field (none of them `null` for an `Option` field, which
/// would be valid).
fn wrong_types(field: &str) -> &'static [&'static str] {
    match field {
        "variant" | "benchmark" => &[
            "1",
            "-1",
            "1.5",
            "true",
            "false",
            "null",
            "[]",
            "{}",
            r#"["scope"]"#,
            r#"{"a":1}"#,
        ],
        "episodes" | "seeds" | "seed" => &[
            r#""1""#,
            "1.5",
            "-1",
            "true",
            "null",
            "[]",
            "{}",
            "1e3",
            r#""0x10""#,
            "[1]",
        ],
        "vlm" | "schedule" => &["1", "true", "[]", "{}", r#"["surrogate"]"#, "0.5"],
        "parallel" => &[r#""1""#, "-1", "1.5", "true", "[]", "{}", "[1]"],
        "dataset" => &["1", "true", "[]", "{}", "[104,105]", "-0"],
        "set" => &[
            r#""agent.image_width=64""#,
            "1",
            "true",
            "null",
            "{}",
            "[1]",
            "[null]",
            "[[]]",
            "[{}]",
            r#"{"agent.image_width":64}"#,
        ],
        _ => unreachable!("{field}"),
    }
}

/// Values of the right type the daemon must still refuse.
fn bad_values(field: &str) -> &'static [&'static str] {
    match field {
        "variant" => &[
            r#""nope""#,
            r#""""#,
            r#""../scope""#,
            r#""scope\u0000""#,
            r#""SCOPE ""#,
        ],
        "benchmark" => &[r#""""#, r#""GOAT""#, r#""x""#, r#""goat\n""#],
        "episodes" => &["0", "10001", "4294967295"],
        "seeds" => &["0", "51", "4294967295"],
        "vlm" => &[r#""gpt""#, r#""""#, r#""SURROGATE""#],
        "schedule" => &[r#""parallel""#, r#""""#, r#""Serial""#],
        "dataset" => &[
            r#""/definitely/not/here""#,
            r#""""#,
            r#""\u0000""#,
            r#""/nonexistent/../../nope""#,
        ],
        "set" => &[
            r#"["agent.hfov_deg=400"]"#,
            r#"["daemon.bind=\"0.0.0.0:1\""]"#,
            r#"["daemon.max_body_bytes=99999999"]"#,
            r#"["vlm.openai.api_key_env=\"HOME\""]"#,
            r#"["vlm.openai.base_url=\"http://example.com/v1\""]"#,
            r#"["vlm.gateway.cassette_path=\"/etc/passwd\""]"#,
            r#"["vlm.gateway.max_concurrent=100000"]"#,
            r#"["telemetry.traces=true"]"#,
            r#"["nokey"]"#,
            r#"["=1"]"#,
            r#"["no.such.key=1"]"#,
            r#"["agent.image_width=-5"]"#,
            r#"["agent.image_width=\"big\""]"#,
            r#"["agent=1"]"#,
            r#"["agent.image_width=64","daemon.db=\"/tmp/x.db\""]"#,
        ],
        _ => &[],
    }
}

/// A run id the daemon must refuse with a 400, or (well formed but unknown) a 404.
fn bad_id(rng: &mut Rng) -> String {
    match rng.below(12) {
        0 => "..%2F..%2Fetc%2Fpasswd".to_owned(),
        1 => "%2e%2e".to_owned(),
        2 => "a.b".to_owned(),
        3 => "x".repeat(10_000),
        4 => "x".repeat(129),
        5 => "%C3%A9t%C3%A9".to_owned(), // "été"
        6 => "%F0%9F%98%80".to_owned(),  // an emoji
        7 => "%00".to_owned(),
        8 => "a%20b".to_owned(),
        9 => "..;%2F".to_owned(),
        10 => format!("{}%2F..", rng.below(1000)),
        _ => {
            // Random characters, percent-encoded byte by byte.
            let n = 1 + rng.below(40);
            let t = rng.text(n);
            t.bytes().map(|b| format!("%{b:02X}")).collect()
        }
    }
}

fn bad_index(rng: &mut Rng) -> String {
    rng.pick(&[
        "-1",
        "abc",
        "1.5",
        "4294967296",
        "99999999999999999999999",
        "0x10",
        "%C3%A9",
        "1e3",
        "+-1",
        "%00",
    ])
    .to_owned()
}

/// The routes of the daemon with their methods (crates/scope-serve/src/api.rs).
const ROUTES: &[(&str, &[&str])] = &[
    ("/", &["GET"]),
    ("/healthz", &["GET"]),
    ("/metrics", &["GET"]),
    ("/openapi.json", &["GET"]),
    ("/api/live", &["GET"]),
    ("/api/events", &["GET"]),
    ("/api/runs", &["GET", "POST"]),
    ("/api/runs/{id}", &["GET"]),
    ("/api/runs/{id}/cancel", &["POST"]),
    ("/api/runs/{id}/resume", &["POST"]),
    ("/api/runs/{id}/episodes", &["GET"]),
    ("/api/runs/{id}/episodes/{index}", &["GET"]),
    ("/api/runs/{id}/episodes/{index}/map.png", &["GET"]),
    ("/api/runs/{id}/episodes/{index}/sight", &["GET"]),
    ("/api/runs/{id}/episodes/{index}/sight/view.jpg", &["GET"]),
    (
        "/api/runs/{id}/episodes/{index}/sight/frontier/{fid}.jpg",
        &["GET"],
    ),
    (
        "/api/runs/{id}/episodes/{index}/sight/decision/{n}.jpg",
        &["GET"],
    ),
    ("/api/runs/{id}/images/{hash}", &["GET"]),
    ("/runs/{id}/episodes/{index}", &["GET"]),
];

const METHODS: &[&str] = &[
    "GET", "POST", "PUT", "DELETE", "PATCH", "OPTIONS", "TRACE", "FOO", "HEAD",
];

/// Broken HTTP/1.1: bad versions, request lines and headers, and contradictory or broken framing.
const BROKEN: &[&[u8]] = &[
    b"GET / HTTP/9.9\r\n\r\n",
    b"GET\r\n\r\n",
    b"POST /api/runs HTTP/1.1\r\nHost: x\r\nConnection: close\r\n\
      Content-Length: -1\r\n\r\n{}",
    b"POST /api/runs HTTP/1.1\r\nHost: x\r\nConnection: close\r\n\
      Content-Length: 99999999999999999999999\r\n\r\n{}",
    b"POST /api/runs HTTP/1.1\r\nHost: x\r\nConnection: close\r\n\
      Content-Length: 2\r\nContent-Length: 3\r\nContent-Type: application/json\r\n\r\n{}",
    b"POST /api/runs HTTP/1.1\r\nHost: x\r\nConnection: close\r\n\
      Content-Length: 2\r\nTransfer-Encoding: chunked\r\n\
      Content-Type: application/json\r\n\r\n2\r\n{}\r\n0\r\n\r\n",
    b"POST /api/runs HTTP/1.1\r\nHost: x\r\nConnection: close\r\nTransfer-Encoding: chunked\r\n\
      Content-Type: application/json\r\n\r\nzz\r\n{}\r\n0\r\n\r\n",
    b"GET / HTTP/1.1\r\nHost: x\r\nConnection: close\r\nX: \x00\x01\xff\r\n\r\n",
    b"GET / HTTP/1.1\r\nHost: x\r\nConnection: close\r\nTransfer-Encoding: gzip, chunked\r\n\r\n",
    b"\r\n\r\n\r\n",
    b"GET http://evil.example/api/runs/a.b HTTP/1.1\r\nHost: x\r\nConnection: close\r\n\r\n",
    b"CONNECT 127.0.0.1:22 HTTP/1.1\r\nHost: x\r\nConnection: close\r\n\r\n",
    b"GET * HTTP/1.1\r\nHost: x\r\nConnection: close\r\n\r\n",
    b"PRI * HTTP/2.0\r\n\r\nSM\r\n\r\n",
];

/// A well-formed (unknown) run id, so a wrong method is the only thing wrong.
const SOME_ID: &str = "scope-goat-s0-1-0";

/// `route` with its run id and episode index, a frontier id and image number of 1, and a
/// well-formed image hash that names no image.
fn fill(route: &str, id: &str, index: &str) -> String {
    route
        .replace("{id}", id)
        .replace("{index}", index)
        .replace("{fid}", "1")
        .replace("{n}", "1")
        .replace("{hash}", &"0f".repeat(32))
}

/// Picks a case by kind; the weights keep every kind well represented in a few thousand.
fn case(rng: &mut Rng) -> Case {
    let refused = |kind, bytes| Case {
        kind,
        bytes,
        expect: Expect::Refused,
        half_close: false,
    };
    let garbage = |kind, bytes, half_close| Case {
        kind,
        bytes,
        expect: Expect::RefusedOrClosed,
        half_close,
    };
    match rng.below(22) {
        0 | 1 => {
            // Random bytes as the body (never, by chance, a JSON object: `{}` is a valid run).
            let n = rng.below(2048);
            let mut b = rng.bytes(n);
            if serde_json::from_slice::<serde_json::Value>(&b).is_ok_and(|v| v.is_object()) {
                b.insert(0, b'#');
            }
            refused("submit: random bytes", post_json(&b))
        }
        2 => {
            let full = object(&template());
            let cut = rng.below(full.len());
            refused("submit: truncated JSON", post_json(&full.as_bytes()[..cut]))
        }
        3 => {
            let full = object(&template());
            let body = match rng.below(3) {
                0 => format!("{full}{full}"),
                1 => format!("{full} {full}"),
                _ => {
                    let mut f = template();
                    let dup = f[rng.below(f.len())].clone();
                    f.push(dup);
                    object(&f)
                }
            };
            refused("submit: duplicated JSON", post_json(body.as_bytes()))
        }
        4..=6 => {
            let mut f = template();
            let i = rng.below(f.len());
            let pool = wrong_types(&f[i].0);
            f[i].1 = pool[rng.below(pool.len())].to_owned();
            if rng.chance(0.2) {
                let v = rng.pick(wrong_types("dataset")).to_owned();
                f.push(("dataset".to_owned(), v));
            }
            refused("submit: wrong type", post_json(object(&f).as_bytes()))
        }
        7 => {
            let mut f = template();
            let fields = [
                "variant",
                "benchmark",
                "episodes",
                "seeds",
                "vlm",
                "schedule",
                "dataset",
                "set",
                "seed",
            ];
            let field = fields[rng.below(fields.len())];
            if field == "seed" {
                // seed + seeds overflows u64.
                f[3].1 = u64::MAX.to_string();
            } else {
                let pool = bad_values(field);
                let v = pool[rng.below(pool.len())].to_owned();
                match f.iter_mut().find(|(k, _)| *k == field) {
                    Some(slot) => slot.1 = v,
                    None => f.push((field.to_owned(), v)),
                }
            }
            refused("submit: bad value", post_json(object(&f).as_bytes()))
        }
        8 => {
            let mut f = template();
            let numeric = ["episodes", "seed", "seeds", "parallel"];
            let field = numeric[rng.below(numeric.len())];
            let digits = 20 + rng.below(5000);
            let mut n = String::from("9");
            n.push_str(&"9".repeat(digits));
            let v = match rng.below(4) {
                0 => n,
                1 => format!("-{n}"),
                2 => format!("{n}.5e{n}"),
                _ => "1e400".to_owned(),
            };
            f.iter_mut().find(|(k, _)| *k == field).unwrap().1 = v;
            refused("submit: huge number", post_json(object(&f).as_bytes()))
        }
        9 => {
            let depth = 200 + rng.below(MAX_BODY / 4);
            let body = match rng.below(3) {
                0 => "[".repeat(depth),
                1 => format!("{}1{}", "[".repeat(depth), "]".repeat(depth)),
                _ => format!(
                    "{{\"set\":{}\"a=1\"{}}}",
                    "[".repeat(depth),
                    "]".repeat(depth)
                ),
            };
            refused("submit: deep nesting", post_json(body.as_bytes()))
        }
        10 => {
            let mut f = template();
            let name = match rng.below(4) {
                0 => "episdoes".to_owned(),
                1 => "daemon".to_owned(),
                2 => "__proto__".to_owned(),
                _ => format!("x{}", rng.below(1_000_000)),
            };
            let at = rng.below(f.len() + 1);
            f.insert(at, (name, "1".to_owned()));
            refused("submit: unknown field", post_json(object(&f).as_bytes()))
        }
        11 => {
            // A body that would be a valid run, with a content type that is not JSON (or none).
            let body = object(&template());
            let ctype = rng.pick(&[
                "text/plain",
                "application/x-www-form-urlencoded",
                "multipart/form-data; boundary=x",
                "application/xml",
                "application/octet-stream",
                "json",
                "",
                ";;;",
                "application/",
            ]);
            let ctype = (rng.below(5) != 0).then_some(ctype);
            refused(
                "submit: bad content type",
                post("/api/runs", ctype, body.as_bytes()),
            )
        }
        12 => {
            // Over the body limit: a declared length, or chunked, or a declared length only.
            let n = if rng.chance(0.05) {
                1 << 20 // 64 times the limit
            } else {
                MAX_BODY + 1 + rng.below(4 * MAX_BODY)
            };
            let body = format!("{{\"set\":[\"{}\"]}}", "x".repeat(n));
            match rng.below(3) {
                0 => refused("submit: oversized body", post_json(body.as_bytes())),
                1 => {
                    let mut chunked = Vec::new();
                    for part in body.as_bytes().chunks(4096) {
                        chunked.extend_from_slice(format!("{:x}\r\n", part.len()).as_bytes());
                        chunked.extend_from_slice(part);
                        chunked.extend_from_slice(b"\r\n");
                    }
                    chunked.extend_from_slice(b"0\r\n\r\n");
                    refused(
                        "submit: oversized chunked body",
                        request(
                            "POST",
                            "/api/runs",
                            &[
                                ("Content-Type", "application/json".to_owned()),
                                ("Transfer-Encoding", "chunked".to_owned()),
                            ],
                            &chunked,
                        ),
                    )
                }
                _ => garbage(
                    "submit: oversized length declared, body cut",
                    request(
                        "POST",
                        "/api/runs",
                        &[
                            ("Content-Type", "application/json".to_owned()),
                            ("Content-Length", (1usize << 30).to_string()),
                        ],
                        b"{\"set\":[",
                    ),
                    true,
                ),
            }
        }
        13 | 14 => {
            let routes: Vec<&str> = ROUTES
                .iter()
                .map(|(r, _)| *r)
                .filter(|r| r.contains("{id}"))
                .collect();
            let route = routes[rng.below(routes.len())];
            let method = if route.ends_with("cancel") || route.ends_with("resume") {
                "POST"
            } else {
                "GET"
            };
            let target = fill(route, &bad_id(rng), "0");
            refused("bad run id", request(method, &target, &[], b""))
        }
        15 => {
            let route = rng.pick(&[
                "/api/runs/{id}/episodes/{index}",
                "/api/runs/{id}/episodes/{index}/map.png",
                "/api/runs/{id}/episodes/{index}/sight",
                "/api/runs/{id}/episodes/{index}/sight/view.jpg",
                "/runs/{id}/episodes/{index}",
            ]);
            let target = fill(route, SOME_ID, &bad_index(rng));
            refused("bad episode index", request("GET", &target, &[], b""))
        }
        16 | 17 => {
            let (route, allowed) = ROUTES[rng.below(ROUTES.len())];
            let others: Vec<&str> = METHODS
                .iter()
                .copied()
                .filter(|m| !(allowed.contains(m) || (*m == "HEAD" && allowed.contains(&"GET"))))
                .collect();
            let method = others[rng.below(others.len())];
            let target = fill(route, SOME_ID, "0");
            let n = rng.below(64);
            let body = rng.bytes(n);
            let h = [("Content-Length", body.len().to_string())];
            refused("wrong method", request(method, &target, &h, &body))
        }
        18 => {
            let target = match rng.below(3) {
                0 => format!("/api/events?run={}", bad_id(rng)),
                1 => "/api/events?run=".to_owned(),
                _ => format!("/api/events?run={SOME_ID}&run={SOME_ID}"),
            };
            refused("events: bad run", request("GET", &target, &[], b""))
        }
        19 => {
            // Paths that are no route (404), some walking out of the tree.
            let target = rng.pick(&[
                "/nowhere",
                "/api",
                "/api/",
                "/api/runs/",
                "/api/runs//episodes",
                "/api/runs/x/episodes/0/map.jpg",
                "/api/runs/x/episodes/0/1",
                "/../../etc/passwd",
                "/api/runs/x/../../../etc/passwd",
                "/%2e%2e/%2e%2e/etc/passwd",
                "/openapi.json/..",
                "/healthz/",
                "/metrics.txt",
                "/assets/dashboard.html",
                "//api/runs",
            ]);
            refused("unknown route", request("GET", target, &[], b""))
        }
        20 => {
            // Broken HTTP: bad request lines, headers and framing.
            let target = format!("/api/runs/{SOME_ID}");
            let bytes: Vec<u8> = match rng.below(9) {
                0 => BROKEN[rng.below(BROKEN.len())].to_vec(),
                1 => format!(
                    "GET {target} HTTP/1.1\r\nHost: x\r\nConnection: close\r\nBad Header\r\n\r\n"
                )
                .into_bytes(),
                2 => format!(
                    "GET {target} HTTP/1.1\r\nHost: x\r\nConnection: close\r\nX-Big: {}\r\n\r\n",
                    "a".repeat(100_000)
                )
                .into_bytes(),
                3 => {
                    let mut r =
                        format!("GET {target} HTTP/1.1\r\nHost: x\r\nConnection: close\r\n");
                    for i in 0..500 {
                        r.push_str(&format!("X-H{i}: v\r\n"));
                    }
                    r.push_str("\r\n");
                    r.into_bytes()
                }
                4 => {
                    let mut r = b"GET /api/runs/".to_vec();
                    r.extend_from_slice("\u{e9}t\u{e9}\u{1f600}".as_bytes());
                    r.extend_from_slice(b" HTTP/1.1\r\nHost: x\r\nConnection: close\r\n\r\n");
                    r
                }
                5 => format!(
                    "GET /{} HTTP/1.1\r\nHost: x\r\nConnection: close\r\n\r\n",
                    "a/".repeat(40_000)
                )
                .into_bytes(),
                _ => BROKEN[rng.below(BROKEN.len())].to_vec(),
            };
            garbage("broken HTTP", bytes, false)
        }
        _ => {
            if rng.chance(0.5) {
                // Raw TCP garbage, sometimes half-closed.
                let n = 1 + rng.below(4096);
                garbage("raw TCP garbage", rng.bytes(n), rng.chance(0.5))
            } else {
                // A request cut short, then the write side closed.
                let full = post_json(object(&template()).as_bytes());
                let cut = rng.below(full.len());
                garbage("half-closed mid-request", full[..cut].to_vec(), true)
            }
        }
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
