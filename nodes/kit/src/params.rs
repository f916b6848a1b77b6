//! Typed node parameters: the `params` map of a node in `dataflow.yaml`.

use serde::de::DeserializeOwned;

/// A parameter that does not fit the node kind's parameter type.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{message}")]
pub struct ParamError {
    /// Path of the offending parameter below `params`, e.g. `motion.radius_m` (may be empty).
    pub path: String,
    /// serde's message, e.g. "unknown field `radius`, expected one of ...".
    pub message: String,
}

impl ParamError {
    /// An error at parameter `path` (e.g. `motion.radius_m`), for range checks after parsing.
    pub fn at(path: &str, message: impl Into<String>) -> Self {
        Self {
            path: path.to_owned(),
            message: message.into(),
        }
    }

    /// The field the message names between backticks (`unknown field \`x\``), if any.
    pub fn named_field(&self) -> Option<&str> {
        let start = self.message.find('`')? + 1;
        let len = self.message[start..].find('`')?;
        Some(&self.message[start..start + len])
    }

    /// Full path of the offending field: the path, plus the named field for unknown or missing
    /// fields (which serde reports at their parent).
    pub fn field_path(&self) -> String {
        let named = (self.message.starts_with("unknown field")
            || self.message.starts_with("missing field"))
        .then(|| self.named_field())
        .flatten();
        // serde_path_to_error already ends the path with the unknown key for plain structs,
        // but not inside internally tagged enums (which buffer their content).
        let already = |p: &str, f: &str| p == f || p.ends_with(&format!(".{f}"));
        match (self.path.as_str(), named) {
            (p, Some(f)) if already(p, f) => p.to_owned(),
            ("" | ".", Some(f)) => f.to_owned(),
            (p, Some(f)) => format!("{p}.{f}"),
            ("" | ".", None) => String::new(),
            (p, None) => p.to_owned(),
        }
    }
}

/// Parses a node's parameters into its typed struct. A missing `params` (null) means all
/// defaults. Parameter structs use `#[serde(deny_unknown_fields)]`, so a misspelt name is an
/// error that names it.
pub fn parse_params<P: DeserializeOwned>(value: &serde_json::Value) -> Result<P, ParamError> {
    let empty = serde_json::Value::Object(Default::default());
    let value = if value.is_null() { &empty } else { value };
    serde_path_to_error::deserialize(value).map_err(|e| ParamError {
        path: e.path().to_string(),
        message: e.inner().to_string(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(Debug, serde::Deserialize)]
    #[serde(deny_unknown_fields)]
    #[allow(dead_code)]
    struct P {
        #[serde(default)]
        rate_hz: f64,
        #[serde(default)]
        inner: Inner,
    }

    #[derive(Debug, Default, serde::Deserialize)]
    #[serde(deny_unknown_fields)]
    #[allow(dead_code)]
    struct Inner {
        #[serde(default)]
        radius_m: f64,
    }

    #[test]
    fn unknown_field_is_named_with_its_path() {
        let err = parse_params::<P>(&serde_json::json!({"inner": {"radius": 1.0}})).expect_err("x");
        assert_eq!(err.field_path(), "inner.radius");
        assert!(err.message.contains("radius_m"), "{err}");
        let err = parse_params::<P>(&serde_json::json!({"rate": 1.0})).expect_err("x");
        assert_eq!(err.field_path(), "rate");
    }

    #[test]
    fn wrong_type_names_the_field() {
        let err = parse_params::<P>(&serde_json::json!({"rate_hz": "fast"})).expect_err("x");
        assert_eq!(err.field_path(), "rate_hz");
    }

    #[test]
    fn null_means_defaults() {
        let p = parse_params::<P>(&serde_json::Value::Null).expect("defaults");
        assert_eq!(p.rate_hz, 0.0);
    }
}
