//! End-to-end tests of the `scope` binary: the commands a user runs, on real files, with the exit
//! codes and messages they must see.
#![allow(clippy::expect_used)] // the harness fails loudly when the binary cannot run

use std::path::Path;
use std::process::{Command, Output};

fn scope(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_scope"))
        .args(args)
        .env_remove("RUST_LOG")
        .output()
        .expect("the scope binary runs")
}

fn text(o: &Output) -> (String, String) {
    (
        String::from_utf8_lossy(&o.stdout).into_owned(),
        String::from_utf8_lossy(&o.stderr).into_owned(),
    )
}

fn ok(args: &[&str]) -> String {
    let o = scope(args);
    let (out, err) = text(&o);
    assert!(
        o.status.success(),
        "scope {args:?} failed ({:?}):\n{out}\n{err}",
        o.status
    );
    out
}

/// Runs a command that must fail with bad input (exit 2, no panic); returns stderr.
fn bad(args: &[&str]) -> String {
    let o = scope(args);
    let (out, err) = text(&o);
    assert_eq!(
        o.status.code(),
        Some(2),
        "scope {args:?} should exit 2:\n{out}\n{err}"
    );
    assert!(!err.contains("panicked"), "scope {args:?} panicked:\n{err}");
    err
}

fn s(p: &Path) -> &str {
    p.to_str().expect("utf-8 temp path")
}

#[test]
fn demo_writes_views_map_and_glb() {
    let dir = tempfile::tempdir().unwrap();
    let out = ok(&[
        "scene",
        "demo",
        "--seed",
        "3",
        "--size",
        "96",
        "--out",
        s(dir.path()),
    ]);
    assert!(out.contains("wrote"), "{out}");
    for name in [
        "house.json",
        "topdown.png",
        "house.glb",
        "view3_+0deg.png",
        "view3_+0deg.depth.png",
        "view3_+0deg.instance.png",
    ] {
        let p = dir.path().join(name);
        assert!(p.is_file(), "{name} missing; stdout:\n{out}");
    }
    let img = image::open(dir.path().join("view3_+0deg.png"))
        .unwrap()
        .to_rgb8();
    assert_eq!(img.dimensions(), (96, 96));
    // Not a flat fill: many distinct colours.
    let mut colours: Vec<[u8; 3]> = img.pixels().map(|p| p.0).collect();
    colours.sort();
    colours.dedup();
    assert!(
        colours.len() > 200,
        "only {} colours in the RGB view",
        colours.len()
    );
}

#[test]
fn generate_render_topdown_export_round_trip() {
    let dir = tempfile::tempdir().unwrap();
    let house = dir.path().join("house.json");
    ok(&["scene", "generate", "--seed", "11", "--out", s(&house)]);
    let again = dir.path().join("again.json");
    ok(&["scene", "generate", "--seed", "11", "--out", s(&again)]);
    assert_eq!(
        std::fs::read(&house).unwrap(),
        std::fs::read(&again).unwrap(),
        "generation is not deterministic"
    );

    let view = dir.path().join("v.png");
    ok(&[
        "scene",
        "render",
        s(&house),
        "--width",
        "64",
        "--height",
        "48",
        "--hfov",
        "90",
        "--out",
        s(&view),
    ]);
    assert_eq!(image::open(&view).unwrap().to_rgb8().dimensions(), (64, 48));
    assert!(dir.path().join("v.depth.png").is_file());
    assert!(dir.path().join("v.instance.png").is_file());

    let map = dir.path().join("map.png");
    ok(&["scene", "topdown", s(&house), "--out", s(&map)]);
    assert!(image::open(&map).unwrap().width() > 100);

    let glb = dir.path().join("h.glb");
    ok(&["scene", "export", s(&house), "--out", s(&glb)]);
    let bytes = std::fs::read(&glb).unwrap();
    assert_eq!(&bytes[..4], b"glTF");
}

#[test]
fn export_hm3d_writes_every_scene_of_a_dataset() {
    let dir = tempfile::tempdir().unwrap();
    let ds = dir.path().join("ds");
    let house = ds.join("scenes/gen-5.json");
    ok(&["scene", "generate", "--seed", "5", "--out", s(&house)]);
    let root = dir.path().join("hm3d");
    ok(&[
        "scene",
        "export-hm3d",
        "--dataset",
        s(&ds),
        "--out",
        s(&root),
    ]);
    let folder = root.join("val/00900-gen-5");
    for f in [
        "gen-5.basis.glb",
        "gen-5.semantic.glb",
        "gen-5.semantic.txt",
        "gen-5.basis.navmesh",
    ] {
        assert!(folder.join(f).is_file(), "{f}");
    }
    let txt = std::fs::read_to_string(folder.join("gen-5.semantic.txt")).unwrap();
    assert!(txt.starts_with("HM3D Semantic Annotations\n"));

    // No scenes folder, and a broken scene file: bad input naming the path.
    let err = bad(&[
        "scene",
        "export-hm3d",
        "--dataset",
        s(dir.path()),
        "--out",
        s(&root),
    ]);
    assert!(err.contains("scenes"), "{err}");
    std::fs::write(ds.join("scenes/gen-6.json"), "{").unwrap();
    let err = bad(&[
        "scene",
        "export-hm3d",
        "--dataset",
        s(&ds),
        "--out",
        s(&root),
    ]);
    assert!(err.contains("gen-6.json"), "{err}");
}

