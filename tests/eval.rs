//! End-to-end tests of `scope eval`: the actor runtime on generated houses with the surrogate
//! VLM, at a tiny image size and time scale so each run takes seconds. They check what a user
//! relies on: the same seed gives the same results under either schedule and over HTTP, an
//! actor panic fails its own episode only, shared memory is left clean, and decisions depend
//! on the VLM (an oracle surrogate beats a weak one).
#![allow(clippy::expect_used, clippy::unwrap_used)] // the harness fails loudly on a broken setup

mod support;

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

#[test]
fn serial_and_concurrent_schedules_give_identical_results_and_leave_shm_clean() {
    let tmp = tempfile::tempdir().unwrap();
    let (a, b) = (tmp.path().join("concurrent"), tmp.path().join("serial"));
    let (oa, pa, seen_a) = eval_watching_shm(
        &a,
        &[
            "--episodes",
            "2",
            "--schedule",
            "concurrent",
            "--parallel",
            "2",
        ],
    );
    let table = ok(&oa);
    let (ob, pb, seen_b) = eval_watching_shm(&b, &["--episodes", "2", "--schedule", "serial"]);
    ok(&ob);
    assert!(table.contains("SR %"), "summary table printed:\n{table}");
    let (ra, rb) = (comparable(&a), comparable(&b));
    assert!(ra.len() >= 2, "both episodes recorded subtasks");
    assert_eq!(
        ra, rb,
        "same seed, different schedule: same trajectories and decisions"
    );
    let sa: Value =
        serde_json::from_str(&std::fs::read_to_string(a.join("summary.json")).unwrap()).unwrap();
    let sb: Value =
        serde_json::from_str(&std::fs::read_to_string(b.join("summary.json")).unwrap()).unwrap();
    for k in ["overall", "by_goal", "subtasks", "steps", "finished"] {
        assert_eq!(sa[k], sb[k], "summary field {k}");
    }
    assert!(sa["vlm"]["calls"]["potential"].as_u64().unwrap() > 0);
    assert!(a.join("config.toml").exists());
    assert!(
        seen_a > 0 && seen_b > 0,
        "the runs' shared-memory files were seen while they ran ({seen_a}, {seen_b}): the \
         leak check looks in the right place"
    );
    for pid in [pa, pb] {
        assert_eq!(
            shm_left(pid),
            Vec::<String>::new(),
            "nothing of the run left in shared memory"
        );
    }
}

#[test]
fn an_actor_panic_fails_its_episode_only() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("panic");
    let (o, pid, seen) = eval_watching_shm(
        &out,
        &[
            "--episodes",
            "3",
            "--set",
            "runtime.fault.panic_episode=1",
            "--set",
            "runtime.fault.panic_actor=\"perception\"",
            "--set",
            "runtime.fault.panic_step=2",
        ],
    );
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(
        o.status.code(),
        Some(1),
        "failed episodes make the exit code 1:\n{err}"
    );
    assert!(!err.contains("the run stopped"), "the run went on:\n{err}");
    let eps = lines(&out.join("episodes.jsonl"));
    assert_eq!(eps.len(), 3, "every episode recorded exactly once");
    for e in &eps {
        let idx = e["index"].as_u64().unwrap();
        if idx == 1 {
            assert_eq!(e["status"]["status"], "failed");
            let reason = e["status"]["reason"].as_str().unwrap();
            assert!(
                reason.contains("perception panicked"),
                "reason names the actor: {reason}"
            );
            assert!(
                reason.contains("injected fault"),
                "reason carries the panic: {reason}"
            );
        } else {
            assert_eq!(e["status"]["status"], "finished", "episode {idx}: {e}");
        }
    }
    let subs = lines(&out.join("subtasks.jsonl"));
    assert!(subs.iter().any(|s| s["episode_index"] == 0));
    assert!(subs.iter().any(|s| s["episode_index"] == 2));
    assert!(
        seen > 0,
        "the run's shared-memory files were seen while it ran"
    );
    assert_eq!(shm_left(pid), Vec::<String>::new());
}

