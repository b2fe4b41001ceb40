//! `section.key=value` overrides: how they are parsed (by the TOML parser, so quoted keys,
//! dotted keys, whitespace and inline tables mean what they mean in a config file), which leaves
//! of the configuration one of them changes, and which leaves a run submitted by a client of the
//! daemon may change at all ([`RUN_OVERRIDABLE`]).
//!
//! An override's value is read as a TOML value, and as a plain string when it is not one
//! (`--set vlm.surrogate.profile=oracle`). A table value is merged into the section it names,
//! key by key, so an override changes exactly the leaves [`Override::leaf_paths`] lists and
//! nothing beside them.

use super::ConfigError;

/// One parsed override.
#[derive(Clone, Debug, PartialEq)]
pub struct Override {
    /// The key's segments, as the TOML parser reads them (`"vlm"."openai" . base_url` →
    /// `["vlm", "openai", "base_url"]`).
    pub path: Vec<String>,
    /// The value.
    pub value: toml::Value,
}

impl Override {
    /// Every leaf this override changes, as key segments: the key itself for a plain value, and
    /// for a table value each leaf below it (an empty table counts as a leaf at its own path, an
    /// array as one leaf).
    pub fn leaf_paths(&self) -> Vec<Vec<String>> {
        let mut out = Vec::new();
        leaves(&self.path, &self.value, &mut out);
        out
    }
}

fn leaves(at: &[String], value: &toml::Value, out: &mut Vec<Vec<String>>) {
    match value {
        toml::Value::Table(t) if !t.is_empty() => {
            for (k, v) in t {
                let mut p = at.to_vec();
                p.push(k.clone());
                leaves(&p, v, out);
            }
        }
        _ => out.push(at.to_vec()),
    }
}

/// Parses `section.key=value`.
///
/// # Errors
/// [`ConfigError::BadOverride`] when there is no `=`, the key is empty, or the key is not a
/// TOML key (a quoted key left open, a comment, a line break).
pub fn parse_override(arg: &str) -> Result<Override, ConfigError> {
    let bad = || ConfigError::BadOverride {
        arg: arg.to_owned(),
    };
    let (key, raw) = arg.split_once('=').ok_or_else(bad)?;
    if key.trim().is_empty() || key.contains(['\n', '\r', '#']) {
        return Err(bad());
    }
    // The key as the TOML parser reads it: a chain of single-key tables ending at the marker.
    let doc: toml::Table = toml::from_str(&format!("{key} = 0")).map_err(|_| bad())?;
    let mut path = Vec::new();
    let mut node = &doc;
    loop {
        let mut entries = node.iter();
        let (Some((k, v)), None) = (entries.next(), entries.next()) else {
            return Err(bad());
        };
        path.push(k.clone());
        match v {
            toml::Value::Table(t) => node = t,
            toml::Value::Integer(0) => break,
            _ => return Err(bad()),
        }
    }
    if path.iter().any(String::is_empty) {
        return Err(bad());
    }
    Ok(Override {
        path,
        value: parse_value(raw.trim()),
    })
}

/// A value as TOML when the whole text is one TOML value, else the text as a string.
fn parse_value(raw: &str) -> toml::Value {
    let string = || toml::Value::String(raw.to_owned());
    let Ok(mut t) = toml::from_str::<toml::Table>(&format!("v = {raw}")) else {
        return string();
    };
    match (t.len(), t.remove("v")) {
        (1, Some(v)) => v,
        _ => string(),
    }
}

