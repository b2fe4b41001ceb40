//! `scope report` and `scope compare` read the store.

use super::*;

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
