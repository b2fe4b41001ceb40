//! `scope bench cluster`: the cluster (issue 17) on one machine against one process at the same
//! total parallelism K. The same generated episodes run (a) in this process through the
//! one-process runner ([`scope_runtime::scheduler::run`], `runtime.parallel_episodes = K`) and
//! (b) through a real cluster on loopback ([`local`]): a `nats-server` with JetStream,
//! `scope serve --cluster` as the coordinator and N `scope worker` processes, all children of
//! this binary with the same configuration file and `--set`s and a `cluster.prefix` of their
//! own. K is split over the workers as evenly as possible ([`split_parallel`]). The run is
//! submitted over the daemon's HTTP API and polled until it is finished.
//!
//! The bench checks that both runs have the same configuration hash and the same per-episode
//! results ([`first_difference`]), then prints both wall times, episodes per second and their
//! ratio, where the cluster's extra time goes, and the queue's overhead per episode, measured
//! and not inferred from wall times: the workers log a `queue timing` event per delivery and
//! the coordinator a `result timing` event per result (debug events of `scope_cluster`, on in
//! the children's `RUST_LOG`), which [`timing`] reads and joins. Its definition is
//! [`timing::QueueParts`], its target [`TARGET_QUEUE_MS`] per episode on average. Every child
//! and the server are killed when the bench ends, on every path; `--logs DIR` keeps their logs
//! (and the coordinator's store) for a closer look.

pub mod local;
pub mod timing;

use super::{Classify as _, CmdResult, bad_input, failed};
use anyhow::anyhow;
use local::{ClusterRun, LocalCluster, cluster_run};
use scope_core::config::Schedule;
use scope_runtime::driver::NoProgress;
use scope_runtime::record::{EpisodeRecord, EpisodeStatus};
use scope_runtime::run_config::{OperatorLayers, RunChoices, Submitter, resolve_run_config};
use scope_runtime::scheduler::{RunOutcome, RunPlan, run};
use scope_runtime::spec::{Benchmark, generated};
use scope_runtime::summary::RunSummary;
use scope_runtime::throughput::process_cpu_s;
use std::collections::HashMap;
use std::path::Path;
use std::sync::Arc;
use std::time::{Instant, SystemTime};
use timing::{Overhead, QueueParts, Spread, fit_line, grant_waits, join_timings, setup_split};

/// Target: the queue's overhead per episode, on average (milliseconds; issue 17).
pub const TARGET_QUEUE_MS: f64 = 5.0;

/// Arguments of `scope bench cluster` (the configuration file and `--set`s are the global
/// `--config` and `--set`, passed to every process).
#[derive(clap::Args, Debug)]
pub struct ClusterArgs {
    /// Worker processes of the cluster.
    #[arg(long, default_value_t = 3)]
    pub workers: u32,
    /// Episodes (generated houses, one episode each).
    #[arg(long, default_value_t = 12)]
    pub episodes: u32,
    /// Episodes at once in all: the one process runs K at once; the cluster's workers get
    /// K / N each, the first K mod N of them one more.
    #[arg(long, default_value_t = 6)]
    pub parallel: u32,
    /// Factor on the surrogate's measured latencies (1/20 by default).
    #[arg(long, default_value_t = 0.05)]
    pub time_factor: f32,
    /// Observation size (pixels, square).
    #[arg(long, default_value_t = 160)]
    pub image_size: u32,
    /// Subtasks per generated GOAT episode (`episodes.goat_min_subtasks` and `_max_`).
    #[arg(long, default_value_t = 1)]
    pub subtasks: u32,
    /// Step budget per subtask.
    #[arg(long, default_value_t = 6)]
    pub steps: u32,
    /// Run seed (picks the houses).
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Keep the cluster's files here (the processes' logs with their timing events, the
    /// coordinator's store, the server's JetStream directory); a new or empty directory.
    /// Default: a temporary directory, removed at the end.
    #[arg(long, value_name = "DIR")]
    pub logs: Option<std::path::PathBuf>,
}

