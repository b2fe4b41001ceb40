//! `scope eval`: run a set of episodes now — generated houses by default, with the surrogate
//! VLM — through the actor runtime, with progress bars, a summary table, and a results directory:
//!
//! ```text
//! <out>/config.toml       the resolved configuration of the run
//! <out>/subtasks.jsonl    one line per subtask (trajectory, decisions, VLM accounting)
//! <out>/episodes.jsonl    one line per episode (finished or failed with its reason)
//! <out>/summary.json      the summary printed at the end
//! ```
//!
//! Lines are appended as each episode ends, so an interrupted run keeps what it finished.
//! Layers: defaults ← `--config` ← the variant's switches ← `--set` ← the flags below.

mod output;
mod progress;

use super::{Classify as _, CmdResult, bad_input, failed};
use indicatif::{MultiProgress, ProgressBar, ProgressDrawTarget, ProgressStyle};
use output::{append_line, export_lines, open_store, prepare_out};
use progress::Bars;
use scope_core::ScopeConfig;
use scope_core::config::{CassetteMode, Schedule, VlmBackendKind};
use scope_eval::store::{RunRow, RunStatus};
use scope_runtime::record::EpisodeRecord;
use scope_runtime::run_config::{
    OperatorLayers, RunChoices, RunConfigError, Submitter, VlmChoice as RunVlm, resolve_run_config,
};
use scope_runtime::scheduler::{RunError, RunPlan, run};
use scope_runtime::spec::{Benchmark, generated};
use scope_runtime::summary::RunSummary;
use std::collections::BTreeSet;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::AtomicU64;

/// Which VLM answers.
#[derive(Clone, Copy, Debug, clap::ValueEnum)]
pub enum VlmChoice {
    /// The in-process surrogate.
    Surrogate,
    /// An OpenAI-compatible server (`vlm.openai.*`).
    Openai,
    /// Answers from the cassette only (`vlm.gateway.cassette_path`).
    Replay,
}

/// Schedules.
#[derive(Clone, Copy, Debug, clap::ValueEnum)]
pub enum ScheduleChoice {
    /// Many episodes at once, every call of a step in flight together.
    Concurrent,
    /// One episode and one call at a time (the reference harness's order).
    Serial,
}

/// Which world the episodes run in.
#[derive(
    Clone,
    Copy,
    Debug,
    Default,
    PartialEq,
    Eq,
    clap::ValueEnum,
    serde::Serialize,
    serde::Deserialize,
)]
#[serde(rename_all = "kebab-case")]
pub enum WorldChoice {
    /// The embedded simulator: generated houses, or a dataset's scenes/ folder.
    #[default]
    Embedded,
    /// habitat-sim bridges over the real HM3D scenes of `--scenes` (`[world.habitat]`).
    Habitat,
}

/// Benchmarks.
#[derive(Clone, Copy, Debug, clap::ValueEnum)]
pub enum BenchmarkChoice {
    /// GOAT-Bench-style multi-goal navigation.
    Goat,
    /// A-EQA-style question answering.
    Aeqa,
}

