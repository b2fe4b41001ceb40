//! `scope eval --world habitat`: the episodes of real GOAT-Bench / A-EQA files in real HM3D
//! scenes, rendered and navigated by habitat-sim bridge processes (`crates/scope-habitat`).
//!
//! Every scene an episode names is resolved in the HM3D tree given by `--scenes`, as the
//! reference resolves it (`scope_sim::episodes::hm3d`: `train` below scan 800, else `val`;
//! `NNNNN-ID/ID.basis.glb`), and becomes a [`PooledScene`] of the run's [`BridgePool`]:
//! bridges start when episodes start, at most `world.habitat.pool_size` at once. GOAT-Bench
//! needs the semantic annotations (`ID.semantic.glb`, `ID.semantic.txt`); A-EQA uses them
//! when they are there and runs without the semantic sensor otherwise (3D-Mem's fallback).
//!
//! `--check` resolves the same scenes without starting a run: it lists every missing file by
//! name, starts one bridge to check its imports and versions (the `hello` handshake), and
//! prints the plan; anything missing is exit 2.

use super::{CmdResult, bad_input};
use scope_core::ScopeConfig;
use scope_core::world::WorldSource;
use scope_habitat::{BridgePool, BridgeProcess, BridgeSpawn, SceneSpec, SemanticMode};
use scope_runtime::spec::{
    Benchmark, EpisodeSpec, SceneLocator, SceneRef, SceneWorlds, SpecError, from_dataset,
};
use scope_sim::episodes::hm3d::{Hm3dFiles, Hm3dScene};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;

/// The scene dataset configuration 3D-Mem points habitat-sim at, when the HM3D root has it.
const SCENE_DATASET_CONFIG: &str = "hm3d_annotated_basis.scene_dataset_config.json";

/// One scene of the dataset, as resolved.
#[derive(Debug)]
struct Resolved {
    /// The scan.
    scan: Hm3dScene,
    /// Its files.
    files: Hm3dFiles,
    /// The first episode that needs it.
    episode: String,
    /// Files it needs that are not there.
    missing: Vec<PathBuf>,
}

/// The [`SceneWorlds`] of an HM3D tree: each scene a [`PooledScene`] of one pool.
#[derive(Debug)]
pub struct HabitatScenes {
    root: PathBuf,
    pool: Arc<BridgePool>,
    semantic: SemanticMode,
    seed: u64,
    dataset_config: Option<PathBuf>,
    /// `--check`: a scene with missing files is recorded, not an error.
    collect: bool,
    resolved: BTreeMap<String, Resolved>,
}

impl HabitatScenes {
    /// The scenes of the HM3D tree at `root` for `benchmark`, lent by `pool`; the path finders
    /// are seeded with `seed`. With `collect`, scenes with missing files are recorded for
    /// [`HabitatScenes::missing`] instead of failing.
    pub fn new(
        root: &Path,
        benchmark: Benchmark,
        pool: Arc<BridgePool>,
        seed: u64,
        collect: bool,
    ) -> Self {
        let dataset_config = Some(root.join(SCENE_DATASET_CONFIG)).filter(|p| p.is_file());
        Self {
            root: root.to_path_buf(),
            pool,
            semantic: match benchmark {
                Benchmark::Goat => SemanticMode::On,
                Benchmark::Aeqa => SemanticMode::Auto,
            },
            seed,
            dataset_config,
            collect,
            resolved: BTreeMap::new(),
        }
    }

    /// Every missing file, by scene, in scene order.
    fn missing(&self) -> Vec<(&str, &Resolved)> {
        self.resolved
            .iter()
            .filter(|(_, r)| !r.missing.is_empty())
            .map(|(s, r)| (s.as_str(), r))
            .collect()
    }
}

impl SceneWorlds for HabitatScenes {
    fn source(&mut self, s: &SceneRef<'_>) -> Result<Arc<dyn WorldSource>, SpecError> {
        let err = |message: String| SpecError::World {
            scene: s.scene.to_owned(),
            message,
        };
        let scan = match s.locator {
            SceneLocator::MeshPath(p) => Hm3dScene::from_mesh_path(p).ok_or_else(|| {
                err(format!(
                    "episode {}: scene_id `{p}` is not an HM3D path (…/NNNNN-ID/ID.basis.glb)",
                    s.episode
                ))
            })?,
            SceneLocator::Folder(f) => Hm3dScene::from_folder(f).ok_or_else(|| {
                err(format!(
                    "episode {}: episode_history `{f}` is not an HM3D scan folder (NNNNN-ID)",
                    s.episode
                ))
            })?,
        };
        let files = scan.files(&self.root);
        let missing: Vec<PathBuf> = files
            .missing(self.semantic == SemanticMode::On)
            .into_iter()
            .map(Path::to_path_buf)
            .collect();
        if !missing.is_empty() && !self.collect {
            let list: Vec<String> = missing.iter().map(|p| p.display().to_string()).collect();
            return Err(err(format!(
                "episode {} needs {} (under --scenes {}), which {} missing: {}",
                s.episode,
                scan.folder(),
                self.root.display(),
                if list.len() == 1 { "is" } else { "are" },
                list.join(", ")
            )));
        }
        let spec = SceneSpec {
            scene: files.mesh.clone(),
            navmesh: Some(files.navmesh.clone()),
            scene_dataset_config: self.dataset_config.clone(),
            semantic: self.semantic,
            seed: self.seed,
        };
        self.resolved.insert(
            s.scene.to_owned(),
            Resolved {
                scan,
                files,
                episode: s.episode.to_owned(),
                missing,
            },
        );
        Ok(self.pool.scene(spec))
    }
}