/// What a run submitted by a client of the daemon may change, as key prefixes: a leaf may be set
/// when one of these is a prefix of it, segment by segment. Everything else — `daemon.*`,
/// `telemetry.*`, `vlm.openai.*` (endpoint, model, key variable), `vlm.gateway.*` (limits,
/// retries, cassette and its path), `vlm.prompts_dir`, `vlm.prices`, the eval failure guards,
/// the runtime's transport, arbiters and timeouts, whether transcripts keep their images (the
/// operator's disk) — is the operator's.
pub const RUN_OVERRIDABLE: &[&str] = &[
    "agent",
    "navigation",
    "scene",
    "render",
    "episodes",
    "map",
    "method",
    "vlm.backend",
    "vlm.image_format",
    "vlm.image_size",
    "vlm.jpeg_quality",
    "vlm.temperature",
    "vlm.top_p",
    "vlm.max_tokens",
    "vlm.judge_temperature",
    "vlm.judge_seed",
    "vlm.surrogate",
    "runtime.parallel_episodes",
    "runtime.schedule",
    "runtime.success_distance_m",
    "runtime.step_budget_min",
    "runtime.step_budget_area_factor",
    "runtime.aeqa_step_budget",
    "runtime.first_views",
    "runtime.first_view_spacing_deg",
    "runtime.views",
    "runtime.view_spacing_deg",
    "runtime.stall_steps",
    "runtime.arrive_distance_m",
    "runtime.map_px_per_cell",
    "runtime.fault",
    "eval.success_bins",
    "eval.judge_max_asks",
];

/// Whether a client's run may set the leaf at `path` ([`RUN_OVERRIDABLE`]).
pub fn run_may_set(path: &[String]) -> bool {
    RUN_OVERRIDABLE.iter().any(|rule| {
        let rule: Vec<&str> = rule.split('.').collect();
        rule.len() <= path.len() && rule.iter().zip(path).all(|(r, p)| *r == p)
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn paths(arg: &str) -> Vec<String> {
        parse_override(arg)
            .unwrap()
            .leaf_paths()
            .iter()
            .map(|p| p.join("."))
            .collect()
    }

    #[test]
    fn keys_are_read_as_toml_reads_them() {
        assert_eq!(paths("agent.hfov_deg=90"), ["agent.hfov_deg"]);
        assert_eq!(paths(r#" "agent" . 'hfov_deg' = 90"#), ["agent.hfov_deg"]);
        assert_eq!(
            paths(r#"vlm={openai={base_url="x"},temperature=0.1}"#),
            ["vlm.openai.base_url", "vlm.temperature"]
        );
        assert_eq!(paths("vlm.openai={}"), ["vlm.openai"]);
        assert_eq!(paths("vlm.prices=[1, 2]"), ["vlm.prices"]);
        let o = parse_override("vlm.surrogate.profile=oracle").unwrap();
        assert_eq!(o.value, toml::Value::String("oracle".into()));
        // A value that smuggles a second key is one string, not two keys.
        let o = parse_override("agent.hfov_deg=90\nvlm.openai.base_url=\"x\"").unwrap();
        assert!(matches!(o.value, toml::Value::String(_)), "{o:?}");
        for bad in [
            "", "=1", "noequals", "a..b=1", "\"open=1", "a #c=1", "a\nb=1", "a.\"\"=1",
        ] {
            assert!(parse_override(bad).is_err(), "{bad:?}");
        }
    }

    #[test]
    fn the_allow_list_matches_by_segment() {
        let p = |s: &str| s.split('.').map(str::to_owned).collect::<Vec<_>>();
        assert!(run_may_set(&p("agent.hfov_deg")));
        assert!(run_may_set(&p("vlm.surrogate.faults.rate_429")));
        assert!(!run_may_set(&p("vlm")));
        assert!(!run_may_set(&p("vlm.openai.base_url")));
        assert!(!run_may_set(&p("vlm.surrogate_x")));
        assert!(!run_may_set(&["vlm".into(), "surrogate.profile".into()]));
        assert!(!run_may_set(&p("daemon.bind")));
    }

    proptest! {
        /// Any bytes: a parse error or an override, never a panic; and a parsed override's
        /// leaves all start with its key.
        #[test]
        fn arbitrary_overrides_never_panic(bytes in proptest::collection::vec(any::<u8>(), 0..80)) {
            let text = String::from_utf8_lossy(&bytes);
            if let Ok(o) = parse_override(&text) {
                for leaf in o.leaf_paths() {
                    prop_assert!(leaf.starts_with(&o.path));
                }
            }
        }
    }
}
