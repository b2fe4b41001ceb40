//! The evaluation's variants (METHOD.md §11) are data: each is a TOML file, a partial
//! configuration layered over the defaults, named by its file stem. The files in
//! `config/variants/` are built into the binary (so `--variant 3dmem` works anywhere), and every
//! `*.toml` in the operator's `eval.variants_dir` is read at run time on top of them: a user adds a
//! variant by adding a file (or changes a built-in one by shadowing it). A variant's switches are
//! the leaves its file sets, applied between the operator's configuration and a run's own
//! overrides.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// The built-in variants: `config/variants/<name>.toml`, embedded.
const BUILT_IN: [(&str, &str); 6] = [
    ("scope", include_str!("../../../config/variants/scope.toml")),
    ("3dmem", include_str!("../../../config/variants/3dmem.toml")),
    (
        "scope-no-fimg",
        include_str!("../../../config/variants/scope-no-fimg.toml"),
    ),
    (
        "scope-no-pg",
        include_str!("../../../config/variants/scope-no-pg.toml"),
    ),
    (
        "scope-no-sr",
        include_str!("../../../config/variants/scope-no-sr.toml"),
    ),
    (
        "nearest-frontier",
        include_str!("../../../config/variants/nearest-frontier.toml"),
    ),
];

/// Errors reading variant files; each names the file.
#[derive(Debug, thiserror::Error)]
pub enum VariantError {
    /// The directory or a file could not be read.
    #[error("cannot read variants from {path}: {source}")]
    Read {
        /// The directory or file.
        path: PathBuf,
        /// The I/O error.
        source: std::io::Error,
    },
    /// A file is not valid TOML.
    #[error("variant file {path} is not valid TOML: {message}")]
    Syntax {
        /// The file (`<built-in>/NAME.toml` for an embedded one).
        path: String,
        /// The parser's message.
        message: String,
    },
    /// A file's stem is not a usable variant name (`[A-Za-z0-9_-]+`).
    #[error("variant file {path}: `{name}` is not a variant name (letters, digits, `-`, `_`)")]
    Name {
        /// The file.
        path: PathBuf,
        /// Its stem.
        name: String,
    },
}

/// One variant.
#[derive(Clone, Debug, PartialEq)]
pub struct Variant {
    /// Its name (the file stem).
    pub name: String,
    /// Where it was defined: `built-in` or the file's path.
    pub origin: String,
    /// Every leaf the file sets: dotted key and TOML value text (`method.graph.enabled`,
    /// `false`), in key order.
    pub switches: Vec<(String, String)>,
}

impl Variant {
    /// The switches as `key=value` overrides.
    pub fn overrides(&self) -> Vec<String> {
        self.switches
            .iter()
            .map(|(k, v)| format!("{k}={v}"))
            .collect()
    }
}

/// The variants a run can name.
#[derive(Clone, Debug, PartialEq)]
pub struct VariantSet {
    variants: BTreeMap<String, Variant>,
}

impl VariantSet {
    /// The built-in variants only.
    ///
    /// # Errors
    /// [`VariantError::Syntax`] if an embedded file does not parse (a build defect).
    pub fn built_in() -> Result<Self, VariantError> {
        let mut variants = BTreeMap::new();
        for (name, text) in BUILT_IN {
            let origin = format!("<built-in>/{name}.toml");
            let v = parse(name, &origin, text)?;
            variants.insert(
                name.to_owned(),
                Variant {
                    origin: "built-in".to_owned(),
                    ..v
                },
            );
        }
        Ok(Self { variants })
    }

    /// The built-in variants, then every `*.toml` directly in `dir` (when given); a file named
    /// like a built-in one replaces it.
    ///
    /// # Errors
    /// [`VariantError`] naming the directory or the first bad file.
    pub fn load(dir: Option<&Path>) -> Result<Self, VariantError> {
        let mut set = Self::built_in()?;
        let Some(dir) = dir else {
            return Ok(set);
        };
        let read = |source| VariantError::Read {
            path: dir.to_owned(),
            source,
        };
        let mut files: Vec<PathBuf> = std::fs::read_dir(dir)
            .map_err(read)?
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| p.is_file() && p.extension().is_some_and(|x| x == "toml"))
            .collect();
        files.sort();
        for path in files {
            let name = path
                .file_stem()
                .and_then(|s| s.to_str())
                .unwrap_or_default()
                .to_owned();
            let valid = !name.is_empty()
                && name
                    .chars()
                    .all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_');
            if !valid {
                return Err(VariantError::Name { path, name });
            }
            let text = std::fs::read_to_string(&path).map_err(|source| VariantError::Read {
                path: path.clone(),
                source,
            })?;
            let v = parse(&name, &path.display().to_string(), &text)?;
            set.variants.insert(name, v);
        }
        Ok(set)
    }

    /// The variant called `name`.
    pub fn get(&self, name: &str) -> Option<&Variant> {
        self.variants.get(name)
    }

    /// Every name, sorted.
    pub fn names(&self) -> Vec<&str> {
        self.variants.keys().map(String::as_str).collect()
    }
}

