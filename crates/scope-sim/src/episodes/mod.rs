//! Episodes in the real formats: GOAT-Bench content files and A-EQA question lists.
//!
//! Two layers, as in the reference harness:
//!
//! - **Schemas** ([`goat`], [`aeqa`]): serde types that read and write the files field for field
//!   (a real file survives a round trip through them).
//! - **Normalised episodes** (this module's [`GoatEpisode`], [`Subtask`], [`EqaQuestion`]):
//!   what an episode driver needs, produced by the loaders in [`load`] with the reference rules —
//!   an object goal accepts every instance of its category and of its
//!   `children_object_categories`; a description longer than
//!   [`EpisodesConfig::description_max_words`] words drops its subtask (counted); an image task
//!   resolves its `image_goals` index. Every rotation is checked and turned into a heading.
//!
//! The generators ([`goat_gen`], [`aeqa_gen`], with descriptions from [`describe`]) write the
//! same schemas for our procedural houses, and [`write_dataset`] lays them out like the real
//! distribution so the same loaders read them; [`stats`] summarises any such directory.
//!
//! ## Scene naming
//!
//! A GOAT `scene_id` is a mesh path; the scene is its file stem before `.basis.glb`
//! (`hm3d/val//00800-TEEsavR23oF/TEEsavR23oF.basis.glb` → `TEEsavR23oF`). Generated houses use
//! `gen/gen-<seed>/gen-<seed>.basis.glb` → `gen-<seed>`. An A-EQA `episode_history` is
//! `<digits>-<scan>` for HM3D (`00826-BFRyYbPCCPE` → `BFRyYbPCCPE`) and the bare scene name for
//! generated houses (`gen-7`). The scene file of a generated house is `<dataset>/scenes/<scene>.json`.

pub mod aeqa;
pub mod aeqa_gen;
pub mod describe;
pub mod fixture;
pub mod goat;
pub mod goat_gen;
pub mod hm3d;
pub mod load;
pub mod stats;
pub mod write;

pub use goat::GoalType;
pub use load::{
    GoatLoad, LoadCounts, goat_content_files, load_aeqa, load_goat_content, load_goat_dir,
};
pub use stats::{DatasetStats, dataset_stats};
pub use write::{DatasetSummary, GeneratedHouse, generate_house, scene_file, write_dataset};

#[allow(unused_imports)] // referenced by the module docs
use scope_core::config::EpisodesConfig;
use scope_core::frame::{AgentState, Point3};
use scope_core::ids::{EpisodeId, SceneId};