/// Arguments of `scope eval`.
#[derive(clap::Args, Debug)]
pub struct EvalArgs {
    /// Method variant (config/variants/: scope, 3dmem, scope-no-fimg, scope-no-pg, scope-no-sr,
    /// nearest-frontier).
    #[arg(long, default_value = "scope")]
    pub variant: String,
    /// Benchmark of the generated episodes.
    #[arg(long, value_enum, default_value = "goat")]
    pub benchmark: BenchmarkChoice,
    /// Number of generated episodes (houses `seed`, `seed+1`, ... one episode each first).
    #[arg(long, default_value_t = 2, conflicts_with = "dataset")]
    pub episodes: usize,
    /// Run the episodes of a dataset instead: a directory (GOAT-Bench `content/` files, the
    /// layout `scope episodes generate` writes) or an A-EQA question file. With the embedded
    /// world its scenes must be under `scenes/`; with `--world habitat`, under `--scenes`.
    #[arg(long, value_name = "DIR")]
    pub dataset: Option<PathBuf>,
    /// The world: the embedded simulator, or habitat-sim bridges (needs `--dataset` and
    /// `--scenes`).
    #[arg(long, value_enum, default_value = "embedded")]
    pub world: WorldChoice,
    /// The HM3D scene root (the folder holding `train/` and `val/`), for `--world habitat`.
    #[arg(long, value_name = "HM3D_ROOT")]
    pub scenes: Option<PathBuf>,
    /// With `--world habitat`: check every scene file the dataset needs and the bridge's imports,
    /// print the plan or every missing file, and exit (2 when anything is missing).
    #[arg(long)]
    pub check: bool,
    /// Episodes at once (`runtime.parallel_episodes`).
    #[arg(long)]
    pub parallel: Option<u32>,
    /// Run seed: picks the generated houses and mixes into every episode's randomness.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Schedule (`runtime.schedule`).
    #[arg(long, value_enum)]
    pub schedule: Option<ScheduleChoice>,
    /// VLM backend.
    #[arg(long, value_enum)]
    pub vlm: Option<VlmChoice>,
    /// Results directory (default `results/<run id>`, the run id being
    /// `<variant>-<benchmark>-s<seed>-<unix time>`); it must not hold a previous run.
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
    /// The result store (SQLite); every episode is committed to it in one transaction when it
    /// ends.
    #[arg(long, value_name = "FILE", default_value = "results/scope.db")]
    pub db: PathBuf,
    /// Continue run RUN of `--db` after a crash or Ctrl-C: its stored configuration and
    /// episodes, without redoing the episodes already recorded (other flags are ignored).
    #[arg(long, value_name = "RUN")]
    pub resume: Option<String>,
    /// Run several variants (comma-separated) on the same episodes, then compare them.
    #[arg(long, value_delimiter = ',', conflicts_with = "resume")]
    pub variants: Vec<String>,
    /// Run seeds `seed .. seed + N` of each variant, then compare (mean ± std, t-tests).
    #[arg(long, default_value_t = 1, conflicts_with = "resume")]
    pub seeds: u64,
}

/// `scope eval --variants ... --seeds N`: one run per (variant, seed) into the same store,
/// then the comparison. A run with failed episodes does not stop the others.
///
/// # Errors
/// Bad input (exit 2), or exit 1 when a run could not start or had failed episodes.
pub fn run_matrix(file: Option<&Path>, sets: &[String], args: &EvalArgs) -> CmdResult {
    let variants = if args.variants.is_empty() {
        vec![args.variant.clone()]
    } else {
        args.variants.clone()
    };
    let mut ids = Vec::new();
    let mut failures = 0;
    for v in &variants {
        for k in 0..args.seeds.max(1) {
            let one = EvalArgs {
                variant: v.clone(),
                benchmark: args.benchmark,
                episodes: args.episodes,
                dataset: args.dataset.clone(),
                world: args.world,
                scenes: args.scenes.clone(),
                check: false,
                parallel: args.parallel,
                seed: args.seed + k,
                schedule: args.schedule,
                vlm: args.vlm,
                out: args
                    .out
                    .as_ref()
                    .map(|o| o.join(format!("{v}-s{}", args.seed + k))),
                db: args.db.clone(),
                resume: None,
                variants: Vec::new(),
                seeds: 1,
            };
            let cfg = resolve_config(file, sets, &one)?;
            match run_eval(one, cfg) {
                Ok(id) => ids.push(id),
                Err(e) if e.code == 1 => {
                    eprintln!("error: {}", e.error);
                    failures += 1;
                }
                Err(e) => return Err(e),
            }
        }
    }
    println!();
    println!("scope compare {} --db {}", ids.join(" "), args.db.display());
    if ids.len() >= 2 {
        super::report::compare(super::report::CompareArgs {
            runs: ids,
            db: args.db.clone(),
            resamples: scope_eval::stats::DEFAULT_RESAMPLES,
        })?;
    }
    if failures > 0 {
        return Err(failed(anyhow::anyhow!("{failures} run(s) had failures")));
    }
    Ok(())
}

/// What a run executes, stored with it so `--resume` rebuilds the same queue.
#[derive(Debug, serde::Serialize, serde::Deserialize)]
struct Plan {
    /// Generated episodes (when no dataset).
    episodes: usize,
    /// The dataset directory, if any.
    dataset: Option<PathBuf>,
    /// The world (runs stored before it existed are embedded).
    #[serde(default)]
    world: WorldChoice,
    /// The HM3D scene root of a habitat run.
    #[serde(default)]
    scenes: Option<PathBuf>,
    /// The results directory.
    out: PathBuf,
}

