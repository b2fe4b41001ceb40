//! `scope report`: a run's report as Markdown + JSON with plots (PNG and SVG, drawn with
//! plotters into memory and encoded with `image`; the embedded DejaVu font, so nothing depends
//! on system fonts): SR/SPL by goal type, the reliability diagram of the final choices, VLM
//! latency histograms by call kind, tokens and cost per episode, and a top-down trajectory map
//! per episode (drawn by the caller, who has the scenes).

use crate::metrics::{Calibration, GoatMetrics, goat_calibration, goat_metrics, vlm_per_episode};
use plotters::coord::Shift;
use plotters::prelude::*;
use scope_runtime::record::EpisodeRecord;
use serde::Serialize;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// Errors writing a report.
#[derive(Debug, thiserror::Error)]
pub enum ReportError {
    /// A file could not be written.
    #[error("cannot write {path}: {message}")]
    Write {
        /// The file.
        path: PathBuf,
        /// Why.
        message: String,
    },
    /// A metric could not be computed.
    #[error("metrics: {0}")]
    Metrics(String),
}

/// What the JSON report holds.
#[derive(Debug, Serialize)]
pub struct ReportData {
    /// The run id.
    pub run_id: String,
    /// Episodes, finished and failed.
    pub episodes: usize,
    /// Failed episodes with their reasons.
    pub failed: Vec<(u32, String)>,
    /// SR/SPL overall, per goal type, success by snapshot.
    pub goat: GoatMetrics,
    /// Calibration of the final choices.
    pub calibration: Calibration,
    /// Latencies by call kind: count, mean, p50, p90 (seconds).
    pub latency: BTreeMap<String, (usize, f64, f64, f64)>,
    /// Tokens and cost per episode.
    pub per_episode: Vec<(u32, u64, f64)>,
    /// Why the run failed, when it did: its numbers are then not a result.
    pub run_failed: Option<String>,
}

const W: u32 = 800;
const H: u32 = 480;

fn fonts() {
    static ONCE: std::sync::Once = std::sync::Once::new();
    ONCE.call_once(|| {
        for (style, bytes) in [
            (FontStyle::Normal, dejavu::sans::regular()),
            (FontStyle::Bold, dejavu::sans::bold()),
        ] {
            if plotters::style::register_font("sans-serif", style, bytes).is_err() {
                tracing::warn!("the embedded font could not be registered; plots lose labels");
            }
        }
    });
}

type Draw<'a> = dyn Fn(&DrawingArea<BitMapBackend<'_>, Shift>) -> Result<(), String> + 'a;
type DrawSvg<'a> = dyn Fn(&DrawingArea<SVGBackend<'_>, Shift>) -> Result<(), String> + 'a;

fn write_png(path: &Path, draw: &Draw<'_>) -> Result<(), ReportError> {
    let fail = |message: String| ReportError::Write {
        path: path.to_owned(),
        message,
    };
    let mut buf = vec![255u8; (W * H * 3) as usize];
    {
        let root = BitMapBackend::with_buffer(&mut buf, (W, H)).into_drawing_area();
        root.fill(&WHITE).map_err(|e| fail(e.to_string()))?;
        draw(&root).map_err(fail)?;
        root.present().map_err(|e| fail(e.to_string()))?;
    }
    let img = image::RgbImage::from_raw(W, H, buf).ok_or_else(|| fail("bad buffer".into()))?;
    img.save_with_format(path, image::ImageFormat::Png)
        .map_err(|e| fail(e.to_string()))
}

fn write_svg(path: &Path, draw: &DrawSvg<'_>) -> Result<(), ReportError> {
    let fail = |message: String| ReportError::Write {
        path: path.to_owned(),
        message,
    };
    let mut text = String::new();
    {
        let root = SVGBackend::with_string(&mut text, (W, H)).into_drawing_area();
        root.fill(&WHITE).map_err(|e| fail(e.to_string()))?;
        draw(&root).map_err(fail)?;
        root.present().map_err(|e| fail(e.to_string()))?;
    }
    std::fs::write(path, text).map_err(|e| fail(e.to_string()))
}

