//! Datasets for tests: a small dataset in the real GOAT-Bench and A-EQA formats that the project
//! writes itself, and the way to the real benchmark files when a user has them.
//!
//! The fixture is written, not copied: two HM3D-style scenes (one content file plain, one
//! gzipped, as distributed) and an A-EQA list, carrying every quirk of the real files that the
//! loaders must get right — `hm3d/val//NNNNN-ID/ID.basis.glb` scene paths with the double
//! slash, `[x, y, z, w]` GOAT rotations and `[w, x, y, z]` A-EQA rotations, goals keyed
//! `ID.basis.glb_<category>` (categories with spaces included), `children_object_categories`,
//! description and image goals, `object_id` values whose integer suffix is the semantic id,
//! `<digits>-<scan>` episode histories, all seven A-EQA categories and `extra_answers`.
//! The `FIXTURE_*` constants state what a correct loader finds in it.
//!
//! The real files are never in the repository: [`real_data_dir`] finds them through the
//! environment variable [`REAL_DATA_ENV`].

use super::EpisodeError;
use serde_json::{Value, json};
use std::io::Write;
use std::path::{Path, PathBuf};

/// sin 45° = cos 45°: the quaternion component of a quarter turn.
const H: f32 = std::f32::consts::FRAC_1_SQRT_2;

/// Environment variable naming the directory with the real benchmark files (`goatbench/` and
/// `aeqa/` below it, as in the 3D-Mem distribution's data folder).
pub const REAL_DATA_ENV: &str = "SCOPE_REAL_DATA";

/// The GOAT-Bench content files the real-data suite expects below [`REAL_DATA_ENV`].
pub const REAL_GOAT_FILES: [&str; 3] = [
    "goatbench/val_unseen/content/4ok3usBNeis.json.gz",
    "goatbench/val_unseen/content/5cdEh9F2hJL.json.gz",
    "goatbench/val_unseen/content/TEEsavR23oF.json.gz",
];

/// The A-EQA question list the real-data suite expects below [`REAL_DATA_ENV`].
pub const REAL_AEQA_FILE: &str = "aeqa/aeqa_questions-184.json";

/// Scene of the fixture's first (plain JSON) content file.
pub const FIXTURE_SCENE_A: &str = "Fx4ab7QwRtY";
/// Scene of the fixture's second (gzipped) content file.
pub const FIXTURE_SCENE_B: &str = "Gy9cd3ZxVbN";
/// Content files of the fixture, relative to its root.
pub const FIXTURE_GOAT_FILES: [&str; 2] = [
    "goatbench/val_unseen/content/Fx4ab7QwRtY.json",
    "goatbench/val_unseen/content/Gy9cd3ZxVbN.json.gz",
];
/// The fixture's A-EQA list, relative to its root.
pub const FIXTURE_AEQA_FILE: &str = "aeqa/aeqa_questions-fixture.json";
/// GOAT episodes in the fixture (3 in scene A, 2 in scene B).
pub const FIXTURE_EPISODES: usize = 5;
/// Object subtasks in the fixture.
pub const FIXTURE_OBJECT_SUBTASKS: usize = 7;
/// Description subtasks in the fixture.
pub const FIXTURE_DESCRIPTION_SUBTASKS: usize = 3;
/// Image subtasks in the fixture.
pub const FIXTURE_IMAGE_SUBTASKS: usize = 4;
/// A-EQA questions in the fixture.
pub const FIXTURE_QUESTIONS: usize = 8;
/// Fixture questions with `extra_answers`.
pub const FIXTURE_QUESTIONS_WITH_EXTRAS: usize = 2;

/// Where the fixture was written, with the paths of its parts.
#[derive(Clone, Debug)]
pub struct Fixture {
    /// The dataset root (`goatbench/`, `aeqa/` below it).
    pub root: PathBuf,
}