/// The configuration of an eval run, resolved as the daemon resolves a submission's
/// ([`resolve_run_config`]) but with the operator's trust: the variant's switches go between the
/// file and `--set`.
///
/// # Errors
/// An unknown variant or an invalid key.
pub fn resolve_config(
    file: Option<&Path>,
    sets: &[String],
    args: &EvalArgs,
) -> CmdResult<ScopeConfig> {
    let choices = RunChoices {
        variant: &args.variant,
        sets,
        parallel: args.parallel,
        schedule: args.schedule.map(|s| match s {
            ScheduleChoice::Concurrent => Schedule::Concurrent,
            ScheduleChoice::Serial => Schedule::Serial,
        }),
        vlm: args.vlm.map(|v| match v {
            VlmChoice::Surrogate => RunVlm::Surrogate,
            VlmChoice::Openai => RunVlm::Openai,
            VlmChoice::Replay => RunVlm::Replay,
        }),
    };
    resolve_run_config(
        OperatorLayers { file, sets: &[] },
        &choices,
        Submitter::Operator,
    )
    .map_err(|e| match e {
        RunConfigError::UnknownVariant { .. } => bad_input(anyhow::anyhow!("{e}")),
        other => bad_input(anyhow::Error::new(other).context("invalid configuration")),
    })
}

/// Runs `scope eval --resume RUN`: the stored configuration and plan, the episodes not yet
/// recorded.
///
/// # Errors
/// An unknown run or store (exit 2), or a run that cannot start (exit 1).
pub fn resume_eval(args: &EvalArgs, run_id: &str) -> CmdResult<String> {
    let store = open_store(&args.db)?;
    let run = store
        .run(run_id)
        .input_ctx(|| format!("cannot resume from {}", args.db.display()))?;
    let cfg: ScopeConfig = toml::from_str(&run.config_toml)
        .input_ctx(|| format!("run {run_id}: its stored configuration cannot be read"))?;
    cfg.validate()
        .input_ctx(|| format!("run {run_id}: its stored configuration is invalid"))?;
    let plan: Plan = serde_json::from_str(&run.plan)
        .input_ctx(|| format!("run {run_id}: its stored plan cannot be read"))?;
    let done = store
        .finished_episodes(run_id)
        .work_ctx(|| format!("cannot read run {run_id}"))?;
    drop(store);
    eprintln!(
        "resuming run {run_id}: {} episode(s) already recorded",
        done.len()
    );
    execute(
        &args.db,
        run_id,
        &run.variant,
        run.benchmark,
        run.seed,
        &plan,
        cfg,
        &done,
        false,
    )
}

/// Runs `scope eval`.
///
/// # Errors
/// Bad input (exit 2) or a run that cannot start (exit 1). Failed episodes are recorded and
/// make the exit code 1 at the end.
pub fn run_eval(args: EvalArgs, cfg: ScopeConfig) -> CmdResult<String> {
    if let Some(run_id) = args.resume.clone() {
        return resume_eval(&args, &run_id);
    }
    let benchmark = match args.benchmark {
        BenchmarkChoice::Goat => Benchmark::Goat,
        BenchmarkChoice::Aeqa => Benchmark::Aeqa,
    };
    if args.episodes == 0 {
        return Err(bad_input(anyhow::anyhow!("--episodes must be at least 1")));
    }
    if args.world == WorldChoice::Habitat {
        let (Some(dataset), Some(scenes)) = (&args.dataset, &args.scenes) else {
            return Err(bad_input(anyhow::anyhow!(
                "--world habitat runs the episodes of a dataset in real scenes: give --dataset                  DIR (GOAT-Bench content files or the A-EQA question list) and --scenes                  HM3D_ROOT (the folder holding train/ and val/)"
            )));
        };
        if !scenes.is_dir() {
            return Err(bad_input(anyhow::anyhow!(
                "--scenes {}: not a directory",
                scenes.display()
            )));
        }
        if args.check {
            super::habitat::check(dataset, scenes, benchmark, &cfg)?;
            return Ok(String::new());
        }
        // A bridge that cannot start (no habitat_sim, other versions) stops the run before it
        // is created, not once per episode.
        let line = super::habitat::preflight(&cfg).map_err(|e| {
            bad_input(anyhow::anyhow!(
                "{e}\n(world.habitat.python names the interpreter; `scope eval --world habitat \
                 --check` checks the dataset's scene files as well)"
            ))
        })?;
        eprintln!("{line}");
    } else if args.check || args.scenes.is_some() {
        return Err(bad_input(anyhow::anyhow!(
            "--check and --scenes belong to --world habitat"
        )));
    }
    let stamp = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_millis());
    let run_id = format!(
        "{}-{}-s{}-{stamp}",
        args.variant,
        benchmark.as_str(),
        args.seed
    );
    let out = args
        .out
        .clone()
        .unwrap_or_else(|| PathBuf::from("results").join(&run_id));
    prepare_out(&out)?;
    let mut store = open_store(&args.db)?;
    let plan = Plan {
        episodes: args.episodes,
        dataset: args.dataset.clone(),
        world: args.world,
        scenes: args.scenes.clone(),
        out: out.clone(),
    };
    let toml = cfg
        .to_toml()
        .work_ctx(|| "cannot write the config snapshot".to_owned())?;
    let mut row = RunRow::new(&run_id, toml.clone(), args.seed, &args.variant, benchmark);
    row.plan = serde_json::to_string(&plan).work_ctx(|| "run plan".to_owned())?;
    store
        .create_run(&row)
        .input_ctx(|| format!("cannot create run {run_id} in {}", args.db.display()))?;
    drop(store);
    std::fs::write(out.join("config.toml"), toml)
        .work_ctx(|| format!("cannot write {}", out.join("config.toml").display()))?;
    execute(
        &args.db,
        &run_id,
        &args.variant,
        benchmark,
        args.seed,
        &plan,
        cfg,
        &BTreeSet::new(),
        true,
    )
}

