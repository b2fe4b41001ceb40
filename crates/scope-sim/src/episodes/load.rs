//! Loaders: GOAT-Bench content files and A-EQA question lists → normalised episodes, with the
//! reference rules.
//!
//! - An **object** task accepts every instance under `"<scene>.basis.glb_<category>"` and every
//!   instance of the categories listed in those instances' `children_object_categories` (a child
//!   category without a goals entry adds nothing).
//! - A **description** task whose instance's `lang_desc` has more than
//!   [`EpisodesConfig::description_max_words`] words is dropped (counted in
//!   [`LoadCounts::descriptions_dropped`]); one without any `lang_desc` is dropped and counted
//!   separately. An episode left with no subtask is dropped and counted.
//! - An **image** task resolves its index into the instance's `image_goals`; an index out of range
//!   is an error naming the file, the episode and the task.
//!
//! Everything read from a file is checked: malformed JSON, wrong types and missing keys give
//! [`EpisodeError::Parse`] with the JSON path; unknown goals or instances, bad quaternions and
//! non-finite numbers give [`EpisodeError::Invalid`] naming the field. Nothing here panics on
//! input. Files ending in `.gz` (or starting with the gzip magic) are decompressed.

use super::aeqa::AeqaQuestionRecord;
use super::goat::{
    GoalType, GoatContentFile, GoatEpisodeRecord, GoatGoalRecord, GoatImageGoal, goal_key,
};
use super::{
    EpisodeError, EqaQuestion, GoalInstance, GoatEpisode, ImageGoal, Subtask, ViewPoint,
    scene_name_from_history, scene_name_from_path, word_count,
};
use scope_core::config::EpisodesConfig;
use scope_core::frame::{AgentState, Point3, yaw_of};
use scope_core::ids::{EpisodeId, SceneId};
use serde::de::DeserializeOwned;
use std::collections::{BTreeMap, BTreeSet, HashSet};
use std::io::Read;
use std::path::{Path, PathBuf};

/// Counts kept while loading GOAT content (per file, or summed over a dataset).
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct LoadCounts {
    /// Episodes in the file(s).
    pub episodes_in_files: usize,
    /// Subtasks per goal type as written in the file(s), before any rule drops one.
    pub subtasks_in_files: BTreeMap<GoalType, usize>,
    /// Subtasks per goal type after the rules.
    pub subtasks_loaded: BTreeMap<GoalType, usize>,
    /// Description subtasks dropped for a description longer than the word limit.
    pub descriptions_dropped: usize,
    /// Description subtasks dropped because their instance has no `lang_desc`.
    pub descriptions_missing: usize,
    /// Episodes dropped because no subtask survived.
    pub episodes_dropped: usize,
}

impl LoadCounts {
    /// Adds another set of counts to this one.
    pub fn add(&mut self, other: &LoadCounts) {
        self.episodes_in_files += other.episodes_in_files;
        for (k, v) in &other.subtasks_in_files {
            *self.subtasks_in_files.entry(*k).or_default() += v;
        }
        for (k, v) in &other.subtasks_loaded {
            *self.subtasks_loaded.entry(*k).or_default() += v;
        }
        self.descriptions_dropped += other.descriptions_dropped;
        self.descriptions_missing += other.descriptions_missing;
        self.episodes_dropped += other.episodes_dropped;
    }

    /// Total subtasks written in the file(s).
    pub fn total_in_files(&self) -> usize {
        self.subtasks_in_files.values().sum()
    }

    /// Total subtasks loaded.
    pub fn total_loaded(&self) -> usize {
        self.subtasks_loaded.values().sum()
    }
}

/// The normalised content of one GOAT-Bench content file.
#[derive(Clone, Debug, PartialEq)]
pub struct GoatLoad {
    /// The file it came from.
    pub path: PathBuf,
    /// The scenes its episodes are in (one for real files).
    pub scenes: Vec<SceneId>,
    /// The episodes that survive the rules.
    pub episodes: Vec<GoatEpisode>,
    /// What was read and dropped.
    pub counts: LoadCounts,
}

