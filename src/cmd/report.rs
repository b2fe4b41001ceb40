//! `scope report RUN` and `scope compare RUN...`: a run's report (Markdown, JSON, plots, a
//! top-down trajectory map per episode) and the comparison of runs (mean ± std over the runs of
//! each variant, unpaired two-tailed t-tests against the first variant).

use super::{Classify as _, CmdResult, bad_input};
use scope_core::ScopeConfig;
use scope_eval::metrics::goat_metrics;
use scope_eval::stats::{mean_std, student_t_test};
use scope_eval::store::Store;
use scope_runtime::record::EpisodeRecord;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// Arguments of `scope report`.
#[derive(clap::Args, Debug)]
pub struct ReportArgs {
    /// The run id (as `scope eval` printed it).
    pub run: String,
    /// The result store.
    #[arg(long, value_name = "FILE", default_value = "results/scope.db")]
    pub db: PathBuf,
    /// Output directory (default: `<results dir of the run>/report`).
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
}

/// Arguments of `scope compare`.
#[derive(clap::Args, Debug)]
pub struct CompareArgs {
    /// Run ids (at least two); runs of the same variant are seeds of one configuration.
    #[arg(required = true, num_args = 2..)]
    pub runs: Vec<String>,
    /// The result store.
    #[arg(long, value_name = "FILE", default_value = "results/scope.db")]
    pub db: PathBuf,
}

fn open(db: &Path) -> CmdResult<Store> {
    if !db.exists() {
        return Err(bad_input(anyhow::anyhow!(
            "result store {} does not exist",
            db.display()
        )));
    }
    Store::open(db).input_ctx(|| format!("cannot use result store {}", db.display()))
}

/// Top-down maps per episode: the agent's own map at the end of each subtask (occupancy,
/// frontiers with ids, potential layer, trajectory, agent, goal view points; stored with the
/// subtask when `runtime.live_map` was on), and, for scenes the embedded generator can rebuild
/// (`gen-<seed>`), the ground-truth house with the whole path and each subtask's end point.
fn maps(cfg: &ScopeConfig, episodes: &[EpisodeRecord]) -> Vec<(String, image::RgbImage)> {
    use scope_sim::topdown::{Overlay, render_topdown_with};
    let mut out = Vec::new();
    for e in episodes {
        for s in &e.subtasks {
            let Some(png) = &s.agent_map_png else {
                continue;
            };
            match image::load_from_memory(png) {
                Ok(img) => out.push((
                    format!("episode-{:04}-subtask-{:02}-agent.png", e.index, s.subtask),
                    img.to_rgb8(),
                )),
                Err(err) => tracing::warn!(
                    episode = e.index,
                    subtask = s.subtask,
                    error = %err,
                    "stored agent map is not a readable PNG; skipped"
                ),
            }
        }
        let Some(seed) = e
            .scene
            .strip_prefix("gen-")
            .and_then(|s| s.parse::<u64>().ok())
        else {
            continue;
        };
        let Ok(scene) = scope_sim::scene::generate::generate(seed, &cfg.scene, &cfg.agent) else {
            continue;
        };
        let path: Vec<[f32; 2]> = e
            .subtasks
            .iter()
            .flat_map(|s| s.trajectory.iter().map(|p| [p[0], p[2]]))
            .collect();
        let mut points = Vec::new();
        if let Some(p) = path.first() {
            points.push((*p, [20, 160, 40]));
        }
        for s in &e.subtasks {
            if let Some(p) = s.trajectory.last() {
                let c = if s.success == Some(true) {
                    [30, 90, 220]
                } else {
                    [220, 40, 40]
                };
                points.push(([p[0], p[2]], c));
            }
        }
        let overlay = Overlay {
            path_xz: path,
            path_rgb: [250, 120, 0],
            points_xz: points,
        };
        let img = render_topdown_with(&scene, None, 30.0, &overlay);
        out.push((format!("episode-{:04}.png", e.index), img));
    }
    out
}

/// Runs `scope report`.
///
/// # Errors
/// An unknown store or run (exit 2), a report that cannot be written (exit 1).
pub fn report(args: ReportArgs, cfg: &ScopeConfig) -> CmdResult {
    let store = open(&args.db)?;
    let run = store
        .run(&args.run)
        .input_ctx(|| format!("cannot report from {}", args.db.display()))?;
    let episodes = store
        .episodes(&args.run)
        .work_ctx(|| format!("cannot read run {}", args.run))?;
    let run_cfg: ScopeConfig = toml::from_str(&run.config_toml).unwrap_or_else(|_| cfg.clone());
    let plan: serde_json::Value = serde_json::from_str(&run.plan).unwrap_or_default();
    let out = args.out.clone().unwrap_or_else(|| {
        plan.get("out")
            .and_then(|o| o.as_str())
            .map_or_else(|| PathBuf::from("results").join(&args.run), PathBuf::from)
            .join("report")
    });
    let images = maps(&run_cfg, &episodes);
    let failure = store
        .run_failure(&args.run)
        .work_ctx(|| format!("cannot read run {}", args.run))?;
    let files = scope_eval::report::write_report(
        &out,
        &args.run,
        &episodes,
        cfg.eval.success_bins,
        &images,
        failure.as_deref(),
    )
    .work_ctx(|| format!("cannot write the report of run {}", args.run))?;
    if let Some(why) = &failure {
        println!("run {} FAILED (not a result): {why}", args.run);
    }
    println!(
        "report of run {} ({} episodes): {} files in {}",
        args.run,
        episodes.len(),
        files.len(),
        out.display()
    );
    println!("  {}", out.join("report.md").display());
    Ok(())
}

