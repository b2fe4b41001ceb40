//! Tests of the GOAT-Bench and A-EQA loaders: schema round trips on the fixture (and on the real
//! files in the real-data suite), the reference rules, errors that name the file and field, and
//! mutations that must never panic.

use super::*;
use crate::episodes::aeqa::AeqaQuestionRecord;
use crate::episodes::fixture::{self, Fixture, write_fixture};
#[cfg(feature = "real-data")]
use crate::episodes::real_data;
use proptest::prelude::*;
use serde_json::Value;
use std::sync::OnceLock;

fn cfg() -> EpisodesConfig {
    EpisodesConfig::default()
}

/// JSON equality where numbers compare as f32 (the schema stores f32) and ints equal floats.
fn json_close(a: &Value, b: &Value, at: &str) -> Result<(), String> {
    match (a, b) {
        (Value::Number(x), Value::Number(y)) => {
            let (x, y) = (
                x.as_f64().unwrap_or(f64::NAN),
                y.as_f64().unwrap_or(f64::NAN),
            );
            let tol = 1e-6 * x.abs().max(1.0);
            if (x - y).abs() <= tol {
                Ok(())
            } else {
                Err(format!("{at}: {x} != {y}"))
            }
        }
        (Value::Array(x), Value::Array(y)) => {
            if x.len() != y.len() {
                return Err(format!("{at}: length {} != {}", x.len(), y.len()));
            }
            for (i, (u, v)) in x.iter().zip(y).enumerate() {
                json_close(u, v, &format!("{at}[{i}]"))?;
            }
            Ok(())
        }
        (Value::Object(x), Value::Object(y)) => {
            let kx: Vec<_> = x.keys().collect();
            let ky: Vec<_> = y.keys().collect();
            if kx != ky {
                return Err(format!("{at}: keys {kx:?} != {ky:?}"));
            }
            for (k, u) in x {
                json_close(u, &y[k], &format!("{at}.{k}"))?;
            }
            Ok(())
        }
        _ if a == b => Ok(()),
        _ => Err(format!("{at}: {a} != {b}")),
    }
}

/// Every content file survives a round trip through the schema, field for field.
fn check_goat_round_trip(files: &[PathBuf]) {
    for f in files {
        let bytes = read_maybe_gz(f).unwrap();
        let raw: Value = serde_json::from_slice(&bytes).unwrap();
        let typed: GoatContentFile = parse_json(&bytes, "x").unwrap();
        let back = serde_json::to_value(&typed).unwrap();
        json_close(&raw, &back, "$").unwrap_or_else(|e| panic!("{}: {e}", f.display()));
        // And the written text parses back to the same typed document.
        let text = serde_json::to_vec(&typed).unwrap();
        let again: GoatContentFile = parse_json(&text, "y").unwrap();
        assert_eq!(again, typed);
    }
}

fn check_aeqa_round_trip(path: &Path, questions: usize) {
    let bytes = read_maybe_gz(path).unwrap();
    let raw: Value = serde_json::from_slice(&bytes).unwrap();
    let typed: Vec<AeqaQuestionRecord> = parse_json(&bytes, "x").unwrap();
    assert_eq!(typed.len(), questions);
    json_close(&raw, &serde_json::to_value(&typed).unwrap(), "$").unwrap();
}

fn with_fixture<R>(f: impl FnOnce(&Fixture) -> R) -> R {
    let d = tempfile::tempdir().unwrap();
    f(&write_fixture(d.path()).unwrap())
}

#[test]
fn fixture_goat_files_round_trip_through_the_schema() {
    with_fixture(|f| {
        let files = goat_content_files(&f.goat_split()).unwrap();
        assert_eq!(files.len(), fixture::FIXTURE_GOAT_FILES.len());
        check_goat_round_trip(&files);
    });
}

#[test]
#[cfg(feature = "real-data")]
fn real_data_goat_files_round_trip_through_the_schema() {
    let files = goat_content_files(&real_data().join("goatbench/val_unseen")).unwrap();
    assert_eq!(files.len(), 3);
    check_goat_round_trip(&files);
}

#[test]
fn fixture_aeqa_file_round_trips_through_the_schema() {
    with_fixture(|f| check_aeqa_round_trip(&f.aeqa_file(), fixture::FIXTURE_QUESTIONS));
}

#[test]
#[cfg(feature = "real-data")]
fn real_data_aeqa_file_round_trips_through_the_schema() {
    check_aeqa_round_trip(&real_data().join(fixture::REAL_AEQA_FILE), 184);
}

