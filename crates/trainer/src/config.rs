//! Configs as TOML with `key=value` command-line overrides, resolved in one place for every
//! stage: the named preset is the base, a TOML file (if any) is merged over it, then each
//! override replaces one value. Every key must already exist in the preset, and a value must
//! keep its type, so a typo or a wrong type is an error naming the key, never a silently ignored
//! setting.

use std::path::{Path, PathBuf};

use serde::Serialize;
use serde::de::DeserializeOwned;
use toml::{Table, Value};

/// Why a config could not be resolved.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// The config file could not be read.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The OS error.
        source: std::io::Error,
    },
    /// The file is not valid TOML.
    #[error("{}: {source}", path.display())]
    Parse {
        /// The file.
        path: PathBuf,
        /// The parser's error (with line and column).
        #[source]
        source: toml::de::Error,
    },
    /// The merged table does not deserialize into the config (a value of the wrong shape).
    #[error("invalid config: {0}")]
    Decode(#[source] toml::de::Error),
    /// `variant` names no Stage 2 variant.
    #[error("variant: {0}")]
    Variant(#[from] policy::UnknownVariant),
    /// A config could not be written as TOML.
    #[error("writing the config as TOML: {0}")]
    Encode(#[source] toml::ser::Error),
    /// An override is not `key=value`.
    #[error("override {0:?}: expected key=value (e.g. optim.lr=3e-4)")]
    Syntax(String),
    /// A key (from a file or an override) does not exist in the config.
    #[error("{source_name}: unknown key {key:?}; known keys here: {known}")]
    UnknownKey {
        /// The file or "command line".
        source_name: String,
        /// The dotted key.
        key: String,
        /// Keys of the enclosing table.
        known: String,
    },
    /// A value has the wrong type.
    #[error("{source_name}: {key} must be {expected}, got {got}")]
    Type {
        /// The file or "command line".
        source_name: String,
        /// The dotted key.
        key: String,
        /// The preset's type.
        expected: &'static str,
        /// The given value.
        got: String,
    },
    /// The merged table does not form a valid config (e.g. a value out of range).
    #[error("invalid config: {0}")]
    Invalid(String),
    /// A value is refused by the part of the system it configures, which says why.
    #[error("invalid config: {key}")]
    Refused {
        /// The dotted key.
        key: &'static str,
        /// The refusal.
        #[source]
        source: Box<dyn std::error::Error + Send + Sync>,
    },
}

fn type_name(v: &Value) -> &'static str {
    match v {
        Value::String(_) => "a string",
        Value::Integer(_) => "an integer",
        Value::Float(_) => "a float",
        Value::Boolean(_) => "a boolean",
        Value::Datetime(_) => "a datetime",
        Value::Array(_) => "an array",
        Value::Table(_) => "a table",
    }
}

/// Converts `new` to the type of `old` where TOML allows it (an integer where a float is
/// expected), or reports the mismatch.
fn coerce(old: &Value, new: Value, source_name: &str, key: &str) -> Result<Value, ConfigError> {
    match (old, new) {
        (Value::Float(_), Value::Integer(i)) => Ok(Value::Float(i as f64)),
        (Value::Table(_), v @ Value::Table(_)) => Ok(v),
        (o, v) if std::mem::discriminant(o) == std::mem::discriminant(&v) => Ok(v),
        (o, v) => Err(ConfigError::Type {
            source_name: source_name.into(),
            key: key.into(),
            expected: type_name(o),
            got: v.to_string(),
        }),
    }
}

fn merge(base: &mut Table, over: Table, prefix: &str, source_name: &str) -> Result<(), ConfigError> {
    for (k, v) in over {
        let key = if prefix.is_empty() { k.clone() } else { format!("{prefix}.{k}") };
        let Some(old) = base.get_mut(&k) else {
            return Err(ConfigError::UnknownKey {
                source_name: source_name.into(),
                key,
                known: base.keys().cloned().collect::<Vec<_>>().join(", "),
            });
        };
        match (old, v) {
            (Value::Table(bt), Value::Table(ot)) => merge(bt, ot, &key, source_name)?,
            (old, v) => *old = coerce(old, v, source_name, &key)?,
        }
    }
    Ok(())
}

/// Parses one override value: a TOML literal (`3e-4`, `true`, `[1, 2]`, `"x"`), or else the
/// bare text as a string (`data.dir=runs/demos`).
fn parse_value(text: &str) -> Value {
    toml::from_str::<Table>(&format!("v = {text}"))
        .ok()
        .and_then(|mut t| t.remove("v"))
        .unwrap_or_else(|| Value::String(text.to_string()))
}

/// Applies `key=value` overrides to `table`.
pub fn apply_overrides(table: &mut Table, overrides: &[String]) -> Result<(), ConfigError> {
    for o in overrides {
        let (key, text) = o.split_once('=').ok_or_else(|| ConfigError::Syntax(o.clone()))?;
        let key = key.trim();
        if key.is_empty() {
            return Err(ConfigError::Syntax(o.clone()));
        }
        let mut over = Table::new();
        let parts: Vec<&str> = key.split('.').collect();
        let mut value = parse_value(text.trim());
        for part in parts.iter().skip(1).rev() {
            let mut t = Table::new();
            t.insert((*part).to_string(), value);
            value = Value::Table(t);
        }
        over.insert(parts[0].to_string(), value);
        merge(table, over, "", "command line")?;
    }
    Ok(())
}

/// Resolves a config: `preset`, then the TOML `file` merged over it, then `overrides`.
pub fn resolve<T: Serialize + DeserializeOwned>(
    preset: &T,
    file: Option<&Path>,
    overrides: &[String],
) -> Result<T, ConfigError> {
    let mut table = Table::try_from(preset).map_err(ConfigError::Encode)?;
    if let Some(path) = file {
        let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Io { path: path.into(), source })?;
        let over: Table = toml::from_str(&text).map_err(|source| ConfigError::Parse { path: path.into(), source })?;
        merge(&mut table, over, "", &path.display().to_string())?;
    }
    apply_overrides(&mut table, overrides)?;
    Value::Table(table).try_into().map_err(ConfigError::Decode)
}

