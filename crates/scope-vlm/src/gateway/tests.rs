//! Tests of the gateway: backoff, `Retry-After`, the breaker, deadlines, limits, accounting,
//! the cassette and re-asks, on scripted backends and the surrogate under paused time.

use super::*;
use crate::backend::BoxFuture;
use crate::request::{CallKind, Usage};
use crate::surrogate::Surrogate;
use scope_core::config::NoiseProfileKind;
use std::collections::{HashSet, VecDeque};
use std::io::Write;
use std::sync::atomic::{AtomicUsize, Ordering};

/// A scripted backend: pops one outcome per attempt (then answers OK), after `delay`, and
/// logs attempt instants and concurrency.
#[derive(Debug, Default)]
struct Scripted {
    script: Mutex<VecDeque<Result<(), BackendError>>>,
    delay: Duration,
    hang: bool,
    log: Mutex<Vec<Instant>>,
    inflight: AtomicUsize,
    max_inflight: AtomicUsize,
}

impl Scripted {
    fn with(script: Vec<Result<(), BackendError>>) -> Self {
        Self {
            script: Mutex::new(script.into()),
            ..Self::default()
        }
    }
    fn times(&self) -> Vec<Instant> {
        self.log.lock().unwrap().clone()
    }
}

impl VlmBackend for Scripted {
    fn model(&self) -> &str {
        "gpt-4o-2024-11-20"
    }
    fn call<'a>(&'a self, req: &'a VlmRequest) -> BoxFuture<'a, Result<VlmResponse, BackendError>> {
        Box::pin(async move {
            self.log.lock().unwrap().push(Instant::now());
            let n = self.inflight.fetch_add(1, Ordering::SeqCst) + 1;
            self.max_inflight.fetch_max(n, Ordering::SeqCst);
            if self.hang {
                std::future::pending::<()>().await;
            }
            tokio::time::sleep(self.delay).await;
            self.inflight.fetch_sub(1, Ordering::SeqCst);
            let next = self.script.lock().unwrap().pop_front().unwrap_or(Ok(()));
            next.map(|()| VlmResponse {
                text: format!("answer to {}", req.text_len()),
                model: "gpt-4o-2024-11-20".into(),
                usage: Usage {
                    prompt_tokens: 1000,
                    completion_tokens: 100,
                },
                finish_reason: Some("stop".into()),
            })
        })
    }
}

fn req(text: &str) -> VlmRequest {
    VlmRequest::text(CallKind::Potential, text)
}

fn cfg(f: impl FnOnce(&mut GatewayConfig)) -> VlmConfig {
    let mut c = VlmConfig::default();
    c.gateway.backoff_jitter = 0.0;
    f(&mut c.gateway);
    c
}

fn server_err() -> Result<(), BackendError> {
    Err(BackendError::Server {
        status: 500,
        snippet: String::new(),
        url: "u".into(),
    })
}

fn gaps(t: &[Instant]) -> Vec<f64> {
    t.windows(2).map(|w| (w[1] - w[0]).as_secs_f64()).collect()
}

#[tokio::test(start_paused = true)]
async fn backoff_doubles_from_the_base_and_caps() {
    let b = Arc::new(Scripted::with(vec![server_err(); 5]));
    let g = Gateway::new(
        b.clone(),
        &cfg(|g| {
            g.max_attempts = 6;
            g.backoff_max_s = 5.0;
            g.breaker_failures = 0;
        }),
    )
    .unwrap();
    let a = g.call(&req("x")).await.unwrap();
    assert_eq!(a.attempts, 6);
    let got = gaps(&b.times());
    let want = [0.5, 1.0, 2.0, 4.0, 5.0];
    for (g, w) in got.iter().zip(want) {
        assert!((g - w).abs() < 1e-3, "{got:?}");
    }
    // Jitter stays inside [b(1-j), b].
    let g = Gateway::new(b.clone(), &cfg(|g| g.backoff_jitter = 0.5)).unwrap();
    for attempt in 1..6 {
        let d = g.backoff(attempt).as_secs_f64();
        let full = (0.5 * 2f64.powi(attempt as i32 - 1)).min(30.0);
        assert!(d <= full + 1e-9 && d >= full * 0.5 - 1e-9, "{attempt}: {d}");
    }
}