/// Runs `scope compare`.
///
/// # Errors
/// An unknown store or run (exit 2).
pub fn compare(args: CompareArgs) -> CmdResult {
    let store = open(&args.db)?;
    // variant -> per-run metrics: SR, SPL, ECE, LLM-Match, LLM-SPL (NaN = not applicable)
    let mut by_variant: BTreeMap<String, Vec<[f64; 5]>> = BTreeMap::new();
    let mut order: Vec<String> = Vec::new();
    let mut excluded: Vec<String> = Vec::new();
    for id in &args.runs {
        let run = store
            .run(id)
            .input_ctx(|| format!("cannot compare runs of {}", args.db.display()))?;
        let eps = store
            .episodes(id)
            .work_ctx(|| format!("cannot read run {id}"))?;
        let cfg: ScopeConfig = toml::from_str(&run.config_toml)
            .input_ctx(|| format!("run {id}: its stored configuration cannot be read"))?;
        // A failed run's numbers are not a result: it is named, and left out of the statistics.
        if let Some(why) = store
            .run_failure(id)
            .work_ctx(|| format!("cannot read run {id}"))?
        {
            excluded.push(format!(
                "run {id} ({}) FAILED, not compared: {why}",
                run.variant
            ));
            continue;
        }
        let subs: Vec<_> = eps.iter().flat_map(|e| e.subtasks.clone()).collect();
        let g = goat_metrics(&subs);
        let m = super::eval::evaluation_metrics(&cfg, &eps)?;
        let has_goat = g.overall.scored + g.overall.unreachable > 0;
        let nan = f64::NAN;
        let row = [
            if has_goat { g.overall.sr } else { nan },
            if has_goat { g.overall.spl } else { nan },
            m.calibration.as_ref().map_or(nan, |c| c.ece),
            m.llm_match.as_ref().map_or(nan, |l| l.llm_match),
            m.llm_match.as_ref().map_or(nan, |l| l.llm_spl),
        ];
        if !order.contains(&run.variant) {
            order.push(run.variant.clone());
        }
        by_variant.entry(run.variant.clone()).or_default().push(row);
    }
    const NAMES: [&str; 5] = ["SR %", "SPL %", "ECE", "LLM-Match", "LLM-SPL"];
    let present: Vec<usize> = (0..5)
        .filter(|c| by_variant.values().flatten().any(|r| r[*c].is_finite()))
        .collect();
    let col = |rows: &[[f64; 5]], c: usize| -> Vec<f64> {
        rows.iter()
            .map(|r| r[c])
            .filter(|x| x.is_finite())
            .collect()
    };
    let mut head = format!("{:<16} {:>4}", "variant", "runs");
    for c in &present {
        head.push_str(&format!(" {:>13} {:>7}", NAMES[*c], "p"));
    }
    println!("{head}");
    let base = order
        .first()
        .and_then(|v| by_variant.get(v))
        .cloned()
        .unwrap_or_default();
    for v in &order {
        let rows = &by_variant[v];
        let mut line = format!("{:<16} {:>4}", v, rows.len());
        for c in &present {
            let x = col(rows, *c);
            let cell = match mean_std(&x) {
                Ok(m) if x.len() > 1 => format!("{:.1} ± {:.1}", m.mean, m.std),
                _ if !x.is_empty() => format!("{:.1}", x.iter().sum::<f64>() / x.len() as f64),
                _ => "–".to_owned(),
            };
            let p = if Some(v) == order.first() {
                "base".to_owned()
            } else {
                match student_t_test(&x, &col(&base, *c)) {
                    Ok(t) => format!("{:.3}", t.p),
                    Err(_) => "–".to_owned(),
                }
            };
            line.push_str(&format!(" {cell:>13} {p:>7}"));
        }
        println!("{line}");
    }
    println!(
        "mean ± std over the runs (seeds) of each variant; p: unpaired two-tailed Student t-test against the first variant"
    );
    for line in &excluded {
        println!("{line}");
    }
    Ok(())
}