/// The bridge pool of a run: bridges on service prefixes `scope/<pid>-<stamp>/bridge<n>`.
pub fn pool(cfg: &ScopeConfig) -> Arc<BridgePool> {
    let stamp = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_millis());
    let prefix = format!("scope/{}-{stamp}", std::process::id());
    BridgePool::new(
        Arc::new(cfg.clone()),
        BridgeSpawn::from_config(&cfg.world.habitat, &prefix),
    )
}

/// The episodes of `dataset` in the HM3D tree at `scenes`, their worlds lent by `pool`.
///
/// # Errors
/// Bad input (exit 2): unreadable dataset files, a scene that is not an HM3D path, or a scene
/// with missing files (each named).
pub fn episodes(
    dataset: &Path,
    scenes: &Path,
    benchmark: Benchmark,
    seed: u64,
    cfg: &ScopeConfig,
    pool: Arc<BridgePool>,
) -> CmdResult<Vec<EpisodeSpec>> {
    let mut worlds = HabitatScenes::new(scenes, benchmark, pool, seed, false);
    from_dataset(dataset, benchmark, cfg, &mut worlds).map_err(|e| {
        bad_input(anyhow::Error::new(e).context(format!(
            "cannot run dataset {} on the HM3D scenes of {}",
            dataset.display(),
            scenes.display()
        )))
    })
}

/// Starts one bridge with `[world.habitat]`'s interpreter, does the `hello` handshake (protocol,
/// iceoryx2 and habitat-sim versions, header types) and stops it: what every episode's bridge
/// will meet, found before the run rather than once per episode. Returns a line naming the
/// versions.
///
/// # Errors
/// Why the bridge cannot serve (a missing `habitat_sim` naming the interpreter, a version
/// mismatch, a failed start with its exit code and stderr).
pub fn preflight(cfg: &ScopeConfig) -> Result<String, String> {
    let spawn = BridgeSpawn::from_config(
        &cfg.world.habitat,
        &format!("scope/preflight-{}", std::process::id()),
    );
    let p = BridgeProcess::start(&spawn)
        .map_err(|e| format!("the bridge ({}) cannot start: {e}", spawn.python))?;
    let h = p.hello();
    let line = format!(
        "bridge: {} runs scope_habitat with habitat_sim {}{}, iceoryx2 {}, protocol {}",
        spawn.python,
        h.habitat_sim,
        if h.standin {
            " (the tests' stand-in)"
        } else {
            ""
        },
        h.iceoryx2,
        h.protocol
    );
    if let Err(e) = p.stop() {
        tracing::warn!(error = %e, "stopping the preflight bridge");
    }
    Ok(line)
}

/// `scope eval --world habitat --check`: resolves every scene of `dataset` under `scenes`,
/// names each missing file, starts one bridge for its imports and versions, and prints the
/// plan.
///
/// # Errors
/// Exit 2 when a file is missing, the dataset is invalid, or the bridge cannot start (a
/// missing `habitat_sim`, a version mismatch: the message says which).
pub fn check(dataset: &Path, scenes: &Path, benchmark: Benchmark, cfg: &ScopeConfig) -> CmdResult {
    let pool = pool(cfg);
    let mut worlds = HabitatScenes::new(scenes, benchmark, pool, 0, true);
    let specs = from_dataset(dataset, benchmark, cfg, &mut worlds).map_err(|e| {
        bad_input(
            anyhow::Error::new(e).context(format!("cannot check dataset {}", dataset.display())),
        )
    })?;
    let mut per_scene: BTreeMap<&str, (usize, usize)> = BTreeMap::new();
    for s in &specs {
        let e = per_scene.entry(s.scene.as_str()).or_default();
        e.0 += 1;
        e.1 += s.subtasks.len();
    }
    println!(
        "dataset {} ({}): {} episode(s) in {} scene(s) under {}",
        dataset.display(),
        benchmark.as_str(),
        specs.len(),
        per_scene.len(),
        scenes.display()
    );
    for (scene, (eps, subs)) in &per_scene {
        let Some(r) = worlds.resolved.get(*scene) else {
            continue;
        };
        let state = if r.missing.is_empty() {
            "ok"
        } else {
            "MISSING FILES"
        };
        println!(
            "  {}/{}  {eps} episode(s), {subs} subtask(s)  {state}",
            r.scan.split(),
            r.scan.folder()
        );
        println!("      {}", r.files.mesh.display());
    }
    let missing = worlds.missing();
    let mut problems = Vec::new();
    if !missing.is_empty() {
        println!("missing files:");
        for (scene, r) in &missing {
            for p in &r.missing {
                println!(
                    "  {}  (scene {scene}, first needed by episode {})",
                    p.display(),
                    r.episode
                );
            }
        }
        let n: usize = missing.iter().map(|(_, r)| r.missing.len()).sum();
        problems.push(format!(
            "{n} file(s) of {} scene(s) are missing",
            missing.len()
        ));
    }
    match preflight(cfg) {
        Ok(line) => println!("{line}"),
        Err(e) => {
            println!("bridge: cannot serve: {e}");
            problems.push(e);
        }
    }
    if problems.is_empty() {
        println!("check ok: `scope eval --world habitat` can run this dataset");
        Ok(())
    } else {
        Err(bad_input(anyhow::anyhow!("{}", problems.join("; "))))
    }
}
