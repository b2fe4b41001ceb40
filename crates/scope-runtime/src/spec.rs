//! What a run executes: episodes with their subtasks, built from generated houses or from
//! dataset files, each carrying where its world comes from.
//!
//! An [`EpisodeSpec`] is self-contained: the episode driver needs nothing else to run it. GOAT
//! episodes have one to ten subtasks that share the episode's memory; an A-EQA question is an
//! episode with one subtask. The world is a [`WorldSource`]: built ahead and shared for the
//! embedded simulator, leased per episode from a pool for a habitat-sim bridge. What depends on
//! the world — the GOAT step budget (from its navigable area) and the evidence points of a
//! generated question — is worked out when the episode has its world ([`StepBudget`],
//! [`evidence_points`]), so both kinds of world take the same path.

use scope_core::config::ScopeConfig;
use scope_core::frame::AgentState;
use scope_core::world::{BuiltWorld, World, WorldSource};
use scope_core::{InstanceId, Point3, SceneId};
use scope_sim::episodes::goat::GoalType;
use scope_sim::episodes::goat_gen::instance_of_object_id;
use scope_sim::episodes::load::{normalise_aeqa, normalise_goat};
use scope_sim::episodes::write::{GeneratedHouse, generate_house_with_world};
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
    /// A generated house has no episode of the rank asked for ([`generated_one`]).
    #[error("generated house gen-{house_seed} holds {episodes} episodes, none of rank {rank}")]
    NotInHouse {
        /// The house's seed.
        house_seed: u64,
        /// The rank asked for.
        rank: u32,
        /// The house's episodes.
        episodes: usize,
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

impl SubtaskGoal {
    /// The goal as the live views show it: the category of a GOAT goal, the question.
    pub fn shown(&self) -> &str {
        match self {
            SubtaskGoal::Goat { category, .. } => category,
            SubtaskGoal::Question { question, .. } => question,
        }
    }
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
    /// success is judged against them; filled in when the episode has its world).
    pub view_points: Vec<Point3>,
    /// Step budget.
    pub budget: StepBudget,
}

/// A subtask's step budget.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum StepBudget {
    /// A fixed number of steps (A-EQA: `runtime.aeqa_step_budget`).
    Steps(u32),
    /// GOAT: from the navigable area of the episode's world ([`goat_budget`]).
    GoatArea,
}

impl StepBudget {
    /// The number of steps, for a world of `area_m2` square metres of navigable floor.
    pub fn steps(self, cfg: &ScopeConfig, area_m2: f32) -> u32 {
        match self {
            StepBudget::Steps(n) => n,
            StepBudget::GoatArea => goat_budget(cfg, area_m2),
        }
    }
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
    /// Where the episode's world comes from.
    pub world: Arc<dyn WorldSource>,
    /// Where the agent starts.
    pub start: AgentState,
    /// The subtasks, in order.
    pub subtasks: Vec<SubtaskSpec>,
    /// Where a generated episode comes from (`None` for a dataset's).
    pub generated: Option<GeneratedOrigin>,
}

/// Where a generated episode comes from: its house and its rank among that house's episodes.
/// With these alone a cluster worker rebuilds the episode ([`generated_one`]) without
/// generating the run's other houses.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct GeneratedOrigin {
    /// The house's seed (its scene is `gen-<seed>`).
    pub house_seed: u64,
    /// The episode's rank among the house's episodes, from 0.
    pub rank: u32,
}

/// GOAT step budget of a house: max(`step_budget_min`, `factor`·√area).
pub fn goat_budget(cfg: &ScopeConfig, area_m2: f32) -> u32 {
    let r = &cfg.runtime;
    (r.step_budget_area_factor * area_m2.max(0.0).sqrt())
        .ceil()
        .max(r.step_budget_min as f32) as u32
}

fn goat_subtask(index: usize, s: &Subtask) -> SubtaskSpec {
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
        budget: StepBudget::GoatArea,
    }
}

/// The GOAT episodes of one house, in file order.
pub fn goat_episodes(episodes: &[GoatEpisode]) -> Vec<(String, AgentState, Vec<SubtaskSpec>)> {
    episodes
        .iter()
        .map(|e| {
            let subtasks = e
                .subtasks
                .iter()
                .enumerate()
                .map(|(i, s)| goat_subtask(i, s))
                .collect();
            (e.id.0.clone(), e.start, subtasks)
        })
        .collect()
}