/// Variants are data: a file in the operator's variants directory runs as a variant, and an
/// unknown name lists what there is.
#[test]
fn a_new_variant_file_runs_as_a_variant() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("variants");
    std::fs::create_dir(&dir).unwrap();
    std::fs::write(
        dir.join("scope-two-tries.toml"),
        "# SCOPE with two decision attempts\n[method.policy]\nmax_attempts = 2\n",
    )
    .unwrap();
    let set = format!("eval.variants_dir={:?}", dir.display().to_string());
    let out = tmp.path().join("two");
    let (o, _) = eval(
        &out,
        &[
            "--episodes",
            "1",
            "--variant",
            "scope-two-tries",
            "--set",
            &set,
        ],
    );
    let table = ok(&o);
    assert!(table.contains("variant scope-two-tries"), "{table}");
    let cfg = std::fs::read_to_string(out.join("config.toml")).unwrap();
    let cfg: toml::Table = toml::from_str(&cfg).unwrap();
    assert_eq!(
        cfg["method"]["policy"]["max_attempts"].as_integer(),
        Some(2)
    );
    let (o, _) = eval(
        &tmp.path().join("nope"),
        &["--variant", "scope-three-tries", "--set", &set],
    );
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(
        err.contains("scope-three-tries")
            && err.contains("scope-two-tries")
            && err.contains("3dmem"),
        "{err}"
    );
}

/// Issue 13: an OpenAI-compatible endpoint that answers every call with HTTP 400 "finished"
/// once made a run "finish" in a second with exit code 0 and SR 11 %.
#[test]
fn a_broken_vlm_endpoint_fails_the_run_instead_of_passing_for_a_weak_agent() {
    let broken = support::catcher::Catcher::start(
        400,
        r#"{"error":{"message":"finished","type":"invalid_request_error"}}"#,
    );
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("broken");
    let base = format!("vlm.openai.base_url=\"{}\"", broken.base_url());
    let (o, _) = eval(
        &out,
        &[
            "--episodes",
            "3",
            "--parallel",
            "1",
            "--vlm",
            "openai",
            "--set",
            &base,
            "--set",
            "eval.min_calls_for_failure_ratio=10",
        ],
    );
    let (stdout, stderr) = (
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr),
    );
    assert_eq!(o.status.code(), Some(1), "a failed run exits 1:\n{stderr}");
    assert!(
        stderr.contains(&broken.base_url())
            && stderr.contains("400")
            && stderr.contains("finished"),
        "the message names the endpoint and the first error:\n{stderr}"
    );
    assert!(
        !stdout.contains("SR %"),
        "no metrics are printed as a result:\n{stdout}"
    );
    assert!(!out.join("metrics.json").exists());
    assert!(
        std::fs::read_to_string(out.join("FAILED"))
            .unwrap()
            .contains("400")
    );
    assert!(
        !broken.requests().is_empty(),
        "the endpoint was really called"
    );
    // The store says failed, with the reason; report and compare mark it.
    let db = db_of(&out);
    let store = scope_eval::store::Store::open(&db).unwrap();
    let run = store.list_runs().unwrap().remove(0);
    assert_eq!(run.status, scope_eval::store::RunStatus::Failed);
    let why = store.run_failure(&run.run_id).unwrap().unwrap();
    assert!(why.contains(&broken.base_url()), "{why}");
    drop(store);
    let scope = |args: &[&str]| {
        Command::new(env!("CARGO_BIN_EXE_scope"))
            .args(args)
            .output()
            .unwrap()
    };
    let rep = tmp.path().join("report");
    let r = scope(&[
        "report",
        &run.run_id,
        "--db",
        db.to_str().unwrap(),
        "--out",
        rep.to_str().unwrap(),
    ]);
    assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
    let md = std::fs::read_to_string(rep.join("report.md")).unwrap();
    assert!(
        md.contains("FAILED RUN") && md.contains("not a result"),
        "{md}"
    );
    let c = scope(&[
        "compare",
        &run.run_id,
        &run.run_id,
        "--db",
        db.to_str().unwrap(),
    ]);
    let text = String::from_utf8_lossy(&c.stdout);
    assert!(
        text.contains(&format!("run {} (scope) FAILED, not compared", run.run_id)),
        "{text}\n{}",
        String::from_utf8_lossy(&c.stderr)
    );
}