fn bars<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    title: &str,
    groups: &[(String, f64, f64)],
) -> Result<(), String> {
    let n = groups.len().max(1) as i32;
    let mut chart = ChartBuilder::on(root)
        .caption(title, ("sans-serif", 22))
        .margin(16)
        .x_label_area_size(36)
        .y_label_area_size(48)
        .build_cartesian_2d(0..n * 3, 0f64..100f64)
        .map_err(|e| e.to_string())?;
    let labels: Vec<String> = groups.iter().map(|g| g.0.clone()).collect();
    chart
        .configure_mesh()
        .disable_x_mesh()
        .y_desc("percent")
        .x_labels(groups.len() * 3)
        .x_label_formatter(&|x| {
            if x % 3 == 1 {
                labels.get((x / 3) as usize).cloned().unwrap_or_default()
            } else {
                String::new()
            }
        })
        .draw()
        .map_err(|e| e.to_string())?;
    for (i, (_, sr, spl)) in groups.iter().enumerate() {
        let x = i as i32 * 3;
        chart
            .draw_series([
                Rectangle::new([(x, 0.0), (x + 1, *sr)], BLUE.filled()),
                Rectangle::new([(x + 1, 0.0), (x + 2, *spl)], RED.mix(0.7).filled()),
            ])
            .map_err(|e| e.to_string())?;
    }
    chart
        .draw_series(std::iter::once(Rectangle::new(
            [(0, 0.0), (0, 0.0)],
            BLUE.filled(),
        )))
        .map_err(|e| e.to_string())?
        .label("SR")
        .legend(|(x, y)| Rectangle::new([(x, y - 5), (x + 10, y + 5)], BLUE.filled()));
    chart
        .draw_series(std::iter::once(Rectangle::new(
            [(0, 0.0), (0, 0.0)],
            RED.filled(),
        )))
        .map_err(|e| e.to_string())?
        .label("SPL")
        .legend(|(x, y)| Rectangle::new([(x, y - 5), (x + 10, y + 5)], RED.mix(0.7).filled()));
    chart
        .configure_series_labels()
        .border_style(BLACK)
        .draw()
        .map_err(|e| e.to_string())
}

fn reliability<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    cal: &Calibration,
) -> Result<(), String> {
    let mut chart = ChartBuilder::on(root)
        .caption(
            format!(
                "reliability of final choices (ECE {:.1}, n = {})",
                cal.ece, cal.n
            ),
            ("sans-serif", 22),
        )
        .margin(16)
        .x_label_area_size(36)
        .y_label_area_size(48)
        .build_cartesian_2d(0f64..100f64, 0f64..100f64)
        .map_err(|e| e.to_string())?;
    chart
        .configure_mesh()
        .x_desc("stated confidence (%)")
        .y_desc("accuracy (%)")
        .draw()
        .map_err(|e| e.to_string())?;
    chart
        .draw_series(LineSeries::new(
            [(0.0, 0.0), (100.0, 100.0)],
            BLACK.mix(0.4),
        ))
        .map_err(|e| e.to_string())?;
    chart
        .draw_series(cal.bins.iter().filter_map(|b| {
            let acc = b.accuracy_pct?;
            Some(Rectangle::new(
                [(b.lo_pct + 1.0, 0.0), (b.hi_pct - 1.0, acc)],
                BLUE.mix(0.6).filled(),
            ))
        }))
        .map_err(|e| e.to_string())?;
    chart
        .draw_series(cal.bins.iter().filter_map(|b| {
            let c = b.mean_confidence_pct?;
            let acc = b.accuracy_pct?;
            Some(Circle::new((c, acc), 4, RED.filled()))
        }))
        .map_err(|e| e.to_string())?;
    Ok(())
}

fn histogram<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    latencies: &BTreeMap<String, Vec<f64>>,
) -> Result<(), String> {
    let max = latencies
        .values()
        .flatten()
        .copied()
        .fold(0.0f64, f64::max)
        .max(1e-6);
    let bins = 30usize;
    let width = max / bins as f64;
    let mut counts: BTreeMap<&str, Vec<u32>> = BTreeMap::new();
    for (k, v) in latencies {
        let mut c = vec![0u32; bins];
        for x in v {
            let i = ((x / width) as usize).min(bins - 1);
            c[i] += 1;
        }
        counts.insert(k.as_str(), c);
    }
    let top = counts.values().flatten().copied().max().unwrap_or(1).max(1);
    let mut chart = ChartBuilder::on(root)
        .caption("VLM latency by call kind", ("sans-serif", 22))
        .margin(16)
        .x_label_area_size(36)
        .y_label_area_size(48)
        .build_cartesian_2d(0f64..max, 0u32..top + 1)
        .map_err(|e| e.to_string())?;
    chart
        .configure_mesh()
        .x_desc("latency (s)")
        .y_desc("calls")
        .draw()
        .map_err(|e| e.to_string())?;
    let palette = [BLUE, RED, GREEN, MAGENTA, CYAN, BLACK];
    for (i, (k, c)) in counts.iter().enumerate() {
        let color = palette[i % palette.len()];
        chart
            .draw_series(LineSeries::new(
                c.iter()
                    .enumerate()
                    .map(|(j, n)| ((j as f64 + 0.5) * width, *n)),
                color.stroke_width(2),
            ))
            .map_err(|e| e.to_string())?
            .label(*k)
            .legend(move |(x, y)| PathElement::new([(x, y), (x + 16, y)], color.stroke_width(2)));
    }
    chart
        .configure_series_labels()
        .border_style(BLACK)
        .draw()
        .map_err(|e| e.to_string())
}

