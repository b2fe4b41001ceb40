//! The fuzzer's cases: a valid submission's template and, per field, wrong types and refused
//! values; bad run ids and episode indices; the route table (checked against `/openapi.json`);
//! broken HTTP; and [`case`], which draws one request of a kind from the seeded generator.

use super::*;

/// A valid submission: every field of `RunRequest` with a value of the right type.
pub(super) const TEMPLATE: &[(&str, &str)] = &[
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

pub(super) fn object(fields: &[(String, String)]) -> String {
    let inner: Vec<String> = fields.iter().map(|(k, v)| format!("\"{k}\":{v}")).collect();
    format!("{{{}}}", inner.join(","))
}

pub(super) fn template() -> Vec<(String, String)> {
    TEMPLATE
        .iter()
        .map(|(k, v)| ((*k).to_owned(), (*v).to_owned()))
        .collect()
}

/// Values of the wrong JSON type for a field (none of them `null` for an `Option` field, which
/// would be valid).
pub(super) fn wrong_types(field: &str) -> &'static [&'static str] {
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
pub(super) fn bad_values(field: &str) -> &'static [&'static str] {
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
pub(super) fn bad_id(rng: &mut Rng) -> String {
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

pub(super) fn bad_index(rng: &mut Rng) -> String {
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
pub(super) const ROUTES: &[(&str, &[&str])] = &[
    ("/", &["GET"]),
    ("/healthz", &["GET"]),
    ("/metrics", &["GET"]),
    ("/openapi.json", &["GET"]),
    ("/api/live", &["GET"]),
    ("/api/events", &["GET"]),
    ("/api/workers", &["GET"]),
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

pub(super) const METHODS: &[&str] = &[
    "GET", "POST", "PUT", "DELETE", "PATCH", "OPTIONS", "TRACE", "FOO", "HEAD",
];

/// Broken HTTP/1.1: bad versions, request lines and headers, and contradictory or broken framing.
pub(super) const BROKEN: &[&[u8]] = &[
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
pub(super) const SOME_ID: &str = "scope-goat-s0-1-0";

/// `route` with its run id and episode index, a frontier id and image number of 1, and a
/// well-formed image hash that names no image.
pub(super) fn fill(route: &str, id: &str, index: &str) -> String {
    route
        .replace("{id}", id)
        .replace("{index}", index)
        .replace("{fid}", "1")
        .replace("{n}", "1")
        .replace("{hash}", &"0f".repeat(32))
}

/// Picks a case by kind; the weights keep every kind well represented in a few thousand.
pub(super) fn case(rng: &mut Rng) -> Case {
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
