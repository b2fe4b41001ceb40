//! One self-contained HTML page per episode (`scope report` writes them to
//! `<report>/episodes/<index>.html`): by subtask, then by step, what the agent saw (its forward
//! view and its top-down map), the decisions it made (choice, confidence, the validator's
//! verdict, the reason and the potentials shown) and every VLM exchange of the step in `seq`
//! order (call, kind, status, latency, tokens, request hash, the prompt with its images inline
//! and the answer). Exchanges and decisions of a step without a step view come last, under
//! "After the last step".
//!
//! The page fetches nothing: images are `data:` URLs, the style sheet is inline and the one
//! small script is inline too. Each distinct image is inlined once, at its first occurrence
//! (`<img id="img-<sha256>" data-hash=… src="data:…">`); later occurrences are
//! `<img data-hash=… data-same-as="img-<sha256>">` that the script points at the same data, with
//! a link to the first occurrence for a reader without scripts.
//!
//! The prompt of exchange `seq` is machine-readable: `<pre class="prompt" data-seq="seq">`
//! holds a newline (which HTML drops after `<pre>`), then the prompt text escaped, where the
//! `n`-th placeholder `<image n>` is an element `<span class="im" data-n="n" data-hash="…">…
//! </span>` (inside it: the placeholder text, the image or "image not stored", the caption
//! `image n · <first 12 hex>`; no nested `span`). Replacing each such element by its
//! placeholder and un-escaping the rest (`&amp;`, `&lt;`, `&gt;`, `&quot;`, `&#39;` and
//! decimal `&#N;`) gives `prompt_text` exactly; the elements' `data-hash` values, in order, are
//! the exchange's image hashes. Text never contains `://` literally (the colon is written
//! `&#58;`), so the page holds no URL at all.

use crate::store::StoredImage;
use scope_runtime::record::{
    DecisionRow, EpisodeRecord, EpisodeStatus, ExchangeRecord, StepView, SubtaskRecord,
};
use scope_vlm::transcript::image_placeholder;
use std::collections::{BTreeMap, BTreeSet, HashMap};
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

mod html;

use html::{attr, bad_type, base64_into, esc, escape_into, missing, safe_mime, short};

/// The directory of the episode pages inside a report directory.
pub const PAGES_DIR: &str = "episodes";

/// Errors rendering or writing episode pages.
#[derive(Debug, thiserror::Error)]
pub enum PageError {
    /// The image lookup failed (not "not stored": that is shown on the page).
    #[error("cannot read image {hash}: {message}")]
    Image {
        /// The image's hash.
        hash: String,
        /// Why.
        message: String,
    },
    /// A page (or its directory) could not be written.
    #[error("cannot write {path}: {message}")]
    Write {
        /// The file or directory.
        path: PathBuf,
        /// Why.
        message: String,
    },
}

/// The file name of episode `index`'s page inside [`PAGES_DIR`]: `<index>.html`.
pub fn page_file_name(index: u32) -> String {
    format!("{index}.html")
}

/// Renders and writes the page of each of `episodes` (run `run_id`) into `dir` (created if
/// needed) as [`page_file_name`], reading images through `image` (`Ok(None)`: not stored).
/// Returns the files written, in episode order.
///
/// # Errors
/// [`PageError::Image`] when the lookup fails, [`PageError::Write`] naming the file.
pub fn write_episode_pages<E: std::fmt::Display>(
    dir: &Path,
    run_id: &str,
    episodes: &[EpisodeRecord],
    mut image: impl FnMut(&str) -> Result<Option<StoredImage>, E>,
) -> Result<Vec<PathBuf>, PageError> {
    let io = |path: &Path| {
        let path = path.to_owned();
        move |e: std::io::Error| PageError::Write {
            path,
            message: e.to_string(),
        }
    };
    std::fs::create_dir_all(dir).map_err(io(dir))?;
    let mut written = Vec::with_capacity(episodes.len());
    for ep in episodes {
        let html = render_episode_page(run_id, ep, &mut image)?;
        let path = dir.join(page_file_name(ep.index));
        std::fs::write(&path, html).map_err(io(&path))?;
        tracing::debug!(episode = ep.index, path = %path.display(), "episode page written");
        written.push(path);
    }
    Ok(written)
}

