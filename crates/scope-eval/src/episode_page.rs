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
    DecisionRow, EpisodeRecord, EpisodeStatus, ExchangeRecord, StepView, SubtaskEnd, SubtaskRecord,
};
use scope_vlm::transcript::image_placeholder;
use std::collections::{BTreeMap, BTreeSet, HashMap};
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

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

fn missing(out: &mut String, hash: &str) {
    let _ = write!(
        out,
        "<em class=\"missing\" data-hash=\"{}\">image not stored</em>",
        attr(hash)
    );
}

fn bad_type(out: &mut String, hash: &str) {
    let _ = write!(
        out,
        "<em class=\"missing\" data-hash=\"{}\">image stored with an unexpected type, not shown</em>",
        attr(hash)
    );
}

/// `image/<subtype>` with a plain subtype: safe inside a `data:` URL in an attribute.
fn safe_mime(mime: &str) -> bool {
    mime.strip_prefix("image/").is_some_and(|s| {
        !s.is_empty()
            && s.bytes()
                .all(|b| b.is_ascii_alphanumeric() || matches!(b, b'.' | b'+' | b'-'))
    })
}

/// The first 12 characters of a hash (all of it when shorter).
fn short(hash: &str) -> &str {
    hash.get(..12).unwrap_or(hash)
}

/// Appends `s` escaped for HTML text or a quoted attribute value: `& < > " '`, a CR (which
/// HTML would turn into a line feed), other control characters but tab and line feed, and a
/// colon before a slash (so no `http://` appears in the page).
fn escape_into(out: &mut String, s: &str) {
    let mut chars = s.chars().peekable();
    while let Some(c) = chars.next() {
        match c {
            '&' => out.push_str("&amp;"),
            '<' => out.push_str("&lt;"),
            '>' => out.push_str("&gt;"),
            '"' => out.push_str("&quot;"),
            '\'' => out.push_str("&#39;"),
            ':' if chars.peek() == Some(&'/') => out.push_str("&#58;"),
            '\n' | '\t' => out.push(c),
            c if c.is_control() => {
                let _ = write!(out, "&#{};", u32::from(c));
            }
            c => out.push(c),
        }
    }
}

/// `s` escaped ([`escape_into`]).
fn esc(s: &str) -> String {
    let mut out = String::with_capacity(s.len() + 8);
    escape_into(&mut out, s);
    out
}

/// `s` escaped for a quoted attribute value (the same escaping as text).
fn attr(s: &str) -> String {
    esc(s)
}

/// Appends the standard base64 (with padding) of `data`.
fn base64_into(out: &mut String, data: &[u8]) {
    const ALPHABET: &[u8; 64] = b"ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/";
    out.reserve(data.len().div_ceil(3) * 4);
    for chunk in data.chunks(3) {
        let b = [
            chunk[0],
            chunk.get(1).copied().unwrap_or(0),
            chunk.get(2).copied().unwrap_or(0),
        ];
        let n = (u32::from(b[0]) << 16) | (u32::from(b[1]) << 8) | u32::from(b[2]);
        let sextet = |shift: u32| char::from(ALPHABET[((n >> shift) & 63) as usize]);
        out.push(sextet(18));
        out.push(sextet(12));
        out.push(if chunk.len() > 1 { sextet(6) } else { '=' });
        out.push(if chunk.len() > 2 { sextet(0) } else { '=' });
    }
}

