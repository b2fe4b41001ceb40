//! What a run executes: episodes with their subtasks, built from generated houses or from
//! dataset files, each carrying the world it runs in.
//!
//! An [`EpisodeSpec`] is self-contained: the episode driver needs nothing else to run it. GOAT
//! episodes have one to ten subtasks that share the episode's memory; an A-EQA question is an
//! episode with one subtask.

use scope_core::config::ScopeConfig;
use scope_core::frame::AgentState;
use scope_core::world::World;
use scope_core::{InstanceId, Point3};
use scope_sim::episodes::goat::GoalType;
use scope_sim::episodes::goat_gen::instance_of_object_id;
use scope_sim::episodes::load::{normalise_aeqa, normalise_goat};
use scope_sim::episodes::write::{GeneratedHouse, generate_house};
use scope_sim::episodes::{EqaQuestion, GoatEpisode, ImageGoal, Subtask};
use scope_sim::sim_world::SimWorld;
use serde::{Deserialize, Serialize};
use std::sync::Arc;

/// Errors building a run's episodes.
#[derive(Debug, thiserror::Error)]
pub enum SpecError {
    /// A house or its episodes could not be generated or loaded.
    #[error(transparent)]
    Episodes(#[from] scope_sim::episodes::EpisodeError),
    /// The world of a house could not be built.
    #[error("scene {scene}: cannot build the world: {message}")]
    World {
        /// The scene.
        scene: String,
        /// Why.
        message: String,
    },
    /// The generator gave fewer episodes than asked for.
    #[error("asked for {wanted} episodes but the generated houses hold only {got}")]
    TooFew {
        /// Episodes asked for.
        wanted: usize,
        /// Episodes available.
        got: usize,
    },
}

/// The benchmark an episode belongs to.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Benchmark {
    /// GOAT-Bench-style multi-goal navigation.
    Goat,
    /// A-EQA-style embodied question answering.
    Aeqa,
}

/// The goal type of a subtask, as metrics group them.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum GoalKindTag {
    /// GOAT object goal.
    Object,
    /// GOAT description goal.
    Description,
    /// GOAT image goal.
    Image,
    /// A-EQA question.
    Question,
}

impl Benchmark {
    /// The name (`goat`, `aeqa`), as in run ids and the `benchmark` columns.
    pub fn as_str(self) -> &'static str {
        match self {
            Benchmark::Goat => "goat",
            Benchmark::Aeqa => "aeqa",
        }
    }
}

impl GoalKindTag {
    /// The name (`object`, `description`, `image`, `question`).
    pub fn as_str(self) -> &'static str {
        match self {
            GoalKindTag::Object => "object",
            GoalKindTag::Description => "description",
            GoalKindTag::Image => "image",
            GoalKindTag::Question => "question",
        }
    }
}

/// What a subtask asks for.
#[derive(Clone, Debug)]
pub enum SubtaskGoal {
    /// A GOAT goal.
    Goat {
        /// Goal category as the task names it.
        category: String,
        /// The description (description goals).
        description: Option<String>,
        /// The goal picture's camera (image goals; rendered when the subtask starts).
        image: Option<ImageGoal>,
        /// The target instance (description and image goals).
        instance: Option<InstanceId>,
        /// Instances that count as reached (grounding for the surrogate; success is measured
        /// against `view_points`).
        goal_instances: Vec<InstanceId>,
    },
    /// An A-EQA question.
    Question {
        /// The question.
        question: String,
        /// The reference answer.
        answer: String,
        /// Further accepted answers.
        extra_answers: Vec<String>,
        /// The question's category.
        category: String,
        /// Instances whose sight answers it (grounding for the surrogate).
        answer_instances: Vec<InstanceId>,
    },
}

