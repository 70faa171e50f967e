//! Reading a scenario: [`Scenario::from_toml_str`] (TOML text, with parse errors that name the
//! line and the table) and [`Scenario::load`] (a built-in name or a file path: the only IO of
//! this crate).

use crate::scenario::builtins::{BUILTIN_NAMES, BUILTINS};
use crate::scenario::error::ConfigError;
use crate::scenario::schema::RawScenario;
use crate::scenario::validated::Scenario;

/// Finds the `[table]` header that precedes byte offset `at`, to name the table of a parse error.
fn table_at(text: &str, at: usize) -> Option<String> {
    // Include the line the error points at: a missing key points at its table's header.
    let at = at.min(text.len());
    let end = text[at..].find('\n').map_or(text.len(), |k| at + k);
    let head = text.get(..end)?;
    head.lines()
        .rev()
        .map(str::trim)
        .find(|l| l.starts_with('['))
        .map(|l| l.to_string())
}

impl Scenario {
    /// Parses and validates a scenario; `origin` (a file name) prefixes every error.
    pub fn from_toml_str(text: &str, origin: &str) -> Result<Scenario, ConfigError> {
        let raw: RawScenario = toml::from_str(text).map_err(|e| {
            let table = e.span().and_then(|s| table_at(text, s.start));
            let mut message = e.message().trim().to_string();
            if let Some(t) = table {
                message = format!("in table {t}: {message}");
            } else {
                message = format!("at top level: {message}");
            }
            if let Some(span) = e.span() {
                let line = text[..span.start.min(text.len())].matches('\n').count() + 1;
                let snippet = text.lines().nth(line - 1).unwrap_or("").trim();
                message = format!("line {line} (`{snippet}`), {message}");
            }
            ConfigError::Parse {
                origin: origin.to_string(),
                message,
            }
        })?;
        Scenario::from_raw(raw, origin)
    }

    /// Loads a built-in scenario by name, or a scenario file by path.
    pub fn load(name_or_path: &str) -> Result<Scenario, ConfigError> {
        if let Some((name, text)) = BUILTINS.iter().find(|(n, _)| *n == name_or_path) {
            return Scenario::from_toml_str(text, &format!("scenarios/{name}.toml (built-in)"));
        }
        let path = std::path::Path::new(name_or_path);
        if path.is_file() {
            // Reading the scenario file is the only IO this crate does.
            let text = std::fs::read_to_string(path).map_err(|e| ConfigError::Io {
                origin: name_or_path.to_string(),
                message: e.to_string(),
            })?;
            if let Ok(table) = text.parse::<toml::Table>()
                && table.contains_key("data")
            {
                return Err(ConfigError::Invalid {
                    origin: name_or_path.to_string(),
                    field: "data".to_string(),
                    value: "(a table)".to_string(),
                    expected: "a scenario without a [data] table here: data-driven scenarios \
                               are resolved by `run::scenario::load` (the `run` library, which \
                               the `learner` tool and the Python package use), as sim reads no \
                               data files"
                        .to_string(),
                });
            }
            return Scenario::from_toml_str(&text, name_or_path);
        }
        if name_or_path.ends_with(".toml") || name_or_path.contains(std::path::MAIN_SEPARATOR) {
            return Err(ConfigError::Io {
                origin: name_or_path.to_string(),
                message: "no such file".to_string(),
            });
        }
        Err(ConfigError::UnknownScenario {
            name: name_or_path.to_string(),
            known: BUILTIN_NAMES.join(", "),
        })
    }
}

impl Default for Scenario {
    /// The default built-in scenario, `shockwave`.
    fn default() -> Scenario {
        Scenario::load(BUILTIN_NAMES[0]).expect("built-in scenarios are valid (tested)")
    }
}
