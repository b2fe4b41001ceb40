//! Writing a generated dataset in the layout of the real distribution.
//!
//! ```text
//! <out>/goatbench/val_unseen/content/gen-<seed>.json.gz   GOAT-Bench content, gzip, one per house
//! <out>/aeqa/aeqa_questions.json                          the A-EQA list of every house
//! <out>/scenes/gen-<seed>.json                            the houses (SceneSpec JSON)
//! ```
//!
//! The episodes' `scene_id` (`gen/gen-<seed>/gen-<seed>.basis.glb`) and the questions'
//! `episode_history` (`gen-<seed>`) name the scene; [`scene_file`] maps that name back to its
//! scene file, so the loaders of [`super::load`] and a world can be built from the directory
//! alone. Houses are generated in parallel (rayon); the output is deterministic per seed list.

use super::EpisodeError;
use super::aeqa::AeqaQuestionRecord;
use super::aeqa_gen::generate_aeqa;
use super::goat::{GoalType, GoatContentFile};
use super::goat_gen::generate_goat;
use crate::scene::SceneSpec;
use crate::scene::generate::{generate, scene_id};
use crate::sim_world::SimWorld;
use rayon::prelude::*;
use scope_core::config::ScopeConfig;
use scope_core::ids::SceneId;
use std::collections::BTreeMap;
use std::io::Write;
use std::path::{Path, PathBuf};

/// The split name generated GOAT content is written under.
pub const GENERATED_SPLIT: &str = "val_unseen";

/// What [`write_dataset`] wrote.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct DatasetSummary {
    /// The output directory.
    pub root: PathBuf,
    /// The houses (scene names), in seed order.
    pub scenes: Vec<SceneId>,
    /// GOAT episodes written.
    pub episodes: usize,
    /// GOAT subtasks written per goal type.
    pub subtasks: BTreeMap<GoalType, usize>,
    /// A-EQA questions written.
    pub questions: usize,
    /// The GOAT content files.
    pub goat_files: Vec<PathBuf>,
    /// The A-EQA question file.
    pub aeqa_file: PathBuf,
}

/// One generated house with its episodes and questions.
#[derive(Clone, Debug)]
pub struct GeneratedHouse {
    /// The house.
    pub scene: SceneSpec,
    /// Its GOAT-Bench content.
    pub goat: GoatContentFile,
    /// Its A-EQA questions.
    pub aeqa: Vec<AeqaQuestionRecord>,
}

/// Generates house `seed` and its GOAT episodes and A-EQA questions (nothing is written).
///
/// # Errors
/// [`EpisodeError::Generate`] naming the scene when the house, its world or its episodes cannot
/// be built.
pub fn generate_house(seed: u64, cfg: &ScopeConfig) -> Result<GeneratedHouse, EpisodeError> {
    generate_house_with_world(seed, cfg).map(|(house, _)| house)
}

/// As [`generate_house`], and the house's world, built to generate the episodes (the same as
/// `SimWorld::new(house.scene, cfg)`): a run keeps it rather than building it again.
///
/// # Errors
/// As [`generate_house`].
pub fn generate_house_with_world(
    seed: u64,
    cfg: &ScopeConfig,
) -> Result<(GeneratedHouse, SimWorld), EpisodeError> {
    let name = scene_id(seed).0;
    let fail = |message: String| EpisodeError::Generate {
        scene: name.clone(),
        message,
    };
    let scene = generate(seed, &cfg.scene, &cfg.agent).map_err(|e| fail(e.to_string()))?;
    let world = SimWorld::new(scene.clone(), cfg).map_err(|e| fail(e.to_string()))?;
    let goat = generate_goat(&scene, &world, world.nav(), cfg)?;
    let aeqa = generate_aeqa(&scene, world.nav(), &cfg.episodes);
    tracing::debug!(scene = %name, episodes = goat.episodes.len(), questions = aeqa.len(), "house generated");
    Ok((GeneratedHouse { scene, goat, aeqa }, world))
}

