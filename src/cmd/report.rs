//! `scope report RUN` and `scope compare RUN...`: a run's report (Markdown, JSON, plots, a
//! top-down trajectory map per episode) and the comparison of runs: mean ± std over the runs of
//! each variant, and against the first variant the paired differences on the episodes both ran
//! (matched by scene and episode id) with their bootstrap CI, the paired t-test and Wilcoxon's
//! signed-rank test.

use super::{Classify as _, CmdResult, bad_input, open_existing_store};
use scope_core::ScopeConfig;
use scope_eval::compare::{Metric, PairedDiff, VariantEpisodes, episode_scores, paired_diff};
use scope_eval::metrics::goat_metrics;
use scope_eval::stats::{BOOTSTRAP_SEED, CI_LEVEL, DEFAULT_RESAMPLES, mean_std};
use scope_runtime::record::EpisodeRecord;
use std::collections::BTreeMap;
use std::path::PathBuf;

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
    /// Bootstrap resamples of each paired difference's 95 % CI (at least 1).
    #[arg(long, value_name = "N", default_value_t = DEFAULT_RESAMPLES)]
    pub resamples: usize,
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
    let store = open_existing_store(&args.db)?;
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
    // The episode pages first: report.md links those it finds.
    let pages_dir = out.join(scope_eval::episode_page::PAGES_DIR);
    let pages = scope_eval::episode_page::write_episode_pages(
        &pages_dir,
        &args.run,
        &episodes,
        |hash: &str| store.image(&args.run, hash),
    )
    .work_ctx(|| {
        format!(
            "cannot write the episode pages of run {} into {}",
            args.run,
            pages_dir.display()
        )
    })?;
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
        files.len() + pages.len(),
        out.display()
    );
    println!("  {}", out.join("report.md").display());
    println!(
        "  episode pages: {} ({} pages)",
        pages_dir.display(),
        pages.len()
    );
    Ok(())
}

/// The per-run columns of `scope compare`: the four pairable metrics ([`Metric::ALL`], in its
/// order) and ECE.
const RUN_COLUMNS: usize = 5;

/// The label of per-run column `c`.
fn column_label(c: usize) -> &'static str {
    Metric::ALL.get(c).map_or("ECE", |m| m.label())
}

/// What `scope compare` gathers of one variant: its per-run metrics (SR, SPL, LLM-Match,
/// LLM-SPL, ECE; NaN = not applicable) and its episodes over those runs.
#[derive(Default)]
struct Variant {
    runs: Vec<[f64; RUN_COLUMNS]>,
    episodes: VariantEpisodes,
}

/// A p-value cell.
fn p_cell(p: f64) -> String {
    if p < 0.001 {
        "<0.001".to_owned()
    } else {
        format!("{p:.3}")
    }
}

/// The mean ± std cell of one column of a variant's runs.
fn runs_cell(rows: &[[f64; RUN_COLUMNS]], c: usize) -> String {
    let x: Vec<f64> = rows
        .iter()
        .map(|r| r[c])
        .filter(|x| x.is_finite())
        .collect();
    match mean_std(&x) {
        Ok(m) if x.len() > 1 => format!("{:.1} ± {:.1}", m.mean, m.std),
        Ok(m) => format!("{:.1}", m.mean),
        Err(_) => "–".to_owned(),
    }
}

/// The paired cells of a row: diff [CI], t-test p, Wilcoxon p, pairs.
fn paired_cells(d: &PairedDiff) -> [String; 4] {
    let pairs = d.pairs.to_string();
    match (&d.tests, d.mean_diff) {
        (Ok(t), _) => [
            format!("{:+.1} [{:.1}, {:.1}]", t.ci.mean_diff, t.ci.lo, t.ci.hi),
            p_cell(t.t.p),
            format!(
                "{}{}",
                p_cell(t.wilcoxon.p),
                if t.wilcoxon.exact { "" } else { "~" }
            ),
            pairs,
        ],
        (Err(_), Some(m)) => [format!("{m:+.1}"), "–".into(), "–".into(), pairs],
        (Err(_), None) => ["–".into(), "–".into(), "–".into(), pairs],
    }
}

/// Runs `scope compare`.
///
/// # Errors
/// An unknown store or run, `--resamples 0` (exit 2); a run whose records cannot be read or
/// scored (exit 1).
pub fn compare(args: CompareArgs) -> CmdResult {
    if args.resamples == 0 {
        return Err(bad_input(anyhow::anyhow!("--resamples must be at least 1")));
    }
    let store = open_existing_store(&args.db)?;
    let mut variants: BTreeMap<String, Variant> = BTreeMap::new();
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
        let scores =
            episode_scores(&eps, &m).work_ctx(|| format!("run {id}: per-episode scores"))?;
        let has_goat = g.overall.scored + g.overall.unreachable > 0;
        let nan = f64::NAN;
        let row = [
            if has_goat { g.overall.sr } else { nan },
            if has_goat { g.overall.spl } else { nan },
            m.llm_match.as_ref().map_or(nan, |l| l.llm_match),
            m.llm_match.as_ref().map_or(nan, |l| l.llm_spl),
            // The ECE of the final choices (GOAT) or of the final answers (A-EQA).
            m.calibration
                .as_ref()
                .or(m.eqa_calibration.as_ref())
                .map_or(nan, |c| c.ece),
        ];
        if !order.contains(&run.variant) {
            order.push(run.variant.clone());
        }
        let v = variants.entry(run.variant.clone()).or_default();
        v.runs.push(row);
        v.episodes.add_run(&scores);
    }
    print_comparison(&order, &variants, args.resamples);
    for line in &excluded {
        println!("{line}");
    }
    Ok(())
}