/// One subtask.
#[derive(Clone, Debug)]
pub struct SubtaskSpec {
    /// Index within the episode, from 0.
    pub index: usize,
    /// The goal type.
    pub kind: GoalKindTag,
    /// The goal.
    pub goal: SubtaskGoal,
    /// Floor points from which the goal counts as reached (metres, habitat frame); for A-EQA
    /// questions, the points the evidence is seen from, which give LLM-SPL its d_gt (no
    /// success is judged against them).
    pub view_points: Vec<Point3>,
    /// Step budget.
    pub budget: u32,
}

/// One episode of a run.
#[derive(Clone, Debug)]
pub struct EpisodeSpec {
    /// Position in the run's queue, from 0 (keys image ids and fault injection).
    pub index: u32,
    /// Episode id (`gen-3/ep-0`, a question id).
    pub id: String,
    /// Scene name.
    pub scene: String,
    /// The benchmark.
    pub benchmark: Benchmark,
    /// The world.
    pub world: Arc<SimWorld>,
    /// Where the agent starts.
    pub start: AgentState,
    /// The subtasks, in order.
    pub subtasks: Vec<SubtaskSpec>,
}

/// GOAT step budget of a house: max(`step_budget_min`, `factor`·√area).
pub fn goat_budget(cfg: &ScopeConfig, area_m2: f32) -> u32 {
    let r = &cfg.runtime;
    (r.step_budget_area_factor * area_m2.max(0.0).sqrt())
        .ceil()
        .max(r.step_budget_min as f32) as u32
}

fn goat_subtask(index: usize, s: &Subtask, budget: u32) -> SubtaskSpec {
    let kind = match s.goal_type {
        GoalType::Object => GoalKindTag::Object,
        GoalType::Description => GoalKindTag::Description,
        GoalType::Image => GoalKindTag::Image,
    };
    let goal_instances = s
        .goals
        .iter()
        .filter_map(|g| instance_of_object_id(&g.object_id))
        .collect();
    SubtaskSpec {
        index,
        kind,
        goal: SubtaskGoal::Goat {
            category: s.category.clone(),
            description: s.description.clone(),
            image: s.image.clone(),
            instance: s.instance.as_deref().and_then(instance_of_object_id),
            goal_instances,
        },
        view_points: s
            .goals
            .iter()
            .flat_map(|g| g.view_points.iter().map(|v| v.agent.position))
            .collect(),
        budget,
    }
}

/// The GOAT episodes of one house, in file order.
pub fn goat_episodes(
    episodes: &[GoatEpisode],
    world: &Arc<SimWorld>,
    cfg: &ScopeConfig,
) -> Vec<(String, AgentState, Vec<SubtaskSpec>)> {
    let budget = goat_budget(cfg, world.navigable_area_m2());
    episodes
        .iter()
        .map(|e| {
            let subtasks = e
                .subtasks
                .iter()
                .enumerate()
                .map(|(i, s)| goat_subtask(i, s, budget))
                .collect();
            (e.id.0.clone(), e.start, subtasks)
        })
        .collect()
}

/// Floor points the evidence of a question is seen from: for each answer instance the world
/// knows, the navigable points nearest to below its centre and just off each side of its box
/// (metres, habitat frame, at the floor height `floor_y`). LLM-SPL's d_gt is the geodesic from
/// the start to the nearest of them; empty when the world knows none (real A-EQA questions
/// name no evidence object in our worlds).
fn evidence_points(world: &dyn World, instances: &[InstanceId], floor_y: f32) -> Vec<Point3> {
    let mut out: Vec<Point3> = Vec::new();
    for id in instances {
        let Ok(o) = world.object(*id) else {
            continue;
        };
        let (hx, hz) = (o.extent_m[0] / 2.0 + 0.25, o.extent_m[2] / 2.0 + 0.25);
        let c = o.center;
        for (dx, dz) in [(0.0, 0.0), (hx, 0.0), (-hx, 0.0), (0.0, hz), (0.0, -hz)] {
            if let Ok(p) = world.snap_point(&Point3::new(c.x + dx, floor_y, c.z + dz))
                && !out.iter().any(|q| (q - p).norm() < 1e-3)
            {
                out.push(p);
            }
        }
    }
    out
}