/// What a split must load to: files, episodes per file, subtasks per goal type.
struct SplitCounts {
    episodes_per_file: &'static [usize],
    object: usize,
    description: usize,
    image: usize,
}

/// Loads a split with the reference rules and checks the counts and the invariants every
/// normalised subtask keeps.
fn check_split(dir: &Path, want: &SplitCounts) -> Vec<GoatLoad> {
    let loads = load_goat_dir(dir, &cfg()).unwrap();
    let mut total = LoadCounts::default();
    let per_file: Vec<usize> = loads.iter().map(|l| l.episodes.len()).collect();
    assert_eq!(per_file, want.episodes_per_file);
    for l in &loads {
        total.add(&l.counts);
        assert_eq!(l.scenes.len(), 1, "{}", l.path.display());
    }
    let episodes: usize = want.episodes_per_file.iter().sum();
    assert_eq!(total.episodes_in_files, episodes);
    assert_eq!(
        total.total_in_files(),
        want.object + want.description + want.image
    );
    assert_eq!(total.subtasks_in_files[&GoalType::Object], want.object);
    assert_eq!(
        total.subtasks_in_files[&GoalType::Description],
        want.description
    );
    assert_eq!(total.subtasks_in_files[&GoalType::Image], want.image);
    // No description exceeds 55 words (the longest real one has 38).
    assert_eq!(total.descriptions_dropped, 0);
    assert_eq!(total.subtasks_loaded, total.subtasks_in_files);
    for ep in loads.iter().flat_map(|l| &l.episodes) {
        assert!(ep.id.0.starts_with(&format!("{}/", ep.scene)));
        for s in &ep.subtasks {
            assert!(!s.goals.is_empty());
            match s.goal_type {
                GoalType::Object => {
                    assert!(s.instance.is_none());
                }
                GoalType::Description => {
                    assert_eq!(s.goals.len(), 1);
                    assert!(s.description.as_deref().is_some_and(|d| !d.is_empty()));
                }
                GoalType::Image => {
                    let im = s.image.as_ref().unwrap();
                    assert_eq!((im.width, im.height), (512, 512));
                    assert!(im.hfov_deg > 0.0);
                }
            }
        }
    }
    loads
}

#[test]
fn fixture_goat_split_loads_with_its_counts() {
    with_fixture(|f| {
        let loads = check_split(
            &f.goat_split(),
            &SplitCounts {
                episodes_per_file: &[3, 2],
                object: fixture::FIXTURE_OBJECT_SUBTASKS,
                description: fixture::FIXTURE_DESCRIPTION_SUBTASKS,
                image: fixture::FIXTURE_IMAGE_SUBTASKS,
            },
        );
        let a = &loads[0];
        assert_eq!(
            a.scenes[0].0,
            fixture::FIXTURE_SCENE_A,
            "the double-slash path"
        );
        let e0 = &a.episodes[0];
        assert_eq!(e0.id.0, format!("{}/0", fixture::FIXTURE_SCENE_A));
        // An object goal counts the instances of its children_object_categories.
        let ids: Vec<&str> = e0.subtasks[0]
            .goals
            .iter()
            .map(|g| g.object_id.as_str())
            .collect();
        assert_eq!(ids, ["chair_14", "chair_15", "armchair_31"]);
        assert_eq!(e0.subtasks[1].instance.as_deref(), Some("pillow_608"));
        assert_eq!(e0.subtasks[2].image.as_ref().unwrap().index, 1);
        // [x, y, z, w] = [0, 0.68746, 0, 0.72622]: a yaw of ~86.9°.
        assert!(
            (e0.start.yaw_rad.to_degrees() - 86.9).abs() < 0.5,
            "{}",
            e0.start.yaw_rad
        );
        // A category with a space keys its goals as written.
        let e1 = &a.episodes[1];
        assert_eq!(e1.subtasks[1].category, "coffee machine");
        assert_eq!(e1.subtasks[1].goals[0].object_id, "coffee machine_330");
        // The gzipped second file: two toilets on two floors.
        let b = &loads[1];
        assert_eq!(b.scenes[0].0, fixture::FIXTURE_SCENE_B);
        assert_eq!(b.episodes[0].subtasks[1].goals.len(), 2);
        // [x, y, z, w] = [0, 1, 0, 0]: facing +z, a yaw of 180°.
        assert!((b.episodes[0].start.yaw_rad.abs().to_degrees() - 180.0).abs() < 0.5);
    });
}

