//! The same results under either schedule, over HTTP (`--vlm openai` against `scope vlm-sim
//! serve`), and from the throughput bench; shared memory left clean.

use super::*;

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
    // The VLM transcript too: every episode's exchanges in the same order, with the same
    // answers and images, although the concurrent run had its calls in flight together and
    // they returned in whatever order (latencies and timings aside).
    let transcript = |out: &Path| {
        let store = scope_eval::store::Store::open(db_of(out)).unwrap();
        let run = store.list_runs().unwrap().remove(0);
        (0..2)
            .map(|ep| {
                store
                    .exchanges(&run.run_id, ep)
                    .unwrap()
                    .into_iter()
                    .map(|x| {
                        (
                            x.seq,
                            x.kind,
                            x.status,
                            x.response_text,
                            x.image_hashes,
                            x.prompt_tokens,
                            (x.step, x.call, x.prompt_text, x.request_hash),
                        )
                    })
                    .collect::<Vec<_>>()
            })
            .collect::<Vec<_>>()
    };
    let (xa, xb) = (transcript(&a), transcript(&b));
    assert!(
        xa.iter().all(|e| e.len() > 3),
        "each episode has exchanges: {:?}",
        xa.iter().map(Vec::len).collect::<Vec<_>>()
    );
    let kinds: std::collections::BTreeSet<&str> =
        xa.iter().flatten().map(|x| x.1.as_str()).collect();
    assert!(
        kinds.contains("potential") && kinds.contains("decision-goat"),
        "the transcript has several call kinds: {kinds:?}"
    );
    assert_eq!(xa, xb, "same seed, different schedule: same VLM transcript");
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