/// Reads a whole file, decompressing gzip (by the `.gz` suffix or the gzip magic bytes).
///
/// # Errors
/// [`EpisodeError::Io`] naming the file, for read and decompression failures alike.
pub fn read_maybe_gz(path: &Path) -> Result<Vec<u8>, EpisodeError> {
    let io = |source| EpisodeError::Io {
        path: path.display().to_string(),
        source,
    };
    let raw = std::fs::read(path).map_err(io)?;
    let gz = path.extension().is_some_and(|e| e == "gz") || raw.starts_with(&[0x1f, 0x8b]);
    if !gz {
        return Ok(raw);
    }
    let mut out = Vec::with_capacity(raw.len() * 8);
    flate2::read::GzDecoder::new(raw.as_slice())
        .read_to_end(&mut out)
        .map_err(io)?;
    Ok(out)
}

/// Parses JSON bytes into `T`, reporting the JSON path of the first bad value.
///
/// # Errors
/// [`EpisodeError::Parse`] naming `origin` and the path (`<root>` for syntax errors outside any
/// value, e.g. trailing characters).
pub fn parse_json<T: DeserializeOwned>(bytes: &[u8], origin: &str) -> Result<T, EpisodeError> {
    let mut de = serde_json::Deserializer::from_slice(bytes);
    let value: T = serde_path_to_error::deserialize(&mut de).map_err(|e| {
        let p = e.path().to_string();
        EpisodeError::Parse {
            path: origin.to_owned(),
            field: if p == "." { "<root>".into() } else { p },
            message: e.into_inner().to_string(),
        }
    })?;
    de.end().map_err(|e| EpisodeError::Parse {
        path: origin.to_owned(),
        field: "<root>".into(),
        message: e.to_string(),
    })?;
    Ok(value)
}

/// Loads one GOAT-Bench content file (`.json` or `.json.gz`) with the reference rules.
///
/// # Errors
/// [`EpisodeError::Io`], [`EpisodeError::Parse`] or [`EpisodeError::Invalid`], each naming the
/// file and the field.
pub fn load_goat_content(path: &Path, cfg: &EpisodesConfig) -> Result<GoatLoad, EpisodeError> {
    let bytes = read_maybe_gz(path)?;
    let origin = path.display().to_string();
    let file: GoatContentFile = parse_json(&bytes, &origin)?;
    let mut load = normalise_goat(&file, &origin, cfg)?;
    load.path = path.to_owned();
    Ok(load)
}

/// The content files of a GOAT-Bench directory, sorted by name: `dir/content/*.json(.gz)` when
/// `dir` is a split directory, else `dir/*.json(.gz)`.
///
/// # Errors
/// [`EpisodeError::Io`] when the directory cannot be listed, [`EpisodeError::Layout`] when it
/// holds no content file.
pub fn goat_content_files(dir: &Path) -> Result<Vec<PathBuf>, EpisodeError> {
    let content = dir.join("content");
    let base = if content.is_dir() {
        content
    } else {
        dir.to_owned()
    };
    let files = list_json(&base)?;
    if files.is_empty() {
        return Err(EpisodeError::Layout {
            path: dir.display().to_string(),
            message: "no GOAT-Bench content file (expected content/*.json.gz or *.json(.gz))"
                .into(),
        });
    }
    Ok(files)
}

/// Files directly in `dir` ending in `.json` or `.json.gz`, sorted.
pub(crate) fn list_json(dir: &Path) -> Result<Vec<PathBuf>, EpisodeError> {
    let io = |source| EpisodeError::Io {
        path: dir.display().to_string(),
        source,
    };
    let mut files = Vec::new();
    for entry in std::fs::read_dir(dir).map_err(io)? {
        let p = entry.map_err(io)?.path();
        let name = p.file_name().and_then(|n| n.to_str()).unwrap_or_default();
        if p.is_file() && (name.ends_with(".json") || name.ends_with(".json.gz")) {
            files.push(p);
        }
    }
    files.sort();
    Ok(files)
}