/// The scene file of a generated scene in a dataset directory: `<root>/scenes/<scene>.json`.
pub fn scene_file(root: &Path, scene: &SceneId) -> PathBuf {
    root.join("scenes").join(format!("{}.json", scene.0))
}

fn io_err(path: &Path) -> impl FnOnce(std::io::Error) -> EpisodeError + '_ {
    move |source| EpisodeError::Io {
        path: path.display().to_string(),
        source,
    }
}

fn json_err(path: &Path, e: serde_json::Error) -> EpisodeError {
    EpisodeError::Io {
        path: path.display().to_string(),
        source: std::io::Error::other(e),
    }
}

/// Writes `value` as compact JSON, gzip-compressed.
fn write_gz_json<T: serde::Serialize>(path: &Path, value: &T) -> Result<(), EpisodeError> {
    let file = std::fs::File::create(path).map_err(io_err(path))?;
    let mut gz = flate2::write::GzEncoder::new(
        std::io::BufWriter::new(file),
        flate2::Compression::default(),
    );
    serde_json::to_writer(&mut gz, value).map_err(|e| json_err(path, e))?;
    gz.finish()
        .and_then(|mut w| w.flush())
        .map_err(io_err(path))
}

/// Generates the houses of `seeds` and writes the dataset under `out` (see the module docs).
///
/// # Errors
/// [`EpisodeError::Generate`] for the first house that cannot be generated,
/// [`EpisodeError::Io`] / [`EpisodeError::Scene`] when a file cannot be written.
pub fn write_dataset(
    out: &Path,
    seeds: &[u64],
    cfg: &ScopeConfig,
) -> Result<DatasetSummary, EpisodeError> {
    let houses: Vec<GeneratedHouse> = seeds
        .par_iter()
        .map(|&s| generate_house(s, cfg))
        .collect::<Result<_, _>>()?;
    write_houses(out, &houses)
}