#[test]
#[cfg(feature = "real-data")]
fn real_data_goat_split_loads_with_the_reference_counts() {
    let loads = check_split(
        &real_data().join("goatbench/val_unseen"),
        &SplitCounts {
            episodes_per_file: &[10, 10, 10],
            object: 85,
            description: 79,
            image: 58,
        },
    );
    for s in loads
        .iter()
        .flat_map(|l| &l.episodes)
        .flat_map(|e| &e.subtasks)
    {
        if s.goal_type == GoalType::Object {
            assert!(s.goals.iter().all(|g| g.category == s.category));
        }
    }
    // TEEsavR23oF episode 0, task 0: pillow_608 by description; the start faces ~+87° yaw.
    let tee = loads
        .iter()
        .find(|l| l.scenes[0].0 == "TEEsavR23oF")
        .unwrap();
    let e0 = &tee.episodes[0];
    assert_eq!(e0.id.0, "TEEsavR23oF/0");
    assert_eq!(e0.subtasks[0].instance.as_deref(), Some("pillow_608"));
    assert!((e0.start.position.x - -2.82445).abs() < 1e-5);
    assert!(
        (e0.start.yaw_rad.to_degrees() - 86.9).abs() < 0.5,
        "{}",
        e0.start.yaw_rad
    );
}

fn check_aeqa_list(path: &Path, questions: usize, with_extras: usize) -> Vec<EqaQuestion> {
    let qs = load_aeqa(path).unwrap();
    assert_eq!(qs.len(), questions);
    let cats: BTreeSet<&str> = qs.iter().map(|q| q.category.as_str()).collect();
    let known: BTreeSet<&str> = crate::episodes::aeqa::AEQA_CATEGORIES.into_iter().collect();
    assert_eq!(cats, known);
    assert_eq!(
        qs.iter().filter(|q| !q.extra_answers.is_empty()).count(),
        with_extras
    );
    qs
}

#[test]
fn fixture_aeqa_list_loads() {
    with_fixture(|f| {
        let qs = check_aeqa_list(
            &f.aeqa_file(),
            fixture::FIXTURE_QUESTIONS,
            fixture::FIXTURE_QUESTIONS_WITH_EXTRAS,
        );
        // episode_history `00802-<scan>` names the scan.
        assert_eq!(qs[0].scene.0, fixture::FIXTURE_SCENE_A);
        assert_eq!(qs[7].scene.0, fixture::FIXTURE_SCENE_B);
        // [w, x, y, z] = [0.9078, 0, 0.4194, 0]: a yaw of 2·asin(0.4194) ≈ 49.6°.
        assert!((qs[0].start.yaw_rad.to_degrees() - 49.6).abs() < 0.2);
        // [w, x, y, z] = [0, 0, 1, 0]: 180°; read as [x, y, z, w] it would be the identity.
        assert!((qs[3].start.yaw_rad.abs().to_degrees() - 180.0).abs() < 0.2);
    });
}

#[test]
#[cfg(feature = "real-data")]
fn real_data_aeqa_list_loads() {
    let qs = check_aeqa_list(&real_data().join(fixture::REAL_AEQA_FILE), 184, 35);
    assert_eq!(qs[0].scene.0, "BFRyYbPCCPE");
    assert_eq!(qs[0].category, "object recognition");
    // rotation [w,x,y,z] = [0.9078, 0, 0.4194, 0]: a yaw of 2·asin(0.4194) ≈ 49.6°.
    assert!((qs[0].start.yaw_rad.to_degrees() - 49.6).abs() < 0.2);
}