impl Fixture {
    /// The GOAT-Bench split directory (`goatbench/val_unseen`).
    pub fn goat_split(&self) -> PathBuf {
        self.root.join("goatbench/val_unseen")
    }

    /// The A-EQA question list.
    pub fn aeqa_file(&self) -> PathBuf {
        self.root.join(FIXTURE_AEQA_FILE)
    }
}

/// Writes the fixture dataset below `root` (created if missing).
///
/// # Errors
/// [`EpisodeError::Io`] naming the file that could not be written.
pub fn write_fixture(root: &Path) -> Result<Fixture, EpisodeError> {
    let io = |path: &Path| {
        let path = path.display().to_string();
        move |source| EpisodeError::Io { path, source }
    };
    let content = root.join("goatbench/val_unseen/content");
    std::fs::create_dir_all(&content).map_err(io(&content))?;
    let aeqa_dir = root.join("aeqa");
    std::fs::create_dir_all(&aeqa_dir).map_err(io(&aeqa_dir))?;

    let a = root.join(FIXTURE_GOAT_FILES[0]);
    std::fs::write(&a, to_json(&scene_a())).map_err(io(&a))?;
    let b = root.join(FIXTURE_GOAT_FILES[1]);
    let mut gz = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::default());
    gz.write_all(&to_json(&scene_b())).map_err(io(&b))?;
    let bytes = gz.finish().map_err(io(&b))?;
    std::fs::write(&b, bytes).map_err(io(&b))?;
    let q = root.join(FIXTURE_AEQA_FILE);
    std::fs::write(&q, to_json(&questions())).map_err(io(&q))?;
    Ok(Fixture {
        root: root.to_owned(),
    })
}

/// The real benchmark files' directory, from [`REAL_DATA_ENV`].
///
/// # Errors
/// A message saying that the variable is unset (and how to get the files), or naming the first
/// expected file that is missing below it.
pub fn real_data_dir() -> Result<PathBuf, String> {
    real_data_dir_from(std::env::var_os(REAL_DATA_ENV))
}

fn real_data_dir_from(value: Option<std::ffi::OsString>) -> Result<PathBuf, String> {
    let Some(dir) = value.filter(|v| !v.is_empty()) else {
        return Err(format!(
            "the real-data suite needs {REAL_DATA_ENV}: set it to the folder holding goatbench/ \
             and aeqa/ (the data folder of the 3D-Mem repository: goatbench/val_unseen/content/\
             *.json.gz and {REAL_AEQA_FILE})"
        ));
    };
    let dir = PathBuf::from(dir);
    for f in REAL_GOAT_FILES.iter().chain([&REAL_AEQA_FILE]) {
        let p = dir.join(f);
        if !p.is_file() {
            return Err(format!(
                "{REAL_DATA_ENV}={}: the real-data suite needs {} (missing)",
                dir.display(),
                p.display()
            ));
        }
    }
    Ok(dir)
}

fn to_json(v: &Value) -> Vec<u8> {
    // A `Value` always serialises.
    serde_json::to_vec(v).unwrap_or_default()
}

fn view_point(position: [f32; 3], rotation: [f32; 4], iou: f32) -> Value {
    json!({"agent_state": {"position": position, "rotation": rotation}, "iou": iou})
}

fn image_goal(position: [f32; 3], rotation: [f32; 4], hfov: f32, frame: f32, obj: f32) -> Value {
    json!({
        "position": position, "rotation": rotation, "frame_coverage": frame,
        "object_coverage": obj, "hfov": hfov, "image_dimensions": [512, 512]
    })
}

fn episode(
    id: u32,
    scene: &str,
    index: u32,
    start: [f32; 3],
    rot: [f32; 4],
    tasks: Value,
) -> Value {
    json!({
        "episode_id": id,
        "start_position": start,
        "start_rotation": rot,
        "scene_id": format!("hm3d/val//{index:05}-{scene}/{scene}.basis.glb"),
        "scene_dataset_config": "./data/scene_datasets/hm3d/hm3d_annotated_basis.scene_dataset_config.json",
        "tasks": tasks
    })
}