/// Loads every content file of a GOAT-Bench split directory (see [`goat_content_files`]).
///
/// # Errors
/// As [`goat_content_files`] and [`load_goat_content`]; the first failing file stops the load.
pub fn load_goat_dir(dir: &Path, cfg: &EpisodesConfig) -> Result<Vec<GoatLoad>, EpisodeError> {
    goat_content_files(dir)?
        .iter()
        .map(|p| load_goat_content(p, cfg))
        .collect()
}

/// Applies the reference rules to a parsed content document; `origin` names it in errors.
///
/// # Errors
/// [`EpisodeError::Invalid`] naming `origin` and the offending field.
pub fn normalise_goat(
    file: &GoatContentFile,
    origin: &str,
    cfg: &EpisodesConfig,
) -> Result<GoatLoad, EpisodeError> {
    let mut counts = LoadCounts {
        episodes_in_files: file.episodes.len(),
        ..LoadCounts::default()
    };
    let mut scenes = BTreeSet::new();
    let mut episodes = Vec::with_capacity(file.episodes.len());
    for (e, rec) in file.episodes.iter().enumerate() {
        let ep = normalise_episode(file, rec, e, origin, cfg, &mut counts)?;
        scenes.insert(ep.scene.clone());
        if ep.subtasks.is_empty() {
            counts.episodes_dropped += 1;
            tracing::debug!(file = origin, episode = %ep.id, "episode has no subtask left; dropped");
            continue;
        }
        episodes.push(ep);
    }
    Ok(GoatLoad {
        path: PathBuf::from(origin),
        scenes: scenes.into_iter().collect(),
        episodes,
        counts,
    })
}

fn invalid(origin: &str, field: String, message: String) -> EpisodeError {
    EpisodeError::Invalid {
        path: origin.to_owned(),
        field,
        message,
    }
}

fn point(
    p: [f32; 3],
    origin: &str,
    field: impl FnOnce() -> String,
) -> Result<Point3, EpisodeError> {
    if p.iter().all(|v| v.is_finite()) {
        Ok(Point3::new(p[0], p[1], p[2]))
    } else {
        Err(invalid(
            origin,
            field(),
            format!("position {p:?} is not finite"),
        ))
    }
}