fn end_name(end: SubtaskEnd) -> &'static str {
    match end {
        SubtaskEnd::Reached => "reached",
        SubtaskEnd::Answered => "answered",
        SubtaskEnd::Budget => "budget",
        SubtaskEnd::AttemptsExhausted => "attempts-exhausted",
        SubtaskEnd::NoOptions => "no-options",
        SubtaskEnd::RejectedAtLimit => "rejected-at-limit",
        SubtaskEnd::Unreachable => "unreachable",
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
            ("end", end_name(s.end).to_owned()),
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
            esc(&x.request_hash),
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
mod tests {
    use super::*;
    use scope_runtime::record::VlmUsage;
    use scope_runtime::spec::{Benchmark, GoalKindTag};

    /// The prompt text and image hashes of exchange `seq` as a reader of the page gets them.
    fn extract(html: &str, seq: u32) -> (String, Vec<String>) {
        let open = format!("<pre class=\"prompt\" data-seq=\"{seq}\">\n");
        let start = html.find(&open).unwrap() + open.len();
        let end = start + html[start..].find("</pre>").unwrap();
        let mut body = &html[start..end];
        let (mut text, mut hashes) = (String::new(), Vec::new());
        while let Some(at) = body.find("<span class=\"im\"") {
            text.push_str(&unescape(&body[..at]));
            let close = at + body[at..].find("</span>").unwrap();
            let el = &body[at..close];
            let n: usize = attr_of(el, "data-n").parse().unwrap();
            text.push_str(&format!("<image {n}>"));
            hashes.push(attr_of(el, "data-hash"));
            body = &body[close + "</span>".len()..];
        }
        text.push_str(&unescape(body));
        (text, hashes)
    }

    fn attr_of(el: &str, name: &str) -> String {
        let key = format!("{name}=\"");
        let s = el.find(&key).unwrap() + key.len();
        let e = s + el[s..].find('"').unwrap();
        unescape(&el[s..e])
    }

    fn unescape(s: &str) -> String {
        assert!(!s.contains('<'), "markup left in text: {s}");
        let mut out = String::new();
        let mut rest = s;
        while let Some(at) = rest.find('&') {
            out.push_str(&rest[..at]);
            let semi = at + rest[at..].find(';').unwrap();
            let ent = &rest[at + 1..semi];
            out.push(match ent {
                "amp" => '&',
                "lt" => '<',
                "gt" => '>',
                "quot" => '"',
                n => char::from_u32(n.strip_prefix('#').unwrap().parse().unwrap()).unwrap(),
            });
            rest = &rest[semi + 1..];
        }
        out.push_str(rest);
        out
    }

    fn exchange(seq: u32, step: u32, prompt: &str, hashes: &[&str]) -> ExchangeRecord {
        ExchangeRecord {
            seq,
            subtask: 0,
            step,
            call: format!("potential f{seq} #1"),
            kind: "potential".into(),
            latency_s: 0.25,
            prompt_tokens: 100,
            completion_tokens: 7,
            status: "ok".into(),
            response_text: "<answer value=\"3\"> & 'so' on".into(),
            prompt_text: prompt.into(),
            image_hashes: hashes.iter().map(|h| (*h).to_owned()).collect(),
            request_hash: "ab".repeat(32),
        }
    }

    fn episode() -> EpisodeRecord {
        let sub = SubtaskRecord {
            episode_index: 3,
            episode_id: "ep-3".into(),
            scene: "gen-7".into(),
            subtask: 0,
            goal_type: GoalKindTag::Object,
            goal: "bed <king>".into(),
            success: Some(true),
            spl: Some(0.5),
            d_gt_m: Some(2.0),
            final_distance_m: Some(0.4),
            path_m: 4.0,
            steps: 2,
            budget: 10,
            end: SubtaskEnd::Reached,
            chosen_instance: Some(4),
            chosen_correct: Some(true),
            final_confidence: Some(80.0),
            forced: false,
            answer: None,
            reference_answer: None,
            trajectory: vec![[0.0; 3]],
            decisions: vec![DecisionRow {
                step: 1,
                attempt: 1,
                choice: "frontier 2".into(),
                confidence: Some(70.0),
                verdict: Some("confirm".into()),
                reason: "it <looks> right".into(),
                potentials: vec![(1, 0.25), (2, 0.75)],
            }],
            vlm: VlmUsage::default(),
            agent_map_png: None,
        };
        let h = |c: char| c.to_string().repeat(64);
        EpisodeRecord {
            index: 3,
            id: "ep-3".into(),
            scene: "gen-7".into(),
            benchmark: Benchmark::Goat,
            status: EpisodeStatus::Finished,
            subtasks: vec![sub],
            steps: 2,
            wall_s: 1.0,
            map_bytes: 0,
            exchanges: vec![
                exchange(
                    1,
                    1,
                    "\nSee <image 1> & <image 2> then \"<image 1>\" http://x\r\n",
                    &[&h('a'), &h('b')],
                ),
                exchange(0, 0, "plain <b>bold</b> <image 1>", &[&h('a')]),
                exchange(2, 9, "after the end <image 1>", &[&h('c')]),
                exchange(3, 1, "no images, literal <image 1>", &[]),
            ],
            views: vec![
                StepView {
                    subtask: 0,
                    step: 0,
                    position: [0.0; 3],
                    yaw_rad: 0.0,
                    view: Some(h('a')),
                    map: None,
                },
                StepView {
                    subtask: 0,
                    step: 1,
                    position: [1.0; 3],
                    yaw_rad: 1.0,
                    view: Some(h('d')),
                    map: Some(h('b')),
                },
            ],
            images: Vec::new(),
        }
    }

    fn store_of(hashes: &[char]) -> HashMap<String, StoredImage> {
        hashes
            .iter()
            .map(|c| {
                (
                    c.to_string().repeat(64),
                    StoredImage {
                        mime: "image/jpeg".into(),
                        data: vec![*c as u8, 0, 255, 1],
                    },
                )
            })
            .collect()
    }

    #[test]
    fn base64_matches_the_standard_vectors() {
        for (plain, enc) in [
            ("", ""),
            ("f", "Zg=="),
            ("fo", "Zm8="),
            ("foo", "Zm9v"),
            ("foob", "Zm9vYg=="),
            ("fooba", "Zm9vYmE="),
            ("foobar", "Zm9vYmFy"),
        ] {
            let mut s = String::new();
            base64_into(&mut s, plain.as_bytes());
            assert_eq!(s, enc);
        }
        let mut s = String::new();
        base64_into(&mut s, &[0xfb, 0xff, 0xbf]);
        assert_eq!(s, "+/+/");
    }

    #[test]
    fn episode_page_prompts_round_trip_exactly_with_their_image_hashes() {
        let ep = episode();
        let store = store_of(&['a', 'b', 'c', 'd']);
        let mut asked = Vec::new();
        let html = render_episode_page("run-1", &ep, |h: &str| {
            asked.push(h.to_owned());
            Ok::<_, std::convert::Infallible>(store.get(h).cloned())
        })
        .unwrap();
        for x in &ep.exchanges {
            let (text, hashes) = extract(&html, x.seq);
            assert_eq!(text, x.prompt_text, "exchange {}", x.seq);
            assert_eq!(hashes, x.image_hashes, "exchange {}", x.seq);
            assert!(html.contains(&format!("data-seq=\"{}\"", x.seq)));
        }
        // Each distinct image is read and inlined once.
        let distinct: BTreeSet<&String> = asked.iter().collect();
        assert_eq!(distinct.len(), asked.len(), "{asked:?}");
        for c in ['a', 'b', 'c', 'd'] {
            let h = c.to_string().repeat(64);
            assert_eq!(html.matches(&format!("id=\"img-{h}\"")).count(), 1, "{c}");
        }
        assert!(html.contains("data-same-as=\"img-"));
        assert!(html.contains(&format!("image 1 · {}", "a".repeat(12))));
        assert!(!html.contains("http://") && !html.contains("https://"));
        assert!(!html.contains("<script src"));
        assert!(!html.contains("<answer"), "answers are escaped");
        assert!(html.contains("&lt;answer value=&quot;3&quot;&gt; &amp; &#39;so&#39; on"));
        // Organised by step, with the after-the-end exchange last.
        let step1 = html.find("id=\"step-1\"").unwrap();
        let after = html.find("id=\"after-last-step\"").unwrap();
        assert!(html.find("id=\"step-0\"").unwrap() < step1 && step1 < after);
        assert!(html.find("data-seq=\"2\"").unwrap() > after);
        assert!(html.find("data-seq=\"3\"").unwrap() < after);
        assert!(html.find("data-seq=\"1\"").unwrap() < html.find("data-seq=\"3\"").unwrap());
        // Decisions with their potentials, the chosen frontier marked.
        assert!(html.contains(
            "<tr class=\"chosen\"><td class=\"num\">2</td><td class=\"num\">0.750</td></tr>"
        ));
        assert!(html.contains("it &lt;looks&gt; right"));
        assert!(html.contains("Subtask 0 · object · bed &lt;king&gt;"));
    }

    #[test]
    fn images_that_were_not_stored_are_named_by_hash() {
        let ep = episode();
        let html = render_episode_page("run-1", &ep, |_: &str| {
            Ok::<_, std::convert::Infallible>(None)
        })
        .unwrap();
        assert!(!html.contains("<img"));
        assert!(html.contains("image not stored"));
        for x in &ep.exchanges {
            let (text, hashes) = extract(&html, x.seq);
            assert_eq!(text, x.prompt_text);
            assert_eq!(hashes, x.image_hashes);
        }
    }

    #[test]
    fn a_failing_lookup_is_a_typed_error_and_odd_types_are_not_inlined() {
        let ep = episode();
        let e = render_episode_page("r", &ep, |_: &str| Err("disk on fire")).unwrap_err();
        assert!(matches!(&e, PageError::Image { message, .. } if message == "disk on fire"));
        let html = render_episode_page("r", &ep, |_: &str| {
            Ok::<_, std::convert::Infallible>(Some(StoredImage {
                mime: "text/html\"><script>".into(),
                data: vec![1],
            }))
        })
        .unwrap();
        assert!(!html.contains("<img") && !html.contains("text/html"));
        assert!(html.contains("unexpected type"));
    }

    #[test]
    fn pages_are_written_one_per_episode() {
        let dir = tempfile::tempdir().unwrap();
        let mut a = episode();
        let mut b = episode();
        a.index = 0;
        b.index = 1;
        let files = write_episode_pages(&dir.path().join(PAGES_DIR), "r", &[a, b], |_: &str| {
            Ok::<_, std::convert::Infallible>(None)
        })
        .unwrap();
        assert_eq!(
            files,
            vec![
                dir.path().join("episodes/0.html"),
                dir.path().join("episodes/1.html")
            ]
        );
        assert!(
            std::fs::read_to_string(&files[1])
                .unwrap()
                .contains("Episode 1")
        );
    }
}
