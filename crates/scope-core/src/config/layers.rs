//! Resolving a configuration through its three layers (defaults ← file ← `--set`
//! overrides): reading the file, parsing and applying overrides, merging TOML tables, and
//! turning serde's errors into [`ConfigError`]s that name the full key.

use super::ConfigError;
#[cfg(doc)]
use super::ScopeConfig; // named by the doc links below
use super::overrides::parse_override;
use serde::{Serialize, de::DeserializeOwned};
use std::path::Path;

/// Resolves any serde config type through the three layers (defaults ← file ← overrides).
/// Used by [`ScopeConfig::load`] and by crates that keep a config type of their own
/// (the daemon's config, a variant file).
///
/// # Errors
/// See [`ConfigError`].
pub fn load_layers<T>(file: Option<&Path>, overrides: &[String]) -> Result<T, ConfigError>
where
    T: Serialize + DeserializeOwned + Default,
{
    let mut tree = toml::Table::try_from(T::default()).map_err(|e| ConfigError::Invalid {
        key: "<defaults>".into(),
        value: String::new(),
        message: e.to_string(),
    })?;
    if let Some(path) = file {
        let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Read {
            path: path.to_owned(),
            source,
        })?;
        let layer: toml::Table = toml::from_str(&text).map_err(|e| ConfigError::Syntax {
            path: path.to_owned(),
            message: e.to_string(),
        })?;
        merge(&mut tree, layer);
        typed::<T>(&tree, &path.display().to_string())?;
    }
    for arg in overrides {
        let o = parse_override(arg)?;
        let key = o.path.join(".");
        apply_override(&mut tree, &o.path, o.value).map_err(|message| ConfigError::Field {
            origin: format!("--set {arg}"),
            key,
            message,
        })?;
        typed::<T>(&tree, &format!("--set {arg}"))?;
    }
    typed::<T>(&tree, "<merged config>")
}

fn typed<T: DeserializeOwned>(tree: &toml::Table, origin: &str) -> Result<T, ConfigError> {
    let value = toml::Value::Table(tree.clone());
    serde_path_to_error::deserialize::<_, T>(value).map_err(|e| {
        let path = e.path().to_string();
        let inner = e.into_inner();
        let message = inner.to_string();
        let key = match unknown_field_name(&message) {
            Some(name) if path == "." || path.is_empty() => name,
            // serde_path_to_error may already end the path with the unknown field.
            Some(name) if path == name || path.ends_with(&format!(".{name}")) => path,
            Some(name) => format!("{path}.{name}"),
            None => path,
        };
        ConfigError::Field {
            origin: origin.to_owned(),
            key,
            message: message.trim().to_owned(),
        }
    })
}

/// serde reports an unknown field at the path of its parent; pull the field's name out of the
/// message so the error names the full key.
fn unknown_field_name(message: &str) -> Option<String> {
    let rest = message.split("unknown field `").nth(1)?;
    Some(rest.split('`').next()?.to_owned())
}

/// Puts `value` at `parts`: a table value is merged key by key into the table already there
/// (so it changes only its own leaves), anything else replaces what was there.
fn apply_override(
    tree: &mut toml::Table,
    parts: &[String],
    value: toml::Value,
) -> Result<(), String> {
    let (last, parents) = parts.split_last().ok_or_else(|| "empty key".to_owned())?;
    let mut node = tree;
    for (i, p) in parents.iter().enumerate() {
        let entry = node
            .entry(p.clone())
            .or_insert_with(|| toml::Value::Table(toml::Table::new()));
        node = match entry {
            toml::Value::Table(t) => t,
            _ => {
                return Err(format!(
                    "`{}` is a value, not a section",
                    parts[..=i].join(".")
                ));
            }
        };
    }
    match (node.get_mut(last), value) {
        (Some(toml::Value::Table(old)), toml::Value::Table(new)) => merge(old, new),
        (_, value) => {
            node.insert(last.clone(), value);
        }
    }
    Ok(())
}

fn merge(base: &mut toml::Table, layer: toml::Table) {
    for (k, v) in layer {
        match (base.get_mut(&k), v) {
            (Some(toml::Value::Table(b)), toml::Value::Table(l)) => merge(b, l),
            (_, v) => {
                base.insert(k, v);
            }
        }
    }
}
