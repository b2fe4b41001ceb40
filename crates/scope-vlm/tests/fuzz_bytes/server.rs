//! The surrogate server over HTTP.

use super::wire::{near_miss, near_miss_bytes, sur_cfg, valid_bodies};
use super::*;

// ---------------------------------------------------------------------------------------------
// The surrogate HTTP server

/// One HTTP/1.1 exchange on a fresh connection: the raw request bytes out, `(status, body)` back.
/// A connection closed before any response byte is an error (a crashed handler looks like that).
fn exchange(addr: SocketAddr, request: &[u8]) -> Result<(u16, Vec<u8>), String> {
    exchange_with(addr, request, false)
}

/// [`exchange`], closing the sending side after the request when `half_close` (so the server
/// does not wait out its request timeout for the rest of an incomplete request).
fn exchange_with(
    addr: SocketAddr,
    request: &[u8],
    half_close: bool,
) -> Result<(u16, Vec<u8>), String> {
    let mut s = TcpStream::connect(addr).map_err(|e| format!("connect: {e}"))?;
    s.set_read_timeout(Some(Duration::from_secs(30)))
        .map_err(|e| e.to_string())?;
    s.set_write_timeout(Some(Duration::from_secs(30)))
        .map_err(|e| e.to_string())?;
    // The server may answer (and close) before it has read everything, e.g. an oversized body.
    let wrote = s.write_all(request);
    if half_close {
        let _ = s.shutdown(std::net::Shutdown::Write);
    }
    let mut buf = Vec::new();
    let read = s.read_to_end(&mut buf);
    if buf.is_empty() {
        return Err(format!(
            "no response (write: {wrote:?}, read: {read:?}); did the server crash?"
        ));
    }
    let text = String::from_utf8_lossy(&buf);
    let status = text
        .strip_prefix("HTTP/1.1 ")
        .and_then(|r| r.get(..3))
        .and_then(|c| c.parse::<u16>().ok())
        .ok_or_else(|| format!("not an HTTP response: {:?}", &text[..text.len().min(200)]))?;
    let body = buf
        .windows(4)
        .position(|w| w == b"\r\n\r\n")
        .map_or_else(Vec::new, |i| buf[i + 4..].to_vec());
    Ok((status, body))
}

fn post(addr: SocketAddr, path: &str, content_type: Option<&str>, body: &[u8]) -> Vec<u8> {
    let mut head = format!(
        "POST {path} HTTP/1.1\r\nHost: {addr}\r\nContent-Length: {}\r\nConnection: close\r\n",
        body.len()
    );
    if let Some(ct) = content_type {
        head.push_str(&format!("Content-Type: {ct}\r\n"));
    }
    head.push_str("\r\n");
    let mut out = head.into_bytes();
    out.extend_from_slice(body);
    out
}

/// What a refusal of a request body names: the body (not JSON, with line and column; or a value
/// at a JSON path), the content type, the size limit, or the missing `scope` extension or image
/// ids. `SCOPE_FUZZ_SHOW=1` prints every refusal.
const BODY_ERROR_NAMES: &[&str] = &[
    "request body",
    "content type",
    "larger than",
    "exceeded limit",
    "scope",
    "image",
];

