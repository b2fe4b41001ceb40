//! `scope transcript RUN EPISODE [--step N] [--json]`: the VLM exchanges of one recorded
//! episode, as the backend received them — call, kind, status, latency, tokens, the prompt text
//! with its `<image n>` placeholders, the images by hash (and whether the store kept them), and
//! the answer — for a person in the terminal, or as JSON lines for scripts (one exchange per
//! line, the stored fields plus the images' MIME types and sizes).

use super::{Classify as _, CmdResult, bad_input, open_existing_store};
use scope_runtime::record::ExchangeRecord;
use std::path::PathBuf;

/// Arguments of `scope transcript`.
#[derive(clap::Args, Debug)]
pub struct TranscriptArgs {
    /// The run id (as `scope eval` printed it).
    pub run: String,
    /// The episode's queue index.
    pub episode: u32,
    /// Only the exchanges of this step (the episode's global step, from 0).
    #[arg(long, value_name = "N")]
    pub step: Option<u32>,
    /// JSON lines (one exchange per line) instead of text.
    #[arg(long)]
    pub json: bool,
    /// The result store.
    #[arg(long, value_name = "FILE", default_value = "results/scope.db")]
    pub db: PathBuf,
}

/// One image of an exchange as the JSON lines list it.
#[derive(serde::Serialize)]
struct ImageLine {
    /// SHA-256 of the encoded file.
    hash: String,
    /// MIME type, when stored.
    mime: Option<String>,
    /// Size in bytes, when stored.
    bytes: Option<usize>,
}

/// One JSON line: the exchange and its images.
#[derive(serde::Serialize)]
struct ExchangeLine<'a> {
    run: &'a str,
    episode: u32,
    #[serde(flatten)]
    exchange: &'a ExchangeRecord,
    images: Vec<ImageLine>,
}

/// Runs `scope transcript`.
///
/// # Errors
/// Bad input (exit 2) for a missing store, an unknown run or episode, or a step without
/// exchanges; a failure (exit 1) when the store cannot be read or stdout is closed.
pub fn run(args: TranscriptArgs) -> CmdResult {
    let store = open_existing_store(&args.db)?;
    store
        .run(&args.run)
        .input_ctx(|| format!("cannot show a transcript from {}", args.db.display()))?;
    let episodes = store
        .episodes(&args.run)
        .work_ctx(|| format!("cannot read run {}", args.run))?;
    let Some(ep) = episodes.iter().find(|e| e.index == args.episode) else {
        let known: Vec<String> = episodes.iter().map(|e| e.index.to_string()).collect();
        return Err(bad_input(anyhow::anyhow!(
            "run {} has no recorded episode {} (recorded: {})",
            args.run,
            args.episode,
            if known.is_empty() {
                "none".to_owned()
            } else {
                known.join(", ")
            }
        )));
    };
    let shown: Vec<&ExchangeRecord> = ep
        .exchanges
        .iter()
        .filter(|x| args.step.is_none_or(|s| x.step == s))
        .collect();
    if let (Some(step), true) = (args.step, shown.is_empty()) {
        let last = ep.exchanges.iter().map(|x| x.step).max();
        return Err(bad_input(anyhow::anyhow!(
            "episode {} of run {} has no exchange at step {step} ({})",
            args.episode,
            args.run,
            match last {
                Some(l) => format!("its exchanges are at steps 0 to {l}"),
                None => "it has no exchanges".to_owned(),
            }
        )));
    }
    let images = |x: &ExchangeRecord| -> CmdResult<Vec<ImageLine>> {
        x.image_hashes
            .iter()
            .map(|h| {
                let stored = store
                    .image(&args.run, h)
                    .work_ctx(|| format!("cannot read image {h} of run {}", args.run))?;
                Ok(ImageLine {
                    hash: h.clone(),
                    mime: stored.as_ref().map(|s| s.mime.clone()),
                    bytes: stored.as_ref().map(|s| s.data.len()),
                })
            })
            .collect()
    };
    let mut out = std::io::stdout().lock();
    let result = write_all(&mut out, &args, ep, &shown, &images);
    match result {
        // A reader that stopped early (`| head`) is not an error.
        Err(e) if e.kind() == std::io::ErrorKind::BrokenPipe => Ok(()),
        Err(e) => Err(super::failed(
            anyhow::Error::from(e).context("cannot write the transcript"),
        )),
        Ok(r) => r,
    }
}

/// Writes the shown exchanges as JSON lines or text; the inner result is a store or encoding
/// failure, the outer one a write failure.
fn write_all(
    out: &mut impl std::io::Write,
    args: &TranscriptArgs,
    ep: &scope_runtime::record::EpisodeRecord,
    shown: &[&ExchangeRecord],
    images: &dyn Fn(&ExchangeRecord) -> CmdResult<Vec<ImageLine>>,
) -> std::io::Result<CmdResult> {
    if args.json {
        for x in shown {
            let images = match images(x) {
                Ok(i) => i,
                Err(e) => return Ok(Err(e)),
            };
            let line = ExchangeLine {
                run: &args.run,
                episode: ep.index,
                exchange: x,
                images,
            };
            match serde_json::to_string(&line) {
                Ok(text) => writeln!(out, "{text}")?,
                Err(e) => {
                    return Ok(Err(super::failed(
                        anyhow::Error::from(e).context(format!("cannot encode exchange {}", x.seq)),
                    )));
                }
            }
        }
        return Ok(Ok(()));
    }
    writeln!(
        out,
        "run {} · episode {} ({}, scene {}) · {} of {} exchanges{}",
        args.run,
        ep.index,
        ep.id,
        ep.scene,
        shown.len(),
        ep.exchanges.len(),
        args.step
            .map(|s| format!(" at step {s}"))
            .unwrap_or_default()
    )?;
    for x in shown {
        match images(x) {
            Ok(i) => write_text(out, x, &i)?,
            Err(e) => return Ok(Err(e)),
        }
    }
    Ok(Ok(()))
}

/// One exchange as text.
fn write_text(
    out: &mut impl std::io::Write,
    x: &ExchangeRecord,
    images: &[ImageLine],
) -> std::io::Result<()> {
    writeln!(out)?;
    writeln!(
        out,
        "── #{} · subtask {} · step {} · {} · {} · {} · {:.2} s · {} + {} tokens",
        x.seq,
        x.subtask,
        x.step,
        if x.call.is_empty() { "-" } else { &x.call },
        x.kind,
        x.status,
        x.latency_s,
        x.prompt_tokens,
        x.completion_tokens
    )?;
    writeln!(out, "prompt:")?;
    for line in x.prompt_text.lines() {
        writeln!(out, "  {line}")?;
    }
    if !images.is_empty() {
        writeln!(out, "images:")?;
        for (n, img) in images.iter().enumerate() {
            let kept = match (&img.mime, img.bytes) {
                (Some(m), Some(b)) => format!("{m}, {:.1} kB", b as f64 / 1000.0),
                _ => "not stored".to_owned(),
            };
            writeln!(
                out,
                "  {} {} ({kept})",
                scope_vlm::transcript::image_placeholder(n + 1),
                img.hash
            )?;
        }
    }
    writeln!(out, "answer:")?;
    for line in x.response_text.lines() {
        writeln!(out, "  {line}")?;
    }
    Ok(())
}