#[test]
fn the_openai_backend_against_vlm_sim_matches_the_in_process_surrogate() {
    let port = std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    let addr = format!("127.0.0.1:{port}");
    let mut server = Command::new(env!("CARGO_BIN_EXE_scope"))
        .args(["vlm-sim", "serve", "--addr", &addr])
        .args(["--set", "vlm.surrogate.time_scale=0.0005"])
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    // Wait for the server to accept connections (bounded, against a hang).
    let mut up = false;
    for _ in 0..200 {
        if std::net::TcpStream::connect(&addr).is_ok() {
            up = true;
            break;
        }
        std::thread::sleep(std::time::Duration::from_millis(50));
    }
    let tmp = tempfile::tempdir().unwrap();
    let (a, b) = (tmp.path().join("inproc"), tmp.path().join("http"));
    let base = format!("vlm.openai.base_url=\"http://{addr}/v1\"");
    let result = std::panic::catch_unwind(|| {
        assert!(up, "vlm-sim came up on {addr}");
        let (oa, _) = eval(&a, &["--episodes", "1"]);
        ok(&oa);
        let (ob, _) = eval(
            &b,
            &[
                "--episodes",
                "1",
                "--vlm",
                "openai",
                "--set",
                &base,
                "--set",
                "vlm.openai.send_grounding=true",
                "--set",
                "vlm.openai.model=\"scope-surrogate\"",
            ],
        );
        let table = ok(&ob);
        assert!(table.contains("VLM openai"), "{table}");
        let strip = |mut rows: Vec<Value>| {
            for r in &mut rows {
                r["vlm"].as_object_mut().unwrap().remove("cost_usd");
            }
            rows
        };
        assert_eq!(strip(comparable(&a)), strip(comparable(&b)));
    });
    let _ = server.kill();
    let _ = server.wait();
    if let Err(p) = result {
        std::panic::resume_unwind(p);
    }
}

#[test]
fn nearest_frontier_runs_and_an_oracle_vlm_beats_a_weak_one() {
    let tmp = tempfile::tempdir().unwrap();
    let nf = tmp.path().join("nf");
    let (o, _) = eval(&nf, &["--episodes", "2", "--variant", "nearest-frontier"]);
    ok(&o);
    let rows = lines(&nf.join("subtasks.jsonl"));
    assert!(!rows.is_empty());
    assert!(
        rows.iter()
            .all(|r| r["vlm"]["calls"].get("potential").is_none()),
        "nearest-frontier makes no potential calls"
    );
    // SR and the share of correct object choices over 12 episodes (100 subtasks) with 30-step
    // subtasks at 96² (the two profiles run at once). Measured: oracle SR 67.0 with 100 % right
    // choices, weak 48.0 and 83.3 %. Four episodes (34 subtasks) were too few: SR has a
    // sampling error of about ±8 points there, and the oracle's margin swung from +14.7 to −5.9
    // over small changes of the agent that moved where the weak profile's draws land.
    let run = |profile: &str| -> (f64, f64) {
        let out = tmp.path().join(profile);
        let set = format!("vlm.surrogate.profile=\"{profile}\"");
        let (o, _) = eval(
            &out,
            &[
                "--episodes",
                "12",
                "--set",
                &set,
                "--set",
                "runtime.step_budget_min=30",
                "--set",
                "agent.image_width=96",
                "--set",
                "agent.image_height=96",
                "--set",
                "map.frontier.snapshot_size_px=96",
            ],
        );
        ok(&o);
        let s: Value =
            serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).unwrap())
                .unwrap();
        let rows = lines(&out.join("subtasks.jsonl"));
        let chosen: Vec<bool> = rows
            .iter()
            .filter_map(|r| r["chosen_correct"].as_bool())
            .collect();
        let correct =
            100.0 * chosen.iter().filter(|c| **c).count() as f64 / chosen.len().max(1) as f64;
        (s["overall"]["sr"].as_f64().unwrap(), correct)
    };
    let ((oracle_sr, oracle_ok), (weak_sr, weak_ok)) = std::thread::scope(|sc| {
        let oracle = sc.spawn(|| run("oracle"));
        let weak = run("weak");
        (oracle.join().unwrap(), weak)
    });
    assert!(
        oracle_sr > weak_sr,
        "oracle SR {oracle_sr:.1} should beat weak SR {weak_sr:.1}"
    );
    assert!(
        oracle_ok >= weak_ok + 10.0,
        "oracle picks the right object {oracle_ok:.0}% of the time, weak {weak_ok:.0}%"
    );
}