/// A small GOAT document with a chair (child category: armchair), a described vase and a
/// picture with image goals.
fn tiny() -> Value {
    serde_json::json!({
        "episodes": [{
            "episode_id": 0,
            "start_position": [0.0, 0.0, 0.0],
            "start_rotation": [0.0, 0.0, 0.0, 1.0],
            "scene_id": "gen/gen-1/gen-1.basis.glb",
            "scene_dataset_config": "x",
            "tasks": [
                ["chair", "object", null],
                ["vase", "description", "vase_3"],
                ["picture", "image", "picture_4", 1]
            ]
        }],
        "goals": {
            "gen-1.basis.glb_chair": [
                {"object_category": "chair", "object_id": "chair_1", "position": [1.0, 0.5, 1.0],
                 "view_points": [{"agent_state": {"position": [1.0, 0.0, 2.0], "rotation": [0, 0, 0, 1]}, "iou": 0.1}],
                 "children_object_categories": ["armchair", "stool"]}
            ],
            "gen-1.basis.glb_armchair": [
                {"object_category": "armchair", "object_id": "armchair_2", "position": [2.0, 0.5, 1.0],
                 "view_points": [], "children_object_categories": []}
            ],
            "gen-1.basis.glb_vase": [
                {"object_category": "vase", "object_id": "vase_3", "position": [3.0, 1.0, 1.0],
                 "view_points": [], "children_object_categories": [],
                 "lang_desc": "the white ceramic vase on the wooden table"}
            ],
            "gen-1.basis.glb_picture": [
                {"object_category": "picture", "object_id": "picture_4", "position": [4.0, 1.5, 0.0],
                 "view_points": [], "children_object_categories": [],
                 "image_goals": [
                    {"position": [4.0, 1.5, 2.0], "rotation": [0, 0, 0, 1], "frame_coverage": 0.3,
                     "object_coverage": 0.9, "hfov": 90, "image_dimensions": [512, 512]},
                    {"position": [4.0, 1.5, 1.5], "rotation": [0, 0, 0, 1], "frame_coverage": 0.4,
                     "object_coverage": 1.0, "hfov": 90, "image_dimensions": [512, 512]}
                 ]}
            ]
        }
    })
}

fn load_value(v: &Value) -> Result<GoatLoad, EpisodeError> {
    let bytes = serde_json::to_vec(v).unwrap();
    let file: GoatContentFile = parse_json(&bytes, "tiny.json")?;
    normalise_goat(&file, "tiny.json", &cfg())
}

#[test]
fn reference_rules_on_a_small_document() {
    let l = load_value(&tiny()).unwrap();
    let s = &l.episodes[0].subtasks;
    assert_eq!(s.len(), 3);
    let ids: Vec<&str> = s[0].goals.iter().map(|g| g.object_id.as_str()).collect();
    assert_eq!(
        ids,
        ["chair_1", "armchair_2"],
        "child category instances count"
    );
    assert_eq!(
        s[1].description.as_deref(),
        Some("the white ceramic vase on the wooden table")
    );
    let im = s[2].image.as_ref().unwrap();
    assert_eq!(im.index, 1);
    assert!((im.frame_coverage - 0.4).abs() < 1e-6);
    assert_eq!(l.scenes[0].0, "gen-1");
}

#[test]
fn long_descriptions_are_dropped_and_counted() {
    let mut v = tiny();
    let long = vec!["word"; 56].join(" ");
    v["goals"]["gen-1.basis.glb_vase"][0]["lang_desc"] = Value::String(long);
    let l = load_value(&v).unwrap();
    assert_eq!(l.counts.descriptions_dropped, 1);
    assert_eq!(l.counts.subtasks_in_files[&GoalType::Description], 1);
    assert_eq!(l.counts.subtasks_loaded.get(&GoalType::Description), None);
    assert_eq!(l.episodes[0].subtasks.len(), 2);
    assert_eq!(l.episodes[0].subtasks[1].task_index, 2);
    // Exactly 55 words is kept.
    v["goals"]["gen-1.basis.glb_vase"][0]["lang_desc"] = Value::String(vec!["word"; 55].join(" "));
    assert_eq!(load_value(&v).unwrap().counts.descriptions_dropped, 0);
    // Without lang_desc the task is dropped too, counted apart.
    v["goals"]["gen-1.basis.glb_vase"][0]
        .as_object_mut()
        .unwrap()
        .remove("lang_desc");
    let l = load_value(&v).unwrap();
    assert_eq!(
        (l.counts.descriptions_dropped, l.counts.descriptions_missing),
        (0, 1)
    );
}

fn err_of(v: &Value) -> String {
    load_value(v).unwrap_err().to_string()
}