/// The HTML page of episode `ep` of run `run_id` (see the module documentation for its
/// layout), reading each distinct image once through `image` (`Ok(None)`: the image was not
/// stored, and the page says so where it would be).
///
/// # Errors
/// [`PageError::Image`] when the lookup fails.
pub fn render_episode_page<E: std::fmt::Display>(
    run_id: &str,
    ep: &EpisodeRecord,
    image: impl FnMut(&str) -> Result<Option<StoredImage>, E>,
) -> Result<String, PageError> {
    let mut page = Page {
        out: String::with_capacity(64 * 1024),
        images: Images {
            lookup: image,
            seen: HashMap::new(),
        },
    };
    page.render(run_id, ep)?;
    Ok(page.out)
}

const STYLE: &str = "
body{font:14px/1.45 system-ui,sans-serif;margin:0 auto;max-width:1200px;padding:0 16px 48px;color:#1d232b;background:#fafbfc}
h1{font-size:22px;margin:18px 0 4px}h2{font-size:18px;margin:28px 0 6px;border-bottom:2px solid #c8d1dc}
h3{font-size:15px;margin:18px 0 6px;color:#2f4f7f}h4{font-size:13px;margin:10px 0 4px;color:#555}
.meta{color:#555;margin:2px 0 10px}nav a{margin-right:10px}
table{border-collapse:collapse;margin:4px 0}td,th{border:1px solid #d6dce4;padding:2px 6px;text-align:left;vertical-align:top}
th{background:#eef2f6;font-weight:600}table.kv th{width:11em}
section.step{border-left:3px solid #c8d1dc;padding-left:10px;margin:12px 0}
.sight{display:flex;flex-wrap:wrap;gap:12px;align-items:flex-start}
figure{margin:0}figcaption{font-size:12px;color:#555}
.sight img{max-width:360px;max-height:360px;border:1px solid #ccd}
details.exchange{border:1px solid #d6dce4;border-radius:4px;background:#fff;margin:6px 0;padding:2px 8px}
details.exchange>summary{cursor:pointer;font-family:ui-monospace,monospace;font-size:12.5px}
details.exchange.error>summary{color:#b00020}
pre{white-space:pre-wrap;word-break:break-word;background:#f3f5f8;border:1px solid #e1e5ea;padding:6px 8px;font:12.5px/1.4 ui-monospace,monospace}
pre.answer{background:#f2f8f2}
span.im{display:inline-block;vertical-align:top;border:1px dashed #9aa7b6;padding:3px;margin:2px;background:#fff}
span.im img{display:block;max-width:240px;max-height:240px}
span.im kbd{font-weight:700;color:#2f4f7f}span.im small{display:block;color:#555}
.missing{display:inline-block;color:#8a5a00;background:#fff6e0;border:1px solid #e8cf8f;padding:2px 6px;font-style:normal}
tr.chosen td{background:#fff3c4}.num{text-align:right;font-variant-numeric:tabular-nums}
code{font-size:12px}
";

/// Fills every `<img data-same-as>` from the first occurrence of its image.
const SCRIPT: &str = "for(const i of document.querySelectorAll('img[data-same-as]')){const s=document.getElementById(i.dataset.sameAs);if(s)i.src=s.src;}";

/// What became of an image the page showed already.
#[derive(Clone, Copy)]
enum Shown {
    /// Inlined (at its first occurrence).
    Inlined,
    /// Not stored.
    Missing,
    /// Stored with a type a `data:` URL cannot carry safely.
    BadType,
}

struct Images<F> {
    lookup: F,
    seen: HashMap<String, Shown>,
}

impl<F, E> Images<F>
where
    F: FnMut(&str) -> Result<Option<StoredImage>, E>,
    E: std::fmt::Display,
{
    /// Writes the `<img>` of `hash` (or why there is none) into `out`; `alt` describes it.
    fn show(&mut self, out: &mut String, hash: &str, alt: &str) -> Result<(), PageError> {
        let id = format!("img-{hash}");
        match self.seen.get(hash) {
            Some(Shown::Inlined) => {
                let _ = write!(
                    out,
                    "<img data-hash=\"{h}\" data-same-as=\"{i}\" alt=\"{a}\"><a href=\"#{i}\">shown before</a>",
                    h = attr(hash),
                    i = attr(&id),
                    a = attr(alt)
                );
                return Ok(());
            }
            Some(Shown::Missing) => {
                missing(out, hash);
                return Ok(());
            }
            Some(Shown::BadType) => {
                bad_type(out, hash);
                return Ok(());
            }
            None => {}
        }
        let stored = (self.lookup)(hash).map_err(|e| PageError::Image {
            hash: hash.to_owned(),
            message: e.to_string(),
        })?;
        let shown = match stored {
            None => {
                missing(out, hash);
                Shown::Missing
            }
            Some(img) if !safe_mime(&img.mime) => {
                tracing::warn!(hash, mime = %img.mime, "stored image has an unexpected type; not inlined");
                bad_type(out, hash);
                Shown::BadType
            }
            Some(img) => {
                let _ = write!(
                    out,
                    "<img id=\"{i}\" data-hash=\"{h}\" alt=\"{a}\" src=\"data:{m};base64,",
                    i = attr(&id),
                    h = attr(hash),
                    a = attr(alt),
                    m = img.mime
                );
                base64_into(out, &img.data);
                out.push_str("\">");
                Shown::Inlined
            }
        };
        self.seen.insert(hash.to_owned(), shown);
        Ok(())
    }
}

fn opt<T: std::fmt::Display>(v: Option<T>) -> String {
    v.map_or_else(|| "–".to_owned(), |v| v.to_string())
}

/// What one step of a subtask has.
#[derive(Default)]
struct StepParts<'a> {
    view: Option<&'a StepView>,
    decisions: Vec<&'a DecisionRow>,
    exchanges: Vec<&'a ExchangeRecord>,
}

/// The episode's parts by subtask, then step.
type Layout<'a> = BTreeMap<u32, BTreeMap<u32, StepParts<'a>>>;

fn layout(ep: &EpisodeRecord) -> Layout<'_> {
    let mut l: Layout<'_> = BTreeMap::new();
    for v in &ep.views {
        l.entry(v.subtask)
            .or_default()
            .entry(v.step)
            .or_default()
            .view = Some(v);
    }
    for s in &ep.subtasks {
        let sub = u32::try_from(s.subtask).unwrap_or(u32::MAX);
        let steps = l.entry(sub).or_default();
        for d in &s.decisions {
            steps.entry(d.step).or_default().decisions.push(d);
        }
    }
    let mut xs: Vec<&ExchangeRecord> = ep.exchanges.iter().collect();
    xs.sort_by_key(|x| x.seq);
    for x in xs {
        l.entry(x.subtask)
            .or_default()
            .entry(x.step)
            .or_default()
            .exchanges
            .push(x);
    }
    l
}

struct Page<F> {
    out: String,
    images: Images<F>,
}

impl<F, E> Page<F>
where
    F: FnMut(&str) -> Result<Option<StoredImage>, E>,
    E: std::fmt::Display,
{
    fn render(&mut self, run_id: &str, ep: &EpisodeRecord) -> Result<(), PageError> {
        let title = format!("Episode {} · {} · run {run_id}", ep.index, ep.id);
        let _ = write!(
            self.out,
            "<!DOCTYPE html>\n<html lang=\"en\">\n<head>\n<meta charset=\"utf-8\">\n\
             <meta name=\"viewport\" content=\"width=device-width, initial-scale=1\">\n\
             <title>{}</title>\n<style>{STYLE}</style>\n</head>\n<body>\n<h1>{}</h1>\n",
            esc(&title),
            esc(&title)
        );
        let status = match &ep.status {
            EpisodeStatus::Finished => "finished".to_owned(),
            EpisodeStatus::Failed(why) => format!("FAILED: {why}"),
        };
        let distinct: BTreeSet<&str> = ep
            .exchanges
            .iter()
            .flat_map(|x| x.image_hashes.iter().map(String::as_str))
            .collect();
        let _ = writeln!(
            self.out,
            "<p class=\"meta\">scene <code>{}</code> · benchmark {} · {} · {} steps · {:.1} s wall · \
             {} subtasks · {} VLM exchanges showing {} distinct images</p>",
            esc(&ep.scene),
            ep.benchmark.as_str(),
            esc(&status),
            ep.steps,
            ep.wall_s,
            ep.subtasks.len(),
            ep.exchanges.len(),
            distinct.len()
        );
        let layout = layout(ep);
        let records: BTreeMap<u32, &SubtaskRecord> = ep
            .subtasks
            .iter()
            .map(|s| (u32::try_from(s.subtask).unwrap_or(u32::MAX), s))
            .collect();
        let mut leftovers: Vec<(u32, u32, &StepParts<'_>)> = Vec::new();
        self.out.push_str("<nav>");
        for sub in layout.keys() {
            let _ = write!(self.out, "<a href=\"#subtask-{sub}\">subtask {sub}</a>");
        }
        let has_leftovers = layout
            .values()
            .flat_map(BTreeMap::values)
            .any(|p| p.view.is_none());
        if has_leftovers {
            self.out
                .push_str("<a href=\"#after-last-step\">after the last step</a>");
        }
        self.out.push_str("</nav>\n");
        for (sub, steps) in &layout {
            self.subtask_header(*sub, records.get(sub).copied());
            for (step, parts) in steps {
                if parts.view.is_some() {
                    self.step(*sub, *step, parts)?;
                } else {
                    leftovers.push((*sub, *step, parts));
                }
            }
            self.out.push_str("</section>\n");
        }
        if !leftovers.is_empty() {
            self.out.push_str(
                "<section id=\"after-last-step\">\n<h2>After the last step</h2>\n\
                 <p class=\"meta\">Decisions and exchanges of steps without a step view (such as \
                 calls made after the last step).</p>\n",
            );
            for (sub, step, parts) in leftovers {
                let _ = writeln!(
                    self.out,
                    "<section class=\"step\" data-subtask=\"{sub}\" data-step=\"{step}\">\
                     <h3>Subtask {sub} · step {step}</h3>"
                );
                self.step_body(parts)?;
                self.out.push_str("</section>\n");
            }
            self.out.push_str("</section>\n");
        }
        let _ = write!(self.out, "<script>{SCRIPT}</script>\n</body>\n</html>\n");
        Ok(())
    }

    fn subtask_header(&mut self, sub: u32, rec: Option<&SubtaskRecord>) {
        let o = &mut self.out;
        let Some(s) = rec else {
            let _ = writeln!(
                o,
                "<section class=\"subtask\" id=\"subtask-{sub}\" data-subtask=\"{sub}\">\n\
                 <h2>Subtask {sub}</h2>\n<p class=\"meta\">No result recorded for this subtask \
                 (the episode ended before it finished).</p>"
            );
            return;
        };
        let _ = writeln!(
            o,
            "<section class=\"subtask\" id=\"subtask-{sub}\" data-subtask=\"{sub}\">\n\
             <h2>Subtask {sub} · {} · {}</h2>",
            s.goal_type.as_str(),
            esc(&s.goal)
        );
        let success = match s.success {
            Some(true) => "yes".to_owned(),
            Some(false) => "no".to_owned(),
            None => "not scored (goal unreachable from the start)".to_owned(),
        };
        let mut rows: Vec<(&str, String)> = vec![
            ("success", success),
            (
                "SPL",
                s.spl.map_or_else(|| "–".into(), |v| format!("{v:.3}")),
            ),
            ("end", crate::store::enum_name(&s.end)),
            ("steps", format!("{} of {}", s.steps, s.budget)),
            ("path", format!("{:.2} m", s.path_m)),
            (
                "shortest path",
                s.d_gt_m.map_or_else(|| "–".into(), |v| format!("{v:.2} m")),
            ),
            (
                "final distance",
                s.final_distance_m
                    .map_or_else(|| "–".into(), |v| format!("{v:.2} m")),
            ),
            (
                "final confidence",
                s.final_confidence
                    .map_or_else(|| "–".into(), |v| format!("{v:.0}")),
            ),
            ("forced", if s.forced { "yes" } else { "no" }.to_owned()),
        ];
        if s.chosen_instance.is_some() {
            rows.push((
                "chosen object",
                format!(
                    "{} ({})",
                    opt(s.chosen_instance),
                    match s.chosen_correct {
                        Some(true) => "a goal instance",
                        Some(false) => "not a goal instance",
                        None => "unknown",
                    }
                ),
            ));
        }
        if let Some(a) = &s.answer {
            rows.push(("answer", a.clone()));
        }
        if let Some(a) = &s.reference_answer {
            rows.push(("reference answer", a.clone()));
        }
        rows.push((
            "VLM",
            format!(
                "{} calls, {} prompt + {} completion tokens, {:.3} s",
                s.vlm.total_calls(),
                s.vlm.prompt_tokens,
                s.vlm.completion_tokens,
                s.vlm.latency_s
            ),
        ));
        o.push_str("<table class=\"kv\">");
        for (k, v) in rows {
            let _ = write!(o, "<tr><th>{k}</th><td>{}</td></tr>", esc(&v));
        }
        o.push_str("</table>\n");
    }

    fn step(&mut self, sub: u32, step: u32, parts: &StepParts<'_>) -> Result<(), PageError> {
        let _ = writeln!(
            self.out,
            "<section class=\"step\" id=\"step-{step}\" data-subtask=\"{sub}\" data-step=\"{step}\">\
             <h3>Step {step}</h3>"
        );
        if let Some(v) = parts.view {
            let _ = write!(
                self.out,
                "<p class=\"meta\">position ({:.2}, {:.2}, {:.2}) m · heading {:.0}°</p>\n<div class=\"sight\">",
                v.position[0],
                v.position[1],
                v.position[2],
                v.yaw_rad.to_degrees()
            );
            for (what, hash) in [("forward view", &v.view), ("top-down map", &v.map)] {
                self.out.push_str("<figure>");
                match hash {
                    Some(h) => {
                        self.images
                            .show(&mut self.out, h, &format!("{what}, step {step}"))?;
                        let _ = write!(
                            self.out,
                            "<figcaption>{what} · <code>{}</code></figcaption>",
                            esc(short(h))
                        );
                    }
                    None => {
                        let _ = write!(
                            self.out,
                            "<em class=\"missing\">image not stored</em><figcaption>{what}</figcaption>"
                        );
                    }
                }
                self.out.push_str("</figure>");
            }
            self.out.push_str("</div>\n");
        }
        self.step_body(parts)?;
        self.out.push_str("</section>\n");
        Ok(())
    }

    fn step_body(&mut self, parts: &StepParts<'_>) -> Result<(), PageError> {
        if !parts.decisions.is_empty() {
            self.decisions(&parts.decisions);
        }
        for x in &parts.exchanges {
            self.exchange(x)?;
        }
        Ok(())
    }

    fn decisions(&mut self, rows: &[&DecisionRow]) {
        let o = &mut self.out;
        o.push_str(
            "<h4>Decisions of this step</h4>\n<p class=\"meta\">As parsed from the decision and \
             validation calls below; the potentials are the values shown with the frontiers, the \
             chosen frontier highlighted.</p>\n<table class=\"decisions\"><tr><th>attempt</th><th>choice</th>\
             <th>confidence</th><th>verdict</th><th>reason</th><th>potentials shown</th></tr>\n",
        );
        for d in rows {
            let _ = write!(
                o,
                "<tr><td class=\"num\">{}</td><td>{}</td><td class=\"num\">{}</td><td>{}</td><td>{}</td><td>",
                d.attempt,
                esc(&d.choice),
                d.confidence
                    .map_or_else(|| "–".into(), |c| format!("{c:.0}")),
                esc(d.verdict.as_deref().unwrap_or("–")),
                esc(&d.reason)
            );
            if d.potentials.is_empty() {
                o.push('–');
            } else {
                let chosen = d
                    .choice
                    .strip_prefix("frontier ")
                    .and_then(|f| f.parse::<u32>().ok());
                o.push_str("<table class=\"potentials\"><tr><th>frontier</th><th>value</th></tr>");
                for (f, v) in &d.potentials {
                    let class = if chosen == Some(*f) {
                        " class=\"chosen\""
                    } else {
                        ""
                    };
                    let _ = write!(
                        o,
                        "<tr{class}><td class=\"num\">{f}</td><td class=\"num\">{v:.3}</td></tr>"
                    );
                }
                o.push_str("</table>");
            }
            o.push_str("</td></tr>\n");
        }
        o.push_str("</table>\n");
    }

    fn exchange(&mut self, x: &ExchangeRecord) -> Result<(), PageError> {
        let failed = x.status != "ok";
        let decision = x.kind.starts_with("decision") || x.kind == "validate";
        let _ = writeln!(
            self.out,
            "<details class=\"exchange{}\" id=\"seq-{seq}\" data-seq=\"{seq}\" data-kind=\"{kind}\"{}>\n\
             <summary>#{seq} · {kind} · {call} · {status} · {lat:.3} s · {pt}+{ct} tokens · {n}</summary>",
            if failed { " error" } else { "" },
            if decision || failed { " open" } else { "" },
            seq = x.seq,
            kind = esc(&x.kind),
            call = esc(&x.call),
            status = esc(&x.status),
            lat = x.latency_s,
            pt = x.prompt_tokens,
            ct = x.completion_tokens,
            n = match x.image_hashes.len() {
                1 => "1 image".to_owned(),
                n => format!("{n} images"),
            },
        );
        let _ = writeln!(
            self.out,
            "<table class=\"kv\"><tr><th>seq</th><td>{}</td></tr><tr><th>call</th><td>{}</td></tr>\
             <tr><th>kind</th><td>{}</td></tr><tr><th>status</th><td>{}</td></tr>\
             <tr><th>latency</th><td>{:.3} s</td></tr><tr><th>tokens</th><td>{} prompt + {} completion</td></tr>\
             <tr><th>request hash</th><td><code>{}</code></td></tr>\
             <tr><th>images</th><td>{}</td></tr></table>",
            x.seq,
            esc(&x.call),
            esc(&x.kind),
            esc(&x.status),
            x.latency_s,
            x.prompt_tokens,
            x.completion_tokens,
            if x.request_hash.is_empty() {
                "– (the run had no cassette)".to_owned()
            } else {
                esc(&x.request_hash)
            },
            if x.image_hashes.is_empty() {
                "none".to_owned()
            } else {
                x.image_hashes
                    .iter()
                    .enumerate()
                    .map(|(i, h)| format!("{} <code>{}</code>", i + 1, esc(h)))
                    .collect::<Vec<_>>()
                    .join("<br>")
            }
        );
        let _ = write!(
            self.out,
            "<h4>Prompt</h4>\n<pre class=\"prompt\" data-seq=\"{}\">\n",
            x.seq
        );
        let placed = self.prompt(x)?;
        self.out.push_str("</pre>\n");
        if let Some(extra) = x.image_hashes.get(placed..).filter(|e| !e.is_empty()) {
            tracing::warn!(
                seq = x.seq,
                placeholders = placed,
                images = x.image_hashes.len(),
                "exchange has more image hashes than placeholders"
            );
            self.out
                .push_str("<p class=\"meta\">Images sent without a placeholder in the text: ");
            for h in extra {
                let _ = write!(
                    self.out,
                    "<code data-extra-hash=\"{}\">{}</code> ",
                    attr(h),
                    esc(h)
                );
            }
            self.out.push_str("</p>\n");
        }
        let _ = write!(
            self.out,
            "<h4>Answer</h4>\n<pre class=\"answer\" data-seq=\"{}\">\n",
            x.seq
        );
        escape_into(&mut self.out, &x.response_text);
        self.out.push_str("</pre>\n</details>\n");
        Ok(())
    }

    /// The prompt text escaped, each `<image n>` placeholder that has a hash as its image.
    /// Returns how many images were placed.
    fn prompt(&mut self, x: &ExchangeRecord) -> Result<usize, PageError> {
        let mut rest = x.prompt_text.as_str();
        let mut n = 0usize;
        while n < x.image_hashes.len() {
            let ph = image_placeholder(n + 1);
            let Some(at) = rest.find(&ph) else {
                break;
            };
            escape_into(&mut self.out, &rest[..at]);
            let hash = &x.image_hashes[n];
            let _ = write!(
                self.out,
                "<span class=\"im\" data-n=\"{}\" data-hash=\"{}\"><kbd>{}</kbd>",
                n + 1,
                attr(hash),
                esc(&ph)
            );
            self.images.show(
                &mut self.out,
                hash,
                &format!("image {} of exchange {}", n + 1, x.seq),
            )?;
            let _ = write!(
                self.out,
                "<small>image {} · {}</small></span>",
                n + 1,
                esc(short(hash))
            );
            rest = &rest[at + ph.len()..];
            n += 1;
        }
        escape_into(&mut self.out, rest);
        Ok(n)
    }
}

#[cfg(test)]
mod tests;