fn tokens<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    per: &[(u32, u64, f64)],
) -> Result<(), String> {
    let n = per.len().max(1) as u32;
    let top = per.iter().map(|p| p.1).max().unwrap_or(1).max(1);
    let mut chart = ChartBuilder::on(root)
        .caption("tokens per episode", ("sans-serif", 22))
        .margin(16)
        .x_label_area_size(36)
        .y_label_area_size(72)
        .build_cartesian_2d(0u32..n, 0u64..top + top / 10 + 1)
        .map_err(|e| e.to_string())?;
    chart
        .configure_mesh()
        .x_desc("episode")
        .y_desc("tokens")
        .draw()
        .map_err(|e| e.to_string())?;
    chart
        .draw_series(per.iter().enumerate().map(|(i, p)| {
            Rectangle::new([(i as u32, 0), (i as u32 + 1, p.1)], BLUE.mix(0.6).filled())
        }))
        .map_err(|e| e.to_string())?;
    Ok(())
}

fn percentile(sorted: &[f64], q: f64) -> f64 {
    if sorted.is_empty() {
        return 0.0;
    }
    let i = ((sorted.len() - 1) as f64 * q).round() as usize;
    sorted[i.min(sorted.len() - 1)]
}

/// Writes the report of `episodes` (run `run_id`) into `dir`: `report.md`, `report.json`, and
/// `sr_spl`, `reliability`, `latency`, `tokens` as PNG and SVG. `maps` are the per-episode
/// trajectory maps the caller drew (file name, image), written under `maps/`. Returns the
/// files written. A failed run (`run_failed`, the store's reason) is marked at the top of both
/// files: what was recorded is shown, but not as a result. `report.md` links the episode pages
/// the caller wrote into `dir/episodes/` ([`crate::episode_page`]), those that exist.
///
/// # Errors
/// [`ReportError`] naming the file that could not be written.
pub fn write_report(
    dir: &Path,
    run_id: &str,
    episodes: &[EpisodeRecord],
    bins: usize,
    maps: &[(String, image::RgbImage)],
    run_failed: Option<&str>,
) -> Result<Vec<PathBuf>, ReportError> {
    fonts();
    let io = |path: &Path| {
        let path = path.to_owned();
        move |e: std::io::Error| ReportError::Write {
            path,
            message: e.to_string(),
        }
    };
    std::fs::create_dir_all(dir).map_err(io(dir))?;
    let subs: Vec<_> = episodes.iter().flat_map(|e| e.subtasks.clone()).collect();
    let goat = goat_metrics(&subs);
    let calibration =
        goat_calibration(&subs, bins).map_err(|e| ReportError::Metrics(e.to_string()))?;
    let mut lat: BTreeMap<String, Vec<f64>> = BTreeMap::new();
    for e in episodes {
        for x in &e.exchanges {
            lat.entry(x.kind.clone()).or_default().push(x.latency_s);
        }
    }
    let latency = lat
        .iter()
        .map(|(k, v)| {
            let mut s = v.clone();
            s.sort_by(f64::total_cmp);
            let mean = s.iter().sum::<f64>() / s.len().max(1) as f64;
            (
                k.clone(),
                (s.len(), mean, percentile(&s, 0.5), percentile(&s, 0.9)),
            )
        })
        .collect();
    let per_episode: Vec<(u32, u64, f64)> = vlm_per_episode(episodes)
        .iter()
        .map(|v| (v.index, v.tokens, v.cost_usd))
        .collect();
    let failed: Vec<(u32, String)> = episodes
        .iter()
        .filter_map(|e| match &e.status {
            scope_runtime::record::EpisodeStatus::Failed(r) => Some((e.index, r.clone())),
            scope_runtime::record::EpisodeStatus::Finished => None,
        })
        .collect();
    let data = ReportData {
        run_id: run_id.to_owned(),
        episodes: episodes.len(),
        failed,
        goat,
        calibration,
        latency,
        per_episode,
        run_failed: run_failed.map(str::to_owned),
    };
    let mut written = Vec::new();
    let mut groups = vec![(
        "overall".to_owned(),
        data.goat.overall.sr,
        data.goat.overall.spl,
    )];
    for (k, r) in &data.goat.by_goal {
        groups.push((k.as_str().to_owned(), r.sr, r.spl));
    }
    let title = format!("SR / SPL by goal type — {run_id}");
    for ext in ["png", "svg"] {
        let p = dir.join(format!("sr_spl.{ext}"));
        if ext == "png" {
            write_png(&p, &|r| bars(r, &title, &groups))?;
            write_png(&dir.join("reliability.png"), &|r| {
                reliability(r, &data.calibration)
            })?;
            write_png(&dir.join("latency.png"), &|r| histogram(r, &lat))?;
            write_png(&dir.join("tokens.png"), &|r| tokens(r, &data.per_episode))?;
        } else {
            write_svg(&p, &|r| bars(r, &title, &groups))?;
            write_svg(&dir.join("reliability.svg"), &|r| {
                reliability(r, &data.calibration)
            })?;
            write_svg(&dir.join("latency.svg"), &|r| histogram(r, &lat))?;
            write_svg(&dir.join("tokens.svg"), &|r| tokens(r, &data.per_episode))?;
        }
        for name in ["sr_spl", "reliability", "latency", "tokens"] {
            written.push(dir.join(format!("{name}.{ext}")));
        }
    }
    if !maps.is_empty() {
        let mdir = dir.join("maps");
        std::fs::create_dir_all(&mdir).map_err(io(&mdir))?;
        for (name, img) in maps {
            let p = mdir.join(name);
            img.save_with_format(&p, image::ImageFormat::Png)
                .map_err(|e| ReportError::Write {
                    path: p.clone(),
                    message: e.to_string(),
                })?;
            written.push(p);
        }
    }
    let json =
        serde_json::to_string_pretty(&data).map_err(|e| ReportError::Metrics(e.to_string()))?;
    let jp = dir.join("report.json");
    std::fs::write(&jp, json).map_err(io(&jp))?;
    written.push(jp);
    // The episode pages the caller wrote beside the report (`episode_page`), linked from it.
    let pages: Vec<(u32, &str, String)> = episodes
        .iter()
        .map(|e| {
            let name = crate::episode_page::page_file_name(e.index);
            (e.index, e.id.as_str(), name)
        })
        .filter(|(_, _, name)| {
            dir.join(crate::episode_page::PAGES_DIR)
                .join(name)
                .is_file()
        })
        .collect();
    let md = markdown(&data, maps, &pages);
    let mp = dir.join("report.md");
    std::fs::write(&mp, md).map_err(io(&mp))?;
    written.push(mp);
    Ok(written)
}

