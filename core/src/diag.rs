//! Errors for configuration-like input: they name the file, the key path and
//! what was expected, and suggest the closest known key for a misspelt one.

use serde::de::DeserializeOwned;
use std::fmt;
use std::path::{Path, PathBuf};

/// A bad value in a configuration or rig file.
#[derive(Debug, Clone, PartialEq)]
pub struct ConfigError {
    pub file: PathBuf,
    /// 1-based line, when known.
    pub line: Option<usize>,
    /// Dotted key path (`volume.voxel_mm`, `camera[3].fx`); empty for the whole file.
    pub key: String,
    pub message: String,
}

impl fmt::Display for ConfigError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}", self.file.display())?;
        if let Some(line) = self.line {
            write!(f, ":{line}")?;
        }
        if !self.key.is_empty() {
            write!(f, ": {}", self.key)?;
        }
        write!(f, ": {}", self.message)
    }
}

impl std::error::Error for ConfigError {}

impl ConfigError {
    pub fn new(file: &Path, key: impl Into<String>, message: impl Into<String>) -> Self {
        Self {
            file: file.to_path_buf(),
            line: None,
            key: key.into(),
            message: message.into(),
        }
    }
}

/// Line number (1-based) of a byte offset.
pub fn line_of(text: &str, offset: usize) -> usize {
    text.as_bytes()[..offset.min(text.len())]
        .iter()
        .filter(|b| **b == b'\n')
        .count()
        + 1
}

/// The closest candidate to `word`, if it is close enough to be a likely typo.
pub fn did_you_mean<'a>(
    word: &str,
    candidates: impl IntoIterator<Item = &'a str>,
) -> Option<&'a str> {
    candidates
        .into_iter()
        .map(|c| (strsim::jaro_winkler(word, c), c))
        .filter(|(score, _)| *score >= 0.8)
        .max_by(|a, b| a.0.total_cmp(&b.0))
        .map(|(_, c)| c)
}

/// Parses `unknown field `x`, expected one of `a`, `b`` (serde's wording) and
/// returns the unknown name and the expected list.
fn unknown_field(message: &str) -> Option<(String, Vec<String>)> {
    let rest = message.strip_prefix("unknown field `")?;
    let end = rest.find('`')?;
    let name = rest[..end].to_string();
    let tail = &rest[end + 1..];
    let expected = tail
        .split('`')
        .enumerate()
        .filter(|(i, _)| i % 2 == 1)
        .map(|(_, s)| s.to_string())
        .collect();
    Some((name, expected))
}

/// Deserializes TOML text into `T`, producing a [`ConfigError`] with the key
/// path, the line and a "did you mean" for unknown keys.
pub fn from_toml<T: DeserializeOwned>(file: &Path, text: &str) -> Result<T, ConfigError> {
    let de = toml::Deserializer::parse(text).map_err(|e| ConfigError {
        file: file.to_path_buf(),
        line: e.span().map(|s| line_of(text, s.start)),
        key: String::new(),
        message: format!("not valid TOML: {}", e.message().trim()),
    })?;
    serde_path_to_error::deserialize::<_, T>(de).map_err(|e| {
        let path = e.path().to_string();
        let inner = e.into_inner();
        let line = inner.span().map(|s| line_of(text, s.start));
        let mut message = inner.message().trim().to_string();
        let mut key = if path == "." { String::new() } else { path };
        if let Some((name, expected)) = unknown_field(&message) {
            // serde_path_to_error reports the path of the table holding the unknown key.
            let full = if key.is_empty() {
                name.clone()
            } else if key == name || key.ends_with(&format!(".{name}")) {
                key.clone()
            } else {
                format!("{key}.{name}")
            };
            key = full;
            message = format!("unknown key `{name}`");
            if let Some(s) = did_you_mean(&name, expected.iter().map(String::as_str)) {
                message.push_str(&format!(" (did you mean `{s}`?)"));
            }
            if !expected.is_empty() {
                message.push_str(&format!("; expected one of: {}", expected.join(", ")));
            }
        }
        ConfigError {
            file: file.to_path_buf(),
            line,
            key,
            message,
        }
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde::Deserialize;

    #[derive(Deserialize, Debug)]
    #[serde(deny_unknown_fields)]
    #[allow(dead_code)]
    struct Inner {
        voxel_mm: f64,
        min_mm: Option<[f64; 3]>,
    }

    #[derive(Deserialize, Debug)]
    #[serde(deny_unknown_fields)]
    #[allow(dead_code)]
    struct Outer {
        volume: Inner,
    }

    #[test]
    fn unknown_key_has_path_and_suggestion() {
        let text = "[volume]\nvoxel_mm = 5\nmin_mn = [0, 0, 0]\n";
        let e = from_toml::<Outer>(Path::new("x.toml"), text).unwrap_err();
        assert_eq!(e.key, "volume.min_mn");
        assert!(e.message.contains("did you mean `min_mm`"), "{e}");
        assert_eq!(e.line, Some(3));
    }

    #[test]
    fn wrong_type_names_key_and_value() {
        let text = "[volume]\nvoxel_mm = \"five\"\n";
        let e = from_toml::<Outer>(Path::new("x.toml"), text).unwrap_err();
        assert_eq!(e.key, "volume.voxel_mm");
        assert!(e.message.contains("five"), "{e}");
        assert_eq!(e.line, Some(2));
    }

    #[test]
    fn syntax_error_has_line() {
        let e = from_toml::<Outer>(Path::new("x.toml"), "[volume]\nvoxel_mm = = 5\n").unwrap_err();
        assert_eq!(e.line, Some(2));
        assert!(e.to_string().starts_with("x.toml:2:"), "{e}");
    }
}

/// serde helpers that read fixed-size arrays and reject a wrong element
/// count (some deserializers, toml among them, silently drop extra elements
/// when filling a `[T; N]`).
pub mod exact {
    use serde::de::{Deserialize, Deserializer, Error};

    fn to_array<E: Error, T, const N: usize>(v: Vec<T>) -> Result<[T; N], E> {
        let len = v.len();
        v.try_into()
            .map_err(|_| E::invalid_length(len, &format!("exactly {N} values").as_str()))
    }

    pub fn array<'de, D, T, const N: usize>(d: D) -> Result<[T; N], D::Error>
    where
        D: Deserializer<'de>,
        T: Deserialize<'de>,
    {
        to_array(Vec::<T>::deserialize(d)?)
    }

    pub fn array_opt<'de, D, T, const N: usize>(d: D) -> Result<Option<[T; N]>, D::Error>
    where
        D: Deserializer<'de>,
        T: Deserialize<'de>,
    {
        match Option::<Vec<T>>::deserialize(d)? {
            Some(v) => to_array(v).map(Some),
            None => Ok(None),
        }
    }

    pub fn matrix_opt<'de, D, const R: usize, const C: usize>(
        d: D,
    ) -> Result<Option<[[f64; C]; R]>, D::Error>
    where
        D: Deserializer<'de>,
    {
        match Option::<Vec<Vec<f64>>>::deserialize(d)? {
            Some(rows) => {
                let rows: Vec<[f64; C]> = rows
                    .into_iter()
                    .map(to_array::<D::Error, f64, C>)
                    .collect::<Result<_, _>>()?;
                to_array(rows).map(Some)
            }
            None => Ok(None),
        }
    }
}