/// Floor points the evidence of a question is seen from: for each answer instance the world
/// knows, the navigable points nearest to below its centre and just off each side of its box
/// (metres, habitat frame, at the floor height `floor_y`). LLM-SPL's d_gt is the geodesic from
/// the start to the nearest of them; empty when the world knows none (real A-EQA questions
/// name no evidence object).
pub fn evidence_points(world: &dyn World, instances: &[InstanceId], floor_y: f32) -> Vec<Point3> {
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

fn question_subtask(q: &EqaQuestion, cfg: &ScopeConfig) -> SubtaskSpec {
    let answer_instances: Vec<InstanceId> = q
        .object_id
        .as_deref()
        .and_then(instance_of_object_id)
        .into_iter()
        .collect();
    SubtaskSpec {
        index: 0,
        kind: GoalKindTag::Question,
        view_points: Vec::new(),
        goal: SubtaskGoal::Question {
            question: q.question.clone(),
            answer: q.answer.clone(),
            extra_answers: q.extra_answers.clone(),
            category: q.category.clone(),
            answer_instances,
        },
        budget: StepBudget::Steps(cfg.runtime.aeqa_step_budget),
    }
}

impl EpisodeSpec {
    /// Fills in what needs the episode's world: the evidence points of questions that name
    /// answer instances (LLM-SPL's d_gt). Each query is a world call (a bridge request for a
    /// habitat world): run it off the async threads.
    pub fn bind_world(&mut self, world: &dyn World) {
        let floor_y = self.start.position.y;
        for sub in &mut self.subtasks {
            if let SubtaskGoal::Question {
                answer_instances, ..
            } = &sub.goal
                && sub.view_points.is_empty()
                && !answer_instances.is_empty()
            {
                sub.view_points = evidence_points(world, answer_instances, floor_y);
            }
        }
    }
}

/// The world a generated house was generated with, as an episode's world source.
fn world_of(world: SimWorld) -> Arc<dyn WorldSource> {
    Arc::new(BuiltWorld::new(Arc::new(world)))
}

/// One episode before it gets its queue index: id, scene, start, subtasks, world.
type Candidate = (
    String,
    String,
    AgentState,
    Vec<SubtaskSpec>,
    Arc<dyn WorldSource>,
);

/// The candidate episodes of one generated house, in the house's order.
fn house_candidates(
    h: &GeneratedHouse,
    world: Arc<dyn WorldSource>,
    benchmark: Benchmark,
    cfg: &ScopeConfig,
) -> Result<Vec<Candidate>, SpecError> {
    let scene = h.scene.scene_id.0.clone();
    Ok(match benchmark {
        Benchmark::Goat => {
            let origin = format!("generated house {scene}");
            let load = normalise_goat(&h.goat, &origin, &cfg.episodes)?;
            goat_episodes(&load.episodes)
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
                        vec![question_subtask(q, cfg)],
                        world.clone(),
                    )
                })
                .collect()
        }
    })
}