/// Scene A: a chair whose object goal also accepts armchairs (`children_object_categories`), a
/// described pillow, a picture and a coffee machine with image goals, a described refrigerator.
fn scene_a() -> Value {
    let s = FIXTURE_SCENE_A;
    let k = |c: &str| format!("{s}.basis.glb_{c}");
    let mut goals = serde_json::Map::new();
    goals.insert(
        k("chair"),
        json!([
            {"object_category": "chair", "object_id": "chair_14", "position": [1.2, 0.45, -3.1],
             "view_points": [view_point([1.3, 0.02, -2.2], [0.0, 0.05145, 0.0, 0.99868], 0.21),
                             view_point([0.4, 0.02, -3.0], [0.0, -H, 0.0, H], 0.18)],
             "children_object_categories": ["armchair"]},
            {"object_category": "chair", "object_id": "chair_15", "position": [2.0, 0.45, -3.1],
             "view_points": [view_point([2.1, 0.02, -2.1], [0.0, 0.0, 0.0, 1.0], 0.2)],
             "children_object_categories": ["armchair"]}
        ]),
    );
    goals.insert(k("armchair"), json!([
        {"object_category": "armchair", "object_id": "armchair_31", "position": [-0.8, 0.5, -5.0],
         "view_points": [view_point([-0.7, 0.02, -4.1], [0.0, 0.1, 0.0, 0.995], 0.25)],
         "children_object_categories": []}
    ]));
    goals.insert(k("pillow"), json!([
        {"object_category": "pillow", "object_id": "pillow_608", "position": [-1.6, 0.7, -8.2],
         "view_points": [view_point([-1.5, 0.02, -7.3], [0.0, 0.0, 0.0, 1.0], 0.12)],
         "children_object_categories": [],
         "lang_desc": "the striped pillow on the left side of the bed, next to the nightstand with the lamp."}
    ]));
    goals.insert(
        k("picture"),
        json!([
            {"object_category": "picture", "object_id": "picture_77", "position": [3.5, 1.6, -6.0],
             "view_points": [view_point([3.4, 0.02, -5.0], [0.0, 0.0, 0.0, 1.0], 0.3),
                             view_point([2.6, 0.02, -5.6], [0.0, -0.38268, 0.0, 0.92388], 0.22)],
             "children_object_categories": [],
             "image_goals": [
                image_goal([3.4, 1.2, -4.6], [-0.1, 0.0, 0.0, 0.995], 71.0, 0.43, 0.71),
                image_goal([2.9, 1.3, -5.1], [-0.12, -0.3, -0.04, 0.946], 85.0, 0.35, 0.93)
             ]}
        ]),
    );
    goals.insert(k("coffee machine"), json!([
        {"object_category": "coffee machine", "object_id": "coffee machine_330",
         "position": [5.1, 1.0, -1.2],
         "view_points": [view_point([4.3, 0.02, -1.1], [0.0, H, 0.0, H], 0.4)],
         "children_object_categories": [],
         "image_goals": [image_goal([4.2, 1.1, -1.2], [-0.05, 0.7, 0.05, 0.71], 60.0, 0.2, 1.0)]}
    ]));
    goals.insert(k("refrigerator"), json!([
        {"object_category": "refrigerator", "object_id": "refrigerator_323",
         "position": [5.4, 0.9, 0.6],
         "view_points": [view_point([4.4, 0.02, 0.5], [0.0, H, 0.0, H], 0.5)],
         "children_object_categories": [],
         "lang_desc": "the tall silver refrigerator in the kitchen, to the right of the coffee machine."}
    ]));
    json!({
        "episodes": [
            episode(0, s, 802, [-2.82445, 0.01338, -7.13785], [0.0, 0.68746, 0.0, 0.72622], json!([
                ["chair", "object", null],
                ["pillow", "description", "pillow_608"],
                ["picture", "image", "picture_77", 1],
                ["chair", "object", null]
            ])),
            episode(1, s, 802, [4.0, 0.01338, -0.2], [0.0, 0.0, 0.0, 1.0], json!([
                ["refrigerator", "description", "refrigerator_323"],
                ["coffee machine", "image", "coffee machine_330", 0],
                ["armchair", "object", null]
            ])),
            episode(2, s, 802, [0.1, 0.01338, -4.0], [0.0, -0.38268, 0.0, 0.92388], json!([
                ["picture", "image", "picture_77", 0],
                ["pillow", "object", null]
            ]))
        ],
        "goals": Value::Object(goals)
    })
}