/// Errors reading, checking, generating or writing episodes. Every variant names the file (or
/// scene) and, where it applies, the JSON path of the offending field.
#[derive(Debug, thiserror::Error)]
pub enum EpisodeError {
    /// A file or directory could not be read or written (including a broken gzip stream).
    #[error("{path}: {source}")]
    Io {
        /// The file or directory.
        path: String,
        /// The I/O error.
        source: std::io::Error,
    },
    /// Not a valid document of the schema: JSON syntax, a wrong type or a missing key.
    #[error("{path}: at `{field}`: {message}")]
    Parse {
        /// The file.
        path: String,
        /// The JSON path of the offending value (`episodes[3].tasks[2][1]`), `<root>` for
        /// syntax errors at the top level.
        field: String,
        /// What is wrong (serde's message, with line and column).
        message: String,
    },
    /// The document parsed but breaks a rule: a task naming an unknown goal or instance, an image
    /// index out of range, a quaternion that is no rotation, a scene that cannot be named.
    #[error("{path}: {field}: {message}")]
    Invalid {
        /// The file.
        path: String,
        /// Where (`episodes[3].tasks[2]`, `goals.<key>[0].view_points[4].agent_state.rotation`).
        field: String,
        /// The rule it breaks, with the offending value.
        message: String,
    },
    /// A directory that holds no dataset file of the expected layout.
    #[error("{path}: {message}")]
    Layout {
        /// The directory.
        path: String,
        /// What was expected there.
        message: String,
    },
    /// Generating episodes for a scene failed.
    #[error("scene {scene}: {message}")]
    Generate {
        /// The scene.
        scene: String,
        /// What went wrong.
        message: String,
    },
    /// A scene file could not be read or written.
    #[error(transparent)]
    Scene(#[from] crate::scene::SceneError),
}

/// One place from which a goal is seen.
#[derive(Clone, Debug, PartialEq)]
pub struct ViewPoint {
    /// The agent there (base on the floor, metres, habitat frame; heading in radians).
    pub agent: AgentState,
    /// How much of the view the goal covers, in [0, 1] (GOAT-Bench's `iou`).
    pub iou: f32,
}

/// A goal picture: where the camera stood and what it measured.
#[derive(Clone, Debug, PartialEq)]
pub struct ImageGoal {
    /// Index in the instance's `image_goals`.
    pub index: usize,
    /// Camera position (metres, habitat frame, at camera height).
    pub position: Point3,
    /// Camera rotation (the camera looks along its −z).
    pub rotation: nalgebra::UnitQuaternion<f32>,
    /// Horizontal field of view (degrees).
    pub hfov_deg: f32,
    /// Picture width (pixels).
    pub width: u32,
    /// Picture height (pixels).
    pub height: u32,
    /// Fraction of the picture covered by the goal, in [0, 1].
    pub frame_coverage: f32,
    /// Fraction of the goal visible in the picture, in [0, 1].
    pub object_coverage: f32,
}

/// One object instance that satisfies a subtask.
#[derive(Clone, Debug, PartialEq)]
pub struct GoalInstance {
    /// `"<category>_<semantic id>"` (`nightstand_22`; ours: `<category>_<instance id>`).
    pub object_id: String,
    /// The instance's category (a child category for some object-goal instances).
    pub category: String,
    /// Centre of the object (metres, habitat frame).
    pub position: Point3,
    /// Places from which it is seen; success is measured against these.
    pub view_points: Vec<ViewPoint>,
    /// Its language description, when the file has one.
    pub description: Option<String>,
}

/// One subtask of a GOAT episode, normalised.
#[derive(Clone, Debug, PartialEq)]
pub struct Subtask {
    /// Index of the task in the file's `tasks` array (kept when earlier tasks were dropped).
    pub task_index: usize,
    /// Goal type.
    pub goal_type: GoalType,
    /// Goal category as the task names it.
    pub category: String,
    /// The target instance (`object_id`) for description and image goals, `None` for object goals.
    pub instance: Option<String>,
    /// Every instance that counts as reaching the goal: for object goals all instances of the
    /// category and of its child categories, otherwise exactly the target instance.
    pub goals: Vec<GoalInstance>,
    /// The language description given to the agent (description goals).
    pub description: Option<String>,
    /// The picture given to the agent (image goals).
    pub image: Option<ImageGoal>,
}

/// One GOAT episode, normalised.
#[derive(Clone, Debug, PartialEq)]
pub struct GoatEpisode {
    /// `<scene>/<episode_id>`.
    pub id: EpisodeId,
    /// The scene name (see the module docs for the naming rule).
    pub scene: SceneId,
    /// The mesh path as written in the file (`scene_id`).
    pub scene_path: String,
    /// The start (base on the floor, heading from `start_rotation`).
    pub start: AgentState,
    /// The subtasks that survive the reference rules, in order.
    pub subtasks: Vec<Subtask>,
}

/// One A-EQA question, normalised.
#[derive(Clone, Debug, PartialEq)]
pub struct EqaQuestion {
    /// The question id.
    pub id: EpisodeId,
    /// The scene name.
    pub scene: SceneId,
    /// The scene's folder as the file names it (`episode_history`, `00826-BFRyYbPCCPE`), from
    /// which an HM3D tree resolves its files ([`hm3d::Hm3dScene::from_folder`]).
    pub scene_folder: String,
    /// The question text.
    pub question: String,
    /// The reference answer.
    pub answer: String,
    /// Further accepted answers (empty when the file has none).
    pub extra_answers: Vec<String>,
    /// The category (`object recognition`...).
    pub category: String,
    /// The object the question is about (`object_id`, printed), when the file names one.
    pub object_id: Option<String>,
    /// The start (base on the floor, heading from the `[w,x,y,z]` rotation).
    pub start: AgentState,
}

/// The scene name of a GOAT `scene_id` mesh path: the last path component with `.basis.glb`
/// (or `.glb`) removed. Returns `None` for an empty name.
pub fn scene_name_from_path(scene_path: &str) -> Option<String> {
    let file = scene_path.rsplit(['/', '\\']).next()?;
    let stem = file
        .strip_suffix(".basis.glb")
        .or_else(|| file.strip_suffix(".glb"))
        .unwrap_or(file);
    (!stem.is_empty()).then(|| stem.to_owned())
}

/// The GOAT `scene_id` mesh path we write for a generated scene, as an HM3D scan filed under
/// `val/00900-<scene>` ([`hm3d::Hm3dScene::generated`]):
/// `hm3d/val//00900-<scene>/<scene>.basis.glb`.
pub fn scene_path_for(scene: &str) -> String {
    hm3d::Hm3dScene::generated(scene).goat_scene_path()
}

/// The scene name of an A-EQA `episode_history`: `<digits>-<scan>` → `<scan>`, anything else is
/// the scene name itself (`gen-7`). Returns `None` for an empty name.
pub fn scene_name_from_history(history: &str) -> Option<String> {
    let name = match history.split_once('-') {
        Some((prefix, rest))
            if !prefix.is_empty() && prefix.bytes().all(|b| b.is_ascii_digit()) =>
        {
            rest
        }
        _ => history,
    };
    (!name.is_empty()).then(|| name.to_owned())
}

/// Number of words of a description, counted as the reference does (whitespace-separated).
pub fn word_count(text: &str) -> usize {
    text.split_whitespace().count()
}

/// The real benchmark files for the real-data suite (tests built with the `real-data` feature,
/// which the test command enables when [`fixture::REAL_DATA_ENV`] is set). Panics, failing the
/// test, with what is missing: a real-data test never passes without the data.
#[cfg(all(test, feature = "real-data"))]
pub(crate) fn real_data() -> std::path::PathBuf {
    fixture::real_data_dir().unwrap_or_else(|e| panic!("{e}"))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn scene_names_follow_the_conventions() {
        assert_eq!(
            scene_name_from_path("hm3d/val//00800-TEEsavR23oF/TEEsavR23oF.basis.glb").as_deref(),
            Some("TEEsavR23oF")
        );
        assert_eq!(
            scene_name_from_path(&scene_path_for("gen-7")).as_deref(),
            Some("gen-7")
        );
        assert_eq!(scene_name_from_path("a/.basis.glb"), None);
        assert_eq!(
            scene_name_from_history("00826-BFRyYbPCCPE").as_deref(),
            Some("BFRyYbPCCPE")
        );
        assert_eq!(scene_name_from_history("gen-7").as_deref(), Some("gen-7"));
        assert_eq!(scene_name_from_history(""), None);
        assert_eq!(scene_name_from_history("00826-"), None);
    }

    #[test]
    fn words_are_counted_on_whitespace() {
        assert_eq!(word_count("the  white vase\non a table"), 6);
        assert_eq!(word_count(""), 0);
    }
}