/// Generates houses `seed, seed+1, ...` until `n` episodes of `benchmark` exist and returns
/// the first `n` (GOAT: one episode per house first, so a small run spans several houses;
/// A-EQA: one question per house first). Houses are generated in parallel. Each episode names
/// its house and rank ([`EpisodeSpec::generated`]).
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
    let houses: Vec<(GeneratedHouse, SimWorld)> = seeds
        .par_iter()
        .map(|&s| generate_house_with_world(s, cfg))
        .collect::<Result<_, _>>()?;
    // Per house: its candidate episodes, then interleave (round robin over houses).
    let per_house: Vec<Vec<Candidate>> = houses
        .into_iter()
        .map(|(h, world)| house_candidates(&h, world_of(world), benchmark, cfg))
        .collect::<Result<_, _>>()?;
    let mut out = Vec::with_capacity(n);
    let mut round = 0;
    while out.len() < n {
        let mut any = false;
        for (list, &house_seed) in per_house.iter().zip(&seeds) {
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
                        generated: Some(GeneratedOrigin {
                            house_seed,
                            rank: round as u32,
                        }),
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

/// One episode of a generated run, rebuilt from where it comes from: house `origin.house_seed`
/// alone is generated, and its episode of rank `origin.rank` gets queue position `index`. The
/// same episode as [`generated`]'s of that origin.
///
/// # Errors
/// [`SpecError`] when the house cannot be generated, [`SpecError::NotInHouse`] when it has no
/// episode of that rank.
pub fn generated_one(
    benchmark: Benchmark,
    origin: GeneratedOrigin,
    index: u32,
    cfg: &ScopeConfig,
) -> Result<EpisodeSpec, SpecError> {
    let (house, world) = generate_house_with_world(origin.house_seed, cfg)?;
    let list = house_candidates(&house, world_of(world), benchmark, cfg)?;
    let episodes = list.len();
    let (id, scene, start, subtasks, world) =
        list.into_iter()
            .nth(origin.rank as usize)
            .ok_or(SpecError::NotInHouse {
                house_seed: origin.house_seed,
                rank: origin.rank,
                episodes,
            })?;
    Ok(EpisodeSpec {
        index,
        id,
        scene,
        benchmark,
        world,
        start,
        subtasks,
        generated: Some(origin),
    })
}

/// How a dataset file names the scene of an episode.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SceneLocator<'a> {
    /// GOAT-Bench: the mesh path of `scene_id` (`hm3d/val//00800-ID/ID.basis.glb`).
    MeshPath(&'a str),
    /// A-EQA: the scan folder of `episode_history` (`00826-ID`).
    Folder(&'a str),
}

/// The scene of one dataset episode, as [`SceneWorlds::source`] is asked for it.
#[derive(Clone, Copy, Debug)]
pub struct SceneRef<'a> {
    /// The scene name (`TEEsavR23oF`, `gen-7`).
    pub scene: &'a str,
    /// How the file names it.
    pub locator: SceneLocator<'a>,
    /// The first episode that needs it (for error messages).
    pub episode: &'a str,
}

/// Turns the scenes a dataset names into world sources: [`EmbeddedScenes`] for the embedded
/// simulator, a habitat-sim bridge pool for real HM3D scenes (the binary's `--world habitat`).
/// Called once per scene, in file order.
pub trait SceneWorlds {
    /// The world source of `scene`.
    ///
    /// # Errors
    /// [`SpecError::World`] naming the scene and why it has no world.
    fn source(&mut self, scene: &SceneRef<'_>) -> Result<Arc<dyn WorldSource>, SpecError>;
}

/// Errors of [`EmbeddedScenes`]: a scene the dataset does not carry.
#[derive(Debug, thiserror::Error)]
#[error(
    "episode {episode} is in scene `{scene}`, but {path} does not exist: the embedded simulator \
     runs the scenes a dataset written by `scope episodes generate` carries under scenes/; real \
     HM3D scenes run through the habitat-sim bridge (`scope eval --world habitat --scenes \
     HM3D_ROOT`)"
)]
pub struct MissingScene {
    /// The episode.
    pub episode: String,
    /// The scene name.
    pub scene: String,
    /// Where its scene file was looked for.
    pub path: String,
}

/// The embedded simulator's worlds of a dataset: each scene from `<dir>/scenes/<scene>.json`
/// (the layout `scope episodes generate` writes), built once and shared by its episodes.
#[derive(Debug)]
pub struct EmbeddedScenes<'a> {
    dir: std::path::PathBuf,
    cfg: &'a ScopeConfig,
}

impl<'a> EmbeddedScenes<'a> {
    /// The scenes of the dataset at `root` (a directory, or a file whose directory holds
    /// `scenes/`).
    pub fn new(root: &std::path::Path, cfg: &'a ScopeConfig) -> Self {
        let dir = if root.is_file() {
            root.parent().unwrap_or(root)
        } else {
            root
        };
        Self {
            dir: dir.to_path_buf(),
            cfg,
        }
    }
}

impl SceneWorlds for EmbeddedScenes<'_> {
    fn source(&mut self, s: &SceneRef<'_>) -> Result<Arc<dyn WorldSource>, SpecError> {
        use scope_sim::scene::SceneSpec;
        let world_err = |message: String| SpecError::World {
            scene: s.scene.to_owned(),
            message,
        };
        let path = scope_sim::episodes::write::scene_file(
            &self.dir,
            &scope_core::SceneId(s.scene.to_owned()),
        );
        if !path.exists() {
            return Err(world_err(
                MissingScene {
                    episode: s.episode.to_owned(),
                    scene: s.scene.to_owned(),
                    path: path.display().to_string(),
                }
                .to_string(),
            ));
        }
        let spec = SceneSpec::read(&path).map_err(|e| world_err(e.to_string()))?;
        let world = SimWorld::new(spec, self.cfg).map_err(|e| world_err(e.to_string()))?;
        Ok(Arc::new(BuiltWorld::new(Arc::new(world))))
    }
}