/// Writes already generated houses under `out` (see the module docs).
///
/// # Errors
/// [`EpisodeError::Io`] / [`EpisodeError::Scene`] when a directory or file cannot be written.
pub fn write_houses(out: &Path, houses: &[GeneratedHouse]) -> Result<DatasetSummary, EpisodeError> {
    let content = out.join("goatbench").join(GENERATED_SPLIT).join("content");
    let aeqa_dir = out.join("aeqa");
    let scenes_dir = out.join("scenes");
    for d in [&content, &aeqa_dir, &scenes_dir] {
        std::fs::create_dir_all(d).map_err(io_err(d))?;
    }
    let mut summary = DatasetSummary {
        root: out.to_owned(),
        aeqa_file: aeqa_dir.join("aeqa_questions.json"),
        ..DatasetSummary::default()
    };
    let mut questions = Vec::new();
    for h in houses {
        let id = &h.scene.scene_id;
        h.scene.write(&scene_file(out, id))?;
        let path = content.join(format!("{}.json.gz", id.0));
        write_gz_json(&path, &h.goat)?;
        summary.scenes.push(id.clone());
        summary.episodes += h.goat.episodes.len();
        for t in h.goat.episodes.iter().flat_map(|e| &e.tasks) {
            *summary.subtasks.entry(t.goal_type).or_default() += 1;
        }
        summary.goat_files.push(path);
        questions.extend(h.aeqa.iter().cloned());
    }
    summary.questions = questions.len();
    let text =
        serde_json::to_vec_pretty(&questions).map_err(|e| json_err(&summary.aeqa_file, e))?;
    std::fs::write(&summary.aeqa_file, text).map_err(io_err(&summary.aeqa_file))?;
    Ok(summary)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::episodes::describe::{describe, matching_instances};
    use crate::episodes::goat_gen::{distance_to_footprint_m, instance_of_object_id};
    use crate::episodes::load::{load_aeqa, load_goat_dir};
    use crate::episodes::stats::dataset_stats;
    use proptest::prelude::*;
    use scope_core::camera::PinholeIntrinsics;
    use scope_core::frame::{Point3, Vec3};
    use scope_core::world::{FrameBuffers, World};

    /// Defaults with low-resolution renders and fewer candidates, to keep the tests fast.
    fn test_cfg() -> ScopeConfig {
        let mut cfg = ScopeConfig::default();
        cfg.episodes.visibility_render_size = 48;
        cfg.episodes.view_point_candidates = 10;
        cfg.episodes.max_view_points = 6;
        cfg.episodes.image_goals_per_instance = 2;
        cfg.episodes.goat_episodes_per_house = 2;
        cfg
    }

    fn sees(world: &SimWorld, pose: &scope_core::frame::Pose, hfov: f32, id: u32) -> bool {
        let k = PinholeIntrinsics::from_hfov(48, 48, hfov).unwrap();
        let n = k.pixel_count();
        let (mut rgb, mut depth, mut inst) = (vec![0; 3 * n], vec![0.0; n], vec![0; n]);
        let out = FrameBuffers {
            rgb: &mut rgb,
            depth_m: &mut depth,
            instance: &mut inst,
        };
        world.render(pose, &k, out).unwrap();
        inst.contains(&id)
    }

    /// Everything the brief asks of generated episodes, checked on what the loaders read back.
    fn check_house(seed: u64) {
        let cfg = test_cfg();
        let e = &cfg.episodes;
        let house = generate_house(seed, &cfg).unwrap();
        let dir = tempfile::tempdir().unwrap();
        let summary = write_houses(dir.path(), std::slice::from_ref(&house)).unwrap();
        let scene = SceneSpec::read(&scene_file(dir.path(), &house.scene.scene_id)).unwrap();
        assert_eq!(scene, house.scene);
        let loads = load_goat_dir(&dir.path().join("goatbench/val_unseen"), &cfg.episodes).unwrap();
        assert_eq!(loads.len(), 1);
        let load = &loads[0];
        assert_eq!(load.scenes, std::slice::from_ref(&scene.scene_id));
        assert_eq!(load.episodes.len(), summary.episodes);
        assert!(summary.episodes >= 1);
        assert_eq!(load.counts.subtasks_loaded, summary.subtasks);
        assert_eq!(load.counts.subtasks_in_files, summary.subtasks);
        assert_eq!(
            load.counts.descriptions_dropped + load.counts.descriptions_missing,
            0
        );
        let qs = load_aeqa(&summary.aeqa_file).unwrap();
        assert_eq!(qs.len(), summary.questions);
        assert!(qs.iter().all(|q| q.scene == scene.scene_id));

        let world = SimWorld::new(scene.clone(), &cfg).unwrap();
        let a = &cfg.agent;
        for ep in &load.episodes {
            let n = ep.subtasks.len() as u32;
            assert!(
                (e.goat_min_subtasks..=e.goat_max_subtasks).contains(&n),
                "{n}"
            );
            assert!(world.is_navigable(&ep.start.position));
            for s in &ep.subtasks {
                assert!(!s.goals.is_empty());
                for g in &s.goals {
                    let id = instance_of_object_id(&g.object_id).unwrap();
                    let obj = scene.object(id).unwrap();
                    assert_eq!(obj.category, g.category);
                    assert!(!g.view_points.is_empty(), "{}", g.object_id);
                    // Reachable from the start, never shorter than the straight line.
                    let targets: Vec<Point3> =
                        g.view_points.iter().map(|v| v.agent.position).collect();
                    let geo = world
                        .geodesic_distance(&ep.start.position, &targets)
                        .unwrap();
                    let straight = targets
                        .iter()
                        .map(|t| (t - ep.start.position).norm())
                        .fold(f32::INFINITY, f32::min);
                    assert!(
                        geo.is_finite() && geo + 1e-3 >= straight,
                        "{geo} < {straight}"
                    );
                    for vp in &g.view_points {
                        let p = vp.agent.position;
                        assert!(
                            distance_to_footprint_m(obj, p.x, p.z) <= e.view_point_radius_m + 1e-4
                        );
                        let pose = vp.agent.camera_pose(
                            a.camera_height_m,
                            0.0,
                            a.camera_tilt_deg.to_radians(),
                        );
                        assert!(
                            sees(&world, &pose, a.hfov_deg, id.0),
                            "{} unseen from {p}",
                            g.object_id
                        );
                        assert!(vp.iou > 0.0 && vp.iou <= 1.0);
                    }
                }
                let target = s.instance.as_deref().and_then(instance_of_object_id);
                match s.goal_type {
                    GoalType::Object => {
                        // Every instance of the category that is seen from somewhere is a goal.
                        assert!(s.goals.iter().all(|g| g.category == s.category));
                        let ids: std::collections::BTreeSet<&str> =
                            s.goals.iter().map(|g| g.object_id.as_str()).collect();
                        assert_eq!(ids.len(), s.goals.len());
                        let key = crate::episodes::goat::goal_key(&scene.scene_id.0, &s.category);
                        assert_eq!(house.goat.goals[&key].len(), s.goals.len());
                    }
                    GoalType::Description => {
                        let id = target.unwrap();
                        let d = describe(&scene, id, &cfg.episodes).unwrap();
                        assert_eq!(s.description.as_deref(), Some(d.text.as_str()));
                        assert_eq!(
                            matching_instances(&scene, &s.category, &d.clauses, &cfg.episodes),
                            [id]
                        );
                        assert!(
                            crate::episodes::word_count(&d.text)
                                <= e.description_max_words as usize
                        );
                    }
                    GoalType::Image => {
                        let im = s.image.as_ref().unwrap();
                        let pose = scope_core::frame::Pose::from_parts(
                            nalgebra::Translation3::from(im.position.coords),
                            im.rotation,
                        );
                        assert!(sees(&world, &pose, im.hfov_deg, target.unwrap().0));
                        assert!(
                            im.frame_coverage > 0.0
                                && im.object_coverage >= e.image_goal_min_object_coverage
                        );
                        // The camera looks at the object (its forward axis points near the centre).
                        let obj = scene.object(target.unwrap()).unwrap();
                        let to = Point3::from(obj.center) - im.position;
                        let fwd = im.rotation * Vec3::new(0.0, 0.0, -1.0);
                        assert!(fwd.dot(&to.normalize()) > 0.95);
                    }
                }
            }
        }
        let stats = dataset_stats(dir.path(), &cfg.episodes).unwrap();
        assert_eq!(stats.episodes, summary.episodes);
        assert_eq!(stats.questions, summary.questions);
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(10))]
        #[test]
        fn generated_episodes_keep_every_rule(seed in 0u64..10_000) {
            check_house(seed);
        }
    }

    #[test]
    fn generation_is_deterministic_and_mixes_goal_types() {
        let cfg = test_cfg();
        let a = generate_house(11, &cfg).unwrap();
        let b = generate_house(11, &cfg).unwrap();
        assert_eq!(a.goat, b.goat);
        assert_eq!(a.aeqa, b.aeqa);
        let dir = tempfile::tempdir().unwrap();
        let s = write_dataset(dir.path(), &[11, 12, 13], &cfg).unwrap();
        assert_eq!(s.scenes.len(), 3);
        for t in GoalType::ALL {
            assert!(
                s.subtasks.get(&t).copied().unwrap_or(0) > 0,
                "no {t} subtask"
            );
        }
        let qs = load_aeqa(&s.aeqa_file).unwrap();
        let cats: std::collections::BTreeSet<&str> =
            qs.iter().map(|q| q.category.as_str()).collect();
        assert!(cats.len() >= 6, "{cats:?}");
        assert!(qs.iter().any(|q| q.question.starts_with("How many")));
        let stats = dataset_stats(dir.path(), &cfg.episodes).unwrap();
        let text = stats.to_string();
        assert!(
            text.contains("GOAT-Bench: 3 content file(s), 3 scene(s)"),
            "{text}"
        );
        assert!(text.contains("A-EQA: 1 file(s)"), "{text}");
    }
}