/// Scene B (gzipped): a described bed, a toilet, a plant with an image goal.
fn scene_b() -> Value {
    let s = FIXTURE_SCENE_B;
    let k = |c: &str| format!("{s}.basis.glb_{c}");
    let mut goals = serde_json::Map::new();
    goals.insert(
        k("bed"),
        json!([
            {"object_category": "bed", "object_id": "bed_3", "position": [2.0, 0.5, 2.0],
             "view_points": [view_point([2.0, 0.0, 3.2], [0.0, 0.0, 0.0, 1.0], 0.6)],
             "children_object_categories": [],
             "lang_desc": "the double bed with a blue cover under the window of the small bedroom."}
        ]),
    );
    goals.insert(
        k("toilet"),
        json!([
            {"object_category": "toilet", "object_id": "toilet_9", "position": [-3.0, 0.4, 1.0],
             "view_points": [view_point([-3.0, 0.0, 1.8], [0.0, 0.0, 0.0, 1.0], 0.3)],
             "children_object_categories": []},
            {"object_category": "toilet", "object_id": "toilet_118", "position": [6.0, 3.3, 1.0],
             "view_points": [view_point([6.0, 2.9, 1.9], [0.0, 0.0, 0.0, 1.0], 0.28)],
             "children_object_categories": []}
        ]),
    );
    goals.insert(k("plant"), json!([
        {"object_category": "plant", "object_id": "plant_41", "position": [0.5, 0.8, -2.0],
         "view_points": [view_point([0.5, 0.0, -1.0], [0.0, 0.0, 0.0, 1.0], 0.35)],
         "children_object_categories": [],
         "image_goals": [image_goal([0.5, 1.0, -0.9], [-0.08, 0.0, 0.0, 0.997], 90.0, 0.5, 0.88)]}
    ]));
    json!({
        "episodes": [
            episode(0, s, 843, [0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0], json!([
                ["bed", "description", "bed_3"],
                ["toilet", "object", null],
                ["plant", "image", "plant_41", 0]
            ])),
            episode(1, s, 843, [1.0, 0.0, 1.0], [0.0, H, 0.0, -H], json!([
                ["toilet", "object", null],
                ["bed", "object", null]
            ]))
        ],
        "goals": Value::Object(goals)
    })
}