#[test]
fn rule_violations_name_file_episode_and_task() {
    let mut v = tiny();
    v["episodes"][0]["tasks"][2][3] = serde_json::json!(7);
    let e = err_of(&v);
    assert!(
        e.contains("tiny.json") && e.contains("episodes[0].tasks[2][3]"),
        "{e}"
    );
    assert!(
        e.contains("image index 7") && e.contains("2 image goals"),
        "{e}"
    );

    let mut v = tiny();
    v["episodes"][0]["tasks"][1][2] = serde_json::json!("vase_99");
    let e = err_of(&v);
    assert!(
        e.contains("episodes[0].tasks[1]") && e.contains("vase_99"),
        "{e}"
    );

    let mut v = tiny();
    v["episodes"][0]["tasks"][0][0] = serde_json::json!("unicorn");
    let e = err_of(&v);
    assert!(
        e.contains("episodes[0].tasks[0]") && e.contains("gen-1.basis.glb_unicorn"),
        "{e}"
    );

    let mut v = tiny();
    v["episodes"][0]["start_rotation"] = serde_json::json!([0, 0, 0, 0]);
    let e = err_of(&v);
    assert!(
        e.contains("episodes[0].start_rotation") && e.contains("quaternion"),
        "{e}"
    );

    let mut v = tiny();
    v["goals"]["gen-1.basis.glb_chair"][0]["view_points"][0]["agent_state"]["rotation"] =
        serde_json::json!([0, 0, 0, 0]);
    let e = err_of(&v);
    assert!(e.contains("view_points[0].agent_state.rotation"), "{e}");

    let mut v = tiny();
    v["episodes"][0]["tasks"][2].as_array_mut().unwrap().pop();
    assert!(err_of(&v).contains("no image index"));
}

#[test]
fn schema_errors_carry_the_json_path() {
    let mut v = tiny();
    v["episodes"][0]["start_position"] = serde_json::json!("here");
    let e = err_of(&v);
    assert!(e.contains("episodes[0].start_position"), "{e}");

    let mut v = tiny();
    v["episodes"][0].as_object_mut().unwrap().remove("tasks");
    let e = err_of(&v);
    assert!(e.contains("episodes[0]") && e.contains("tasks"), "{e}");

    let mut v = tiny();
    v["episodes"][0]["tasks"][1][1] = serde_json::json!("smell");
    let e = err_of(&v);
    assert!(
        e.contains("episodes[0].tasks[1][1]") && e.contains("smell"),
        "{e}"
    );

    let e = parse_json::<GoatContentFile>(b"{\"episodes\": [", "broken.json")
        .unwrap_err()
        .to_string();
    assert!(e.contains("broken.json"), "{e}");
    let e = parse_json::<GoatContentFile>(b"{\"episodes\": [], \"goals\": {}} x", "t.json")
        .unwrap_err()
        .to_string();
    assert!(e.contains("t.json") && e.contains("<root>"), "{e}");
}

#[test]
fn files_gzip_and_directories() {
    let dir = tempfile::tempdir().unwrap();
    let plain = dir.path().join("gen-1.json");
    std::fs::write(&plain, serde_json::to_vec(&tiny()).unwrap()).unwrap();
    let gz = dir.path().join("gen-2.json.gz");
    {
        use std::io::Write;
        let mut w = flate2::write::GzEncoder::new(
            std::fs::File::create(&gz).unwrap(),
            flate2::Compression::fast(),
        );
        w.write_all(&serde_json::to_vec(&tiny()).unwrap()).unwrap();
        w.finish().unwrap();
    }
    let loads = load_goat_dir(dir.path(), &cfg()).unwrap();
    assert_eq!(loads.len(), 2);
    assert_eq!(loads[0].episodes, loads[1].episodes);
    // A truncated gzip stream is an I/O error naming the file.
    let bad = dir.path().join("gen-3.json.gz");
    let bytes = std::fs::read(&gz).unwrap();
    std::fs::write(&bad, &bytes[..bytes.len() / 2]).unwrap();
    let e = load_goat_content(&bad, &cfg()).unwrap_err().to_string();
    assert!(e.contains("gen-3.json.gz"), "{e}");
    let e = load_goat_dir(&dir.path().join("nowhere"), &cfg())
        .unwrap_err()
        .to_string();
    assert!(e.contains("nowhere"), "{e}");
    let empty = tempfile::tempdir().unwrap();
    assert!(matches!(
        load_goat_dir(empty.path(), &cfg()),
        Err(EpisodeError::Layout { .. })
    ));
}

#[test]
fn aeqa_errors_name_the_question() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("q.json");
    let fx = tempfile::tempdir().unwrap();
    let f = write_fixture(fx.path()).unwrap();
    let mut qs: Value = serde_json::from_slice(&read_maybe_gz(&f.aeqa_file()).unwrap()).unwrap();
    qs[5]["rotation"] = serde_json::json!([0, 0, 0, 0]);
    std::fs::write(&p, serde_json::to_vec(&qs).unwrap()).unwrap();
    let e = load_aeqa(&p).unwrap_err().to_string();
    assert!(e.contains("q.json") && e.contains("[5].rotation"), "{e}");
    qs[5]["rotation"] = serde_json::json!([1, 0, 0]);
    std::fs::write(&p, serde_json::to_vec(&qs).unwrap()).unwrap();
    let e = load_aeqa(&p).unwrap_err().to_string();
    assert!(e.contains("[5].rotation"), "{e}");
    qs[5]["rotation"] = serde_json::json!([1, 0, 0, 0]);
    qs[6]["question_id"] = qs[7]["question_id"].clone();
    std::fs::write(&p, serde_json::to_vec(&qs).unwrap()).unwrap();
    let e = load_aeqa(&p).unwrap_err().to_string();
    assert!(
        e.contains("[7].question_id") && e.contains("repeated"),
        "{e}"
    );
}