/// The episodes of a dataset directory (the layout `scope episodes generate` writes, or real
/// GOAT-Bench / A-EQA files), in file order, each with the world source `worlds` gives its
/// scene (asked once per scene).
///
/// # Errors
/// [`SpecError::Episodes`] for unreadable or invalid files, and whatever `worlds` returns for
/// a scene it cannot serve.
pub fn from_dataset(
    root: &std::path::Path,
    benchmark: Benchmark,
    cfg: &ScopeConfig,
    worlds: &mut dyn SceneWorlds,
) -> Result<Vec<EpisodeSpec>, SpecError> {
    use std::collections::BTreeMap;
    let files = scope_sim::episodes::stats::discover(root)?;
    let mut sources: BTreeMap<String, Arc<dyn WorldSource>> = BTreeMap::new();
    let mut source_of = |s: SceneRef<'_>| -> Result<Arc<dyn WorldSource>, SpecError> {
        if let Some(w) = sources.get(s.scene) {
            return Ok(w.clone());
        }
        let w = worlds.source(&s)?;
        sources.insert(s.scene.to_owned(), w.clone());
        Ok(w)
    };
    let mut out = Vec::new();
    match benchmark {
        Benchmark::Goat => {
            for f in &files.goat {
                let load = scope_sim::episodes::load::load_goat_content(f, &cfg.episodes)?;
                for e in &load.episodes {
                    let world = source_of(SceneRef {
                        scene: &e.scene.0,
                        locator: SceneLocator::MeshPath(&e.scene_path),
                        episode: &e.id.0,
                    })?;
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
                            .map(|(i, s)| goat_subtask(i, s))
                            .collect(),
                        world,
                        generated: None,
                    });
                }
            }
        }
        Benchmark::Aeqa => {
            for f in &files.aeqa {
                for q in scope_sim::episodes::load::load_aeqa(f)? {
                    let world = source_of(SceneRef {
                        scene: &q.scene.0,
                        locator: SceneLocator::Folder(&q.scene_folder),
                        episode: &q.id.0,
                    })?;
                    out.push(EpisodeSpec {
                        index: out.len() as u32,
                        id: q.id.0.clone(),
                        scene: q.scene.0.clone(),
                        benchmark,
                        start: q.start,
                        subtasks: vec![question_subtask(&q, cfg)],
                        world,
                        generated: None,
                    });
                }
            }
        }
    }
    Ok(out)
}

/// The scenes of a dataset whose episodes run elsewhere (a cluster coordinator plans a run
/// without loading any world: its workers load them): every scene gets a [`RemoteWorld`].
#[derive(Clone, Copy, Debug, Default)]
pub struct RemoteScenes;

impl SceneWorlds for RemoteScenes {
    fn source(&mut self, scene: &SceneRef<'_>) -> Result<Arc<dyn WorldSource>, SpecError> {
        Ok(Arc::new(RemoteWorld(SceneId(scene.scene.to_owned()))))
    }
}

/// The world of an episode that runs on another machine: it cannot be acquired here.
#[derive(Clone, Debug)]
pub struct RemoteWorld(SceneId);

impl WorldSource for RemoteWorld {
    fn scene_id(&self) -> &SceneId {
        &self.0
    }

    fn acquire(&self) -> Result<Arc<dyn World>, scope_core::world::WorldError> {
        Err(scope_core::world::WorldError::Bridge {
            message: format!(
                "scene {} runs on a cluster worker; this process only plans its episodes",
                self.0.0
            ),
        })
    }

    fn release(&self, _world: Arc<dyn World>, _healthy: bool) {}
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every episode of a generated run, rebuilt alone from its origin, is that episode.
    #[test]
    fn one_generated_episode_rebuilt_from_its_origin_is_the_runs() {
        let cfg = ScopeConfig::default();
        for (benchmark, n) in [(Benchmark::Goat, 3), (Benchmark::Aeqa, 2)] {
            let all = generated(benchmark, n, 4, &cfg).unwrap();
            assert_eq!(all.len(), n);
            for spec in &all {
                let origin = spec
                    .generated
                    .expect("a generated episode names its origin");
                assert_eq!(spec.scene, format!("gen-{}", origin.house_seed));
                let one = generated_one(benchmark, origin, spec.index, &cfg).unwrap();
                assert_eq!(one.index, spec.index);
                assert_eq!(one.id, spec.id);
                assert_eq!(one.scene, spec.scene);
                assert_eq!(one.start, spec.start);
                assert_eq!(
                    format!("{:?}", one.subtasks),
                    format!("{:?}", spec.subtasks)
                );
                assert_eq!(one.generated, spec.generated);
            }
        }
        let e = generated_one(
            Benchmark::Goat,
            GeneratedOrigin {
                house_seed: 4,
                rank: 10_000,
            },
            0,
            &cfg,
        )
        .unwrap_err();
        assert!(
            e.to_string().contains("gen-4") && e.to_string().contains("rank 10000"),
            "{e}"
        );
    }
}
