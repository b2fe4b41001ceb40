//! `scope eval --world habitat` end to end, the bridge being the real Python server on the
//! stand-in `habitat_sim` (interpreter from `SCOPE_BRIDGE_PYTHON`, which `bash .ci/run` sets):
//! scene resolution and `--check` against HM3D trees with files missing, bad command lines,
//! and (real-data suite) the real GOAT-Bench scenes and A-EQA list resolving to their HM3D
//! paths.

#![allow(clippy::unwrap_used, clippy::expect_used)] // a test fails loudly on a broken setup

use scope_sim::episodes::fixture::{FIXTURE_SCENE_A, FIXTURE_SCENE_B, write_fixture};
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

/// The interpreter with `scope_habitat` installed.
fn python() -> String {
    match std::env::var("SCOPE_BRIDGE_PYTHON") {
        Ok(p) if !p.trim().is_empty() => p,
        _ => panic!(
            "SCOPE_BRIDGE_PYTHON is not set: run `bash .ci/run` (it creates target/bridge-venv and \
             sets it) or set it to a Python with `pip install -e ./bridge[test]`"
        ),
    }
}

fn standin() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("bridge/tests/standin")
}

/// `scope <args>` with the bridge's interpreter and the stand-in on its `PYTHONPATH`.
fn scope(args: &[&str]) -> Output {
    let set = format!("world.habitat.python=\"{}\"", python());
    Command::new(env!("CARGO_BIN_EXE_scope"))
        .args(args)
        .args(["--set", &set])
        .env("PYTHONPATH", standin())
        .env("RUST_LOG", "warn")
        .output()
        .unwrap()
}