/// `total` episodes at once over `workers` workers as evenly as possible: each gets
/// `total / workers`, the first `total % workers` one more. Empty when `workers` is 0.
pub fn split_parallel(total: u32, workers: u32) -> Vec<u32> {
    if workers == 0 {
        return Vec::new();
    }
    let (each, more) = (total / workers, total % workers);
    (0..workers).map(|i| each + u32::from(i < more)).collect()
}

/// The first difference between two runs' episodes (index, status, steps, and each subtask's
/// success and SPL), or `None` when they agree. Timings are not results.
pub fn first_difference(a: &[EpisodeRecord], b: &[EpisodeRecord]) -> Option<String> {
    if a.len() != b.len() {
        return Some(format!("{} episodes against {}", a.len(), b.len()));
    }
    let finished = |e: &EpisodeRecord| matches!(e.status, EpisodeStatus::Finished);
    for (x, y) in a.iter().zip(b) {
        let at = format!("episode {}", x.index);
        if x.index != y.index || x.id != y.id {
            return Some(format!(
                "{at}: `{}` against episode {} `{}`",
                x.id, y.index, y.id
            ));
        }
        if finished(x) != finished(y) {
            return Some(format!("{at}: {} against {}", x.status, y.status));
        }
        if x.steps != y.steps {
            return Some(format!("{at}: {} steps against {}", x.steps, y.steps));
        }
        if x.subtasks.len() != y.subtasks.len() {
            return Some(format!(
                "{at}: {} subtasks against {}",
                x.subtasks.len(),
                y.subtasks.len()
            ));
        }
        for (i, (s, t)) in x.subtasks.iter().zip(&y.subtasks).enumerate() {
            // SPL crosses JSON on the cluster's way: equal to well below a display digit.
            let spl_same = match (s.spl, t.spl) {
                (Some(p), Some(q)) => (p - q).abs() <= 1e-9,
                (p, q) => p == q,
            };
            if s.success != t.success || !spl_same {
                return Some(format!(
                    "{at}, subtask {i}: success {:?} SPL {:?} against {:?} {:?}",
                    s.success, s.spl, t.success, t.spl
                ));
            }
        }
    }
    None
}

/// `met` or `NOT met`.
fn verdict(ok: bool) -> &'static str {
    if ok { "met" } else { "NOT met" }
}

fn joined(xs: &[u32], sep: &str) -> String {
    xs.iter()
        .map(ToString::to_string)
        .collect::<Vec<_>>()
        .join(sep)
}

