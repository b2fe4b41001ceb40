//! A fault storm over loopback: `scope vlm-sim serve` injects faults into 30 % of all attempts
//! (429 with `Retry-After`, 500, hangs past the gateway's attempt timeout, truncated bodies, 7.5 %
//! each), and `scope eval --vlm openai` runs against it. What must hold: the run finishes, every
//! episode is recorded exactly once, and the calls that failed for good as the store records them
//! (exchanges whose status starts with `error`) are exactly the failed calls the run reports
//! (`summary.json`'s `vlm.failed` and the printed table), kind by kind; so do the call counts.
//!
//! Bounded: 3 episodes of tiny settings, injected hangs of 1 s against a 0.3 s attempt timeout,
//! backoffs and honoured `Retry-After` capped at 50 ms.
#![allow(clippy::expect_used, clippy::unwrap_used)] // the harness fails loudly on a broken setup

use serde_json::Value;
use std::collections::BTreeMap;
use std::process::{Command, Stdio};
use std::time::Duration;

const BIN: &str = env!("CARGO_BIN_EXE_scope");
const EPISODES: u32 = 3;

/// Each of the four faults on 7.5 % of attempts: 30 % in all.
const FAULTS: &[&str] = &[
    "vlm.surrogate.faults.rate_429=0.075",
    "vlm.surrogate.faults.rate_500=0.075",
    "vlm.surrogate.faults.rate_timeout=0.075",
    "vlm.surrogate.faults.rate_truncated=0.075",
    "vlm.surrogate.faults.retry_after_s=0.05",
    "vlm.surrogate.faults.hang_s=1.0",
    "vlm.surrogate.time_scale=0.0005",
];

/// The client side: tiny runs, and a gateway that gives up on an attempt quickly and retries
/// fast. Three attempts per call (not the default six) so that some calls fail for good
/// (0.3³ ≈ 2.7 % of them) and the failed-call accounting has something to count. That is far
/// below the run-level failure guard (`eval.max_failed_call_ratio`, 0.5 by default), which is left
/// at its default: the storm must not trip it.
const CLIENT: &[&str] = &[
    "agent.image_width=96",
    "agent.image_height=96",
    "map.frontier.snapshot_size_px=96",
    "runtime.step_budget_min=8",
    "runtime.step_budget_area_factor=0.0",
    "runtime.parallel_episodes=3",
    "vlm.openai.send_grounding=true",
    "vlm.openai.model=\"scope-surrogate\"",
    "vlm.openai.request_timeout_s=5.0",
    "vlm.gateway.max_attempts=3",
    "vlm.gateway.attempt_timeout_s=0.3",
    "vlm.gateway.backoff_base_s=0.01",
    "vlm.gateway.backoff_max_s=0.05",
    "vlm.gateway.retry_after_max_s=0.05",
    "vlm.gateway.breaker_open_s=0.5",
];

fn sets(keys: &[&str]) -> Vec<String> {
    keys.iter()
        .flat_map(|k| ["--set".to_owned(), (*k).to_owned()])
        .collect()
}

/// `scope vlm-sim serve` on a free loopback port, killed when dropped.
struct VlmSim {
    child: std::process::Child,
    addr: String,
}

impl VlmSim {
    fn start() -> VlmSim {
        let port = std::net::TcpListener::bind("127.0.0.1:0")
            .unwrap()
            .local_addr()
            .unwrap()
            .port();
        let addr = format!("127.0.0.1:{port}");
        let child = Command::new(BIN)
            .args(["vlm-sim", "serve", "--addr", &addr])
            .args(sets(FAULTS))
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .unwrap();
        let sim = VlmSim { child, addr };
        // Bounded wait for it to accept connections.
        let up = (0..200).any(|_| {
            std::thread::sleep(Duration::from_millis(50));
            std::net::TcpStream::connect(&sim.addr).is_ok()
        });
        assert!(up, "vlm-sim came up on {}", sim.addr);
        sim
    }
}

