//! Run submissions: the JSON body of `POST /api/runs`, checked and resolved into one run per
//! seed, each with its complete configuration (the daemon's base configuration, then the
//! variant's switches, then the submission's overrides).

use scope_core::config::{Schedule, ScopeConfig};
use scope_runtime::run_config::{
    OperatorLayers, RunChoices, Submitter, VlmChoice, resolve_run_config,
};
use scope_runtime::spec::Benchmark;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// What a client submits.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RunRequest {
    /// Method variant (`scope`, `3dmem`, `scope-no-pg`, `scope-no-sr`, `scope-no-fimg`,
    /// `nearest-frontier`).
    #[serde(default = "default_variant")]
    pub variant: String,
    /// `goat` or `aeqa`.
    #[serde(default = "default_benchmark")]
    pub benchmark: String,
    /// Generated episodes per run (ignored with `dataset`).
    #[serde(default = "default_episodes")]
    pub episodes: u32,
    /// A dataset instead of generated houses: a relative path below the daemon's
    /// `daemon.datasets_dir` (never a path of the client's choosing elsewhere).
    #[serde(default)]
    pub dataset: Option<PathBuf>,
    /// First seed.
    #[serde(default)]
    pub seed: u64,
    /// Runs `seed .. seed + seeds`, one run each.
    #[serde(default = "default_seeds")]
    pub seeds: u32,
    /// VLM backend: `surrogate`, `openai` or `replay` (default: the daemon's configuration).
    #[serde(default)]
    pub vlm: Option<String>,
    /// Episodes at once within the run (`runtime.parallel_episodes`).
    #[serde(default)]
    pub parallel: Option<u32>,
    /// `concurrent` or `serial`.
    #[serde(default)]
    pub schedule: Option<String>,
    /// Further `section.key=value` overrides, each limited to what a run may change
    /// (`scope_core::config::RUN_OVERRIDABLE`: never the endpoint, key, gateway, cassette,
    /// files, daemon or telemetry settings, which are the daemon operator's).
    #[serde(default)]
    pub set: Vec<String>,
}

fn default_variant() -> String {
    "scope".to_owned()
}
fn default_benchmark() -> String {
    "goat".to_owned()
}
fn default_episodes() -> u32 {
    2
}
fn default_seeds() -> u32 {
    1
}

/// What the daemon stores as a run's plan (the `plan` column): enough to rebuild the queue.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct DaemonPlan {
    /// Always `"daemon"`: the daemon resumes only its own runs.
    pub source: String,
    /// Generated episodes.
    pub episodes: u32,
    /// Dataset directory, if any (resolved below `daemon.datasets_dir`).
    pub dataset: Option<PathBuf>,
    /// The submission the run came from.
    pub request: RunRequest,
}

/// One run a submission resolved into.
#[derive(Clone, Debug)]
pub struct PlannedRun {
    /// The run's seed.
    pub seed: u64,
    /// Benchmark.
    pub benchmark: Benchmark,
    /// The complete configuration.
    pub cfg: ScopeConfig,
    /// The plan to store.
    pub plan: DaemonPlan,
}

/// A submission that cannot be run (HTTP 400); the message names the field or value.
#[derive(Debug, thiserror::Error)]
#[error("{field}: {message}")]
pub struct RequestError {
    /// The offending field (`variant`, `set[2]`, ...).
    pub field: String,
    /// What is wrong.
    pub message: String,
}

fn bad(field: impl Into<String>, message: impl Into<String>) -> RequestError {
    RequestError {
        field: field.into(),
        message: message.into(),
    }
}

/// Limits a submission is checked against.
#[derive(Clone, Copy, Debug)]
pub struct Limits<'a> {
    /// Largest `episodes`.
    pub max_episodes: u32,
    /// Largest `seeds`.
    pub max_seeds: u32,
    /// `daemon.datasets_dir`: where a submission's `dataset` is looked up (`None`: submissions
    /// cannot name datasets).
    pub datasets_dir: Option<&'a Path>,
}