/// The evaluation metrics beyond the summary: ECE of the final choices (GOAT) and LLM-Match /
/// LLM-SPL with the judge and the blind-answer fallback (A-EQA); computed by the library.
pub(crate) type EvalMetrics = scope_eval::evaluation::Evaluation;

/// [`scope_eval::evaluation::evaluate`] for the CLI: builds the judge's gateway and prompts from
/// `cfg.vlm` and a current-thread runtime to drive it, only when the records hold A-EQA
/// questions (otherwise no VLM is needed).
pub(crate) fn evaluation_metrics(
    cfg: &ScopeConfig,
    episodes: &[EpisodeRecord],
) -> CmdResult<EvalMetrics> {
    use scope_eval::evaluation::{evaluate, evaluate_offline, needs_vlm};
    if !needs_vlm(episodes) {
        return evaluate_offline(cfg, episodes).work_ctx(|| "evaluation metrics".to_owned());
    }
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .work_ctx(|| "cannot start the judge's runtime".to_owned())?;
    rt.block_on(async {
        let gateway = scope_vlm::Gateway::from_config(&cfg.vlm)
            .map_err(|e| failed(anyhow::anyhow!("cannot set up the judge: {e}")))?;
        let prompts = scope_vlm::prompt::PromptSet::from_config(&cfg.vlm)
            .map_err(|e| failed(anyhow::anyhow!("cannot load the prompts: {e}")))?;
        evaluate(cfg, &gateway, &prompts, episodes)
            .await
            .work_ctx(|| "evaluation metrics".to_owned())
    })
}