#[tokio::test(start_paused = true)]
async fn retry_after_is_obeyed_and_clamped() {
    let rl = |s: u64| {
        Err(BackendError::RateLimited {
            retry_after: Some(Duration::from_secs(s)),
            url: "u".into(),
        })
    };
    let b = Arc::new(Scripted::with(vec![rl(7), rl(500)]));
    let g = Gateway::new(b.clone(), &cfg(|g| g.retry_after_max_s = 60.0)).unwrap();
    g.call(&req("x")).await.unwrap();
    let got = gaps(&b.times());
    assert!(
        (got[0] - 7.0).abs() < 1e-3 && (got[1] - 60.0).abs() < 1e-3,
        "{got:?}"
    );
    assert_eq!(g.stats().attempt_failures.get("rate_limited"), Some(&2));
    assert_eq!(g.stats().breaker_opens, 0, "429s do not open the breaker");
}

#[tokio::test(start_paused = true)]
async fn final_errors_are_not_retried() {
    let b = Arc::new(Scripted::with(vec![Err(BackendError::Unauthorized {
        url: "u".into(),
    })]));
    let g = Gateway::new(b.clone(), &cfg(|_| {})).unwrap();
    let e = g.call(&req("x")).await.unwrap_err();
    assert!(
        matches!(
            e,
            VlmError::Backend {
                attempts: 1,
                source: BackendError::Unauthorized { .. },
                ..
            }
        ),
        "{e}"
    );
    assert_eq!(b.times().len(), 1);
    let s = g.stats();
    assert_eq!((s.failed, s.failures.len()), (1, 1));
    assert_eq!(s.failures[0].hash, req("x").hash());
}

#[tokio::test(start_paused = true)]
async fn breaker_opens_blocks_then_half_opens_and_closes() {
    let b = Arc::new(Scripted::with(vec![
        server_err(),
        server_err(),
        server_err(),
    ]));
    let g = Gateway::new(
        b.clone(),
        &cfg(|g| {
            g.max_attempts = 1;
            g.breaker_failures = 3;
            g.breaker_open_s = 20.0;
        }),
    )
    .unwrap();
    let t0 = Instant::now();
    for i in 0..3 {
        assert_eq!(g.breaker_open_for(), None, "closed until the third failure");
        assert!(g.call(&req(&format!("f{i}"))).await.is_err());
    }
    assert_eq!(g.stats().breaker_opens, 1);
    assert_eq!(g.breaker_open_for(), Some(Duration::ZERO));
    assert_eq!(g.failure_count(), 3);
    assert!(
        g.failure(0).is_some_and(|f| f.error.contains("500")),
        "{:?}",
        g.failure(0)
    );
    assert!(g.failure(3).is_none());
    // Open: the next call does not reach the backend until 20 s have passed.
    let a = g.call(&req("probe")).await.unwrap();
    let times = b.times();
    assert_eq!(times.len(), 4);
    assert!(
        times[3] - t0 >= Duration::from_secs(20),
        "{:?}",
        times[3] - t0
    );
    assert_eq!(a.attempts, 1);
    assert_eq!(g.breaker_open_for(), None, "a success closes it");
    // Closed again: the next call goes straight through.
    let before = Instant::now();
    g.call(&req("after")).await.unwrap();
    assert_eq!(b.times()[4], before);
    // A failed probe re-opens it.
    b.script
        .lock()
        .unwrap()
        .extend([server_err(), server_err(), server_err(), server_err()]);
    for i in 0..3 {
        let _ = g.call(&req(&format!("g{i}"))).await;
    }
    assert_eq!(g.stats().breaker_opens, 2);
    let reopened = Instant::now();
    let _ = g.call(&req("probe2")).await;
    assert_eq!(g.stats().breaker_opens, 3);
    // A failed probe keeps the unhealthy period running from the first opening.
    let open_for = g.breaker_open_for().unwrap();
    assert!(open_for >= Instant::now() - reopened, "{open_for:?}");
    assert!(open_for >= Duration::from_secs(20), "{open_for:?}");
}

#[tokio::test(start_paused = true)]
async fn deadline_bounds_a_hanging_backend() {
    let b = Arc::new(Scripted {
        hang: true,
        ..Scripted::default()
    });
    let g = Gateway::new(
        b.clone(),
        &cfg(|g| {
            g.attempt_timeout_s = 10.0;
            g.call_deadline_s = 25.0;
            g.max_attempts = 10;
            g.breaker_failures = 0;
        }),
    )
    .unwrap();
    let t0 = Instant::now();
    let e = g.call(&req("x")).await.unwrap_err();
    assert!(matches!(e, VlmError::Deadline { .. }), "{e}");
    let el = t0.elapsed();
    assert!(
        el <= Duration::from_secs(25) && el >= Duration::from_secs(20),
        "{el:?}"
    );
    assert_eq!(g.stats().attempt_failures.get("timeout"), Some(&3));
}

