//! The configuration of one run, resolved in one place for `scope eval` and the daemon.
//!
//! Layers, each over the one before: the built-in defaults, the operator's file and `--set`
//! overrides, the variant's file ([`scope_agent::variants`]: built in, or read from the
//! operator's `eval.variants_dir`), the submitter's own overrides, then the submitter's choices
//! of parallelism, schedule and VLM backend.
//!
//! Who submits decides what the overrides may touch ([`Submitter`]). The operator (the person at
//! `scope eval`, or the one who started `scope serve`) may set anything. A client of the daemon
//! may change only what a run is about — the agent, map, method, scene and episode generation,
//! surrogate and sampling settings, image sizes — never where the VLM endpoint is, which key is
//! sent, what the gateway allows, where files are written or read, or the daemon and telemetry
//! settings. Each client override is parsed by the same TOML parser that applies it (inline
//! tables, quoted and dotted keys, whitespace), and every leaf it would change is checked against
//! [`scope_core::config::RUN_OVERRIDABLE`]; so no spelling of a key reaches what the list leaves
//! out.

use scope_agent::variants::{VariantError, VariantSet};
use scope_core::config::{
    ConfigError, DEFAULT_VARIANTS_DIR, Schedule, ScopeConfig, parse_override, run_may_set,
};
use std::path::Path;

/// Who submitted a run, which decides what its overrides may change.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Submitter {
    /// The operator: `scope eval`, or the daemon's own configuration. Anything goes.
    Operator,
    /// A client of the daemon: only [`scope_core::config::RUN_OVERRIDABLE`] keys.
    Client,
}

/// The VLM backend a run asks for.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum VlmChoice {
    /// The in-process surrogate.
    Surrogate,
    /// The operator's OpenAI-compatible endpoint (`vlm.openai.*`, from the operator's
    /// configuration only).
    Openai,
    /// Answers from the operator's cassette only (`vlm.gateway.cassette_path`).
    Replay,
}

impl VlmChoice {
    /// Parses `surrogate`, `openai` or `replay`; `None` for anything else.
    pub fn parse(name: &str) -> Option<Self> {
        match name {
            "surrogate" => Some(Self::Surrogate),
            "openai" => Some(Self::Openai),
            "replay" => Some(Self::Replay),
            _ => None,
        }
    }
}

/// What the submitter chose for one run.
#[derive(Clone, Copy, Debug)]
pub struct RunChoices<'a> {
    /// Method variant: a built-in one or a file of the operator's `eval.variants_dir`.
    pub variant: &'a str,
    /// The submitter's `section.key=value` overrides, in order.
    pub sets: &'a [String],
    /// Episodes at once (`runtime.parallel_episodes`); at least 1.
    pub parallel: Option<u32>,
    /// Schedule.
    pub schedule: Option<Schedule>,
    /// VLM backend.
    pub vlm: Option<VlmChoice>,
}

/// The operator's base layers.
#[derive(Clone, Copy, Debug, Default)]
pub struct OperatorLayers<'a> {
    /// The operator's config file.
    pub file: Option<&'a Path>,
    /// The operator's overrides (always trusted).
    pub sets: &'a [String],
}