fn markdown(
    d: &ReportData,
    maps: &[(String, image::RgbImage)],
    pages: &[(u32, &str, String)],
) -> String {
    use std::fmt::Write as _;
    let mut s = String::new();
    let _ = writeln!(s, "# Run {}\n", d.run_id);
    if let Some(why) = &d.run_failed {
        let _ = writeln!(
            s,
            "> **FAILED RUN: these numbers are not a result.** {why}\n"
        );
    }
    let _ = writeln!(
        s,
        "{} episodes, {} failed. Success by snapshot: {:.1}% of successes.\n",
        d.episodes,
        d.failed.len(),
        d.goat.success_by_snapshot.percent
    );
    let _ = writeln!(
        s,
        "| goal | scored | unreachable | SR % | SPL % |\n|---|---|---|---|---|"
    );
    let mut row = |name: &str, r: &crate::metrics::Rates| {
        let _ = writeln!(
            s,
            "| {name} | {} | {} | {:.1} | {:.1} |",
            r.scored, r.unreachable, r.sr, r.spl
        );
    };
    row("overall", &d.goat.overall);
    for (k, r) in &d.goat.by_goal {
        row(k.as_str(), r);
    }
    let _ = writeln!(s, "\n![SR and SPL](sr_spl.png)\n");
    let _ = writeln!(
        s,
        "ECE of the final choices: {:.1} over {} choices ({} without a confidence or a correctness).\n\n![reliability](reliability.png)\n",
        d.calibration.ece, d.calibration.n, d.calibration.skipped
    );
    let _ = writeln!(
        s,
        "| call kind | calls | mean s | p50 s | p90 s |\n|---|---|---|---|---|"
    );
    for (k, (n, mean, p50, p90)) in &d.latency {
        let _ = writeln!(s, "| {k} | {n} | {mean:.3} | {p50:.3} | {p90:.3} |");
    }
    let _ = writeln!(s, "\n![latency](latency.png)\n\n![tokens](tokens.png)\n");
    for (i, r) in &d.failed {
        let _ = writeln!(s, "- episode {i} failed: {r}");
    }
    if !maps.is_empty() {
        let _ = writeln!(s, "\n## Trajectories\n");
        for (name, _) in maps {
            let _ = writeln!(s, "![{name}](maps/{name})");
        }
    }
    if !pages.is_empty() {
        let _ = writeln!(
            s,
            "\n## Episode pages\n\nStep by step: the agent's view and map, every VLM exchange \
             (prompt with its images, answer), the decisions and the potentials shown.\n"
        );
        for (index, id, name) in pages {
            let _ = writeln!(
                s,
                "- [episode {index} ({id})]({}/{name})",
                crate::episode_page::PAGES_DIR
            );
        }
    }
    s
}