/// What the server answered, classified: `Ok(true)` accepted (200 with a chat completion),
/// `Ok(false)` rejected with a 4xx whose JSON error message is not empty.
fn check_answer(what: &str, r: Result<(u16, Vec<u8>), String>) -> Result<bool, TestCaseError> {
    let (status, body) = r.map_err(|e| TestCaseError::fail(format!("{what}: {e}")))?;
    let text = String::from_utf8_lossy(&body);
    match status {
        200 => {
            let resp: ChatResponse = serde_json::from_slice(&body).map_err(|e| {
                TestCaseError::fail(format!(
                    "{what}: 200 with a body that is no chat completion ({e}): {text}"
                ))
            })?;
            prop_assert!(!resp.choices.is_empty(), "{what}: 200 without a choice");
            Ok(true)
        }
        400..=499 => {
            let err: ErrorBody = serde_json::from_slice(&body).map_err(|e| {
                TestCaseError::fail(format!(
                    "{what}: {status} without a JSON error body ({e}): {text:?}"
                ))
            })?;
            prop_assert!(
                !err.error.message.trim().is_empty(),
                "{what}: {status} with an empty message"
            );
            let lower = err.error.message.to_lowercase();
            prop_assert!(
                BODY_ERROR_NAMES.iter().any(|n| lower.contains(n)),
                "{what}: {status} message {:?} names none of {:?}",
                err.error.message,
                BODY_ERROR_NAMES
            );
            if std::env::var_os("SCOPE_FUZZ_SHOW").is_some() {
                eprintln!("{what}: {status} {}", err.error.message);
            }
            Ok(false)
        }
        _ => Err(TestCaseError::fail(format!(
            "{what}: status {status} for bad input: {text}"
        ))),
    }
}

/// A valid request still gets a 200 and `/v1/models` still lists the model.
fn assert_still_serving(srv: &RunningServer, bodies: &[Value]) {
    for (i, b) in bodies.iter().enumerate() {
        let bytes = b.to_string().into_bytes();
        let r = exchange(
            srv.addr,
            &post(
                srv.addr,
                "/v1/chat/completions",
                Some("application/json"),
                &bytes,
            ),
        );
        assert!(
            matches!(check_answer("valid request", r), Ok(true)),
            "valid body {i} refused after fuzzing"
        );
    }
    let models = format!(
        "GET /v1/models HTTP/1.1\r\nHost: {}\r\nConnection: close\r\n\r\n",
        srv.addr
    );
    let (status, body) = exchange(srv.addr, models.as_bytes()).unwrap();
    assert_eq!(status, 200, "{}", String::from_utf8_lossy(&body));
    assert!(String::from_utf8_lossy(&body).contains("scope-surrogate"));
}

fn start() -> RunningServer {
    let mut cfg = sur_cfg();
    cfg.model = "scope-surrogate".into();
    spawn(&cfg, "127.0.0.1:0".parse().unwrap(), 2).unwrap()
}

#[test]
fn server_takes_arbitrary_bytes_as_request_bodies() {
    let srv = start();
    let addr = srv.addr;
    fuzz(
        "server/arbitrary body bytes",
        2000,
        (
            proptest::collection::vec(any::<u8>(), 0..2048),
            proptest::sample::select(&[Some("application/json"), None, Some("text/plain")][..]),
        ),
        |(bytes, ct), tally| {
            let r = exchange(addr, &post(addr, "/v1/chat/completions", ct, &bytes));
            let ok = check_answer("arbitrary body", r)?;
            if ok {
                tally.accepted("/v1/chat/completions");
            } else {
                tally.rejected("/v1/chat/completions");
            }
            Ok(())
        },
    );
    assert_still_serving(&srv, &valid_bodies());
}

#[test]
fn server_takes_near_miss_json_bodies() {
    let srv = start();
    let addr = srv.addr;
    let bodies = valid_bodies();
    fuzz(
        "server/near-miss JSON bodies",
        1500,
        near_miss(),
        |m, tally| {
            let bytes = near_miss_bytes(&bodies, &m);
            let r = exchange(
                addr,
                &post(
                    addr,
                    "/v1/chat/completions",
                    Some("application/json"),
                    &bytes,
                ),
            );
            if check_answer("near-miss body", r)? {
                tally.accepted("/v1/chat/completions");
            } else {
                tally.rejected("/v1/chat/completions");
            }
            Ok(())
        },
    );
    assert_still_serving(&srv, &bodies);
}

