//! `scope`: the command line of SCOPE-rs.
//!
//! A thin binary: it parses arguments, resolves the layered configuration, sets up tracing, calls
//! into the library crates and maps failures to exit codes — `2` for bad input (a config key, a
//! scene or dataset file, a pose or size that cannot be used), `1` for failures while working.
//! Every error is printed with its whole context chain.

mod cmd;

use clap::{Parser, Subcommand};
use std::path::PathBuf;
use std::process::ExitCode;

/// SCOPE-rs: run VLM navigation agents (SCOPE) on generated houses, GOAT-Bench and A-EQA.
#[derive(Parser, Debug)]
#[command(name = "scope", version, about, long_about = None)]
struct Cli {
    /// A TOML config file layered over the built-in defaults (see config/default.toml).
    #[arg(long, global = true, value_name = "FILE")]
    config: Option<PathBuf>,
    /// Override one config key, e.g. `--set agent.hfov_deg=90` (repeatable, applied in order).
    #[arg(long = "set", global = true, value_name = "SECTION.KEY=VALUE")]
    set: Vec<String>,
    /// More logging (-v info, -vv debug); RUST_LOG overrides.
    #[arg(short, long, global = true, action = clap::ArgAction::Count)]
    verbose: u8,
    /// Write a Chrome trace (JSON, open in Perfetto) of the run's spans to FILE.
    #[arg(long, global = true, value_name = "FILE")]
    trace_chrome: Option<PathBuf>,
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Generate, render, map and export procedural houses.
    #[command(subcommand)]
    Scene(cmd::scene::SceneCmd),
    /// Generate episode datasets in the GOAT-Bench and A-EQA formats, and summarise datasets.
    #[command(subcommand)]
    Episodes(cmd::episodes::EpisodesCmd),
    /// Run episodes through the actor runtime (the embedded default: generated houses and the
    /// surrogate VLM) and report SR/SPL, VLM calls, tokens and wall time.
    Eval(cmd::eval::EvalArgs),
    /// Benchmarks of the whole runtime (`throughput`: serial vs concurrent, lower bound,
    /// memory, projection; `cluster`: the cluster on loopback against one process).
    #[command(subcommand)]
    Bench(cmd::bench::BenchCmd),
    /// A run's report: Markdown, JSON, plots and trajectory maps.
    Report(cmd::report::ReportArgs),
    /// Compare runs: mean ± std over seeds per variant and t-test p-values.
    Compare(cmd::report::CompareArgs),
    /// The VLM exchanges of a recorded episode: prompts (with image placeholders), images by
    /// hash, answers — as text or JSON lines.
    Transcript(cmd::transcript::TranscriptArgs),
    /// Show the resolved configuration.
    #[command(subcommand)]
    Config(cmd::config::ConfigCmd),
    /// The surrogate VLM as an OpenAI-compatible HTTP server.
    VlmSim(cmd::vlm_sim::VlmSimArgs),
    /// The evaluation daemon: HTTP API, live events, dashboard and /metrics (use
    /// `--config config/daemon.toml`).
    Serve(cmd::serve::ServeArgs),
    /// One evaluation worker of a cluster: pulls episodes from the NATS JetStream queue of a
    /// `scope serve --cluster` coordinator, runs them and publishes their records.
    Worker(cmd::worker::WorkerArgs),
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let telemetry = cmd::telemetry::load(cli.config.as_deref(), &cli.set)
        .and_then(|cfg| cmd::telemetry::init(cli.verbose, cli.trace_chrome.as_deref(), &cfg));
    let guard = match telemetry {
        Ok(g) => g,
        Err(err) => return report(&err),
    };
    let code = match run(cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(err) => report(&err),
    };
    // Flushes the Chrome trace and shuts OTLP down (bounded) on every path out of `main`.
    drop(guard);
    code
}

/// Prints a failure with its context chain and maps it to its exit code.
fn report(err: &cmd::Failure) -> ExitCode {
    eprintln!("error: {}", err.error);
    for cause in err.error.chain().skip(1) {
        eprintln!("  caused by: {cause}");
    }
    ExitCode::from(err.code)
}

fn run(cli: Cli) -> cmd::CmdResult {
    match cli.command {
        Command::Eval(args) if !args.variants.is_empty() || args.seeds > 1 => {
            cmd::eval::run_matrix(cli.config.as_deref(), &cli.set, &args)
        }
        Command::Eval(args) => cmd::eval::resolve_config(cli.config.as_deref(), &cli.set, &args)
            .and_then(|cfg| cmd::eval::run_eval(args, cfg))
            .map(|_| ()),
        other => run_other(other, cli.config.as_deref(), &cli.set),
    }
}

fn run_other(command: Command, config: Option<&std::path::Path>, set: &[String]) -> cmd::CmdResult {
    cmd::load_config(config, set).and_then(|cfg| match command {
        Command::Scene(c) => cmd::scene::run(c, &cfg),
        Command::Episodes(c) => cmd::episodes::run(c, &cfg),
        Command::Config(c) => cmd::config::run(c, &cfg),
        Command::Bench(c) => cmd::bench::run_bench(c, &cfg, config, set),
        Command::Report(a) => cmd::report::report(a, &cfg),
        Command::Compare(a) => cmd::report::compare(a),
        Command::Transcript(a) => cmd::transcript::run(a),
        // Binding or serving failures are failures while working (exit 1).
        Command::VlmSim(a) => cmd::vlm_sim::run(a, &cfg).map_err(cmd::failed),
        Command::Serve(a) => cmd::serve::run(a, cfg, config.map(Into::into), set.to_vec()),
        Command::Worker(a) => cmd::worker::run(a, &cfg),
        Command::Eval(_) => unreachable!("eval resolves its own configuration"),
    })
}
