//! Failures a run survives or reports: an actor panic, a broken VLM endpoint, bad input, a
//! SIGKILL and resume, a foreign or corrupt store.

use super::*;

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
    assert!(
        err.contains("habitat-sim bridge") && err.contains("--world habitat --scenes"),
        "{err}"
    );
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