#[tokio::test(start_paused = true)]
async fn concurrency_limit_and_request_bucket_are_respected() {
    let b = Arc::new(Scripted {
        delay: Duration::from_millis(100),
        ..Scripted::default()
    });
    let g = Arc::new(
        Gateway::new(
            b.clone(),
            &cfg(|g| {
                g.max_concurrent = 4;
                g.requests_per_minute = 60;
            }),
        )
        .unwrap(),
    );
    let t0 = Instant::now();
    let hs: Vec<_> = (0..100)
        .map(|i| {
            let g = g.clone();
            tokio::spawn(async move { g.call(&req(&format!("c{i}"))).await })
        })
        .collect();
    for h in hs {
        h.await.unwrap().unwrap();
    }
    assert_eq!(b.max_inflight.load(Ordering::SeqCst), 4);
    // 6 at once (a full bucket), then one per second.
    let el = t0.elapsed().as_secs_f64();
    assert!((93.0..96.0).contains(&el), "{el}");
    let times = b.times();
    for (i, t) in times.iter().enumerate() {
        let in_window = times
            .iter()
            .filter(|u| **u >= *t && **u < *t + Duration::from_secs(60))
            .count();
        assert!(in_window <= 66, "window from call {i}: {in_window}");
    }
}

#[tokio::test(start_paused = true)]
async fn token_bucket_paces_by_estimated_tokens_and_costs_are_accounted() {
    let b = Arc::new(Scripted::default());
    // Each request estimates ~250 tokens (1000 chars); the real use is 1100.
    let g = Gateway::new(b.clone(), &cfg(|g| g.tokens_per_minute = 6000)).unwrap();
    let t0 = Instant::now();
    for i in 0..10 {
        g.call(&req(&format!("{i:01000}"))).await.unwrap();
    }
    // 9 × 1100 + 250 tokens before the last call, 600 in the bucket, 100 per second.
    assert!(
        t0.elapsed() >= Duration::from_secs(90),
        "{:?}",
        t0.elapsed()
    );
    assert!(
        t0.elapsed() <= Duration::from_secs(100),
        "{:?}",
        t0.elapsed()
    );
    let s = g.stats();
    assert_eq!((s.prompt_tokens, s.completion_tokens), (10_000, 1_000));
    // gpt-4o-2024-11-20: 2.5 / 10 USD per million.
    assert!(
        (s.cost_usd - (0.01 * 2.5 + 0.001 * 10.0)).abs() < 1e-9,
        "{}",
        s.cost_usd
    );
}

#[tokio::test(start_paused = true)]
async fn cassette_records_once_and_replays_without_the_backend() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("sub/cassette.jsonl");
    let path_s = path.display().to_string();
    let b = Arc::new(Scripted::default());
    let g = Gateway::new(
        b.clone(),
        &cfg(|g| {
            g.cassette = CassetteMode::Record;
            g.cassette_path = path_s.clone();
        }),
    )
    .unwrap();
    let a1 = g.call(&req("one")).await.unwrap();
    g.call(&req("one")).await.unwrap();
    g.call(&req("two")).await.unwrap();
    assert_eq!(b.times().len(), 3, "record mode always calls");
    assert_eq!(std::fs::read_to_string(&path).unwrap().lines().count(), 2);

    let r = Gateway::new(
        Arc::new(Scripted::default()),
        &cfg(|g| {
            g.cassette = CassetteMode::Replay;
            g.cassette_path = path_s.clone();
        }),
    )
    .unwrap();
    let back = r.call(&req("one")).await.unwrap();
    assert!(back.from_cassette);
    assert_eq!(back.response, a1.response);
    let e = r.call(&req("three")).await.unwrap_err();
    let msg = e.to_string();
    assert!(matches!(e, VlmError::CassetteMiss { .. }));
    assert!(
        msg.contains(&req("three").hash().to_string()) && msg.contains("potential"),
        "{msg}"
    );

    // record-or-replay: hits from the file, misses go to the backend and are appended.
    let b3 = Arc::new(Scripted::default());
    let rr = Gateway::new(
        b3.clone(),
        &cfg(|g| {
            g.cassette = CassetteMode::RecordOrReplay;
            g.cassette_path = path_s.clone();
        }),
    )
    .unwrap();
    assert!(rr.call(&req("two")).await.unwrap().from_cassette);
    assert!(!rr.call(&req("three")).await.unwrap().from_cassette);
    assert_eq!(b3.times().len(), 1);
    // A torn last line (a crash mid-write) is skipped.
    std::fs::OpenOptions::new()
        .append(true)
        .open(&path)
        .unwrap()
        .write_all(b"{\"hash\":\"ab")
        .unwrap();
    assert_eq!(Cassette::open(&path, false).unwrap().len(), 3);
    // Replay of a missing file is an error naming it.
    let e = Cassette::open(&dir.path().join("nope.jsonl"), false).unwrap_err();
    assert!(e.to_string().contains("nope.jsonl"));
}