fn question_subtask(q: &EqaQuestion, world: &dyn World, cfg: &ScopeConfig) -> SubtaskSpec {
    let answer_instances: Vec<InstanceId> = q
        .object_id
        .as_deref()
        .and_then(instance_of_object_id)
        .into_iter()
        .collect();
    SubtaskSpec {
        index: 0,
        kind: GoalKindTag::Question,
        view_points: evidence_points(world, &answer_instances, q.start.position.y),
        goal: SubtaskGoal::Question {
            question: q.question.clone(),
            answer: q.answer.clone(),
            extra_answers: q.extra_answers.clone(),
            category: q.category.clone(),
            answer_instances,
        },
        budget: cfg.runtime.aeqa_step_budget,
    }
}

fn world_of(house: &GeneratedHouse, cfg: &ScopeConfig) -> Result<Arc<SimWorld>, SpecError> {
    SimWorld::new(house.scene.clone(), cfg)
        .map(Arc::new)
        .map_err(|e| SpecError::World {
            scene: house.scene.scene_id.0.clone(),
            message: e.to_string(),
        })
}

/// One episode before it gets its queue index: id, scene, start, subtasks, world.
type Candidate = (String, String, AgentState, Vec<SubtaskSpec>, Arc<SimWorld>);

/// Generates houses `seed, seed+1, ...` until `n` episodes of `benchmark` exist and returns
/// the first `n` (GOAT: one episode per house first, so a small run spans several houses;
/// A-EQA: one question per house first). Houses are generated in parallel.
///
/// # Errors
/// [`SpecError`] when a house cannot be generated, or [`SpecError::TooFew`].
pub fn generated(
    benchmark: Benchmark,
    n: usize,
    seed: u64,
    cfg: &ScopeConfig,
) -> Result<Vec<EpisodeSpec>, SpecError> {
    use rayon::prelude::*;
    let houses_needed = n.max(1);
    let seeds: Vec<u64> = (0..houses_needed as u64).map(|i| seed + i).collect();
    let houses: Vec<GeneratedHouse> = seeds
        .par_iter()
        .map(|&s| generate_house(s, cfg))
        .collect::<Result<_, _>>()?;
    // Per house: its candidate episodes, then interleave (round robin over houses).
    let mut per_house: Vec<Vec<Candidate>> = Vec::new();
    for h in &houses {
        let world = world_of(h, cfg)?;
        let scene = h.scene.scene_id.0.clone();
        let list = match benchmark {
            Benchmark::Goat => {
                let origin = format!("generated house {scene}");
                let load = normalise_goat(&h.goat, &origin, &cfg.episodes)?;
                goat_episodes(&load.episodes, &world, cfg)
                    .into_iter()
                    .map(|(id, start, subs)| (id, scene.clone(), start, subs, world.clone()))
                    .collect()
            }
            Benchmark::Aeqa => {
                let origin = format!("generated questions of {scene}");
                normalise_aeqa(&h.aeqa, &origin)?
                    .iter()
                    .map(|q| {
                        (
                            q.id.0.clone(),
                            scene.clone(),
                            q.start,
                            vec![question_subtask(q, world.as_ref(), cfg)],
                            world.clone(),
                        )
                    })
                    .collect()
            }
        };
        per_house.push(list);
    }
    let mut out = Vec::with_capacity(n);
    let mut round = 0;
    while out.len() < n {
        let mut any = false;
        for list in &per_house {
            if let Some((id, scene, start, subtasks, world)) = list.get(round) {
                any = true;
                if out.len() < n {
                    out.push(EpisodeSpec {
                        index: out.len() as u32,
                        id: id.clone(),
                        scene: scene.clone(),
                        benchmark,
                        world: world.clone(),
                        start: *start,
                        subtasks: subtasks.clone(),
                    });
                }
            }
        }
        if !any {
            break;
        }
        round += 1;
    }
    if out.len() < n {
        return Err(SpecError::TooFew {
            wanted: n,
            got: out.len(),
        });
    }
    Ok(out)
}