/// Prints the comparison table and its footer: one row per variant and metric.
fn print_comparison(order: &[String], variants: &BTreeMap<String, Variant>, resamples: usize) {
    const ECE: usize = 4;
    let present: Vec<usize> = (0..RUN_COLUMNS)
        .filter(|c| {
            variants
                .values()
                .flat_map(|v| &v.runs)
                .any(|r| r[*c].is_finite())
        })
        .collect();
    println!(
        "{:<16} {:<10} {:>4} {:>13}  {:<24} {:>8} {:>10} {:>5}",
        "variant",
        "metric",
        "runs",
        "mean ± std",
        "diff vs base [95 % CI]",
        "t-test p",
        "Wilcoxon p",
        "pairs"
    );
    let Some((base_name, base)) = order.first().and_then(|b| variants.get(b).map(|v| (b, v)))
    else {
        println!("no run to compare");
        return;
    };
    // Per row with tests: Wilcoxon exact or not, and the pairs; per row without: why.
    let (mut exact, mut approx) = (0usize, 0usize);
    let mut pair_counts: Vec<usize> = Vec::new();
    let mut missing: Vec<String> = Vec::new();
    for name in order {
        let Some(v) = variants.get(name) else {
            continue;
        };
        for &c in &present {
            let runs = runs_cell(&v.runs, c);
            let row = format!(
                "{name:<16} {:<10} {:>4} {runs:>13}",
                column_label(c),
                v.runs.len()
            );
            if name == base_name {
                println!("{row}  base");
                continue;
            }
            if c == ECE {
                println!("{row}  not paired (per-run calibration)");
                continue;
            }
            let metric = Metric::ALL[c];
            let d = paired_diff(
                &v.episodes,
                &base.episodes,
                metric,
                resamples,
                CI_LEVEL,
                BOOTSTRAP_SEED,
            );
            match &d.tests {
                Ok(t) => {
                    if t.wilcoxon.exact {
                        exact += 1;
                    } else {
                        approx += 1;
                    }
                    pair_counts.push(d.pairs);
                }
                Err(e) => missing.push(format!(
                    "– {name} {}: {e} (episodes scored by both {name} and {base_name})",
                    metric.label()
                )),
            }
            let [diff, t, w, pairs] = paired_cells(&d);
            println!("{row}  {diff:<24} {t:>8} {w:>10} {pairs:>5}");
        }
    }
    println!("mean ± std: over the runs (seeds) of each variant");
    if order.len() < 2 {
        println!("one variant: nothing to pair");
        return;
    }
    let averaged: Vec<String> = order
        .iter()
        .filter_map(|n| variants.get(n).map(|v| (n, v)))
        .map(|(n, v)| {
            format!(
                "{n}: {} of {} episodes",
                v.episodes.repeated(),
                v.episodes.episodes()
            )
        })
        .collect();
    println!(
        "paired against {base_name} (the base) on per-episode scores, episodes matched by (scene, episode id); an episode in several runs of one variant is averaged over those runs first ({})",
        averaged.join(", ")
    );
    println!(
        "diff: mean of the per-episode differences (variant − base) with its 95 % paired percentile bootstrap CI ({resamples} resamples, seed {BOOTSTRAP_SEED})"
    );
    if !pair_counts.is_empty() {
        let lo = pair_counts.iter().min().copied().unwrap_or(0);
        let hi = pair_counts.iter().max().copied().unwrap_or(0);
        let on = if lo == hi {
            format!("{lo} pairs")
        } else {
            format!("{lo}–{hi} pairs (see the pairs column)")
        };
        let wilcoxon = match (exact, approx) {
            (_, 0) => "exact p".to_owned(),
            (0, _) => {
                "normal approximation with tie and continuity correction, marked ~".to_owned()
            }
            _ => format!(
                "exact p on {exact} row(s), normal approximation with tie and continuity correction on {approx} (marked ~)"
            ),
        };
        println!(
            "tests: paired two-tailed t-test (df = pairs − 1) and two-tailed Wilcoxon signed-rank test (zero differences dropped, Wilcoxon's method; {wilcoxon}), on {on}"
        );
    }
    if pair_counts.is_empty() && !missing.is_empty() {
        println!("tests: none, no paired row has 2 pairs (why: the – lines below)");
    }
    if present.contains(&ECE) {
        println!("ECE: not paired, per-run calibration");
    }
    for line in &missing {
        println!("{line}");
    }
}
