//! End-to-end tests of `scope eval`: the actor runtime on generated houses with the surrogate
//! VLM, at a tiny image size and time scale so each run takes seconds. They check what a user
//! relies on: the same seed gives the same results under either schedule and over HTTP, an
//! actor panic fails its own episode only, shared memory is left clean, and decisions depend
//! on the VLM (an oracle surrogate beats a weak one).
#![allow(clippy::expect_used, clippy::unwrap_used)] // the harness fails loudly on a broken setup

#[path = "../support/mod.rs"]
mod support;

mod faults;
mod method;
mod schedules;
mod store;
mod transcripts;

use serde_json::Value;
use std::path::Path;
use std::process::{Command, Output};

/// Small, fast settings: 128² views, latencies ×0.0005, 12 steps per subtask.
const SMALL: &[&str] = &[
    "--set",
    "agent.image_width=128",
    "--set",
    "agent.image_height=128",
    "--set",
    "map.frontier.snapshot_size_px=128",
    "--set",
    "vlm.surrogate.time_scale=0.0005",
    "--set",
    "runtime.step_budget_min=12",
    "--set",
    "runtime.step_budget_area_factor=0.0",
];

/// The result store of a test run: beside its results directory.
fn db_of(out: &Path) -> std::path::PathBuf {
    out.with_extension("db")
}

fn eval(out: &Path, extra: &[&str]) -> (Output, u32) {
    let (o, pid, _) = eval_watching_shm(out, extra);
    (o, pid)
}

/// Runs `scope eval` and, while it runs, looks for its shared-memory files (recursively, in
/// /dev/shm and iceoryx2's root); returns the most it saw at once, so a leak check can first
/// assert that the files it looks for existed at all.
fn eval_watching_shm(out: &Path, extra: &[&str]) -> (Output, u32, usize) {
    let db = db_of(out);
    let mut args = vec![
        "eval",
        "--out",
        out.to_str().unwrap(),
        "--db",
        db.to_str().unwrap(),
    ];
    args.extend_from_slice(SMALL);
    args.extend_from_slice(extra);
    let mut child = Command::new(env!("CARGO_BIN_EXE_scope"))
        .args(&args)
        .env_remove("RUST_LOG")
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .expect("the scope binary runs");
    let pid = child.id();
    let read = |mut r: Box<dyn std::io::Read + Send>| {
        std::thread::spawn(move || {
            let mut buf = Vec::new();
            r.read_to_end(&mut buf).expect("read the child's output");
            buf
        })
    };
    let out_t = read(Box::new(child.stdout.take().unwrap()));
    let err_t = read(Box::new(child.stderr.take().unwrap()));
    let mut seen = 0;
    let status = loop {
        if let Some(st) = child.try_wait().expect("wait for scope eval") {
            break st;
        }
        seen = seen.max(shm_left(pid).len());
        std::thread::sleep(std::time::Duration::from_millis(20));
    };
    let output = Output {
        status,
        stdout: out_t.join().unwrap(),
        stderr: err_t.join().unwrap(),
    };
    (output, pid, seen)
}

fn lines(path: &Path) -> Vec<Value> {
    std::fs::read_to_string(path)
        .unwrap_or_else(|e| panic!("{}: {e}", path.display()))
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect()
}

/// Subtask rows without what depends on the clock (latencies).
fn comparable(out: &Path) -> Vec<Value> {
    let mut rows = lines(&out.join("subtasks.jsonl"));
    for r in &mut rows {
        let v = r["vlm"].as_object_mut().unwrap();
        v.remove("latency_s");
        v.remove("critical_s");
    }
    rows.sort_by_key(|r| (r["episode_index"].as_u64(), r["subtask"].as_u64()));
    rows
}

fn ok(o: &Output) -> String {
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        o.status.success(),
        "scope eval failed ({:?}):\n{err}",
        o.status
    );
    String::from_utf8_lossy(&o.stdout).into_owned()
}

/// The run's files in /dev/shm and iceoryx2's root path, searched recursively (the CLI's
/// iceoryx2 prefix is `scope_<pid>_`).
fn shm_left(pid: u32) -> Vec<String> {
    scope_runtime::transport::leftover_files(&format!("scope_{pid}_"))
        .into_iter()
        .map(|p| p.display().to_string())
        .collect()
}

/// The run id `scope eval` printed.
fn run_id_of(stdout: &str) -> String {
    stdout
        .lines()
        .find_map(|l| l.strip_prefix("scope eval: run "))
        .and_then(|l| l.split_whitespace().next())
        .expect("the run id is printed")
        .to_owned()
}
