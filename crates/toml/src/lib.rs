//! TOML into typed values, with errors that say where: the file, the 1-based line and
//! column, and the dotted key (`rates.camera_hz`). The pipeline configuration, the
//! kitchen scene, task files and disturbance scenarios all parse through [`from_str`]; a
//! library that owns one table of a shared file (the arbiter's `[arbiter]`, motion's
//! `[motion]`) declares it as a [`Section`] and reads it with [`section`].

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
    let de = toml::de::Deserializer::parse(text)
        .map_err(|e| error_at(text, file, ".".into(), e.message().into(), e.span()))?;
    serde_path_to_error::deserialize(de).map_err(|e| {
        let path = e.path().to_string();
        let inner = e.into_inner();
        let message = inner.message().to_string();
        error_at(text, file, key_of(path, &message), message, inner.span())
    })
}

/// One table of a shared configuration file, owned by the library that reads it: its name,
/// its schema (the type) and the checks beyond types.
pub trait Section: DeserializeOwned {
    /// The table's name in the file (`arbiter` for `[arbiter]`).
    const NAME: &'static str;
    /// Checks beyond the types: the key within the table and what was expected.
    fn check(&self) -> Result<(), (&'static str, String)> {
        Ok(())
    }
}

/// Reads the table [`Section::NAME`] of `text` (the contents of `file`) into `T` and checks
/// it; the other tables are not looked at. Errors name the file, line, column and the
/// dotted key (`arbiter.search`), as [`from_str`]'s do.
pub fn section<T: Section>(text: &str, file: &str) -> Result<T, TomlError> {
    let mut track = serde_path_to_error::Track::new();
    let de = toml::de::Deserializer::parse(text)
        .map_err(|e| error_at(text, file, ".".into(), e.message().into(), e.span()))?;
    let found = serde::de::DeserializeSeed::deserialize(
        OneTable::<T>(std::marker::PhantomData),
        serde_path_to_error::Deserializer::new(de, &mut track),
    );
    let value = match found {
        Ok(Some(v)) => v,
        Ok(None) => {
            let message = format!("missing table `[{}]`", T::NAME);
            return Err(error_at(text, file, T::NAME.into(), message, None));
        }
        Err(e) => {
            let message = e.message().to_string();
            let key = key_of(track.path().to_string(), &message);
            return Err(error_at(text, file, key, message, e.span()));
        }
    };
    value.check().map_err(|(key, message)| {
        error_at(text, file, format!("{}.{key}", T::NAME), message, None)
    })?;
    Ok(value)
}

/// An error at `span` of `text`, or where `key` is written when there is no span.
fn error_at(
    text: &str,
    file: &str,
    key: String,
    message: String,
    span: Option<std::ops::Range<usize>>,
) -> TomlError {
    let (line, column) = match span {
        Some(s) => line_column(text, s.start),
        None if key == "." => (0, 0),
        None => find_key(text, &key),
    };
    TomlError {
        file: file.to_string(),
        line,
        column,
        key,
        message,
    }
}

/// The dotted key an error is about: for a missing key serde reports the enclosing table,
/// so the key itself is added.
fn key_of(path: String, message: &str) -> String {
    match quoted_name(message) {
        Some(name) if message.starts_with("missing field") && !path.ends_with(&name) => {
            if path == "." {
                name
            } else {
                format!("{path}.{name}")
            }
        }
        _ => path,
    }
}

/// Deserializes the one top-level table named `T::NAME`, skipping the others.
struct OneTable<T>(std::marker::PhantomData<T>);

impl<'de, T: Section> serde::de::DeserializeSeed<'de> for OneTable<T> {
    type Value = Option<T>;
    fn deserialize<D: serde::Deserializer<'de>>(self, d: D) -> Result<Option<T>, D::Error> {
        d.deserialize_map(self)
    }
}

impl<'de, T: Section> serde::de::Visitor<'de> for OneTable<T> {
    type Value = Option<T>;
    fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
        write!(f, "a file with a table `[{}]`", T::NAME)
    }
    fn visit_map<M: serde::de::MapAccess<'de>>(self, mut map: M) -> Result<Option<T>, M::Error> {
        let mut found = None;
        while let Some(key) = map.next_key::<String>()? {
            if key == T::NAME {
                found = Some(map.next_value::<T>()?);
            } else {
                map.next_value::<serde::de::IgnoredAny>()?;
            }
        }
        Ok(found)
    }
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