fn text(o: &Output) -> (String, String) {
    (
        String::from_utf8_lossy(&o.stdout).into_owned(),
        String::from_utf8_lossy(&o.stderr).into_owned(),
    )
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

/// Creates `files` (empty: `--check` looks at existence only) of scan `folder` in `root/val`.
fn touch(root: &Path, folder: &str, id: &str, files: &[&str]) {
    let dir = root.join("val").join(folder);
    std::fs::create_dir_all(&dir).unwrap();
    for f in files {
        std::fs::write(dir.join(format!("{id}.{f}")), b"").unwrap();
    }
}

const ALL: [&str; 4] = ["basis.glb", "basis.navmesh", "semantic.glb", "semantic.txt"];

#[test]
fn check_names_every_missing_scene_file_and_passes_when_all_are_there() {
    let tmp = tempfile::tempdir().unwrap();
    let data = write_fixture(&tmp.path().join("data")).unwrap();
    let scenes = tmp.path().join("hm3d");
    let a = format!("00802-{FIXTURE_SCENE_A}");
    let b = format!("00843-{FIXTURE_SCENE_B}");
    touch(&scenes, &a, FIXTURE_SCENE_A, &ALL);
    touch(&scenes, &b, FIXTURE_SCENE_B, &["basis.glb"]);
    let goat = data.goat_split();
    let o = scope(&[
        "eval",
        "--world",
        "habitat",
        "--check",
        "--dataset",
        s(&goat),
        "--scenes",
        s(&scenes),
    ]);
    let (out, err) = text(&o);
    assert_eq!(o.status.code(), Some(2), "{out}\n{err}");
    // GOAT-Bench needs the semantic pair: scene B lacks three files, each named.
    for f in ["basis.navmesh", "semantic.glb", "semantic.txt"] {
        let p = scenes
            .join("val")
            .join(&b)
            .join(format!("{FIXTURE_SCENE_B}.{f}"));
        assert!(out.contains(&p.display().to_string()), "{p:?} in\n{out}");
    }
    assert!(
        !out.contains(&format!("{FIXTURE_SCENE_A}.basis.navmesh  (")),
        "scene A is complete:\n{out}"
    );
    assert!(
        out.contains(&format!("val/{a}")) && out.contains("MISSING FILES"),
        "{out}"
    );
    assert!(err.contains("3 file(s) of 1 scene(s) are missing"), "{err}");
    // The bridge was started and answered its hello (the stand-in).
    assert!(out.contains("(the tests' stand-in)"), "{out}");

    // A-EQA runs without the semantic files: only the mesh and navmesh count.
    let o = scope(&[
        "eval",
        "--world",
        "habitat",
        "--check",
        "--benchmark",
        "aeqa",
        "--dataset",
        s(&data.aeqa_file()),
        "--scenes",
        s(&scenes),
    ]);
    let (out, err) = text(&o);
    assert_eq!(o.status.code(), Some(2), "{out}\n{err}");
    assert!(
        err.contains("1 file(s) of 1 scene(s) are missing"),
        "{out}\n{err}"
    );

    // Everything there: the plan, exit 0.
    touch(&scenes, &b, FIXTURE_SCENE_B, &ALL);
    let o = scope(&[
        "eval",
        "--world",
        "habitat",
        "--check",
        "--dataset",
        s(&goat),
        "--scenes",
        s(&scenes),
    ]);
    let (out, err) = text(&o);
    assert_eq!(o.status.code(), Some(0), "{out}\n{err}");
    assert!(
        out.contains("check ok") && out.contains("2 scene(s)"),
        "{out}"
    );
}

#[test]
fn a_habitat_run_needs_a_dataset_and_its_scenes() {
    let tmp = tempfile::tempdir().unwrap();
    let o = scope(&["eval", "--world", "habitat"]);
    let (_, err) = text(&o);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(
        err.contains("--dataset") && err.contains("--scenes"),
        "{err}"
    );
    let data = write_fixture(&tmp.path().join("data")).unwrap();
    let o = scope(&[
        "eval",
        "--world",
        "habitat",
        "--dataset",
        s(&data.goat_split()),
        "--scenes",
        s(&tmp.path().join("nowhere")),
    ]);
    let (_, err) = text(&o);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(
        err.contains("nowhere") && err.contains("not a directory"),
        "{err}"
    );
    // A run (not --check) over a tree without the scene files names the first one missing.
    let empty = tmp.path().join("empty");
    std::fs::create_dir_all(&empty).unwrap();
    let o = scope(&[
        "eval",
        "--world",
        "habitat",
        "--dataset",
        s(&data.goat_split()),
        "--scenes",
        s(&empty),
        "--out",
        s(&tmp.path().join("out")),
        "--db",
        s(&tmp.path().join("s.db")),
    ]);
    let (_, err) = text(&o);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(
        err.contains(&format!("{FIXTURE_SCENE_A}.basis.glb")) && err.contains("missing"),
        "{err}"
    );
    // --check belongs to the habitat world.
    let o = scope(&["eval", "--check"]);
    assert_eq!(o.status.code(), Some(2));
}

#[test]
#[cfg(feature = "real-data")]
fn real_data_goat_bench_and_aeqa_scenes_resolve_to_their_hm3d_paths() {
    let data = scope_sim::episodes::fixture::real_data_dir().unwrap_or_else(|e| panic!("{e}"));
    let tmp = tempfile::tempdir().unwrap();
    let scenes = tmp.path().join("hm3d");
    std::fs::create_dir_all(&scenes).unwrap();
    let o = scope(&[
        "eval",
        "--world",
        "habitat",
        "--check",
        "--dataset",
        s(&data.join("goatbench/val_unseen")),
        "--scenes",
        s(&scenes),
    ]);
    let (out, err) = text(&o);
    assert_eq!(o.status.code(), Some(2), "{out}\n{err}");
    for (folder, id) in [
        ("00800-TEEsavR23oF", "TEEsavR23oF"),
        ("00853-5cdEh9F2hJL", "5cdEh9F2hJL"),
        ("00877-4ok3usBNeis", "4ok3usBNeis"),
    ] {
        for f in ALL {
            let p = scenes.join("val").join(folder).join(format!("{id}.{f}"));
            assert!(out.contains(&p.display().to_string()), "{p:?} in\n{out}");
        }
    }
    assert!(
        err.contains("12 file(s) of 3 scene(s) are missing"),
        "{err}"
    );
    let o = scope(&[
        "eval",
        "--world",
        "habitat",
        "--check",
        "--benchmark",
        "aeqa",
        "--dataset",
        s(&data.join("aeqa/aeqa_questions-184.json")),
        "--scenes",
        s(&scenes),
    ]);
    let (out, err) = text(&o);
    assert_eq!(o.status.code(), Some(2), "{out}\n{err}");
    assert!(out.contains("184 episode(s) in 57 scene(s)"), "{out}");
    let p = scenes.join("val/00801-HaxA7YrQdEC/HaxA7YrQdEC.basis.glb");
    assert!(out.contains(&p.display().to_string()), "{out}");
    // A-EQA's semantic files are optional: mesh and navmesh of each of the 57 scans.
    assert!(
        err.contains("114 file(s) of 57 scene(s) are missing"),
        "{err}"
    );
}
