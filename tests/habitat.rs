//! `scope eval --world habitat` end to end, the bridge being the real Python server on the
//! stand-in `habitat_sim` (interpreter from `SCOPE_BRIDGE_PYTHON`, which `bash .ci/run` sets):
//! scene resolution and `--check` against HM3D trees with files missing, bad command lines,
//! a cluster worker (`scope worker --world habitat`) running a dataset run of a coordinator
//! through its bridge, and (real-data suite) the real GOAT-Bench scenes and A-EQA list
//! resolving to their HM3D paths.

#![allow(clippy::unwrap_used, clippy::expect_used)] // a test fails loudly on a broken setup

mod support;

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

/// A generated house with 2 GOAT episodes and 2 A-EQA questions, its dataset in `dir/d` and
/// its HM3D scene folder in `dir/hm3d`.
fn generated_hm3d(dir: &Path) -> (PathBuf, PathBuf) {
    let (d, hm3d) = (dir.join("d"), dir.join("hm3d"));
    for args in [
        vec![
            "episodes",
            "generate",
            "--houses",
            "1",
            "--seed",
            "5",
            "--out",
            s(&d),
            "--set",
            "episodes.goat_episodes_per_house=2",
            "--set",
            "episodes.aeqa_questions_per_house=2",
        ],
        vec![
            "scene",
            "export-hm3d",
            "--dataset",
            s(&d),
            "--out",
            s(&hm3d),
        ],
    ] {
        let o = scope(&args);
        assert!(o.status.success(), "{args:?}: {:?}", text(&o));
    }
    (d, hm3d)
}

/// Runs `scope eval --world habitat <args> <quick flags>` and expects it to record `episodes`
/// episodes, all finished; returns stdout and stderr.
fn habitat_eval(args: &[&str], out: &Path, db: &Path, episodes: usize) -> (String, String) {
    let mut all: Vec<String> = ["eval", "--world", "habitat"]
        .iter()
        .chain(args)
        .map(ToString::to_string)
        .collect();
    all.extend(quick(out, db));
    let refs: Vec<&str> = all.iter().map(String::as_str).collect();
    let o = scope(&refs);
    let (stdout, stderr) = text(&o);
    assert_eq!(o.status.code(), Some(0), "{stdout}\n{stderr}");
    assert!(
        stdout.contains(&format!(
            "episodes {episodes} (finished {episodes}, failed 0)"
        )),
        "{stdout}"
    );
    (stdout, stderr)
}

/// The flags of a quick habitat run (small views, one bridge).
fn quick(out: &Path, db: &Path) -> Vec<String> {
    [
        "--out",
        s(out),
        "--db",
        s(db),
        "--set",
        "agent.image_width=96",
        "--set",
        "agent.image_height=96",
    ]
    .iter()
    .map(ToString::to_string)
    .collect()
}

fn lines(path: &Path) -> Vec<serde_json::Value> {
    std::fs::read_to_string(path)
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect()
}