#[tokio::test(start_paused = true)]
async fn call_parsed_reasks_with_the_corrective_note() {
    let mut c = VlmConfig::default();
    c.surrogate.profile = NoiseProfileKind::Oracle;
    let g = Gateway::new(Arc::new(Surrogate::new(&c.surrogate)), &c).unwrap();
    let seen = Mutex::new(Vec::new());
    let r = g
        .call_parsed(req("x"), 3, |t| {
            seen.lock().unwrap().push(t.to_owned());
            if seen.lock().unwrap().len() < 2 {
                Err(ParseError {
                    message: "m".into(),
                    note: "say Frontier".into(),
                })
            } else {
                Ok(t.len())
            }
        })
        .await
        .unwrap();
    assert_eq!(r.asks, 2);
    let e = g
        .call_parsed(req("y"), 2, |_| {
            Err::<(), _>(ParseError {
                message: "bad".into(),
                note: "n".into(),
            })
        })
        .await
        .unwrap_err();
    assert!(matches!(e, AskError::Unparseable { asks: 2, .. }), "{e}");
}

/// 10 000 calls through the surrogate with 20% injected faults: every call ends answered or
/// recorded failed, and the cassette holds each answered request exactly once.
#[tokio::test(start_paused = true)]
async fn ten_thousand_calls_under_twenty_percent_faults_lose_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("c.jsonl");
    let mut c = VlmConfig::default();
    c.surrogate.time_scale = 0.1;
    c.surrogate.faults.rate_429 = 0.05;
    c.surrogate.faults.retry_after_s = 1.0;
    c.surrogate.faults.rate_500 = 0.05;
    c.surrogate.faults.rate_timeout = 0.05;
    c.surrogate.faults.rate_truncated = 0.05;
    c.gateway.max_concurrent = 256;
    c.gateway.max_attempts = 3;
    c.gateway.attempt_timeout_s = 5.0;
    c.gateway.breaker_failures = 0;
    c.gateway.cassette = CassetteMode::Record;
    c.gateway.cassette_path = path.display().to_string();
    let g = Arc::new(Gateway::new(Arc::new(Surrogate::new(&c.surrogate)), &c).unwrap());
    let n = 10_000;
    let hs: Vec<_> = (0..n)
        .map(|i| {
            let g = g.clone();
            // 1% of requests are exact duplicates of another one.
            let text = if i % 100 == 99 {
                format!("call {}", i - 1)
            } else {
                format!("call {i}")
            };
            tokio::spawn(async move {
                let r = req(&text);
                (r.hash(), g.call(&r).await)
            })
        })
        .collect();
    let (mut ok, mut failed) = (HashSet::new(), 0u64);
    let mut answered = 0u64;
    for h in hs {
        let (hash, res) = h.await.unwrap();
        match res {
            Ok(a) => {
                assert_eq!(a.hash, hash);
                answered += 1;
                ok.insert(hash);
            }
            Err(_) => failed += 1,
        }
    }
    let s = g.stats();
    assert_eq!(answered + failed, n as u64);
    assert_eq!(
        (s.calls, s.answered, s.failed),
        (n as u64, answered, failed)
    );
    assert_eq!(s.failures.len() as u64, failed);
    assert!(failed > 0 && failed < 300, "failed {failed}");
    assert!(
        s.attempt_failures.values().sum::<u64>() > 1500,
        "{:?}",
        s.attempt_failures
    );
    let text = std::fs::read_to_string(&path).unwrap();
    let hashes: Vec<&str> = text
        .lines()
        .map(|l| {
            let v: serde_json::Value = serde_json::from_str(l).unwrap();
            let h = v["hash"].as_str().unwrap().to_owned();
            &l[l.find(&h).unwrap()..l.find(&h).unwrap() + 64]
        })
        .collect();
    let unique: HashSet<&str> = hashes.iter().copied().collect();
    assert_eq!(unique.len(), hashes.len(), "duplicated cassette entries");
    assert_eq!(unique.len(), ok.len());
    for h in &ok {
        assert!(unique.contains(h.to_string().as_str()));
    }
}