#[test]
fn an_aeqa_run_reports_llm_match_and_the_ece_of_its_answers() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("aeqa");
    let (o, _) = eval(&out, &["--benchmark", "aeqa", "--episodes", "3"]);
    ok(&o);
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(stdout.contains("LLM-Match"), "{stdout}");
    assert!(stdout.contains("ECE of final answers"), "{stdout}");
    let m: Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("metrics.json")).unwrap()).unwrap();
    let cal = &m["eqa_calibration"];
    let (n, skipped) = (cal["n"].as_u64().unwrap(), cal["skipped"].as_u64().unwrap());
    assert_eq!(n + skipped, 3, "{cal}");
    let ece = cal["ece"].as_f64().unwrap();
    assert!((0.0..=100.0).contains(&ece), "{ece}");
    // Generated questions know their evidence: LLM-SPL has a d_gt for each (METHOD.md §10).
    let lm = &m["llm_match"];
    assert_eq!(lm["without_d_gt"].as_u64(), Some(0), "{lm}");
    assert!(lm["llm_spl"].as_f64().unwrap() <= lm["llm_match"].as_f64().unwrap() + 1e-9);
    let rows = lines(&out.join("subtasks.jsonl"));
    assert!(
        rows.iter().all(|r| r["d_gt_m"].as_f64().is_some()),
        "a question without d_gt"
    );
    // Questions are not GOAT subtasks: their evidence points judge no success.
    assert!(
        rows.iter()
            .all(|r| r["success"].is_null() && r["spl"].is_null())
    );
    // The answered, marked questions are binned (those with a stated confidence).
    let marked = m["marks"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|x| !x.is_null())
        .count() as u64;
    assert!(
        n <= marked && (marked == 0 || n > 0),
        "{n} binned of {marked} marked: {m}"
    );
}

#[test]
fn an_eqa_answer_from_an_older_snapshot_is_walked_to_before_answering() {
    // House 1's question is answered from a snapshot taken earlier, away from where the agent
    // then stands: steps without a decision follow the answer while the agent walks to within
    // observe_distance_aeqa_m of that snapshot's observation point (METHOD.md §14). Found by
    // scanning generated questions; a change of the agent may move it to another house.
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("walk");
    let (o, _) = eval(
        &out,
        &[
            "--benchmark",
            "aeqa",
            "--episodes",
            "2",
            "--variant",
            "3dmem",
            "--set",
            "map.frontier.snapshot_size_px=360",
        ],
    );
    ok(&o);
    let rows = lines(&out.join("subtasks.jsonl"));
    let walked: Vec<(u64, u64)> = rows
        .iter()
        .filter(|r| r["answer"].is_string())
        .map(|r| {
            let decided: std::collections::BTreeSet<u64> = r["decisions"]
                .as_array()
                .unwrap()
                .iter()
                .filter_map(|d| d["step"].as_u64())
                .collect();
            (r["steps"].as_u64().unwrap(), decided.len() as u64)
        })
        .filter(|(steps, decided)| steps > decided)
        .collect();
    assert!(!walked.is_empty(), "no answer was walked to: {rows:?}");
}

#[test]
fn decision_prompts_send_every_shown_object_with_its_crop() {
    // The same episode with and without crops: a decision that shows snapshots sends one image
    // more per shown object (METHOD.md §8, §14), so across the run the crop run sends more.
    let tmp = tempfile::tempdir().unwrap();
    let images = |name: &str, extra: &[&str]| -> (usize, usize) {
        let out = tmp.path().join(name);
        let mut args = vec!["--episodes", "1"];
        args.extend_from_slice(extra);
        let (o, _) = eval(&out, &args);
        ok(&o);
        let store = scope_eval::store::Store::open(db_of(&out)).unwrap();
        let run = store.list_runs().unwrap().remove(0).run_id;
        let ex = store.exchanges(&run, 0).unwrap();
        let decisions: Vec<_> = ex.iter().filter(|e| e.kind == "decision-goat").collect();
        assert!(!decisions.is_empty());
        (
            decisions.iter().map(|e| e.image_hashes.len()).sum(),
            decisions.len(),
        )
    };
    let (with, n_with) = images("crops", &[]);
    let (without, n_without) = images("names", &["--set", "map.snapshot.object_crops=false"]);
    assert!(
        with as f64 / n_with as f64 > without as f64 / n_without as f64 + 0.5,
        "images per decision: {with}/{n_with} with crops, {without}/{n_without} without"
    );
}