fn normalise_episode(
    file: &GoatContentFile,
    rec: &GoatEpisodeRecord,
    e: usize,
    origin: &str,
    cfg: &EpisodesConfig,
    counts: &mut LoadCounts,
) -> Result<GoatEpisode, EpisodeError> {
    let at = |f: &str| format!("episodes[{e}].{f}");
    let scene = scene_name_from_path(&rec.scene_id).ok_or_else(|| {
        invalid(
            origin,
            at("scene_id"),
            format!("`{}` names no scene", rec.scene_id),
        )
    })?;
    let position = point(rec.start_position, origin, || at("start_position"))?;
    let rotation = rec
        .start_rotation
        .to_unit()
        .map_err(|err| invalid(origin, at("start_rotation"), err.to_string()))?;
    let mut subtasks = Vec::with_capacity(rec.tasks.len());
    for (t, task) in rec.tasks.iter().enumerate() {
        *counts.subtasks_in_files.entry(task.goal_type).or_default() += 1;
        let task_at = || at(&format!("tasks[{t}]"));
        let key = goal_key(&scene, &task.category);
        let subtask = match task.goal_type {
            GoalType::Object => {
                let goals = object_goals(file, &scene, &key, origin, &task_at())?;
                Subtask {
                    task_index: t,
                    goal_type: GoalType::Object,
                    category: task.category.clone(),
                    instance: None,
                    goals,
                    description: None,
                    image: None,
                }
            }
            GoalType::Description | GoalType::Image => {
                let Some(inst_id) = task.instance.as_deref() else {
                    return Err(invalid(
                        origin,
                        task_at(),
                        format!(
                            "{} goal `{}` names no instance",
                            task.goal_type, task.category
                        ),
                    ));
                };
                let (j, inst) = file
                    .goals
                    .get(&key)
                    .and_then(|list| {
                        list.iter()
                            .enumerate()
                            .find(|(_, g)| g.object_id == inst_id)
                    })
                    .ok_or_else(|| {
                        invalid(
                            origin,
                            task_at(),
                            format!("instance `{inst_id}` is not among the goals under `{key}`"),
                        )
                    })?;
                let goal = goal_instance(inst, &key, j, origin)?;
                let mut subtask = Subtask {
                    task_index: t,
                    goal_type: task.goal_type,
                    category: task.category.clone(),
                    instance: Some(inst_id.to_owned()),
                    goals: vec![goal],
                    description: None,
                    image: None,
                };
                if task.goal_type == GoalType::Description {
                    match inst.lang_desc.as_deref() {
                        None => {
                            counts.descriptions_missing += 1;
                            tracing::debug!(file = origin, task = %task_at(), "description task without lang_desc; dropped");
                            continue;
                        }
                        Some(d) if word_count(d) > cfg.description_max_words as usize => {
                            counts.descriptions_dropped += 1;
                            continue;
                        }
                        Some(d) => subtask.description = Some(d.to_owned()),
                    }
                } else {
                    let Some(idx) = task.image_index else {
                        return Err(invalid(
                            origin,
                            task_at(),
                            format!("image goal `{inst_id}` has no image index"),
                        ));
                    };
                    let images = inst.image_goals.as_deref().unwrap_or_default();
                    let index = usize::try_from(idx)
                        .ok()
                        .filter(|&i| i < images.len())
                        .ok_or_else(|| {
                            invalid(
                                origin,
                                format!("{}[3]", task_at()),
                                format!(
                                    "image index {idx} is out of range: instance `{inst_id}` has {} image goals",
                                    images.len()
                                ),
                            )
                        })?;
                    let field = format!("goals.{key}[{j}].image_goals[{index}]");
                    subtask.image = Some(image_goal(&images[index], index, origin, &field)?);
                }
                subtask
            }
        };
        *counts.subtasks_loaded.entry(subtask.goal_type).or_default() += 1;
        subtasks.push(subtask);
    }
    Ok(GoatEpisode {
        id: EpisodeId(format!("{scene}/{}", rec.episode_id)),
        scene: SceneId(scene),
        scene_path: rec.scene_id.clone(),
        start: AgentState {
            position,
            yaw_rad: yaw_of(&rotation),
        },
        subtasks,
    })
}

/// Every instance of `key` and of its child categories; `task_field` locates the task in errors.
fn object_goals(
    file: &GoatContentFile,
    scene: &str,
    key: &str,
    origin: &str,
    task_field: &str,
) -> Result<Vec<GoalInstance>, EpisodeError> {
    let list = file.goals.get(key).map(Vec::as_slice).unwrap_or_default();
    if list.is_empty() {
        return Err(invalid(
            origin,
            task_field.to_owned(),
            format!("object goal: no goal instances under `{key}`"),
        ));
    }
    let mut keys = vec![key.to_owned()];
    let mut seen: HashSet<String> = HashSet::from([key.to_owned()]);
    for child in list.iter().flat_map(|g| &g.children_object_categories) {
        let k = goal_key(scene, child);
        if seen.insert(k.clone()) {
            if file.goals.contains_key(&k) {
                keys.push(k);
            } else {
                tracing::debug!(file = origin, child = %k, "child category has no goals entry");
            }
        }
    }
    let mut out = Vec::new();
    for k in &keys {
        for (j, g) in file.goals.get(k).into_iter().flatten().enumerate() {
            out.push(goal_instance(g, k, j, origin)?);
        }
    }
    Ok(out)
}