/// Runs `scope bench cluster`. `file` and `user_sets` are the global `--config` and `--set`s,
/// given to every process of the cluster.
///
/// # Errors
/// Bad arguments or configuration (exit 2); a run, a process or the server that cannot start
/// or fails, or a cluster run whose results differ from the one process's (exit 1), with the
/// processes' log tails where they tell why.
pub fn run_bench_cluster(a: ClusterArgs, file: Option<&Path>, user_sets: &[String]) -> CmdResult {
    if a.workers == 0 || a.episodes == 0 || a.steps == 0 || a.subtasks == 0 {
        return Err(bad_input(anyhow!(
            "--workers, --episodes, --steps and --subtasks must be at least 1"
        )));
    }
    if a.parallel < a.workers || a.parallel > 256 * a.workers {
        return Err(bad_input(anyhow!(
            "--parallel {} must be in {}..={} (each of the {} workers takes 1..=256)",
            a.parallel,
            a.workers,
            256 * a.workers,
            a.workers
        )));
    }
    if !(a.time_factor > 0.0 && a.time_factor.is_finite()) {
        return Err(bad_input(anyhow!(
            "--time-factor must be a positive number"
        )));
    }
    if let Some(d) = &a.logs
        && std::fs::read_dir(d).is_ok_and(|mut e| e.next().is_some())
    {
        return Err(bad_input(anyhow!(
            "--logs {}: must be a new or empty directory",
            d.display()
        )));
    }
    let file = match file {
        Some(f) => {
            Some(std::path::absolute(f).input_ctx(|| format!("config file {}", f.display()))?)
        }
        None => None,
    };
    let stamp = SystemTime::now()
        .duration_since(SystemTime::UNIX_EPOCH)
        .map_or(0, |d| d.as_millis() % 1_000_000);
    let mut sets = user_sets.to_vec();
    sets.extend([
        format!("vlm.surrogate.time_scale={}", a.time_factor),
        format!("agent.image_width={}", a.image_size),
        format!("agent.image_height={}", a.image_size),
        format!("runtime.step_budget_min={}", a.steps),
        "runtime.step_budget_area_factor=0.0".to_owned(),
        format!("episodes.goat_min_subtasks={}", a.subtasks),
        format!("episodes.goat_max_subtasks={}", a.subtasks),
        // A prefix of this bench run's own (the server is fresh too).
        format!("cluster.prefix=\"BENCH{}_{stamp}\"", std::process::id()),
    ]);
    // The run's configuration exactly as the daemon resolves a submission over its base layers
    // (its file and `--set`s, then live maps), so both runs are the same run.
    let mut operator = sets.clone();
    operator.push("runtime.live_map=true".to_owned());
    let cfg = resolve_run_config(
        OperatorLayers {
            file: file.as_deref(),
            sets: &operator,
        },
        &RunChoices {
            variant: "scope",
            sets: &[],
            parallel: Some(a.parallel),
            schedule: Some(Schedule::Concurrent),
            vlm: None,
        },
        Submitter::Operator,
    )
    .input_ctx(|| "invalid benchmark configuration".to_owned())?;
    let hash = scope_eval::store::config_hash(
        &cfg.to_toml()
            .input_ctx(|| "cannot write the run's configuration".to_owned())?,
    );
    let split = split_parallel(a.parallel, a.workers);

    eprintln!(
        "generating {} houses (one GOAT episode each, {} subtask(s), {} steps per subtask) ...",
        a.episodes, a.subtasks, a.steps
    );
    let t_gen = Instant::now();
    let specs = generated(Benchmark::Goat, a.episodes as usize, a.seed, &cfg)
        .work_ctx(|| "cannot generate the episodes".to_owned())?;
    let gen_s = t_gen.elapsed().as_secs_f64();
    eprintln!("generated in {gen_s:.1} s");

    eprintln!("(a) one process: {} episodes at once ...", a.parallel);
    let plan = RunPlan {
        cfg: Arc::new(cfg.clone()),
        seed: a.seed,
        prefix: format!("scopebench_{}_cluster", std::process::id()),
    };
    let bar = super::episodes::progress(u64::from(a.episodes));
    let vlm = cfg.vlm.clone();
    let cpu0 = process_cpu_s().unwrap_or(0.0);
    let one = run(
        specs,
        &plan,
        move || scope_vlm::Gateway::from_config(&vlm).map_err(|e| e.to_string()),
        Arc::new(NoProgress),
        &mut |_r: &EpisodeRecord| {
            bar.inc(1);
            Ok(())
        },
    )
    .work_ctx(|| "the one-process run stopped".to_owned())?;
    let one_cpu_s = process_cpu_s().unwrap_or(0.0) - cpu0;
    bar.finish_and_clear();
    eprintln!("    {:.1} s", one.wall_s);

    eprintln!(
        "(b) cluster: nats-server, the coordinator and {} worker(s) (--parallel {}) ...",
        a.workers,
        joined(&split, " + ")
    );
    let mut cluster = LocalCluster::start(file.as_deref(), &sets, &cfg, &split, a.logs.as_deref())
        .map_err(|e| failed(e.context("cannot start the cluster on loopback")))?;
    let body = serde_json::json!({
        "variant": "scope",
        "benchmark": "goat",
        "episodes": a.episodes,
        "seed": a.seed,
        "seeds": 1,
        "parallel": a.parallel,
        "schedule": "concurrent",
    })
    .to_string();
    let cr = match cluster_run(&mut cluster, &body, a.episodes) {
        Ok(r) => r,
        Err(e) => {
            let dir = cluster.keep_files();
            return Err(failed(e.context(format!(
                "the cluster run failed (the cluster's logs are kept in {})",
                dir.display()
            ))));
        }
    };
    // Every child and the server stop here, before the figures are printed.
    drop(cluster);
    eprintln!("    {:.1} s", cr.wall_s);

    let same = report(
        &a,
        &split,
        &Measured {
            one: &one,
            one_cpu_s,
            gen_s,
            cluster: &cr,
            hash: &hash,
        },
    );
    if !same {
        return Err(failed(anyhow!(
            "the cluster's run differs from the one-process run (see above)"
        )));
    }
    Ok(())
}