/// Errors of [`from_dataset`] beyond loading: a scene the dataset does not carry.
#[derive(Debug, thiserror::Error)]
#[error(
    "episode {episode} is in scene `{scene}`, but {path} does not exist: this runtime runs the \
     embedded simulator's scenes (a dataset written by `scope episodes generate` carries them \
     under scenes/); real HM3D scenes need the Habitat bridge, which is not part of this build"
)]
pub struct MissingScene {
    /// The episode.
    pub episode: String,
    /// The scene name.
    pub scene: String,
    /// Where its scene file was looked for.
    pub path: String,
}

/// The episodes of a dataset directory (the layout `scope episodes generate` writes, or real
/// GOAT-Bench / A-EQA files), in file order, each with the world of its scene from
/// `<root>/scenes/<scene>.json`.
///
/// # Errors
/// [`SpecError::Episodes`] for unreadable or invalid files, and [`SpecError::World`] wrapping a
/// [`MissingScene`] when a scene file is not there.
pub fn from_dataset(
    root: &std::path::Path,
    benchmark: Benchmark,
    cfg: &ScopeConfig,
) -> Result<Vec<EpisodeSpec>, SpecError> {
    use scope_sim::scene::SceneSpec;
    use std::collections::BTreeMap;
    let files = scope_sim::episodes::stats::discover(root)?;
    let mut worlds: BTreeMap<String, Arc<SimWorld>> = BTreeMap::new();
    let mut world_for = |scene: &str, episode: &str| -> Result<Arc<SimWorld>, SpecError> {
        if let Some(w) = worlds.get(scene) {
            return Ok(w.clone());
        }
        let dir = if root.is_file() {
            root.parent().unwrap_or(root)
        } else {
            root
        };
        let path =
            scope_sim::episodes::write::scene_file(dir, &scope_core::SceneId(scene.to_owned()));
        if !path.exists() {
            return Err(SpecError::World {
                scene: scene.to_owned(),
                message: MissingScene {
                    episode: episode.to_owned(),
                    scene: scene.to_owned(),
                    path: path.display().to_string(),
                }
                .to_string(),
            });
        }
        let spec = SceneSpec::read(&path).map_err(|e| SpecError::World {
            scene: scene.to_owned(),
            message: e.to_string(),
        })?;
        let w = Arc::new(SimWorld::new(spec, cfg).map_err(|e| SpecError::World {
            scene: scene.to_owned(),
            message: e.to_string(),
        })?);
        worlds.insert(scene.to_owned(), w.clone());
        Ok(w)
    };
    let mut out = Vec::new();
    match benchmark {
        Benchmark::Goat => {
            for f in &files.goat {
                let load = scope_sim::episodes::load::load_goat_content(f, &cfg.episodes)?;
                for e in &load.episodes {
                    let world = world_for(&e.scene.0, &e.id.0)?;
                    let budget = goat_budget(cfg, world.navigable_area_m2());
                    out.push(EpisodeSpec {
                        index: out.len() as u32,
                        id: e.id.0.clone(),
                        scene: e.scene.0.clone(),
                        benchmark,
                        start: e.start,
                        subtasks: e
                            .subtasks
                            .iter()
                            .enumerate()
                            .map(|(i, s)| goat_subtask(i, s, budget))
                            .collect(),
                        world,
                    });
                }
            }
        }
        Benchmark::Aeqa => {
            for f in &files.aeqa {
                for q in scope_sim::episodes::load::load_aeqa(f)? {
                    let world = world_for(&q.scene.0, &q.id.0)?;
                    out.push(EpisodeSpec {
                        index: out.len() as u32,
                        id: q.id.0.clone(),
                        scene: q.scene.0.clone(),
                        benchmark,
                        start: q.start,
                        subtasks: vec![question_subtask(&q, world.as_ref(), cfg)],
                        world,
                    });
                }
            }
        }
    }
    Ok(out)
}