/// The fixture's first scene (a document in the real format, small enough to mutate).
fn small_real() -> &'static Value {
    static DOC: OnceLock<Value> = OnceLock::new();
    DOC.get_or_init(|| {
        with_fixture(|f| {
            let bytes = read_maybe_gz(&f.root.join(fixture::FIXTURE_GOAT_FILES[0])).unwrap();
            serde_json::from_slice(&bytes).unwrap()
        })
    })
}

/// Every node of a JSON tree as a JSON pointer.
fn pointers(v: &Value, at: String, out: &mut Vec<String>) {
    match v {
        Value::Array(a) => {
            for (i, x) in a.iter().enumerate() {
                pointers(x, format!("{at}/{i}"), out);
            }
        }
        Value::Object(o) => {
            for (k, x) in o {
                pointers(
                    x,
                    format!("{at}/{}", k.replace('~', "~0").replace('/', "~1")),
                    out,
                );
            }
        }
        _ => {}
    }
    out.push(at);
}

fn replacement(kind: u8) -> Value {
    match kind % 10 {
        0 => Value::Null,
        1 => serde_json::json!(-1),
        2 => serde_json::json!(1e30),
        3 => serde_json::json!("x"),
        4 => serde_json::json!([]),
        5 => serde_json::json!({}),
        6 => serde_json::json!([0, 0, 0, 0]),
        7 => serde_json::json!(u64::MAX),
        8 => serde_json::json!(["chair", "image", "chair_1", 99]),
        _ => serde_json::json!(true),
    }
}

fn check_no_panic(bytes: &[u8]) {
    if let Ok(file) = parse_json::<GoatContentFile>(bytes, "fuzz.json") {
        let _ = normalise_goat(&file, "fuzz.json", &cfg());
    }
    let _ = parse_json::<Vec<AeqaQuestionRecord>>(bytes, "fuzz.json")
        .map(|r| normalise_aeqa(&r, "fuzz.json"));
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(48))]

    /// Replacing any node of a real file with a wrong value, or deleting it, gives Ok or a
    /// typed error, never a panic.
    #[test]
    fn json_mutations_of_a_real_file_never_panic(
        picks in proptest::collection::vec((any::<prop::sample::Index>(), any::<u8>()), 1..4)
    ) {
        let mut v = small_real().clone();
        for (pick, kind) in picks {
            let mut ptrs = Vec::new();
            pointers(&v, String::new(), &mut ptrs);
            let ptr = pick.get(&ptrs).clone();
            if kind % 11 == 10 {
                // Delete the node from its parent.
                if let Some((parent, last)) = ptr.rsplit_once('/')
                    && let Some(p) = v.pointer_mut(parent)
                {
                    match p {
                        Value::Object(o) => { o.remove(last); }
                        Value::Array(a) => {
                            if let Ok(i) = last.parse::<usize>() && i < a.len() { a.remove(i); }
                        }
                        _ => {}
                    }
                }
            } else if let Some(node) = v.pointer_mut(&ptr) {
                *node = replacement(kind);
            }
        }
        check_no_panic(&serde_json::to_vec(&v).unwrap());
    }

    /// Byte-level damage (overwrites, truncation) of a real file never panics.
    #[test]
    fn byte_mutations_of_a_real_file_never_panic(
        edits in proptest::collection::vec((any::<prop::sample::Index>(), any::<u8>()), 1..8),
        cut in any::<prop::sample::Index>(),
    ) {
        static BYTES: OnceLock<Vec<u8>> = OnceLock::new();
        let base = BYTES.get_or_init(|| serde_json::to_vec(small_real()).unwrap());
        let mut b = base.clone();
        for (at, byte) in edits {
            let i = at.index(b.len());
            b[i] = byte;
        }
        check_no_panic(&b);
        let n = cut.index(b.len());
        check_no_panic(&b[..n]);
    }
}