impl Drop for VlmSim {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// Failed calls by kind from the printed table's `VLM calls N: kind n (k failed), ...` line.
fn printed_failed(stdout: &str) -> BTreeMap<String, u64> {
    let line = stdout
        .lines()
        .find(|l| l.starts_with("VLM calls "))
        .unwrap_or_else(|| panic!("no VLM calls line in:\n{stdout}"));
    let (_, list) = line.split_once(": ").unwrap();
    list.split(", ")
        .filter_map(|item| {
            let (kind, rest) = item.split_once(' ')?;
            let failed = rest
                .split_once(" (")
                .and_then(|(_, f)| f.strip_suffix(" failed)"))
                .map_or(0, |f| f.parse().unwrap());
            (failed > 0).then(|| (kind.to_owned(), failed))
        })
        .collect()
}

fn by_kind(v: &Value) -> BTreeMap<String, u64> {
    v.as_object()
        .unwrap()
        .iter()
        .map(|(k, n)| (k.clone(), n.as_u64().unwrap()))
        .filter(|(_, n)| *n > 0)
        .collect()
}

#[test]
fn a_30_percent_fault_storm_records_every_episode_once_and_counts_failures_alike() {
    let sim = VlmSim::start();
    let tmp = tempfile::tempdir().unwrap();
    let (out, db) = (tmp.path().join("run"), tmp.path().join("run.db"));
    let base = format!("vlm.openai.base_url=\"http://{}/v1\"", sim.addr);
    let started = std::time::Instant::now();
    let o = Command::new(BIN)
        .args([
            "eval",
            "--vlm",
            "openai",
            "--episodes",
            &EPISODES.to_string(),
        ])
        .arg("--out")
        .arg(&out)
        .arg("--db")
        .arg(&db)
        .args(sets(CLIENT))
        .args(["--set", &base])
        .env_remove("RUST_LOG")
        .output()
        .unwrap();
    let wall = started.elapsed().as_secs_f64();
    drop(sim);
    let stdout = String::from_utf8_lossy(&o.stdout).into_owned();
    let stderr = String::from_utf8_lossy(&o.stderr).into_owned();
    assert!(
        o.status.success(),
        "scope eval failed ({:?}):\n{stdout}\n{stderr}",
        o.status
    );
    assert!(stdout.contains("VLM openai"), "{stdout}");
    let run_id = stdout
        .lines()
        .find_map(|l| l.strip_prefix("scope eval: run "))
        .and_then(|r| r.split_whitespace().next())
        .unwrap()
        .to_owned();

    // Every episode exactly once, finished.
    let store = scope_eval::store::Store::open(&db).unwrap();
    assert!(store.integrity_check().unwrap());
    let eps = store.episodes(&run_id).unwrap();
    assert_eq!(
        eps.iter().map(|e| e.index).collect::<Vec<_>>(),
        (0..EPISODES).collect::<Vec<_>>()
    );
    for e in &eps {
        assert_eq!(
            e.status,
            scope_runtime::record::EpisodeStatus::Finished,
            "episode {}",
            e.index
        );
    }

    // The store's exchanges against the run's own accounting.
    let mut stored_calls: BTreeMap<String, u64> = BTreeMap::new();
    let mut stored_failed: BTreeMap<String, u64> = BTreeMap::new();
    let mut reasons: BTreeMap<String, u64> = BTreeMap::new();
    for e in &eps {
        let ex = store.exchanges(&run_id, e.index).unwrap();
        assert_eq!(ex.len(), e.exchanges.len());
        for x in ex {
            *stored_calls.entry(x.kind.clone()).or_default() += 1;
            if x.status.starts_with("error") {
                *stored_failed.entry(x.kind.clone()).or_default() += 1;
                // The last attempt's error, without request-specific detail.
                let last = x.status.split_once("attempt(s): ").map_or("?", |(_, r)| r);
                let short = last
                    .split_whitespace()
                    .take(3)
                    .collect::<Vec<_>>()
                    .join(" ");
                *reasons.entry(short).or_default() += 1;
            } else {
                assert_eq!(x.status, "ok", "{x:?}");
            }
        }
    }
    let summary: Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).unwrap()).unwrap();
    let summary_calls = by_kind(&summary["vlm"]["calls"]);
    let summary_failed = by_kind(&summary["vlm"]["failed"]);
    let total = |m: &BTreeMap<String, u64>| m.values().sum::<u64>();
    println!(
        "fault_storm: run {run_id}: {EPISODES} episodes recorded once each in {wall:.1} s; \
         {} VLM calls, {} failed for good after 3 attempts ({:.1} %)",
        total(&stored_calls),
        total(&stored_failed),
        100.0 * total(&stored_failed) as f64 / total(&stored_calls).max(1) as f64
    );
    println!("fault_storm: failed calls by kind {stored_failed:?}; reasons {reasons:?}");
    assert_eq!(stored_calls, summary_calls, "calls: store vs summary.json");
    assert_eq!(
        stored_failed, summary_failed,
        "failed: store vs summary.json"
    );
    assert_eq!(
        stored_failed,
        printed_failed(&stdout),
        "failed: store vs printed"
    );
    // At 30 % per attempt and 3 attempts, ~2.7 % of the calls fail for good: with hundreds of
    // calls, some do (so the comparison above compared something).
    assert!(total(&stored_calls) >= 200, "{stored_calls:?}");
    assert!(total(&stored_failed) > 0, "no call failed for good");
}