#[test]
fn bad_eval_input_is_named() {
    let tmp = tempfile::tempdir().unwrap();
    let (o, _) = eval(&tmp.path().join("x"), &["--variant", "nope"]);
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("unknown variant `nope`"));
    // A results directory that already holds a run is not overwritten.
    let out = tmp.path().join("used");
    std::fs::create_dir_all(&out).unwrap();
    std::fs::write(out.join("summary.json"), "{}").unwrap();
    let (o, _) = eval(&out, &["--episodes", "1"]);
    assert_eq!(o.status.code(), Some(2));
    assert_eq!(
        std::fs::read_to_string(out.join("summary.json")).unwrap(),
        "{}"
    );
    // A dataset without its scenes (GOAT-Bench files naming HM3D meshes) says so.
    let fixture_dir = tempfile::tempdir().unwrap();
    let data = scope_sim::episodes::fixture::write_fixture(fixture_dir.path())
        .unwrap()
        .root;
    let (o, _) = eval(
        &tmp.path().join("real"),
        &["--dataset", data.to_str().unwrap()],
    );
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(err.contains("Habitat bridge"), "{err}");
}

#[test]
fn throughput_bench_runs_both_schedules_and_reports_the_bound() {
    let o = Command::new(env!("CARGO_BIN_EXE_scope"))
        .args([
            "bench",
            "throughput",
            "--episodes",
            "2",
            "--parallel",
            "2",
            "--steps",
            "2",
            "--image-size",
            "96",
            "--memory-episodes",
            "0",
            "--time-factor",
            "0.002",
        ])
        .env_remove("RUST_LOG")
        .output()
        .expect("scope bench runs");
    let out = String::from_utf8_lossy(&o.stdout);
    assert!(
        o.status.success(),
        "{out}\n{}",
        String::from_utf8_lossy(&o.stderr)
    );
    for want in [
        "results identical across schedules: yes",
        "speed-up concurrent vs serial",
        "lower bound",
        "mean calls in flight",
        "projection:",
    ] {
        assert!(out.contains(want), "missing `{want}` in:\n{out}");
    }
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

#[test]
fn a_run_killed_with_sigkill_resumes_without_redoing_episodes() {
    let tmp = tempfile::tempdir().unwrap();
    // The uninterrupted reference.
    let whole = tmp.path().join("whole");
    let (o, _) = eval(&whole, &["--episodes", "4", "--parallel", "2"]);
    ok(&o);
    // The same run, killed once an episode is recorded.
    let cut = tmp.path().join("cut");
    let db = db_of(&cut);
    let mut args: Vec<String> = ["eval", "--episodes", "4", "--parallel", "2", "--out"]
        .iter()
        .map(|s| (*s).to_owned())
        .collect();
    args.push(cut.to_str().unwrap().to_owned());
    args.push("--db".to_owned());
    args.push(db.to_str().unwrap().to_owned());
    args.extend(SMALL.iter().map(|s| (*s).to_owned()));
    let mut child = Command::new(env!("CARGO_BIN_EXE_scope"))
        .args(&args)
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    let lines_now = |p: &Path| std::fs::read_to_string(p).map_or(0, |t| t.lines().count());
    let mut waited = 0;
    while lines_now(&cut.join("episodes.jsonl")) < 1 && waited < 1200 {
        std::thread::sleep(std::time::Duration::from_millis(50));
        waited += 1;
    }
    child.kill().unwrap(); // SIGKILL
    let _ = child.wait();
    let recorded = lines_now(&cut.join("episodes.jsonl"));
    assert!(
        (1..4).contains(&recorded),
        "killed mid-run: {recorded} of 4 episodes recorded"
    );
    // The run id is the results directory's run in the store.
    let store = scope_eval::store::Store::open(&db).unwrap();
    let runs = store.list_runs().unwrap();
    assert_eq!(runs.len(), 1);
    let run_id = runs[0].run_id.clone();
    drop(store);
    let o = Command::new(env!("CARGO_BIN_EXE_scope"))
        .args(["eval", "--resume", &run_id, "--db", db.to_str().unwrap()])
        .output()
        .unwrap();
    let out = ok(&o);
    assert_eq!(run_id_of(&out), run_id);
    let store = scope_eval::store::Store::open(&db).unwrap();
    assert!(store.integrity_check().unwrap(), "PRAGMA integrity_check");
    let eps = store.episodes(&run_id).unwrap();
    let idx: Vec<u32> = eps.iter().map(|e| e.index).collect();
    assert_eq!(idx, vec![0, 1, 2, 3], "every episode exactly once");
    // Metrics equal the uninterrupted run's.
    let read = |p: &Path| -> Value {
        serde_json::from_str(&std::fs::read_to_string(p.join("summary.json")).unwrap()).unwrap()
    };
    let (a, b) = (read(&whole), read(&cut));
    for k in ["overall", "by_goal", "subtasks", "steps", "finished"] {
        assert_eq!(a[k], b[k], "summary field {k}");
    }
    assert_eq!(comparable(&whole), comparable(&cut));
    // An unknown run id is refused, naming it.
    let o = Command::new(env!("CARGO_BIN_EXE_scope"))
        .args([
            "eval",
            "--resume",
            "no-such-run",
            "--db",
            db.to_str().unwrap(),
        ])
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("no-such-run"));
}