#[test]
fn goat_and_aeqa_run_through_the_bridge_and_success_is_the_bridges_geodesic() {
    use scope_core::world::World as _;
    let tmp = tempfile::tempdir().unwrap();
    let (d, hm3d) = generated_hm3d(tmp.path());
    let db = tmp.path().join("s.db");
    let goat_out = tmp.path().join("goat");
    let (_, err) = habitat_eval(
        &["--dataset", s(&d), "--scenes", s(&hm3d)],
        &goat_out,
        &db,
        2,
    );
    assert!(err.contains("habitat bridges: 1 started"), "{err}");
    let subs = lines(&goat_out.join("subtasks.jsonl"));
    assert!(subs.len() >= 2, "{subs:?}");

    // Success was judged by the bridge's path finder: the recorded distance from where each
    // subtask ended to its goal's view points is the bridge's geodesic, asked again here.
    let cfg = scope_core::ScopeConfig::default();
    let specs = scope_runtime::spec::from_dataset(
        &d,
        scope_runtime::spec::Benchmark::Goat,
        &cfg,
        &mut scope_runtime::spec::EmbeddedScenes::new(&d, &cfg),
    )
    .unwrap();
    let mut spawn = scope_habitat::BridgeSpawn::from_config(
        &cfg.world.habitat,
        &format!("scope-test/{}/habitat-e2e", std::process::id()),
    );
    spawn.python = python();
    spawn.env = vec![(
        "PYTHONPATH".into(),
        standin().to_string_lossy().into_owned(),
    )];
    let bridge = scope_habitat::BridgeProcess::start(&spawn).unwrap();
    let scan = scope_sim::episodes::hm3d::Hm3dScene::generated(&specs[0].scene);
    let mut scene = scope_habitat::SceneSpec::new(scan.files(&hm3d).mesh);
    scene.semantic = scope_habitat::SemanticMode::On;
    let mut small = cfg.clone();
    small.agent.image_width = 96;
    small.agent.image_height = 96;
    let world = scope_habitat::HabitatWorld::load(
        scope_habitat::Connection::Owned(Box::new(bridge)),
        &small,
        &scene,
    )
    .unwrap();
    for sub in &subs {
        let e = sub["episode_index"].as_u64().unwrap() as usize;
        let k = sub["subtask"].as_u64().unwrap() as usize;
        let end = sub["trajectory"]
            .as_array()
            .unwrap()
            .last()
            .unwrap()
            .clone();
        let p: Vec<f32> = serde_json::from_value(end).unwrap();
        let d_bridge = world
            .geodesic_distance(
                &scope_core::Point3::new(p[0], p[1], p[2]),
                &specs[e].subtasks[k].view_points,
            )
            .unwrap();
        let recorded = sub["final_distance_m"].as_f64().unwrap() as f32;
        assert!(
            (d_bridge - recorded).abs() < 1e-3,
            "episode {e} subtask {k}: recorded {recorded}, bridge {d_bridge}"
        );
        assert_eq!(
            sub["success"].as_bool(),
            Some(recorded < cfg.runtime.success_distance_m),
            "{sub}"
        );
    }
    drop(world);

    // A-EQA: both questions answered, LLM-SPL from the bridge's geodesic to the evidence.
    let aeqa_out = tmp.path().join("aeqa");
    let file = d.join("aeqa/aeqa_questions.json");
    let (out, _) = habitat_eval(
        &[
            "--benchmark",
            "aeqa",
            "--dataset",
            s(&file),
            "--scenes",
            s(&hm3d),
        ],
        &aeqa_out,
        &db,
        2,
    );
    assert!(out.contains("questions answered: 2 of 2"), "{out}");
    let qs = lines(&aeqa_out.join("subtasks.jsonl"));
    assert_eq!(qs.len(), 2);
    assert!(
        qs.iter()
            .any(|q| q["d_gt_m"].as_f64().is_some_and(|d| d > 0.0)),
        "the evidence of a generated question has a geodesic d_gt: {qs:?}"
    );
}

/// Runs 2 GOAT episodes one at a time through the bridge, sends `signal` to the bridge once
/// the first subtask of the first episode to run is done, and checks that only that episode
/// failed, that a second bridge ran the other one and that no bridge outlives the run. Returns
/// the failure's reason.
fn fault_mid_episode(signal: i32, extra: &[&str]) -> String {
    use std::io::BufRead as _;
    let tmp = tempfile::tempdir().unwrap();
    let (d, hm3d) = generated_hm3d(tmp.path());
    let db = tmp.path().join("s.db");
    let out = tmp.path().join("out");
    let set = format!("world.habitat.python=\"{}\"", python());
    let mut args: Vec<String> = [
        "eval",
        "--world",
        "habitat",
        "--dataset",
        s(&d),
        "--scenes",
        s(&hm3d),
        "--parallel",
        "1",
        "--set",
        &set,
    ]
    .iter()
    .chain(extra)
    .map(ToString::to_string)
    .collect();
    args.extend(quick(&out, &db));
    let mut child = Command::new(env!("CARGO_BIN_EXE_scope"))
        .args(&args)
        .env("PYTHONPATH", standin())
        .env("RUST_LOG", "warn")
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let scope_pid = child.id();
    let stderr = child.stderr.take().unwrap();
    let mut seen = Vec::new();
    let mut hit = None;
    for line in std::io::BufReader::new(stderr).lines() {
        let line = line.unwrap();
        // The first subtask of the first episode run (the scheduler picks the order) is done and
        // the episode goes on: strike its bridge.
        if hit.is_none()
            && line.starts_with("subtask done: episode ")
            && line.contains(" subtask 0 ")
        {
            let pid = bridge_of(scope_pid).expect("the bridge process of the run");
            // SAFETY: kill(2) on the bridge process this test's child started.
            assert_eq!(unsafe { libc::kill(pid as i32, signal) }, 0);
            hit = Some(pid);
        }
        seen.push(line);
    }
    let status = child.wait().unwrap();
    let mut stdout = String::new();
    std::io::Read::read_to_string(&mut child.stdout.take().unwrap(), &mut stdout).unwrap();
    let err = seen.join("\n");
    assert!(hit.is_some(), "{err}");
    assert_eq!(status.code(), Some(1), "{stdout}\n{err}");
    assert!(
        stdout.contains("episodes 2 (finished 1, failed 1)"),
        "{stdout}\n{err}"
    );
    let eps = lines(&out.join("episodes.jsonl"));
    let failed: Vec<String> = eps
        .iter()
        .filter(|e| e["status"]["status"] == "failed")
        .filter_map(|e| e["status"]["reason"].as_str().map(str::to_owned))
        .collect();
    assert_eq!(failed.len(), 1, "{eps:?}");
    assert!(
        err.contains("habitat bridges: 2 started"),
        "a replacement ran episode 1:\n{err}"
    );
    // No bridge outlives the run (a stopped one included: it was SIGKILLed after the grace).
    assert_eq!(bridge_of(scope_pid), None);
    failed[0].clone()
}