/// Eight questions over the two scenes: every category once, object localization twice, two
/// with extra answers, rotations `[w, x, y, z]`.
fn questions() -> Value {
    let q = |id: &str, scene: &str, cat: &str, question: &str, answer: &str, rot: [f32; 4]| {
        json!({
            "question": question, "answer": answer, "category": cat, "question_id": id,
            "episode_history": scene, "position": [0.5, 0.02, -1.5], "rotation": rot,
            "object_id": null, "class": null
        })
    };
    let hist_a = format!("00802-{FIXTURE_SCENE_A}");
    let hist_b = format!("00843-{FIXTURE_SCENE_B}");
    let yaw_49 = [0.907_794_2, 0.0, 0.419_415_9, 0.0];
    let mut list = vec![
        q(
            "0b1c2d3e-0000-4000-8000-000000000001",
            &hist_a,
            "object recognition",
            "What is hanging on the wall above the sofa?",
            "A picture",
            yaw_49,
        ),
        q(
            "0b1c2d3e-0000-4000-8000-000000000002",
            &hist_a,
            "attribute recognition",
            "What colour is the refrigerator?",
            "Silver",
            [1.0, 0.0, 0.0, 0.0],
        ),
        q(
            "0b1c2d3e-0000-4000-8000-000000000003",
            &hist_a,
            "object state recognition",
            "Is the coffee machine switched on?",
            "No",
            [H, 0.0, H, 0.0],
        ),
        q(
            "0b1c2d3e-0000-4000-8000-000000000004",
            &hist_a,
            "spatial understanding",
            "What is to the left of the bed?",
            "A nightstand",
            [0.0, 0.0, 1.0, 0.0],
        ),
        q(
            "0b1c2d3e-0000-4000-8000-000000000005",
            &hist_b,
            "object localization",
            "Where is the plant?",
            "In the hallway",
            [0.9239, 0.0, -0.3827, 0.0],
        ),
        q(
            "0b1c2d3e-0000-4000-8000-000000000006",
            &hist_b,
            "functional reasoning",
            "Where can I wash my hands?",
            "In the bathroom sink",
            [1.0, 0.0, 0.0, 0.0],
        ),
        q(
            "0b1c2d3e-0000-4000-8000-000000000007",
            &hist_b,
            "world knowledge",
            "What is the blue cover on the bed made of?",
            "Cotton",
            [1.0, 0.0, 0.0, 0.0],
        ),
        q(
            "0b1c2d3e-0000-4000-8000-000000000008",
            &hist_b,
            "object localization",
            "Where is the toilet?",
            "In the bathroom",
            [0.5577, 0.0, 0.8300, 0.0],
        ),
    ];
    list[4]["extra_answers"] = json!(["next to the front door", "by the stairs"]);
    list[7]["extra_answers"] = json!(["on the ground floor"]);
    Value::Array(list)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_fixture_is_written_where_its_constants_say() {
        let d = tempfile::tempdir().unwrap();
        let f = write_fixture(d.path()).unwrap();
        for p in FIXTURE_GOAT_FILES.iter().chain([&FIXTURE_AEQA_FILE]) {
            assert!(f.root.join(p).is_file(), "{p}");
        }
        let gz = std::fs::read(f.root.join(FIXTURE_GOAT_FILES[1])).unwrap();
        assert_eq!(
            &gz[..2],
            &[0x1f, 0x8b],
            "the second content file is gzipped"
        );
        assert!(f.goat_split().join("content").is_dir());
        // Written twice, the same bytes (tests compare against it).
        let again = tempfile::tempdir().unwrap();
        write_fixture(again.path()).unwrap();
        assert_eq!(
            std::fs::read(f.aeqa_file()).unwrap(),
            std::fs::read(again.path().join(FIXTURE_AEQA_FILE)).unwrap()
        );
    }

    #[test]
    fn the_real_data_dir_is_named_when_missing() {
        let e = real_data_dir_from(None).unwrap_err();
        assert!(e.contains(REAL_DATA_ENV) && e.contains("goatbench"), "{e}");
        let d = tempfile::tempdir().unwrap();
        let e = real_data_dir_from(Some(d.path().into())).unwrap_err();
        assert!(
            e.contains(REAL_GOAT_FILES[0]) && e.contains("missing"),
            "{e}"
        );
        for f in REAL_GOAT_FILES.iter().chain([&REAL_AEQA_FILE]) {
            let p = d.path().join(f);
            std::fs::create_dir_all(p.parent().unwrap()).unwrap();
            std::fs::write(p, b"{}").unwrap();
        }
        assert_eq!(real_data_dir_from(Some(d.path().into())).unwrap(), d.path());
    }
}