fn goal_instance(
    g: &GoatGoalRecord,
    key: &str,
    j: usize,
    origin: &str,
) -> Result<GoalInstance, EpisodeError> {
    let at = |f: &str| format!("goals.{key}[{j}].{f}");
    let position = point(g.position, origin, || at("position"))?;
    let mut view_points = Vec::with_capacity(g.view_points.len());
    for (k, vp) in g.view_points.iter().enumerate() {
        let p = point(vp.agent_state.position, origin, || {
            at(&format!("view_points[{k}].agent_state.position"))
        })?;
        let q = vp.agent_state.rotation.to_unit().map_err(|err| {
            invalid(
                origin,
                at(&format!("view_points[{k}].agent_state.rotation")),
                err.to_string(),
            )
        })?;
        view_points.push(ViewPoint {
            agent: AgentState {
                position: p,
                yaw_rad: yaw_of(&q),
            },
            iou: vp.iou,
        });
    }
    Ok(GoalInstance {
        object_id: g.object_id.clone(),
        category: g.object_category.clone(),
        position,
        view_points,
        description: g.lang_desc.clone(),
    })
}

fn image_goal(
    g: &GoatImageGoal,
    index: usize,
    origin: &str,
    field: &str,
) -> Result<ImageGoal, EpisodeError> {
    let position = point(g.position, origin, || format!("{field}.position"))?;
    let rotation = g
        .rotation
        .to_unit()
        .map_err(|err| invalid(origin, format!("{field}.rotation"), err.to_string()))?;
    let [width, height] = g.image_dimensions;
    if width == 0 || height == 0 {
        return Err(invalid(
            origin,
            format!("{field}.image_dimensions"),
            format!("image size {width}x{height} is empty"),
        ));
    }
    if !(g.hfov > 0.0 && g.hfov < 180.0) {
        return Err(invalid(
            origin,
            format!("{field}.hfov"),
            format!("hfov {} is outside (0, 180) degrees", g.hfov),
        ));
    }
    Ok(ImageGoal {
        index,
        position,
        rotation,
        hfov_deg: g.hfov,
        width,
        height,
        frame_coverage: g.frame_coverage,
        object_coverage: g.object_coverage,
    })
}

/// Loads an A-EQA question list (`.json` or `.json.gz`).
///
/// # Errors
/// [`EpisodeError::Io`], [`EpisodeError::Parse`] (with the JSON path, e.g. `[12].rotation`) or
/// [`EpisodeError::Invalid`] (a scene that cannot be named, a bad quaternion, a repeated
/// question id).
pub fn load_aeqa(path: &Path) -> Result<Vec<EqaQuestion>, EpisodeError> {
    let bytes = read_maybe_gz(path)?;
    let origin = path.display().to_string();
    let records: Vec<AeqaQuestionRecord> = parse_json(&bytes, &origin)?;
    normalise_aeqa(&records, &origin)
}

/// Normalises parsed A-EQA records; `origin` names them in errors.
///
/// # Errors
/// As [`load_aeqa`].
pub fn normalise_aeqa(
    records: &[AeqaQuestionRecord],
    origin: &str,
) -> Result<Vec<EqaQuestion>, EpisodeError> {
    let mut ids = HashSet::new();
    let mut out = Vec::with_capacity(records.len());
    for (i, r) in records.iter().enumerate() {
        let at = |f: &str| format!("[{i}].{f}");
        if !ids.insert(r.question_id.as_str()) {
            return Err(invalid(
                origin,
                at("question_id"),
                format!("question id `{}` is repeated", r.question_id),
            ));
        }
        let scene = scene_name_from_history(&r.episode_history).ok_or_else(|| {
            invalid(
                origin,
                at("episode_history"),
                format!("`{}` names no scene", r.episode_history),
            )
        })?;
        let position = point(r.position, origin, || at("position"))?;
        let rotation = r
            .rotation
            .to_unit()
            .map_err(|err| invalid(origin, at("rotation"), err.to_string()))?;
        out.push(EqaQuestion {
            id: EpisodeId(r.question_id.clone()),
            scene: SceneId(scene),
            scene_folder: r.episode_history.clone(),
            question: r.question.clone(),
            answer: r.answer.clone(),
            extra_answers: r.extra_answers.clone().unwrap_or_default(),
            category: r.category.clone(),
            object_id: r.object_id.as_ref().map(ToString::to_string),
            start: AgentState {
                position,
                yaw_rad: yaw_of(&rotation),
            },
        });
    }
    Ok(out)
}

#[cfg(test)]
mod tests;