#[test]
fn a_bridge_killed_mid_episode_fails_only_that_episode_and_is_replaced() {
    let reason = fault_mid_episode(libc::SIGKILL, &[]);
    assert!(
        reason.contains("bridge") && reason.contains("exited"),
        "the reason names the dead bridge: {reason}"
    );
}

#[test]
fn a_hung_bridge_times_out_fails_only_its_episode_and_is_replaced() {
    let reason = fault_mid_episode(
        libc::SIGSTOP,
        &[
            "--set",
            "world.habitat.request_timeout_s=3",
            "--set",
            "world.habitat.stop_grace_s=1",
        ],
    );
    assert!(
        reason.contains("timed out after 3.0 s"),
        "the reason names the hung request: {reason}"
    );
}

/// The pid of a running bridge started by process `parent` (`--parent-pid parent`), if any.
fn bridge_of(parent: u32) -> Option<u32> {
    let needle = format!("--parent-pid\0{parent}\0");
    for e in std::fs::read_dir("/proc").ok()?.flatten() {
        let Some(pid) = e.file_name().to_str().and_then(|n| n.parse::<u32>().ok()) else {
            continue;
        };
        let Ok(cmd) = std::fs::read(e.path().join("cmdline")) else {
            continue;
        };
        let cmd = String::from_utf8_lossy(&cmd);
        if cmd.contains("scope_habitat") && cmd.contains(&needle) {
            let zombie = std::fs::read_to_string(e.path().join("status"))
                .map(|s| {
                    s.lines()
                        .any(|l| l.starts_with("State:") && l.contains('Z'))
                })
                .unwrap_or(true);
            if !zombie {
                return Some(pid);
            }
        }
    }
    None
}

/// The fixture dataset and an HM3D tree holding every file of both its scenes (empty files: a
/// run that refuses its bridge never opens them).
fn fixture_with_complete_scenes() -> (
    tempfile::TempDir,
    scope_sim::episodes::fixture::Fixture,
    PathBuf,
) {
    let tmp = tempfile::tempdir().unwrap();
    let data = write_fixture(&tmp.path().join("data")).unwrap();
    let scenes = tmp.path().join("hm3d");
    for (folder, id) in [("00802", FIXTURE_SCENE_A), ("00843", FIXTURE_SCENE_B)] {
        touch(&scenes, &format!("{folder}-{id}"), id, &ALL);
    }
    (tmp, data, scenes)
}

#[test]
fn a_missing_habitat_sim_stops_the_run_before_it_starts() {
    let (tmp, data, scenes) = fixture_with_complete_scenes();
    let db = tmp.path().join("s.db");
    let set = format!("world.habitat.python=\"{}\"", python());
    // No stand-in on the path: this interpreter has scope_habitat but no habitat_sim.
    let o = Command::new(env!("CARGO_BIN_EXE_scope"))
        .args([
            "eval",
            "--world",
            "habitat",
            "--dataset",
            s(&data.goat_split()),
        ])
        .args(["--scenes", s(&scenes), "--db", s(&db), "--set", &set])
        .args(["--out", s(&tmp.path().join("out"))])
        .env("PYTHONPATH", "")
        .env("RUST_LOG", "warn")
        .output()
        .unwrap();
    let (out, err) = text(&o);
    assert_eq!(o.status.code(), Some(2), "{out}\n{err}");
    assert!(
        err.contains("habitat_sim") && err.contains(&python()),
        "names the module and the interpreter: {err}"
    );
    assert!(!db.exists(), "no run was created");
}

/// An interpreter with the bridge but iceoryx2 0.9.3 instead of 0.10.0
/// (`SCOPE_BRIDGE_PYTHON_OTHER_ICEORYX2`, which `bash .ci/run` makes and sets).
fn python_other_iceoryx2() -> String {
    match std::env::var("SCOPE_BRIDGE_PYTHON_OTHER_ICEORYX2") {
        Ok(p) if !p.trim().is_empty() => p,
        _ => panic!(
            "SCOPE_BRIDGE_PYTHON_OTHER_ICEORYX2 is not set: run `bash .ci/run` (it creates \
             target/bridge-venv-iceoryx2-0.9 with iceoryx2==0.9.3 and the bridge, and sets it)"
        ),
    }
}

