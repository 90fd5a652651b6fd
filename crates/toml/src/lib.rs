//! TOML into typed values, with errors that say where: the file, the 1-based line and
//! column, and the dotted key (`rates.camera_hz`). The pipeline configuration, the
//! kitchen scene, task files and disturbance scenarios all parse through [`from_str`].

use serde::de::DeserializeOwned;

/// A TOML file that is not valid TOML or does not match its schema.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{file}:{line}:{column}: {}", self.what())]
pub struct TomlError {
    /// The file, as the caller named it.
    pub file: String,
    /// 1-based line of the offending text (0 if unknown).
    pub line: usize,
    /// 1-based column (0 if unknown).
    pub column: usize,
    /// Dotted path of the key; `.` for the top level.
    pub key: String,
    /// What was wrong and what was expected.
    pub message: String,
}

impl TomlError {
    /// The key and the message, without the place: "key `rates.camera_hz`: ...".
    pub fn what(&self) -> String {
        if self.key == "." {
            self.message.clone()
        } else {
            format!("key `{}`: {}", self.key, self.message)
        }
    }
}

/// Deserializes `text` (the contents of `file`) into `T`.
pub fn from_str<T: DeserializeOwned>(text: &str, file: &str) -> Result<T, TomlError> {
    let invalid = |span: Option<std::ops::Range<usize>>, key: String, message: String| {
        let (line, column) = span.map_or((0, 0), |s| line_column(text, s.start));
        TomlError {
            file: file.to_string(),
            line,
            column,
            key,
            message,
        }
    };
    let de = toml::de::Deserializer::parse(text)
        .map_err(|e| invalid(e.span(), ".".into(), e.message().to_string()))?;
    serde_path_to_error::deserialize(de).map_err(|e| {
        let mut key = e.path().to_string();
        let inner = e.into_inner();
        let message = inner.message().to_string();
        // For a missing key serde reports the enclosing table; name the key itself.
        if let Some(name) = quoted_name(&message)
            && message.starts_with("missing field")
            && !key.ends_with(&name)
        {
            key = if key == "." {
                name
            } else {
                format!("{key}.{name}")
            };
        }
        invalid(inner.span(), key, message)
    })
}

fn quoted_name(message: &str) -> Option<String> {
    let start = message.find('`')? + 1;
    let len = message[start..].find('`')?;
    Some(message[start..start + len].to_string())
}

/// 1-based line and column of byte `offset` in `text`.
pub fn line_column(text: &str, offset: usize) -> (usize, usize) {
    let mut offset = offset.min(text.len());
    // A span may end inside a multi-byte character of a damaged file.
    while !text.is_char_boundary(offset) {
        offset -= 1;
    }
    let before = &text[..offset];
    let line = before.matches('\n').count() + 1;
    let column = before.len() - before.rfind('\n').map_or(0, |i| i + 1) + 1;
    (line, column)
}

/// Line and column of a dotted key's last segment, for errors found after parsing
/// (`(0, 0)` when it is not written in the file).
pub fn find_key(text: &str, dotted: &str) -> (usize, usize) {
    let name = dotted.rsplit('.').next().unwrap_or(dotted);
    let mut offset = 0;
    for line in text.split_inclusive('\n') {
        let trimmed = line.trim_start();
        if let Some(rest) = trimmed.strip_prefix(name)
            && rest.trim_start().starts_with('=')
        {
            return line_column(text, offset + (line.len() - trimmed.len()));
        }
        offset += line.len();
    }
    (0, 0)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(Debug, serde::Deserialize)]
    #[serde(deny_unknown_fields)]
    #[allow(dead_code)]
    struct Rates {
        camera_hz: u32,
        control_hz: u32,
    }

    #[derive(Debug, serde::Deserialize)]
    #[serde(deny_unknown_fields)]
    #[allow(dead_code)]
    struct File {
        rates: Rates,
    }

    #[test]
    fn errors_name_the_file_line_column_and_key() {
        let text = "[rates]\ncontrol_hz = 120\ncamera_hz = \"fast\"\n";
        let e = from_str::<File>(text, "p.toml").unwrap_err();
        assert_eq!(
            (e.line, e.column, e.key.as_str()),
            (3, 13, "rates.camera_hz")
        );
        assert!(
            e.to_string()
                .starts_with("p.toml:3:13: key `rates.camera_hz`: "),
            "{e}"
        );

        let e = from_str::<File>("[rates]\ncontrol_hz = 120\n", "p.toml").unwrap_err();
        assert_eq!(
            e.key, "rates.camera_hz",
            "a missing key is named itself: {e}"
        );

        let e = from_str::<File>("[rates]\ncamera_hz = 30\ncontrol_hz = 1\nx = 1\n", "p.toml")
            .unwrap_err();
        assert_eq!(e.line, 4, "{e}");

        let e = from_str::<File>("[rates\n", "p.toml").unwrap_err();
        assert_eq!((e.line, e.key.as_str()), (1, "."), "{e}");
        assert!(!e.to_string().contains("key `.`"), "{e}");
    }

    #[test]
    fn positions_are_one_based_and_found_after_parsing_too() {
        let text = "a = 1\n[t]\n  camera_hz = 30\n";
        assert_eq!(line_column(text, 0), (1, 1));
        assert_eq!(find_key(text, "t.camera_hz"), (3, 3));
        assert_eq!(find_key(text, "t.nothing"), (0, 0));
        assert_eq!(line_column("é", 1), (1, 1), "inside a character: its start");
    }
}