/// Garbage instead of HTTP: the server may refuse it or hang up, but must survive it.
#[test]
fn server_survives_garbage_http() {
    let srv = start();
    let addr = srv.addr;
    fuzz(
        "server/garbage HTTP",
        1000,
        proptest::collection::vec(any::<u8>(), 1..1024),
        |bytes, tally| {
            // Either a refusal or a closed connection; never a 5xx.
            match exchange_with(addr, &bytes, true) {
                Ok((status, _)) => {
                    prop_assert!(status < 500, "status {status} for garbage HTTP");
                    tally.rejected("garbage HTTP");
                }
                Err(_) => tally.rejected("garbage HTTP (connection closed)"),
            }
            Ok(())
        },
    );
    assert_still_serving(&srv, &valid_bodies());
}

/// Fixed edge cases: an oversized declared body, a large body, wrong content types, wrong
/// methods and paths, an empty body, wrong JSON types at the top level.
#[test]
fn server_refuses_oversized_and_mistyped_bodies_with_a_message() {
    let srv = start();
    let addr = srv.addr;
    let bodies = valid_bodies();
    let start_time = Instant::now();
    let message = |r: Result<(u16, Vec<u8>), String>| -> (u16, String) {
        let (status, body) = r.unwrap();
        let err: ErrorBody = serde_json::from_slice(&body).unwrap_or_else(|e| {
            panic!(
                "{status} without a JSON error ({e}): {}",
                String::from_utf8_lossy(&body)
            )
        });
        (status, err.error.message)
    };
    let mut rejected = 0;

    // A declared body over the limit: refused from the header alone.
    let head = format!(
        "POST /v1/chat/completions HTTP/1.1\r\nHost: {addr}\r\nContent-Type: application/json\r\n\
         Content-Length: 300000000\r\nConnection: close\r\n\r\n"
    );
    let (status, m) = message(exchange(addr, head.as_bytes()));
    assert!((400..500).contains(&status), "{status} {m}");
    assert!(m.contains("larger than") || m.contains("limit"), "{m}");
    rejected += 1;

    // 4 MB of noise, and 4 MB of valid text in a valid request.
    let noise: Vec<u8> = (0..4_000_000u32)
        .map(|i| (i.wrapping_mul(2654435761) >> 24) as u8)
        .collect();
    let (status, m) = message(exchange(
        addr,
        &post(
            addr,
            "/v1/chat/completions",
            Some("application/json"),
            &noise,
        ),
    ));
    assert!((400..500).contains(&status), "{status} {m}");
    rejected += 1;
    let mut big = bodies[0].clone();
    big["messages"][0]["content"]
        .as_array_mut()
        .unwrap()
        .push(serde_json::json!({"type": "text", "text": "a".repeat(4_000_000)}));
    let r = exchange(
        addr,
        &post(
            addr,
            "/v1/chat/completions",
            Some("application/json"),
            big.to_string().as_bytes(),
        ),
    );
    assert!(matches!(check_answer("4 MB valid", r), Ok(true)));

    // A huge offending value is quoted only in part.
    let mut huge = bodies[0].clone();
    huge["model"] = Value::Array(vec![Value::String("x".repeat(100_000))]);
    let (status, m) = message(exchange(
        addr,
        &post(
            addr,
            "/v1/chat/completions",
            Some("application/json"),
            huge.to_string().as_bytes(),
        ),
    ));
    assert!((400..500).contains(&status), "{status}");
    assert!(m.contains("at `model`") && m.chars().count() < 1000, "{m}");
    rejected += 1;

    // Valid JSON with the wrong content type, and without one.
    let valid = bodies[0].to_string().into_bytes();
    for ct in [
        Some("text/plain"),
        None,
        Some("application/x-www-form-urlencoded"),
    ] {
        let (status, m) = message(exchange(
            addr,
            &post(addr, "/v1/chat/completions", ct, &valid),
        ));
        assert!((400..500).contains(&status), "{ct:?}: {status} {m}");
        assert!(m.to_lowercase().contains("content type"), "{ct:?}: {m}");
        assert!(
            m.contains(ct.unwrap_or("no Content-Type header")),
            "{ct:?}: {m}"
        );
        rejected += 1;
    }

    // Wrong JSON at the top level, and an empty body; each message says what is wrong.
    // Every message names the cause, and for a wrong value its JSON path.
    let cases: &[(&str, &[&str])] = &[
        ("", &["not valid json", "eof"]),
        ("{\"model\": ", &["not valid json", "eof", "line 1 column"]),
        ("{\"model\": \"m\",}", &["not valid json", "line 1 column"]),
        ("null", &["request body:", "invalid type: null"]),
        ("[]", &["request body:", "expected struct chatrequest"]),
        ("42", &["request body:", "invalid type: integer"]),
        ("\"text\"", &["request body:", "invalid type: string"]),
        ("{}", &["request body:", "missing field `model`"]),
        (
            r#"{"model": 5, "messages": []}"#,
            &["at `model`", "expected a string"],
        ),
        (
            r#"{"model": "m", "messages": {}}"#,
            &["at `messages`", "expected a sequence"],
        ),
        (r#"{"model": "m", "messages": []}"#, &["`scope` extension"]),
        (
            r#"{"model": "m", "messages": [], "scope": 1}"#,
            &["at `scope`", "invalid type"],
        ),
        (
            r#"{"model": "m", "messages": [], "max_tokens": -1}"#,
            &["at `max_tokens`", "expected u32"],
        ),
        (
            r#"{"model": "m", "messages": [], "max_tokens": 1e40}"#,
            &["at `max_tokens`", "u32"],
        ),
        (
            r#"{"model": "m", "messages": [{"role": "user", "content": 1}]}"#,
            &[
                "at `messages[0].content`",
                "message content must be a string or an array of parts",
            ],
        ),
        (
            r#"{"model": "m", "messages": [{"role": "user"}]}"#,
            &["at `messages[0]`", "missing field `content`"],
        ),
        (
            r#"{"model": "m", "messages": [], "scope": {"kind": "dance", "image_ids": [], "grounding": {}}}"#,
            &["at `scope.kind`", "unknown variant `dance`"],
        ),
        (
            r#"{"model": "m", "messages": [], "scope": {"kind": "validate", "image_ids": [-1], "grounding": {}}}"#,
            &["at `scope.image_ids[0]`", "expected u64"],
        ),
    ];
    for (body, names) in cases {
        let (status, m) = message(exchange(
            addr,
            &post(
                addr,
                "/v1/chat/completions",
                Some("application/json"),
                body.as_bytes(),
            ),
        ));
        assert!((400..500).contains(&status), "{body}: {status} {m}");
        let lower = m.to_lowercase();
        for n in *names {
            assert!(
                lower.contains(n),
                "{body}: message {m:?} does not name {n:?}"
            );
        }
        rejected += 1;
    }

    // More image parts than ids.
    let mut v = bodies
        .iter()
        .find(|b| !b["scope"]["image_ids"].as_array().unwrap().is_empty())
        .unwrap()
        .clone();
    v["scope"]["image_ids"] = Value::Array(Vec::new());
    let (status, m) = message(exchange(
        addr,
        &post(
            addr,
            "/v1/chat/completions",
            Some("application/json"),
            v.to_string().as_bytes(),
        ),
    ));
    assert_eq!(status, 400, "{m}");
    assert!(m.contains("image"), "{m}");
    rejected += 1;

    // Wrong methods and paths are 4xx, not 5xx.
    for req in [
        format!("GET /v1/chat/completions HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\n\r\n"),
        format!(
            "POST /v1/models HTTP/1.1\r\nHost: {addr}\r\nContent-Length: 0\r\nConnection: close\r\n\r\n"
        ),
        format!("DELETE /v1/nowhere HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\n\r\n"),
    ] {
        let (status, _) = exchange(addr, req.as_bytes()).unwrap();
        assert!((400..500).contains(&status), "{req:?}: {status}");
        rejected += 1;
    }

    assert_still_serving(&srv, &bodies);
    eprintln!(
        "fuzz server/edge cases: {rejected} rejected / 1 accepted (+{} valid after) in {:.2} s",
        bodies.len(),
        start_time.elapsed().as_secs_f64()
    );
}