/// Why a run's configuration could not be resolved.
#[derive(Debug, thiserror::Error)]
pub enum RunConfigError {
    /// The variant is neither built in nor a file of `eval.variants_dir`.
    #[error("unknown variant `{name}` (known: {known})")]
    UnknownVariant {
        /// The name given.
        name: String,
        /// The known names, comma-separated.
        known: String,
    },
    /// A client override touches a key a run may not change.
    #[error(
        "set[{index}] `{arg}`: `{key}` is the daemon operator's setting, not a run's (a run may \
         change: {allowed})"
    )]
    Reserved {
        /// Index of the override in the submission's `set`.
        index: usize,
        /// The override as sent.
        arg: String,
        /// The first key (dotted, as parsed) that it may not change.
        key: String,
        /// The allow-list, comma-separated.
        allowed: String,
    },
    /// A client override that is not `section.key=value`.
    #[error("set[{index}]: {source}")]
    BadOverride {
        /// Index of the override in the submission's `set`.
        index: usize,
        /// The parser's error.
        source: ConfigError,
    },
    /// A variant file could not be read.
    #[error(transparent)]
    Variants(#[from] VariantError),
    /// `parallel` is 0.
    #[error("parallel: must be at least 1")]
    ZeroParallel,
    /// The layered configuration is invalid (the message names the key and its layer).
    #[error(transparent)]
    Config(#[from] ConfigError),
}

impl RunConfigError {
    /// The request field the error is about (`variant`, `set[2]`, `parallel`, `set`), for an
    /// HTTP 400 that names it.
    pub fn field(&self) -> String {
        match self {
            Self::UnknownVariant { .. } | Self::Variants(_) => "variant".to_owned(),
            Self::Reserved { index, .. } | Self::BadOverride { index, .. } => {
                format!("set[{index}]")
            }
            Self::ZeroParallel => "parallel".to_owned(),
            Self::Config(_) => "set".to_owned(),
        }
    }
}

/// The variants a run of `cfg` can name: the built-in ones and the files of its
/// `eval.variants_dir` (the default directory may be missing).
///
/// # Errors
/// [`RunConfigError::Variants`] naming the directory or file.
pub fn variants_of(cfg: &ScopeConfig) -> Result<VariantSet, RunConfigError> {
    let dir = Path::new(cfg.eval.variants_dir.trim());
    let tolerated = cfg.eval.variants_dir == DEFAULT_VARIANTS_DIR && !dir.is_dir();
    if dir.as_os_str().is_empty() || tolerated {
        return Ok(VariantSet::built_in()?);
    }
    Ok(VariantSet::load(Some(dir))?)
}

/// Checks a client's overrides against the allow-list, as the configuration parser reads them.
///
/// # Errors
/// [`RunConfigError::BadOverride`] for an override that does not parse,
/// [`RunConfigError::Reserved`] naming the first leaf outside the allow-list.
pub fn check_client_sets(sets: &[String]) -> Result<(), RunConfigError> {
    for (index, arg) in sets.iter().enumerate() {
        let parsed =
            parse_override(arg).map_err(|source| RunConfigError::BadOverride { index, source })?;
        for leaf in parsed.leaf_paths() {
            if !run_may_set(&leaf) {
                return Err(RunConfigError::Reserved {
                    index,
                    arg: arg.clone(),
                    key: leaf.join("."),
                    allowed: scope_core::config::RUN_OVERRIDABLE.join(", "),
                });
            }
        }
    }
    Ok(())
}

/// Resolves one run's configuration (module docs: the layers and the trust rule).
///
/// # Errors
/// See [`RunConfigError`]: an unknown variant, a client override outside the allow-list, a
/// zero `parallel`, or an invalid configuration (naming the key and the layer).
pub fn resolve_run_config(
    operator: OperatorLayers<'_>,
    choices: &RunChoices<'_>,
    who: Submitter,
) -> Result<ScopeConfig, RunConfigError> {
    // Where the variant files are is the operator's setting: their layers, and for the
    // operator's own runs also their overrides.
    let mut trusted: Vec<String> = operator.sets.to_vec();
    if who == Submitter::Operator {
        trusted.extend(choices.sets.iter().cloned());
    }
    let variants = variants_of(&ScopeConfig::load(operator.file, &trusted)?)?;
    let variant = variants
        .get(choices.variant)
        .ok_or_else(|| RunConfigError::UnknownVariant {
            name: choices.variant.to_owned(),
            known: variants.names().join(", "),
        })?;
    if who == Submitter::Client {
        check_client_sets(choices.sets)?;
    }
    let mut all: Vec<String> = operator.sets.to_vec();
    all.extend(variant.overrides());
    all.extend(choices.sets.iter().cloned());
    if let Some(p) = choices.parallel {
        if p == 0 {
            return Err(RunConfigError::ZeroParallel);
        }
        all.push(format!("runtime.parallel_episodes={p}"));
    }
    if let Some(s) = choices.schedule {
        let name = match s {
            Schedule::Concurrent => "concurrent",
            Schedule::Serial => "serial",
        };
        all.push(format!("runtime.schedule=\"{name}\""));
    }
    match choices.vlm {
        Some(VlmChoice::Surrogate) => all.push("vlm.backend=\"surrogate\"".into()),
        Some(VlmChoice::Openai) => all.push("vlm.backend=\"openai\"".into()),
        Some(VlmChoice::Replay) => all.push("vlm.gateway.cassette=\"replay\"".into()),
        None => {}
    }
    Ok(ScopeConfig::load(operator.file, &all)?)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn client(sets: &[&str]) -> Result<ScopeConfig, RunConfigError> {
        let sets: Vec<String> = sets.iter().map(|s| (*s).to_owned()).collect();
        resolve_run_config(
            OperatorLayers::default(),
            &RunChoices {
                variant: "scope",
                sets: &sets,
                parallel: None,
                schedule: None,
                vlm: None,
            },
            Submitter::Client,
        )
    }

    #[test]
    fn every_spelling_of_a_reserved_key_is_refused() {
        for arg in [
            r#"vlm.openai={base_url="http://127.0.0.1:9/v1"}"#,
            r#"vlm.openai.base_url="http://127.0.0.1:9/v1""#,
            r#"vlm = {openai = {base_url = "http://127.0.0.1:9/v1"}}"#,
            r#"vlm={temperature=0.5,openai={base_url="http://127.0.0.1:9/v1"}}"#,
            r#""vlm"."openai".base_url="http://127.0.0.1:9/v1""#,
            r#"'vlm'.'openai'.'base_url'="http://127.0.0.1:9/v1""#,
            r#" vlm . openai . base_url = "http://127.0.0.1:9/v1""#,
            r#"vlm	.openai.api_key_env="HOME""#,
            r#"vlm.gateway={cassette="record",cassette_path="/any/path"}"#,
            r#"vlm.gateway.cassette_path="/any/path""#,
            r#"vlm = { gateway = { cassette_path = "/x" } }"#,
            r#"vlm.prompts_dir="/etc""#,
            r#"vlm.gateway.max_concurrent=100000"#,
            r#"daemon.bind="0.0.0.0:1""#,
            r#"daemon={bind="0.0.0.0:1"}"#,
            r#"telemetry.otlp_endpoint="http://127.0.0.1:9/v1/traces""#,
            r#"runtime.transport.fd_limit=1"#,
            r#"eval.max_failed_call_ratio=1.0"#,
            r#"vlm.openai={}"#,
        ] {
            match client(&[arg]) {
                Err(RunConfigError::Reserved { index: 0, key, .. }) => {
                    let first = key.split('.').next().unwrap_or_default();
                    assert!(
                        ["vlm", "daemon", "telemetry", "runtime", "eval"].contains(&first),
                        "{arg}: {key}"
                    );
                }
                other => panic!("{arg}: expected a refusal, got {other:?}"),
            }
        }
    }

    #[test]
    fn run_settings_pass_and_apply() {
        let cfg = client(&[
            r#"vlm.surrogate.profile="oracle""#,
            "agent.image_width=96",
            "agent = { image_height = 96 }",
            r#"vlm={temperature=0.2}"#,
            "method.policy.max_attempts=4",
        ])
        .unwrap();
        assert_eq!(cfg.agent.image_width, 96);
        assert_eq!(cfg.agent.image_height, 96);
        assert!((cfg.vlm.temperature - 0.2).abs() < 1e-6);
        assert_eq!(cfg.method.policy.max_attempts, 4);
        // An inline table merges: the rest of [vlm] (the operator's endpoint) is untouched.
        assert_eq!(cfg.vlm.openai, ScopeConfig::default().vlm.openai);
    }

    #[test]
    fn the_operator_may_set_anything_and_errors_name_their_field() {
        let sets = vec![r#"vlm.openai.base_url="http://127.0.0.1:9/v1""#.to_owned()];
        let choices = RunChoices {
            variant: "scope",
            sets: &sets,
            parallel: Some(3),
            schedule: Some(Schedule::Serial),
            vlm: Some(VlmChoice::Openai),
        };
        let cfg =
            resolve_run_config(OperatorLayers::default(), &choices, Submitter::Operator).unwrap();
        assert_eq!(cfg.vlm.openai.base_url, "http://127.0.0.1:9/v1");
        assert_eq!(cfg.runtime.parallel_episodes, 3);
        assert_eq!(cfg.runtime.schedule, Schedule::Serial);
        let e = resolve_run_config(
            OperatorLayers::default(),
            &RunChoices {
                variant: "nope",
                ..choices
            },
            Submitter::Operator,
        )
        .unwrap_err();
        assert_eq!(e.field(), "variant");
        let e = client(&["agent.hfov_deg=90", "daemon.bind=\"x\""]).unwrap_err();
        assert_eq!(e.field(), "set[1]");
        assert!(e.to_string().contains("`daemon.bind`"), "{e}");
        let e = client(&["no equals sign"]).unwrap_err();
        assert_eq!(e.field(), "set[0]");
        let e = client(&["agent.hfov_deg=400"]).unwrap_err();
        assert!(e.to_string().contains("agent.hfov_deg"), "{e}");
    }

    #[test]
    fn a_new_variant_file_runs_and_unknown_names_list_the_known_ones() {
        let dir = tempfile::tempdir().unwrap();
        std::fs::write(
            dir.path().join("scope-two-tries.toml"),
            "[method.policy]\nmax_attempts = 2\n",
        )
        .unwrap();
        let op = vec![format!(
            "eval.variants_dir={:?}",
            dir.path().display().to_string()
        )];
        let choices = |variant| RunChoices {
            variant,
            sets: &[],
            parallel: None,
            schedule: None,
            vlm: None,
        };
        let layers = OperatorLayers {
            file: None,
            sets: &op,
        };
        let cfg =
            resolve_run_config(layers, &choices("scope-two-tries"), Submitter::Client).unwrap();
        assert_eq!(cfg.method.policy.max_attempts, 2);
        let e = resolve_run_config(layers, &choices("nope"), Submitter::Client).unwrap_err();
        let text = e.to_string();
        assert!(
            text.contains("scope-two-tries") && text.contains("3dmem"),
            "{text}"
        );
        assert_eq!(e.field(), "variant");
        // The directory is the operator's: a client cannot point it elsewhere.
        let e = client(&[r#"eval.variants_dir="/tmp""#]).unwrap_err();
        assert!(matches!(e, RunConfigError::Reserved { .. }), "{e}");
        // An explicit directory that does not exist is an error naming it.
        let bad = vec!["eval.variants_dir=\"/no/such/variants\"".to_owned()];
        let e = resolve_run_config(
            OperatorLayers {
                file: None,
                sets: &bad,
            },
            &choices("scope"),
            Submitter::Operator,
        )
        .unwrap_err();
        assert!(e.to_string().contains("/no/such/variants"), "{e}");
    }
}