#[test]
fn a_foreign_or_corrupt_store_is_refused_and_left_alone() {
    let tmp = tempfile::tempdir().unwrap();
    let db = tmp.path().join("notes.db");
    let junk: Vec<u8> = (0..4096u32).map(|i| (i * 31 % 251) as u8).collect();
    std::fs::write(&db, &junk).unwrap();
    let o = Command::new(env!("CARGO_BIN_EXE_scope"))
        .args(["eval", "--episodes", "1", "--db", db.to_str().unwrap()])
        .args(["--out", tmp.path().join("o").to_str().unwrap()])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(err.contains("notes.db"), "{err}");
    assert_eq!(std::fs::read(&db).unwrap(), junk, "nothing overwritten");
}

#[test]
fn report_and_compare_read_the_store() {
    let tmp = tempfile::tempdir().unwrap();
    let db = tmp.path().join("runs.db");
    let mut ids = Vec::new();
    for (variant, seed) in [
        ("scope", "0"),
        ("scope", "1"),
        ("3dmem", "0"),
        ("3dmem", "1"),
    ] {
        let out = tmp.path().join(format!("{variant}-{seed}"));
        let mut args = vec![
            "eval",
            "--episodes",
            "2",
            "--variant",
            variant,
            "--seed",
            seed,
            "--out",
            out.to_str().unwrap(),
            "--db",
            db.to_str().unwrap(),
        ];
        args.extend_from_slice(SMALL);
        let o = Command::new(env!("CARGO_BIN_EXE_scope"))
            .args(&args)
            .output()
            .unwrap();
        ids.push(run_id_of(&ok(&o)));
    }
    let o = Command::new(env!("CARGO_BIN_EXE_scope"))
        .args(["report", &ids[0], "--db", db.to_str().unwrap()])
        .output()
        .unwrap();
    ok(&o);
    let dir = tmp.path().join("scope-0").join("report");
    for f in [
        "report.md",
        "report.json",
        "sr_spl.png",
        "reliability.png",
        "latency.png",
        "tokens.png",
        "sr_spl.svg",
    ] {
        assert!(dir.join(f).exists(), "{f} written");
    }
    let img = image::open(dir.join("latency.png")).unwrap();
    assert_eq!((img.width(), img.height()), (800, 480));
    let md = std::fs::read_to_string(dir.join("report.md")).unwrap();
    let maps: Vec<String> = std::fs::read_dir(dir.join("maps"))
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    assert!(
        maps.iter().any(|m| !m.contains("-agent")),
        "a ground-truth trajectory map in {maps:?}"
    );
    // The agent's own map of every subtask: occupancy, frontiers, potential layer, path, goals.
    let agent: Vec<&String> = maps.iter().filter(|m| m.ends_with("-agent.png")).collect();
    assert!(!agent.is_empty(), "no agent maps in {maps:?}");
    let a = image::open(dir.join("maps").join(agent[0]))
        .unwrap()
        .to_rgb8();
    let colours: std::collections::BTreeSet<[u8; 3]> = a.pixels().map(|p| p.0).collect();
    assert!(
        colours.len() >= 4,
        "an agent map with {} colours",
        colours.len()
    );
    assert!(
        md.contains("-agent.png"),
        "agent maps linked from report.md"
    );
    assert!(md.contains("SR %") && md.contains("ECE"), "{md}");
    let json: Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("report.json")).unwrap()).unwrap();
    assert!(
        json["latency"]["decision-goat"][0].as_u64().unwrap() > 0,
        "latencies from the exchanges"
    );
    let mut args = vec!["compare".to_owned()];
    args.extend(ids.iter().cloned());
    args.extend(["--db".to_owned(), db.to_str().unwrap().to_owned()]);
    let o = Command::new(env!("CARGO_BIN_EXE_scope"))
        .args(&args)
        .output()
        .unwrap();
    let out = ok(&o);
    assert!(
        out.contains("scope") && out.contains("3dmem") && out.contains('±'),
        "{out}"
    );
    // Paired by what an episode is: seed 0 ran houses 0 and 1, seed 1 houses 1 and 2, so each
    // variant has 3 distinct episodes, house 1's averaged over its two runs, and the variants
    // share all 3.
    let store = scope_eval::store::Store::open(&db).unwrap();
    let mut seen: std::collections::BTreeMap<
        String,
        std::collections::BTreeMap<(String, String), u32>,
    > = Default::default();
    for id in &ids {
        let variant = store.run(id).unwrap().variant;
        for e in store.episodes(id).unwrap() {
            *seen
                .entry(variant.clone())
                .or_default()
                .entry((e.scene, e.id))
                .or_default() += 1;
        }
    }
    drop(store);
    let shared = seen["scope"]
        .keys()
        .filter(|k| seen["3dmem"].contains_key(*k))
        .count();
    let repeated = seen["scope"].values().filter(|n| **n > 1).count();
    assert_eq!(
        (shared, repeated, seen["scope"].len()),
        (3, 1, 3),
        "{seen:?}"
    );
    assert!(
        out.contains("paired two-tailed t-test")
            && out.contains("Wilcoxon signed-rank test")
            && out.contains(&format!("on {shared} pairs")),
        "the footer names the tests and the pairs:\n{out}"
    );
    assert!(
        out.contains("matched by (scene, episode id)")
            && out.contains("scope: 1 of 3 episodes, 3dmem: 1 of 3 episodes"),
        "the footer says how episodes are paired and averaged:\n{out}"
    );
    assert!(
        out.contains("ECE: not paired, per-run calibration"),
        "{out}"
    );
    for metric in ["SR %", "SPL %"] {
        let row = out
            .lines()
            .find(|l| l.starts_with("3dmem") && l.contains(metric))
            .unwrap_or_else(|| panic!("no 3dmem {metric} row in\n{out}"));
        assert!(
            row.contains('[') && row.contains(']'),
            "a bootstrap CI: {row}"
        );
        assert_eq!(
            row.split_whitespace().last(),
            Some(shared.to_string().as_str()),
            "the pairs column: {row}"
        );
        let base = out
            .lines()
            .find(|l| l.starts_with("scope ") && l.contains(metric))
            .unwrap_or_else(|| panic!("no scope {metric} row in\n{out}"));
        assert!(base.trim_end().ends_with("base"), "{base}");
    }
    // --resamples 0 is refused.
    let mut zero = args.clone();
    zero.extend(["--resamples".to_owned(), "0".to_owned()]);
    let o = Command::new(env!("CARGO_BIN_EXE_scope"))
        .args(&zero)
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("--resamples"));
    // An unknown run is named.
    let o = Command::new(env!("CARGO_BIN_EXE_scope"))
        .args(["report", "nope", "--db", db.to_str().unwrap()])
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("nope"));
}