/// The directory a submission's `dataset` names: a relative path of plain components below
/// `root`, which must exist there (symbolic links may not lead outside `root`).
fn dataset_dir(requested: &Path, root: Option<&Path>) -> Result<PathBuf, RequestError> {
    let root = root.ok_or_else(|| {
        bad(
            "dataset",
            "this daemon serves no datasets (its operator has not set daemon.datasets_dir)",
        )
    })?;
    let plain = requested
        .components()
        .all(|c| matches!(c, std::path::Component::Normal(_)));
    if !plain || requested.as_os_str().is_empty() {
        return Err(bad(
            "dataset",
            format!(
                "`{}`: must be a relative path below the daemon's datasets directory (no `..`, \
                 no leading `/`)",
                requested.display()
            ),
        ));
    }
    let missing = || {
        bad(
            "dataset",
            format!(
                "`{}` is not a dataset directory of this daemon",
                requested.display()
            ),
        )
    };
    let root = root.canonicalize().map_err(|_| missing())?;
    let dir = root.join(requested).canonicalize().map_err(|_| missing())?;
    if !dir.starts_with(&root) || !dir.is_dir() {
        return Err(missing());
    }
    Ok(dir)
}

/// Checks `req` and resolves it over the daemon's base configuration (`base_file` and
/// `base_sets`, as given to `scope serve`) with [`resolve_run_config`] as a
/// [`Submitter::Client`]. Every run gets `runtime.live_map = true`.
///
/// # Errors
/// [`RequestError`] naming the field: unknown variant or benchmark, counts out of range, a
/// reserved or invalid override (the configuration's own message names the key), a dataset
/// directory that does not exist.
pub fn resolve(
    req: &RunRequest,
    base_file: Option<&Path>,
    base_sets: &[String],
    limits: Limits<'_>,
) -> Result<Vec<PlannedRun>, RequestError> {
    let benchmark = match req.benchmark.as_str() {
        "goat" => Benchmark::Goat,
        "aeqa" => Benchmark::Aeqa,
        other => {
            return Err(bad(
                "benchmark",
                format!("`{other}`: expected goat or aeqa"),
            ));
        }
    };
    if req.dataset.is_none() && !(1..=limits.max_episodes).contains(&req.episodes) {
        return Err(bad(
            "episodes",
            format!("{} is not in 1..={}", req.episodes, limits.max_episodes),
        ));
    }
    if !(1..=limits.max_seeds).contains(&req.seeds) {
        return Err(bad(
            "seeds",
            format!("{} is not in 1..={}", req.seeds, limits.max_seeds),
        ));
    }
    if req.seed.checked_add(u64::from(req.seeds)).is_none() {
        return Err(bad("seed", "seed + seeds overflows"));
    }
    let dataset = match &req.dataset {
        Some(d) => Some(dataset_dir(d, limits.datasets_dir)?),
        None => None,
    };
    let schedule = match req.schedule.as_deref() {
        None => None,
        Some("concurrent") => Some(Schedule::Concurrent),
        Some("serial") => Some(Schedule::Serial),
        Some(other) => {
            return Err(bad(
                "schedule",
                format!("`{other}`: expected concurrent or serial"),
            ));
        }
    };
    let vlm = match req.vlm.as_deref() {
        None => None,
        Some(name) => Some(VlmChoice::parse(name).ok_or_else(|| {
            bad(
                "vlm",
                format!("`{name}`: expected surrogate, openai or replay"),
            )
        })?),
    };
    // The daemon's own layers: its file and `--set`s, and live maps for the dashboard. A
    // client's overrides can reach neither (run_config's allow-list).
    let mut operator_sets: Vec<String> = base_sets.to_vec();
    operator_sets.push("runtime.live_map=true".to_owned());
    let cfg = resolve_run_config(
        OperatorLayers {
            file: base_file,
            sets: &operator_sets,
        },
        &RunChoices {
            variant: &req.variant,
            sets: &req.set,
            parallel: req.parallel,
            schedule,
            vlm,
        },
        Submitter::Client,
    )
    .map_err(|e| bad(e.field(), e.to_string()))?;
    let plan = DaemonPlan {
        source: "daemon".to_owned(),
        episodes: req.episodes,
        dataset,
        request: req.clone(),
    };
    Ok((0..u64::from(req.seeds))
        .map(|k| PlannedRun {
            seed: req.seed + k,
            benchmark,
            cfg: cfg.clone(),
            plan: plan.clone(),
        })
        .collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn req(json: &str) -> RunRequest {
        serde_json::from_str(json).unwrap()
    }

    const LIM: Limits<'static> = Limits {
        max_episodes: 10,
        max_seeds: 3,
        datasets_dir: None,
    };

    #[test]
    fn defaults_resolve_to_one_live_run() {
        let runs = resolve(&req("{}"), None, &[], LIM).unwrap();
        assert_eq!(runs.len(), 1);
        assert!(runs[0].cfg.runtime.live_map);
        assert_eq!(runs[0].plan.source, "daemon");
    }

    #[test]
    fn seeds_make_one_run_each_and_variant_switches_apply() {
        let runs = resolve(
            &req(r#"{"variant":"3dmem","seed":5,"seeds":3}"#),
            None,
            &[],
            LIM,
        )
        .unwrap();
        assert_eq!(runs.iter().map(|r| r.seed).collect::<Vec<_>>(), [5, 6, 7]);
        let plain = resolve(&req("{}"), None, &[], LIM).unwrap();
        assert_ne!(runs[0].cfg.method, plain[0].cfg.method);
    }

    #[test]
    fn bad_fields_are_named() {
        let e = |j: &str| resolve(&req(j), None, &[], LIM).unwrap_err().field;
        assert_eq!(e(r#"{"variant":"nope"}"#), "variant");
        assert_eq!(e(r#"{"benchmark":"x"}"#), "benchmark");
        assert_eq!(e(r#"{"episodes":0}"#), "episodes");
        assert_eq!(e(r#"{"episodes":11}"#), "episodes");
        assert_eq!(e(r#"{"seeds":4}"#), "seeds");
        assert_eq!(e(r#"{"vlm":"gpt"}"#), "vlm");
        assert_eq!(
            e(r#"{"set":["agent.hfov_deg=90","daemon.bind=\"0.0.0.0:1\""]}"#),
            "set[1]"
        );
        assert_eq!(
            e(r#"{"set":["vlm.openai.api_key_env=\"HOME\""]}"#),
            "set[0]"
        );
        assert_eq!(e(r#"{"dataset":"/definitely/not/here"}"#), "dataset");
        let err = resolve(&req(r#"{"set":["agent.hfov_deg=400"]}"#), None, &[], LIM).unwrap_err();
        assert!(err.message.contains("agent.hfov_deg"), "{err}");
        assert!(serde_json::from_str::<RunRequest>(r#"{"episdoes":3}"#).is_err());
    }

    #[test]
    fn datasets_resolve_below_the_operators_directory_only() {
        let root = tempfile::tempdir().unwrap();
        std::fs::create_dir_all(root.path().join("goat/val")).unwrap();
        let outside = tempfile::tempdir().unwrap();
        std::os::unix::fs::symlink(outside.path(), root.path().join("escape")).unwrap();
        let lim = Limits {
            datasets_dir: Some(root.path()),
            ..LIM
        };
        let ok = resolve(&req(r#"{"dataset":"goat/val"}"#), None, &[], lim).unwrap();
        assert_eq!(
            ok[0].plan.dataset.as_deref(),
            Some(
                root.path()
                    .canonicalize()
                    .unwrap()
                    .join("goat/val")
                    .as_path()
            )
        );
        let outside_path = format!(r#"{{"dataset":{:?}}}"#, outside.path());
        for bad_one in [
            r#"{"dataset":"../x"}"#,
            r#"{"dataset":"goat/../../x"}"#,
            r#"{"dataset":"/etc"}"#,
            outside_path.as_str(),
            r#"{"dataset":"escape"}"#,
            r#"{"dataset":"missing"}"#,
            r#"{"dataset":""}"#,
        ] {
            let e = resolve(&req(bad_one), None, &[], lim).unwrap_err();
            assert_eq!(e.field, "dataset", "{bad_one}: {e}");
        }
        let e = resolve(&req(r#"{"dataset":"goat/val"}"#), None, &[], LIM).unwrap_err();
        assert!(e.message.contains("daemon.datasets_dir"), "{e}");
    }
}