#[test]
fn a_bridge_with_another_iceoryx2_is_refused_at_start() {
    let (tmp, data, scenes) = fixture_with_complete_scenes();
    let other = python_other_iceoryx2();
    let set = format!("world.habitat.python=\"{other}\"");
    let db = tmp.path().join("s.db");
    let run = |extra: &[&str]| {
        Command::new(env!("CARGO_BIN_EXE_scope"))
            .args(["eval", "--world", "habitat"])
            .args(extra)
            .args(["--dataset", s(&data.goat_split()), "--scenes", s(&scenes)])
            .args(["--set", &set])
            .env("PYTHONPATH", standin())
            .env("RUST_LOG", "warn")
            .output()
            .unwrap()
    };
    // `--check` names the interpreter, the version found and the one needed.
    let o = run(&["--check"]);
    let (out, err) = text(&o);
    assert_eq!(o.status.code(), Some(2), "{out}\n{err}");
    for needle in [
        other.as_str(),
        "iceoryx2 0.9.3",
        "iceoryx2==0.10.0",
        "exited 5",
    ] {
        assert!(err.contains(needle), "{needle:?} in\n{err}");
    }
    // A run stops before it starts: no store, no episode.
    let o = run(&["--db", s(&db), "--out", s(&tmp.path().join("out"))]);
    let (out, err) = text(&o);
    assert_eq!(o.status.code(), Some(2), "{out}\n{err}");
    assert!(err.contains("iceoryx2 0.9.3"), "{err}");
    assert!(!db.exists(), "no run was created");
}

#[test]
fn a_cluster_worker_runs_a_coordinators_dataset_run_through_its_habitat_bridge() {
    let tmp = tempfile::tempdir().unwrap();
    let (d, hm3d) = generated_hm3d(tmp.path());
    let nats = scope_cluster::local::LocalServer::start(&tmp.path().join("nats"), None).unwrap();
    let args = support::sets(&[
        "agent.image_width=96",
        "agent.image_height=96",
        "cluster.prefix=TH1",
        &format!("daemon.datasets_dir=\"{}\"", s(tmp.path())),
        &format!("world.habitat.python=\"{}\"", python()),
    ]);
    // The coordinator plans the dataset without any world (it has no HM3D tree).
    let cdir = tmp.path().join("coordinator");
    std::fs::create_dir_all(&cdir).unwrap();
    let mut cargs = args.clone();
    cargs.extend(["--cluster".to_owned(), nats.url()]);
    let daemon = support::Daemon::start(&cdir, &cargs, &[]);
    // Bad worker command lines are exit 2, naming what is missing.
    let o = Command::new(support::BIN)
        .args(["worker", "--nats", &nats.url(), "--world", "habitat"])
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2));
    assert!(text(&o).1.contains("--scenes"), "{:?}", text(&o));
    let log = tmp.path().join("worker.log");
    let _worker = support::Proc(
        Command::new(support::BIN)
            .args([
                "--config",
                support::DAEMON_TOML,
                "worker",
                "--nats",
                &nats.url(),
            ])
            .args([
                "--world",
                "habitat",
                "--scenes",
                s(&hm3d),
                "--datasets",
                s(tmp.path()),
            ])
            .args(&args)
            .env("PYTHONPATH", standin())
            .env("RUST_LOG", "info")
            .stdout(std::process::Stdio::null())
            .stderr(std::fs::File::create(&log).unwrap())
            .spawn()
            .unwrap(),
    );
    let name = d.file_name().unwrap().to_str().unwrap();
    let id = support::submit(
        &daemon.addr,
        &format!(r#"{{"dataset":"{name}","benchmark":"goat"}}"#),
    )
    .remove(0);
    support::wait_for(
        std::time::Duration::from_secs(300),
        "the habitat run",
        || support::status_of(&daemon.addr, &id) == "finished",
    );
    assert_eq!(support::recorded(&daemon.addr, &id), [0, 1]);
    let (_, v) = support::json(
        &daemon.addr,
        "GET",
        &format!("/api/runs/{id}/episodes/0"),
        None,
    );
    assert_eq!(v["episode"]["status"]["status"], "finished");
    assert!(v["episode"]["steps"].as_u64().unwrap() > 0);
    let wlog = std::fs::read_to_string(&log).unwrap();
    assert!(
        wlog.contains("habitat"),
        "the worker checked its bridge: {wlog}"
    );
}