/// A config as TOML text (what is saved beside a checkpoint).
pub fn to_toml<T: Serialize>(config: &T) -> Result<String, ConfigError> {
    toml::to_string_pretty(config).map_err(ConfigError::Encode)
}

/// Serde default of `train.workers` in configs written before it existed: one worker.
pub(crate) fn one_worker() -> usize {
    1
}

/// Serde default of `train.precision` in configs written before it existed: f32.
pub(crate) fn f32_precision() -> String {
    "f32".into()
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde::Deserialize;

    #[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
    #[serde(deny_unknown_fields)]
    struct Inner {
        lr: f64,
        steps: u64,
    }

    #[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
    #[serde(deny_unknown_fields)]
    struct Cfg {
        name: String,
        optim: Inner,
    }

    fn preset() -> Cfg {
        Cfg { name: "a".into(), optim: Inner { lr: 1e-4, steps: 10 } }
    }

    #[test]
    fn overrides_and_files_layer_over_the_preset() {
        let dir = tempfile::tempdir().unwrap();
        let file = dir.path().join("c.toml");
        std::fs::write(&file, "[optim]\nsteps = 20\n").unwrap();
        let c = resolve(&preset(), Some(&file), &["optim.lr=3e-4".into(), "name=runs/x y".into()]).unwrap();
        assert_eq!(c, Cfg { name: "runs/x y".into(), optim: Inner { lr: 3e-4, steps: 20 } });
        // An integer where a float is expected is accepted.
        assert_eq!(resolve(&preset(), None, &["optim.lr=1".into()]).unwrap().optim.lr, 1.0);
        // Round trip through the saved text.
        let text = to_toml(&c).unwrap();
        assert_eq!(toml::from_str::<Cfg>(&text).unwrap(), c);
    }

    #[test]
    fn mistakes_name_the_key() {
        let e = resolve(&preset(), None, &["optim.lrr=1".into()]).unwrap_err().to_string();
        assert!(e.contains("optim.lrr") && e.contains("lr, steps"), "{e}");
        let e = resolve(&preset(), None, &["optim.steps=fast".into()]).unwrap_err().to_string();
        assert!(e.contains("optim.steps must be an integer"), "{e}");
        assert!(matches!(resolve(&preset(), None, &["lr".into()]), Err(ConfigError::Syntax(_))));
        let dir = tempfile::tempdir().unwrap();
        let file = dir.path().join("c.toml");
        std::fs::write(&file, "[optim]\nsteps = \n").unwrap();
        let e = resolve(&preset(), Some(&file), &[]).unwrap_err().to_string();
        assert!(e.contains("c.toml") && e.contains("line 2"), "{e}");
        let e = resolve(&preset(), None, &["optim.steps=-3".into()]).unwrap_err().to_string();
        assert!(e.contains("invalid config"), "{e}");
    }
}