/// What both runs measured.
struct Measured<'a> {
    one: &'a RunOutcome,
    one_cpu_s: f64,
    /// The bench's own generation of the episodes (s).
    gen_s: f64,
    cluster: &'a ClusterRun,
    /// The configuration hash of the one-process run.
    hash: &'a str,
}

/// Prints the figures; returns whether both runs were the same run with the same results.
fn report(a: &ClusterArgs, split: &[u32], m: &Measured<'_>) -> bool {
    let (one, cr) = (m.one, m.cluster);
    let same_cfg = cr.config_hash == m.hash;
    let diff = first_difference(&one.episodes, &cr.records);
    let sum_a = RunSummary::of(&one.episodes, one.wall_s);
    let sum_b = RunSummary::of(&cr.records, cr.wall_s);
    let (pairs, unmatched) = join_timings(&cr.workers, &cr.commits);
    let parts: Vec<QueueParts> = pairs.iter().map(|(_, p)| p.clone()).collect();
    let over = Overhead::of(&parts);
    let wall_ms: HashMap<u32, f64> = cr
        .records
        .iter()
        .map(|r| (r.index, r.wall_s * 1e3))
        .collect();
    let with_wall: Vec<_> = pairs
        .iter()
        .filter_map(|(w, _)| Some((w.clone(), *wall_ms.get(&w.episode)?)))
        .collect();
    let parallel_of = |worker: &str| -> usize {
        worker
            .strip_prefix("bench-w")
            .and_then(|i| i.parse::<usize>().ok())
            .and_then(|i| split.get(i.checked_sub(1)?))
            .map_or(0, |k| *k as usize)
    };
    let (first, later) = setup_split(&with_wall, parallel_of);
    let (first, later) = (Spread::of(&first), Spread::of(&later));
    let grant_wait = Spread::of(&grant_waits(&with_wall, &cr.first_grant_unix_ms));
    // The object store's cost (put + get) against the payload's size.
    let store_points: Vec<(f64, f64)> = pairs
        .iter()
        .map(|(w, p)| (w.payload_bytes as f64 / 1e6, p.put + p.get))
        .collect();
    let payload = Spread::of(&store_points.iter().map(|p| p.0).collect::<Vec<_>>());
    let cores = std::thread::available_parallelism().map_or(2, |n| n.get());
    let n = f64::from(a.episodes);

    println!(
        "scope bench cluster: {} episodes x {} subtask(s), <= {} steps each, {}² views, latencies x{}, K = {} in all",
        a.episodes, a.subtasks, a.steps, a.image_size, a.time_factor, a.parallel
    );
    println!(
        "  one process at K = {}; cluster on loopback: nats-server, `scope serve --cluster` and {} worker(s) at --parallel {} (K / N each, the first K mod N one more)",
        a.parallel,
        a.workers,
        joined(split, " + ")
    );
    println!(
        "  same configuration (SHA-256 of the run's TOML): {}",
        if same_cfg { "yes" } else { "NO" }
    );
    match &diff {
        None => println!(
            "  results identical (per episode: status, steps, each subtask's success and SPL): yes"
        ),
        Some(d) => println!("  results identical: NO ({d})"),
    }
    println!(
        "  steps {} / {}, VLM calls {} / {}, SR {:.1} / {:.1} %, SPL {:.1} / {:.1} %, failed episodes {} / {}",
        sum_a.steps,
        sum_b.steps,
        sum_a.vlm.total_calls(),
        sum_b.vlm.total_calls(),
        sum_a.overall.sr,
        sum_b.overall.sr,
        sum_a.overall.spl,
        sum_b.overall.spl,
        sum_a.failed.len(),
        sum_b.failed.len()
    );
    println!("  {:<36} {:>12} {:>12}", "", "one process", "cluster");
    println!(
        "  {:<36} {:>12.1} {:>12.1}",
        "wall time (s)", one.wall_s, cr.wall_s
    );
    println!(
        "  {:<36} {:>12.2} {:>12.2}",
        "episodes per second",
        n / one.wall_s.max(1e-9),
        n / cr.wall_s.max(1e-9)
    );
    let ep_wall = |r: &[EpisodeRecord]| Spread::of(&r.iter().map(|e| e.wall_s).collect::<Vec<_>>());
    let (wa, wb) = (ep_wall(&one.episodes), ep_wall(&cr.records));
    println!(
        "  {:<36} {:>12} {:>12}",
        "an episode's own wall, mean / max (s)",
        format!("{:.2} / {:.2}", wa.mean, wa.max),
        format!("{:.2} / {:.2}", wb.mean, wb.max)
    );
    println!(
        "  {:<36} {:>12.1} {:>12.1}   ({cores} cores; the cluster's: coordinator, workers, nats-server)",
        "CPU (s)", m.one_cpu_s, cr.cpu_s
    );
    println!(
        "  throughput cluster / one process: {:.2}x; {:.2}x against the one process's run plus its generation of the episodes ({:.1} s) (no target: issue 17 asks for the figure)",
        one.wall_s / cr.wall_s.max(1e-9),
        (one.wall_s + m.gen_s) / cr.wall_s.max(1e-9),
        one.wall_s + m.gen_s
    );
    if let Some(first_item) = cr.to_first_item_s {
        println!(
            "  the cluster's extra time: {first_item:.2} s from the submission to the first item on the queue (the coordinator builds the run's {} episodes; this process took {:.2} s)",
            a.episodes, m.gen_s
        );
    }
    println!(
        "    each worker's first {} item(s) (they wait for it to build the run's {} episodes): {:.2} s mean, {:.2} s max outside the episode (its run_ms less the episode's own wall); later items: {:.0} ms mean, {:.0} ms max",
        joined(split, "/"),
        a.episodes,
        first.mean / 1e3,
        first.max / 1e3,
        later.mean,
        later.max
    );
    if !cr.first_grant_unix_ms.is_empty() {
        println!(
            "    the coordinator's first VLM share grant that lets a worker call (max_concurrent > 0) reached each worker {:.2} s mean, {:.2} s max after its first episode began (its calls wait for it; `VLM share applied` in the workers' logs)",
            grant_wait.mean / 1e3,
            grant_wait.max / 1e3
        );
    }
    let unmatched_note = if unmatched > 0 {
        format!(", {unmatched} worker events without the coordinator's")
    } else {
        String::new()
    };
    println!(
        "  queue overhead per episode, measured ({} of {} episodes{unmatched_note}): mean {:.2} ms, median {:.2} ms, max {:.2} ms (target <= {TARGET_QUEUE_MS} ms on average): {}",
        over.episodes,
        a.episodes,
        over.total.mean,
        over.total.median,
        over.total.max,
        verdict(over.episodes > 0 && over.total.mean <= TARGET_QUEUE_MS)
    );
    let part = |range: std::ops::Range<usize>| {
        over.parts[range]
            .iter()
            .map(|(k, v)| format!("{k} {v:.2}"))
            .collect::<Vec<_>>()
            .join(", ")
    };
    println!(
        "    means (ms): worker {}; coordinator {}",
        part(0..4),
        part(4..8)
    );
    if let Some((fixed, per_mb)) = fit_line(&store_points) {
        println!(
            "    object store (put + get) = {fixed:.2} ms + {per_mb:.2} ms per MB of payload (least squares; payloads {:.2} MB mean, {:.2} MB max: the record's JSON and its transcript images)",
            payload.mean, payload.max
        );
    }
    let ahead_n = Spread::of(
        &pairs
            .iter()
            .map(|(w, _)| w.ahead_images as f64)
            .collect::<Vec<_>>(),
    );
    let ahead_mb = Spread::of(
        &pairs
            .iter()
            .map(|(w, _)| w.ahead_bytes as f64 / 1e6)
            .collect::<Vec<_>>(),
    );
    println!(
        "    transcript images sent ahead while the episodes ran (the coordinator stores them as they come, off the result's path): {:.1} images, {:.2} MB per episode (mean); what was left for the result: {:.2} MB",
        ahead_n.mean, ahead_mb.mean, payload.mean
    );
    println!(
        "    the overhead of an episode = the worker's fetch (from taking a free slot, or the item's publication if later, to the item in hand), wait for its images sent ahead and object-store put, header until the results stream's ack and item ack, + the coordinator's wait (header at the server to in hand), object get (and any image sent ahead not stored yet), checks and store commit, and result ack"
    );
    same_cfg && diff.is_none()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn k_is_split_as_evenly_as_possible_and_kept_whole() {
        assert_eq!(split_parallel(6, 3), [2, 2, 2]);
        assert_eq!(split_parallel(7, 3), [3, 2, 2]);
        assert_eq!(split_parallel(8, 3), [3, 3, 2]);
        assert_eq!(split_parallel(3, 3), [1, 1, 1]);
        assert_eq!(split_parallel(5, 1), [5]);
        assert!(split_parallel(4, 0).is_empty());
        for total in 1..40 {
            for workers in 1..=total {
                let s = split_parallel(total, workers);
                assert_eq!(s.len(), workers as usize);
                assert_eq!(s.iter().sum::<u32>(), total);
                let (lo, hi) = (s.iter().min().unwrap(), s.iter().max().unwrap());
                assert!(hi - lo <= 1 && *lo >= 1, "{total} over {workers}: {s:?}");
                assert!(s.windows(2).all(|w| w[0] >= w[1]), "{s:?}");
            }
        }
    }

    fn record(index: u32, steps: u32, spl: Option<f64>) -> EpisodeRecord {
        use scope_runtime::record::{SubtaskEnd, SubtaskRecord};
        let (id, scene) = (format!("gen-{index}/ep-0"), format!("gen-{index}"));
        let subtasks = spl
            .map(|spl| SubtaskRecord {
                episode_index: index,
                episode_id: id.clone(),
                scene: scene.clone(),
                subtask: 0,
                goal_type: scope_runtime::spec::GoalKindTag::Object,
                goal: "a chair".into(),
                success: Some(spl > 0.0),
                spl: Some(spl),
                d_gt_m: Some(1.0),
                final_distance_m: Some(0.5),
                path_m: 2.0,
                steps,
                budget: 6,
                end: SubtaskEnd::Reached,
                chosen_instance: None,
                chosen_correct: None,
                final_confidence: None,
                forced: false,
                answer: None,
                reference_answer: None,
                trajectory: Vec::new(),
                decisions: Vec::new(),
                vlm: Default::default(),
                agent_map_png: None,
            })
            .into_iter()
            .collect();
        EpisodeRecord {
            index,
            id,
            scene,
            benchmark: Benchmark::Goat,
            status: EpisodeStatus::Finished,
            subtasks,
            steps,
            wall_s: 1.0,
            map_bytes: 0,
            exchanges: Vec::new(),
            views: Vec::new(),
            images: Vec::new(),
        }
    }

    #[test]
    fn results_differ_only_in_what_an_episode_scored() {
        let a = vec![record(0, 6, Some(0.5)), record(1, 4, None)];
        let mut b = a.clone();
        b[0].wall_s = 9.0; // timings are not results
        b[0].subtasks[0].spl = Some(0.5 + 1e-12);
        assert_eq!(first_difference(&a, &b), None);
        b[1].steps = 5;
        let d = first_difference(&a, &b).unwrap();
        assert!(
            d.contains("episode 1") && d.contains("4 steps against 5"),
            "{d}"
        );
        let mut c = a.clone();
        c[0].subtasks[0].spl = Some(0.25);
        assert!(first_difference(&a, &c).unwrap().contains("subtask 0"));
        c[0].status = EpisodeStatus::Failed("x".into());
        assert!(first_difference(&a, &c).unwrap().contains("failed"));
        assert!(
            first_difference(&a, &a[..1])
                .unwrap()
                .contains("2 episodes against 1")
        );
    }
}
