//! The method as the runs show it: variant files, the VLM's effect (oracle beats weak), A-EQA
//! metrics and the walk to the answer's view point, object crops in decision prompts.

use super::*;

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
    // The weak profile hallucinates in 15 % of its answers, so the expected margin is about 15
    // points; over the weak run's choices (about 90) the share has a standard error of about 4
    // points, and the margin is asked to be at least 5, some 2.5 standard errors below what is
    // expected. Measured: 16.7 points when depth integration marched strided rays, 9.9 since it
    // applies the voxel rule to every voxel in range (at 96², a slightly different map).
    let margin = 5.0;
    assert!(
        oracle_ok >= weak_ok + margin,
        "oracle picks the right object {oracle_ok:.1}% of the time, weak {weak_ok:.1}%"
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
    // scanning generated questions with the ray caster (the rasterizer's views differ on a few
    // silhouette pixels, enough to change this episode's path); a change of the agent may move
    // it to another house.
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
            "--set",
            "render.renderer=\"raycast\"",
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
