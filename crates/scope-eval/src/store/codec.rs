//! Conversions between Rust values and SQLite columns: enums by their serde names, JSON
//! columns, checked integer columns; a bad value is a [`StoreError::Decode`] naming the column.

use super::StoreError;
use serde::{Serialize, de::DeserializeOwned};
use std::path::Path;

/// The serde (kebab-case) name of a unit enum value: how the store writes enums and the
/// episode pages show them.
pub(crate) fn enum_name<T: Serialize>(v: &T) -> String {
    match serde_json::to_value(v) {
        Ok(serde_json::Value::String(s)) => s,
        // Every enum stored here is a unit enum with kebab-case names.
        Ok(other) => other.to_string(),
        Err(e) => e.to_string(),
    }
}

pub(super) fn u32_col(path: &Path, column: &'static str, v: i64) -> Result<u32, StoreError> {
    u32::try_from(v).map_err(|_| StoreError::Decode {
        column,
        message: format!("{v} is not a u32"),
        path: path.to_owned(),
    })
}

pub(super) fn json_col<T: DeserializeOwned>(
    path: &Path,
    column: &'static str,
    text: &str,
) -> Result<T, StoreError> {
    serde_json::from_str(text).map_err(|e| StoreError::Decode {
        column,
        message: e.to_string(),
        path: path.to_owned(),
    })
}

pub(super) fn enum_col<T: DeserializeOwned>(
    path: &Path,
    column: &'static str,
    name: String,
) -> Result<T, StoreError> {
    serde_json::from_value(serde_json::Value::String(name)).map_err(|e| StoreError::Decode {
        column,
        message: e.to_string(),
        path: path.to_owned(),
    })
}

pub(super) fn to_json<T: Serialize>(
    path: &Path,
    column: &'static str,
    v: &T,
) -> Result<String, StoreError> {
    serde_json::to_string(v).map_err(|e| StoreError::Decode {
        column,
        message: format!("cannot encode: {e}"),
        path: path.to_owned(),
    })
}