#[test]
fn bad_input_exits_2_naming_file_and_field() {
    let dir = tempfile::tempdir().unwrap();
    let house = dir.path().join("house.json");
    ok(&["scene", "generate", "--seed", "5", "--out", s(&house)]);
    let view = dir.path().join("v.png");

    // Malformed JSON.
    let broken = dir.path().join("broken.json");
    std::fs::write(&broken, "{\"format_version\": 1, \"rooms\": [").unwrap();
    let err = bad(&["scene", "render", s(&broken), "--out", s(&view)]);
    assert!(err.contains("broken.json"), "{err}");

    // Wrong type and unknown category, both named.
    let mut doc: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&house).unwrap()).unwrap();
    doc["objects"][0]["category"] = serde_json::json!("spaceship");
    let unknown = dir.path().join("unknown.json");
    std::fs::write(&unknown, doc.to_string()).unwrap();
    let err = bad(&["scene", "topdown", s(&unknown), "--out", s(&view)]);
    assert!(
        err.contains("unknown.json")
            && err.contains("spaceship")
            && err.contains("objects[0].category"),
        "{err}"
    );

    doc["objects"][0]["category"] = serde_json::json!(42);
    let wrong = dir.path().join("wrong.json");
    std::fs::write(&wrong, doc.to_string()).unwrap();
    let err = bad(&["scene", "export", s(&wrong), "--out", s(&view)]);
    assert!(
        err.contains("wrong.json") && err.contains("objects[0].category"),
        "{err}"
    );

    // Missing key.
    let mut doc2: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&house).unwrap()).unwrap();
    doc2.as_object_mut().unwrap().remove("rooms");
    let missing = dir.path().join("missing.json");
    std::fs::write(&missing, doc2.to_string()).unwrap();
    let err = bad(&["scene", "render", s(&missing), "--out", s(&view)]);
    assert!(
        err.contains("missing.json") && err.contains("rooms"),
        "{err}"
    );

    // A pose outside the house, a zero-size image, a malformed pose.
    let err = bad(&[
        "scene",
        "render",
        s(&house),
        "--pose",
        "500,500,0",
        "--out",
        s(&view),
    ]);
    assert!(err.contains("outside"), "{err}");
    let err = bad(&[
        "scene",
        "render",
        s(&house),
        "--width",
        "0",
        "--out",
        s(&view),
    ]);
    assert!(err.contains("0x"), "{err}");
    let err = bad(&[
        "scene",
        "render",
        s(&house),
        "--pose",
        "1,2",
        "--out",
        s(&view),
    ]);
    assert!(err.contains("--pose"), "{err}");

    // Config: unknown key and a bad value, named.
    let err = bad(&["--set", "agent.radius=1", "config", "show"]);
    assert!(err.contains("agent.radius"), "{err}");
    let err = bad(&["--set", "agent.hfov_deg=0", "config", "show"]);
    assert!(err.contains("agent.hfov_deg"), "{err}");
    let missing_cfg = dir.path().join("nope.toml");
    let err = bad(&["--config", s(&missing_cfg), "config", "show"]);
    assert!(err.contains("nope.toml"), "{err}");
}

#[test]
fn config_show_reflects_overrides() {
    let out = ok(&["--set", "agent.hfov_deg=90", "config", "show"]);
    assert!(out.contains("hfov_deg = 90.0"), "{out}");
}

#[test]
fn episodes_stats_on_the_fixture_in_the_real_formats() {
    use scope_sim::episodes::fixture;
    let dir = tempfile::tempdir().unwrap();
    let data = fixture::write_fixture(dir.path()).unwrap().root;
    let out = ok(&["episodes", "stats", s(&data.join("goatbench"))]);
    let total = fixture::FIXTURE_OBJECT_SUBTASKS
        + fixture::FIXTURE_DESCRIPTION_SUBTASKS
        + fixture::FIXTURE_IMAGE_SUBTASKS;
    assert!(
        out.contains("2 content file(s)") && out.contains(&format!(" {total} ")),
        "{out}"
    );
    let out = ok(&["episodes", "stats", s(&data.join("aeqa"))]);
    assert!(
        out.contains(&format!("{} question(s)", fixture::FIXTURE_QUESTIONS)),
        "{out}"
    );
}

#[test]
#[cfg(feature = "real-data")]
fn real_data_episodes_stats_on_goat_bench_and_aeqa() {
    let data = scope_sim::episodes::fixture::real_data_dir().unwrap_or_else(|e| panic!("{e}"));
    let out = ok(&["episodes", "stats", s(&data.join("goatbench"))]);
    assert!(out.contains("30") && out.contains("222"), "{out}");
    let out = ok(&["episodes", "stats", s(&data.join("aeqa"))]);
    assert!(out.contains("184"), "{out}");
}

#[test]
fn episodes_generate_then_stats() {
    let dir = tempfile::tempdir().unwrap();
    let out = ok(&[
        "episodes",
        "generate",
        "--houses",
        "2",
        "--seed",
        "100",
        "--out",
        s(dir.path()),
    ]);
    assert!(out.contains("wrote"), "{out}");
    let stats = ok(&["episodes", "stats", s(dir.path())]);
    assert!(
        stats.contains("object") && stats.contains("description") && stats.contains("image"),
        "{stats}"
    );
    let err = bad(&["episodes", "stats", s(&dir.path().join("nothing-here"))]);
    assert!(err.contains("nothing-here"), "{err}");
}
