//! `scope episodes ...`: generate datasets in the GOAT-Bench and A-EQA formats, and summarise
//! datasets (ours or the real ones).

use super::{Classify, CmdResult, bad_input};
use clap::{Args, Subcommand};
use indicatif::{ProgressBar, ProgressStyle};
use rayon::prelude::*;
use scope_core::ScopeConfig;
use scope_sim::episodes::dataset_stats;
use scope_sim::episodes::write::{GeneratedHouse, generate_house, write_houses};
use std::io::IsTerminal;
use std::path::PathBuf;

/// Episode subcommands.
#[derive(Subcommand, Debug)]
pub enum EpisodesCmd {
    /// Generate houses with GOAT-style episodes and A-EQA-style questions, written in the real
    /// formats (`goatbench/val_unseen/content/*.json.gz`, `aeqa/aeqa_questions.json`, `scenes/`).
    Generate(GenerateArgs),
    /// Count episodes, subtasks per goal type and questions per category of a dataset directory
    /// (ours or GOAT-Bench/A-EQA), after the loaders' rules.
    Stats(StatsArgs),
}

/// `scope episodes generate`.
#[derive(Args, Debug)]
pub struct GenerateArgs {
    /// Number of houses.
    #[arg(long)]
    pub houses: u32,
    /// Seed of the first house; house i uses seed + i.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Output directory.
    #[arg(long)]
    pub out: PathBuf,
}

/// `scope episodes stats`.
#[derive(Args, Debug)]
pub struct StatsArgs {
    /// A dataset directory or file.
    pub dir: PathBuf,
}

/// Runs an episodes subcommand.
pub fn run(cmd: EpisodesCmd, cfg: &ScopeConfig) -> CmdResult {
    match cmd {
        EpisodesCmd::Generate(a) => generate(a, cfg),
        EpisodesCmd::Stats(a) => {
            let stats = dataset_stats(&a.dir, &cfg.episodes)
                .input_ctx(|| format!("cannot read dataset {}", a.dir.display()))?;
            print!("{stats}");
            Ok(())
        }
    }
}

fn generate(a: GenerateArgs, cfg: &ScopeConfig) -> CmdResult {
    if a.houses == 0 {
        return Err(bad_input(anyhow::anyhow!(
            "--houses 0: nothing to generate"
        )));
    }
    let seeds: Vec<u64> = (0..u64::from(a.houses))
        .map(|i| a.seed.wrapping_add(i))
        .collect();
    let bar = progress(seeds.len() as u64);
    let done = std::sync::atomic::AtomicUsize::new(0);
    // Houses are independent: generate them in parallel (each also renders in parallel inside).
    let houses: Vec<GeneratedHouse> = seeds
        .par_iter()
        .map(|&seed| {
            let house =
                generate_house(seed, cfg).work_ctx(|| format!("cannot generate house {seed}"))?;
            bar.inc(1);
            let n = done.fetch_add(1, std::sync::atomic::Ordering::Relaxed) + 1;
            if bar.is_hidden() {
                eprintln!("generated house {n}/{} (gen-{seed})", seeds.len());
            }
            Ok(house)
        })
        .collect::<CmdResult<_>>()?;
    bar.finish_and_clear();
    let summary = write_houses(&a.out, &houses)
        .work_ctx(|| format!("cannot write the dataset to {}", a.out.display()))?;
    let per_type: Vec<String> = summary
        .subtasks
        .iter()
        .map(|(t, n)| format!("{n} {}", t.as_str()))
        .collect();
    println!(
        "{} houses, {} GOAT episodes ({} subtasks: {}), {} A-EQA questions",
        summary.scenes.len(),
        summary.episodes,
        summary.subtasks.values().sum::<usize>(),
        per_type.join(", "),
        summary.questions
    );
    for f in &summary.goat_files {
        println!("wrote {}", f.display());
    }
    println!("wrote {}", summary.aeqa_file.display());
    println!(
        "wrote {} scene files under {}",
        summary.scenes.len(),
        a.out.join("scenes").display()
    );
    Ok(())
}

/// A progress bar on stderr when it is a terminal; hidden (plain lines instead) otherwise.
pub(super) fn progress(len: u64) -> ProgressBar {
    if !std::io::stderr().is_terminal() {
        return ProgressBar::hidden();
    }
    let bar = ProgressBar::new(len);
    if let Ok(style) =
        ProgressStyle::with_template("{spinner} [{elapsed_precise}] {bar:30} {pos}/{len} {msg}")
    {
        bar.set_style(style);
    }
    bar
}