/// Line and column of a dotted key (`rates.camera_hz`, `roles.arbiter.writes`, or a table
/// such as `roles.record`), for errors found after parsing: the key under its own `[table]`
/// header where the file has one, else the first line that sets its last segment
/// (`(0, 0)` when it is not written in the file).
pub fn find_key(text: &str, dotted: &str) -> (usize, usize) {
    let (table, name) = dotted.rsplit_once('.').unwrap_or(("", dotted));
    let mut current = String::new();
    let mut offset = 0;
    let mut loose = None;
    for line in text.split_inclusive('\n') {
        let trimmed = line.trim_start();
        let at = offset + (line.len() - trimmed.len());
        offset += line.len();
        if let Some(header) = trimmed.strip_prefix('[') {
            current = header
                .split(']')
                .next()
                .unwrap_or("")
                .trim_matches('[')
                .trim()
                .to_string();
            if current == dotted {
                return line_column(text, at);
            }
            continue;
        }
        if let Some(rest) = trimmed.strip_prefix(name)
            && rest.trim_start().starts_with('=')
        {
            if current == table {
                return line_column(text, at);
            }
            loose.get_or_insert(at);
        }
    }
    loose.map_or((0, 0), |at| line_column(text, at))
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

    #[derive(Debug, serde::Deserialize)]
    #[serde(deny_unknown_fields)]
    struct Gains {
        kp: f64,
    }

    impl Section for Gains {
        const NAME: &'static str = "gains";
        fn check(&self) -> Result<(), (&'static str, String)> {
            if self.kp > 0.0 {
                Ok(())
            } else {
                Err(("kp", format!("expected a gain above 0, got {}", self.kp)))
            }
        }
    }

    #[test]
    fn a_section_is_read_alone_and_named_in_its_errors() {
        let text = "[rates]\nanything = \"else\"\n\n[gains]\nkp = 2.5\n";
        assert_eq!(section::<Gains>(text, "p.toml").unwrap().kp, 2.5);
        let e = section::<Gains>("[gains]\nkp = \"big\"\n", "p.toml").unwrap_err();
        assert_eq!((e.line, e.key.as_str()), (2, "gains.kp"), "{e}");
        let e = section::<Gains>("[gains]\nkp = 1.0\nki = 1.0\n", "p.toml").unwrap_err();
        assert_eq!(e.line, 3, "an unknown key: {e}");
        assert!(e.message.contains("unknown field"), "{e}");
        let e = section::<Gains>("[gains]\n", "p.toml").unwrap_err();
        assert_eq!(e.key, "gains.kp", "{e}");
        let e = section::<Gains>("[gains]\nkp = -1.0\n", "p.toml").unwrap_err();
        assert_eq!(
            e.to_string(),
            "p.toml:2:1: key `gains.kp`: expected a gain above 0, got -1"
        );
        let e = section::<Gains>("[rates]\n", "p.toml").unwrap_err();
        assert!(e.message.contains("missing table `[gains]`"), "{e}");
    }

    #[test]
    fn positions_are_one_based_and_found_after_parsing_too() {
        let text = "a = 1\n[t]\n  camera_hz = 30\n";
        assert_eq!(line_column(text, 0), (1, 1));
        assert_eq!(find_key(text, "t.camera_hz"), (3, 3));
        assert_eq!(find_key(text, "t.nothing"), (0, 0));
        assert_eq!(line_column("é", 1), (1, 1), "inside a character: its start");
    }

    #[test]
    fn a_key_is_found_under_its_own_table() {
        let text = "a = 1\n[x]\nw = 2\n[y.z]\nw = 3\n";
        assert_eq!(find_key(text, "y.z.w"), (5, 1));
        assert_eq!(find_key(text, "x.w"), (3, 1));
        assert_eq!(find_key(text, "y.z"), (4, 1));
        assert_eq!(find_key(text, "a"), (1, 1));
        // Not under its table (a dotted key, an inline table): the first line setting it.
        assert_eq!(find_key(text, "q.w"), (3, 1));
        assert_eq!(find_key(text, "nothing"), (0, 0));
    }
}