fn parse(name: &str, origin: &str, text: &str) -> Result<Variant, VariantError> {
    let table: toml::Table = toml::from_str(text).map_err(|e| VariantError::Syntax {
        path: origin.to_owned(),
        message: e.to_string(),
    })?;
    let mut switches = Vec::new();
    flatten("", &toml::Value::Table(table), &mut switches);
    Ok(Variant {
        name: name.to_owned(),
        origin: origin.to_owned(),
        switches,
    })
}

fn flatten(prefix: &str, v: &toml::Value, out: &mut Vec<(String, String)>) {
    match v {
        toml::Value::Table(t) => {
            for (k, v) in t {
                let key = if prefix.is_empty() {
                    k.clone()
                } else {
                    format!("{prefix}.{k}")
                };
                flatten(&key, v, out);
            }
        }
        other => out.push((prefix.to_owned(), other.to_string())),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use scope_core::ScopeConfig;
    use std::collections::BTreeMap;
    use std::path::{Path, PathBuf};

    fn config_dir() -> PathBuf {
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config")
    }

    fn flatten(prefix: &str, v: &toml::Value, out: &mut BTreeMap<String, String>) {
        match v {
            toml::Value::Table(t) => {
                for (k, v) in t {
                    let key = if prefix.is_empty() {
                        k.clone()
                    } else {
                        format!("{prefix}.{k}")
                    };
                    flatten(&key, v, out);
                }
            }
            other => {
                out.insert(prefix.to_owned(), other.to_string());
            }
        }
    }

    fn flat(cfg: &ScopeConfig) -> BTreeMap<String, String> {
        let mut out = BTreeMap::new();
        flatten("", &toml::Value::try_from(cfg).unwrap(), &mut out);
        out
    }

    /// METHOD.md §11, pinned: what each built-in variant switches (the files are the
    /// definition; this table checks them).
    fn method_table(name: &str) -> Vec<(&'static str, &'static str)> {
        match name {
            "scope" => vec![("method.exploration", "\"vlm\"")],
            "3dmem" => vec![
                ("method.graph.enabled", "false"),
                ("method.policy.max_attempts", "3"),
                ("method.potential.enabled", "false"),
                ("method.validator.enabled", "false"),
            ],
            "scope-no-fimg" => vec![("method.policy.frontier_images", "false")],
            "scope-no-pg" => vec![("method.graph.enabled", "false")],
            "scope-no-sr" => vec![("method.validator.enabled", "false")],
            "nearest-frontier" => vec![
                ("method.exploration", "\"nearest-frontier\""),
                ("method.graph.enabled", "false"),
                ("method.potential.enabled", "false"),
                ("method.validator.enabled", "false"),
            ],
            other => panic!("no METHOD.md row for {other}"),
        }
    }

    #[test]
    fn every_built_in_variant_switches_what_method_md_says() {
        let set = VariantSet::built_in().unwrap();
        assert_eq!(
            set.names(),
            [
                "3dmem",
                "nearest-frontier",
                "scope",
                "scope-no-fimg",
                "scope-no-pg",
                "scope-no-sr"
            ]
        );
        let scope = flat(&ScopeConfig::default());
        for name in set.names() {
            let v = set.get(name).unwrap();
            let want: Vec<(String, String)> = method_table(name)
                .into_iter()
                .map(|(k, v)| (k.to_owned(), v.to_owned()))
                .collect();
            assert_eq!(v.switches, want, "variant {name}");
            // Applied over the defaults they change exactly those keys (scope changes none).
            let cfg = ScopeConfig::load(None, &v.overrides()).unwrap();
            let changed: Vec<String> = flat(&cfg)
                .into_iter()
                .filter(|(k, val)| scope.get(k) != Some(val))
                .map(|(k, _)| k)
                .collect();
            let switched: Vec<String> = want
                .iter()
                .filter(|(k, val)| scope.get(k) != Some(val))
                .map(|(k, _)| k.clone())
                .collect();
            assert_eq!(changed, switched, "variant {name}");
        }
        // The embedded copies are the files of config/variants/, and nothing else is there.
        let dir = config_dir().join("variants");
        assert_eq!(VariantSet::load(Some(&dir)).unwrap().variants.len(), 6);
        for (name, text) in BUILT_IN {
            assert_eq!(
                std::fs::read_to_string(dir.join(format!("{name}.toml"))).unwrap(),
                text
            );
        }
    }

    #[test]
    fn a_file_adds_a_variant_and_bad_files_are_named() {
        let dir = tempfile::tempdir().unwrap();
        std::fs::write(
            dir.path().join("scope-fast.toml"),
            "# fewer attempts\n[method.policy]\nmax_attempts = 2\n",
        )
        .unwrap();
        std::fs::write(dir.path().join("notes.txt"), "not a variant").unwrap();
        let set = VariantSet::load(Some(dir.path())).unwrap();
        let v = set.get("scope-fast").unwrap();
        assert_eq!(v.overrides(), ["method.policy.max_attempts=2"]);
        assert!(v.origin.ends_with("scope-fast.toml"), "{}", v.origin);
        assert!(set.get("3dmem").is_some(), "built-ins stay");
        assert!(set.get("notes").is_none());
        std::fs::write(dir.path().join("broken.toml"), "[method\n").unwrap();
        let e = VariantSet::load(Some(dir.path())).unwrap_err().to_string();
        assert!(e.contains("broken.toml"), "{e}");
        std::fs::remove_file(dir.path().join("broken.toml")).unwrap();
        std::fs::write(dir.path().join("bad name.toml"), "").unwrap();
        let e = VariantSet::load(Some(dir.path())).unwrap_err().to_string();
        assert!(e.contains("bad name"), "{e}");
        let e = VariantSet::load(Some(&dir.path().join("missing")))
            .unwrap_err()
            .to_string();
        assert!(e.contains("missing"), "{e}");
    }

    /// `config/reference.toml` reproduces the reference code: it differs from the defaults in
    /// exactly the documented switches (docs/fidelity.md), and in nothing else.
    #[test]
    fn reference_toml_differs_from_the_defaults_in_exactly_the_documented_switches() {
        let cfg = ScopeConfig::load(Some(&config_dir().join("reference.toml")), &[]).unwrap();
        let defaults = flat(&ScopeConfig::default());
        let changed: BTreeMap<String, String> = flat(&cfg)
            .into_iter()
            .filter(|(k, v)| defaults.get(k) != Some(v))
            .collect();
        let want: BTreeMap<String, String> = [
            ("method.potential.reference_cache", "true"),
            ("method.graph.policy_value", "\"potential\""),
            ("method.policy.prefilter_on_failure", "\"first-k\""),
            ("method.validator.on_exhausted", "\"stop\""),
            ("map.snapshot.recluster_touched", "true"),
            ("map.snapshot.frame_confidence", "\"group\""),
            ("map.snapshot.prefer_kept_frames", "false"),
            ("map.detection.distance_from", "\"agent-xz\""),
            ("map.detection.cleanup_every_frames", "12"),
            // `map.snapshot.min_detections = 1` is stated there too but is the default: 3D-Mem's
            // evaluation configs set `min_detection: 1`, which keeps every object.
        ]
        .into_iter()
        .map(|(k, v)| (k.to_owned(), v.to_owned()))
        .collect();
        assert_eq!(changed, want);
    }

    #[test]
    fn paper_toml_loads_with_the_published_constants() {
        let cfg = ScopeConfig::load(Some(&config_dir().join("paper.toml")), &[]).unwrap();
        let m = &cfg.method;
        assert_eq!(m.graph.radius_m, 3.0);
        assert_eq!(
            (
                m.graph.weight_potential,
                m.graph.weight_semantic,
                m.graph.weight_explore,
                m.graph.weight_goal
            ),
            (0.5, 0.0, 0.3, 0.2)
        );
        assert_eq!(m.policy.max_attempts, 5);
        assert_eq!(cfg.vlm.temperature, 0.7);
        assert_eq!(cfg.vlm.openai.model, "gpt-4o-2024-11-20");
        // Variants layer over it the same way.
        let v = ScopeConfig::load(
            Some(&config_dir().join("variants/3dmem.toml")),
            &["method.policy.max_attempts=4".into()],
        )
        .unwrap();
        assert_eq!(v.method.policy.max_attempts, 4);
    }
}