#[allow(clippy::too_many_arguments)] // one call per entry point (new run, resume)
fn execute(
    db: &Path,
    run_id: &str,
    variant: &str,
    benchmark: Benchmark,
    seed: u64,
    plan: &Plan,
    cfg: ScopeConfig,
    done: &BTreeSet<u32>,
    fresh: bool,
) -> CmdResult<String> {
    let bench = benchmark.as_str();
    let out = plan.out.clone();
    // Lives until the run's episodes are done; dropping it stops the idle bridges.
    let mut bridges = None;
    let all = match (&plan.dataset, plan.world, &plan.scenes) {
        (Some(dir), WorldChoice::Habitat, Some(scenes)) => {
            let pool = super::habitat::pool(&cfg);
            bridges = Some(pool.clone());
            super::habitat::episodes(dir, scenes, benchmark, seed, &cfg, pool)?
        }
        (_, WorldChoice::Habitat, _) => {
            return Err(bad_input(anyhow::anyhow!(
                "run {run_id} is a habitat run without a dataset or scenes in its plan"
            )));
        }
        (Some(dir), WorldChoice::Embedded, _) => scope_runtime::spec::from_dataset(
            dir,
            benchmark,
            &cfg,
            &mut scope_runtime::spec::EmbeddedScenes::new(dir, &cfg),
        )
        .input_ctx(|| format!("cannot run dataset {}", dir.display()))?,
        (None, WorldChoice::Embedded, _) => {
            eprintln!(
                "generating {} {bench} episode(s) from houses {seed}.. (seed {seed})",
                plan.episodes
            );
            generated(benchmark, plan.episodes, seed, &cfg)
                .work_ctx(|| "cannot generate the episodes".to_owned())?
        }
    };
    let total = all.len();
    let specs: Vec<_> = all
        .into_iter()
        .filter(|s| !done.contains(&s.index))
        .collect();
    if !fresh {
        std::fs::create_dir_all(&out)
            .input_ctx(|| format!("cannot create results directory {}", out.display()))?;
    }
    let n_sub: usize = specs.iter().map(|s| s.subtasks.len()).sum();
    let mp = MultiProgress::new();
    let plain = !std::io::IsTerminal::is_terminal(&std::io::stderr());
    if plain {
        mp.set_draw_target(ProgressDrawTarget::hidden());
    }
    let style = ProgressStyle::with_template("{prefix:>9} [{bar:30}] {pos}/{len} {msg}")
        .unwrap_or_else(|_| ProgressStyle::default_bar())
        .progress_chars("=> ");
    let eb = mp.add(
        ProgressBar::new(total as u64)
            .with_style(style.clone())
            .with_prefix("episodes"),
    );
    eb.set_position(done.len() as u64);
    let sb = mp.add(
        ProgressBar::new(n_sub as u64)
            .with_style(style)
            .with_prefix("subtasks"),
    );
    let vb = mp.add(ProgressBar::new_spinner().with_prefix("vlm"));
    let bars = Arc::new(Bars {
        episodes: eb,
        subtasks: sb,
        vlm: vb,
        in_flight: AtomicU64::new(0),
        calls: AtomicU64::new(0),
        tokens: AtomicU64::new(0),
        cost_micro: AtomicU64::new(0),
        plain,
    });
    let stamp = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_secs());
    // Runs killed with SIGKILL leave their iceoryx2 files behind (each has its own prefix).
    if let Err(e) = scope_runtime::transport::remove_dead_process_files("scope_") {
        tracing::warn!(error = %e, "cannot remove the shared-memory files of dead runs");
    }
    let run_plan = RunPlan {
        cfg: Arc::new(cfg.clone()),
        seed,
        prefix: format!("scope_{}_{stamp}", std::process::id()),
    };
    let (subs_path, eps_path) = (out.join("subtasks.jsonl"), out.join("episodes.jsonl"));
    let b2 = bars.clone();
    let mut store = open_store(db)?;
    let run_id_owned = run_id.to_owned();
    let mut sink = move |rec: &EpisodeRecord| -> Result<(), String> {
        // The store first: it is the record; the JSON lines follow it.
        store
            .record_episode(&run_id_owned, rec, &rec.exchanges)
            .map_err(|e| e.to_string())?;
        for s in &rec.subtasks {
            append_line(&subs_path, s)?;
        }
        let mut slim = rec.clone();
        slim.subtasks.clear();
        slim.exchanges.clear();
        slim.views.clear();
        append_line(&eps_path, &slim)?;
        b2.episodes.inc(1);
        if b2.plain {
            eprintln!("episode {} ({}) {}", rec.index, rec.id, rec.status);
        }
        Ok(())
    };
    let vlm_cfg = cfg.vlm.clone();
    let outcome = match run(
        specs,
        &run_plan,
        move || scope_vlm::Gateway::from_config(&vlm_cfg).map_err(|e| e.to_string()),
        bars.clone(),
        &mut sink,
    ) {
        Ok(o) => o,
        // The store (or the results directory) refused a record: a full disk, a read-only
        // file. That is the environment's input, not a bug: exit 2, saying what stays.
        Err(e @ RunError::Sink { .. }) => {
            return Err(bad_input(anyhow::Error::new(e).context(format!(
                "the run {run_id} stopped: a record could not be written (result store {}, \
                 results {}); everything recorded before stays, and `scope eval --resume \
                 {run_id}` continues once there is room",
                db.display(),
                out.display()
            ))));
        }
        Err(e) => return Err(failed(anyhow::Error::new(e).context("the run stopped"))),
    };
    drop(sink);
    if let Some(pool) = bridges.take() {
        eprintln!(
            "habitat bridges: {} started (at most {} at once; a failed one is replaced)",
            pool.started(),
            cfg.world.habitat.pool_size.max(1)
        );
        drop(pool);
    }
    bars.episodes.finish();
    bars.subtasks.finish();
    bars.vlm.finish();
    let mut store = open_store(db)?;
    let episodes = store
        .episodes(run_id)
        .work_ctx(|| format!("cannot read run {run_id} back"))?;
    if let Some(reason) = &outcome.vlm_failure {
        // A broken endpoint is not a weak agent: no metrics, a failed run, exit code 1.
        store
            .set_run_failed(run_id, reason)
            .work_ctx(|| format!("cannot mark run {run_id} failed"))?;
        export_lines(&out, &episodes)?;
        std::fs::write(out.join("FAILED"), format!("{reason}\n"))
            .work_ctx(|| format!("cannot write {}", out.join("FAILED").display()))?;
        let (calls, failed_calls) = outcome.vlm_calls;
        return Err(failed(anyhow::anyhow!(
            "run {run_id} failed: {reason}\n{failed_calls} of {calls} VLM call(s) failed; \
             {} episode(s) recorded before it stopped stay in {} (not a result: `scope report` \
             and `scope compare` mark the run failed); fix the endpoint, then \
             `scope eval --resume {run_id}`",
            episodes.len(),
            db.display()
        )));
    }
    store
        .set_run_status(run_id, RunStatus::Finished)
        .work_ctx(|| format!("cannot finish run {run_id}"))?;
    export_lines(&out, &episodes)?;
    // A resumed run that had failed is a result now.
    if let Err(e) = std::fs::remove_file(out.join("FAILED"))
        && e.kind() != std::io::ErrorKind::NotFound
    {
        return Err(failed(anyhow::anyhow!(
            "cannot remove {}: {e}",
            out.join("FAILED").display()
        )));
    }
    let summary = RunSummary::of(&episodes, outcome.wall_s);
    let json = serde_json::to_string_pretty(&summary).work_ctx(|| "summary".to_owned())?;
    std::fs::write(out.join("summary.json"), json)
        .work_ctx(|| format!("cannot write {}", out.join("summary.json").display()))?;
    let metrics = evaluation_metrics(&cfg, &episodes)?;
    let json = serde_json::to_string_pretty(&metrics).work_ctx(|| "metrics".to_owned())?;
    std::fs::write(out.join("metrics.json"), json)
        .work_ctx(|| format!("cannot write {}", out.join("metrics.json").display()))?;
    let mode = match (cfg.vlm.backend, cfg.vlm.gateway.cassette) {
        (_, CassetteMode::Replay) => "replay".to_owned(),
        (VlmBackendKind::Surrogate, _) => {
            format!("surrogate ({:?})", cfg.vlm.surrogate.profile).to_lowercase()
        }
        (VlmBackendKind::Openai, _) => format!("openai ({})", cfg.vlm.openai.model),
    };
    let sched = match cfg.runtime.schedule {
        Schedule::Serial => "serial".to_owned(),
        Schedule::Concurrent => format!("concurrent x{}", cfg.runtime.parallel_episodes),
    };
    println!("scope eval: run {run_id} (variant {variant}, {bench}, VLM {mode}, {sched})");
    print!("{}", summary.table());
    if let Some(c) = &metrics.calibration {
        println!("ECE of final choices {:.1} (n = {})", c.ece, c.n);
    }
    if let Some(m) = &metrics.llm_match {
        println!(
            "LLM-Match {:.1}, LLM-SPL {:.1} ({} questions, {} unanswered, {} scored by a blind answer, {} unmarked)",
            m.llm_match,
            m.llm_spl,
            m.questions,
            m.questions - m.answered,
            m.blind_fallbacks,
            m.unscored
        );
    }
    if let Some(c) = &metrics.eqa_calibration {
        println!(
            "ECE of final answers {:.1} (n = {}, {} skipped: unanswered or unmarked)",
            c.ece, c.n, c.skipped
        );
    }
    println!("results: {} (store {})", out.display(), db.display());
    let t = store
        .transcript_size(run_id)
        .work_ctx(|| format!("cannot read run {run_id}'s transcripts"))?;
    let mb = |b: u64| b as f64 / 1e6;
    println!(
        "transcripts: {} exchanges ({:.1} MB of text), {} images stored ({:.1} MB; {:.1} MB per \
         episode); `scope transcript {run_id} EPISODE`",
        t.exchanges,
        mb(t.text_bytes),
        t.images,
        mb(t.image_bytes),
        mb(t.text_bytes + t.image_bytes) / episodes.len().max(1) as f64
    );
    if summary.failed.is_empty() {
        Ok(run_id.to_owned())
    } else {
        Err(failed(anyhow::anyhow!(
            "{} of {} episode(s) failed in run {run_id} (recorded in {})",
            summary.failed.len(),
            summary.episodes,
            db.display()
        )))
    }
}
