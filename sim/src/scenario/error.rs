//! [`ConfigError`]: why a scenario could not be loaded (every variant names the file).

/// A scenario that could not be loaded: every variant names the file (`origin`).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ConfigError {
    /// Neither a built-in name nor an existing file.
    #[error(
        "unknown scenario `{name}`: expected a built-in name ({known}) or a path to a .toml file"
    )]
    UnknownScenario {
        /// What was asked for.
        name: String,
        /// The built-in names, comma separated.
        known: String,
    },
    /// The file could not be read.
    #[error("{origin}: cannot read the scenario file: {message}")]
    Io {
        /// The path.
        origin: String,
        /// The OS error.
        message: String,
    },
    /// TOML syntax, an unknown or missing key, or a value of the wrong type.
    #[error("{origin}: {message}")]
    Parse {
        /// The file.
        origin: String,
        /// The parser's message (it names the key, the line and, for unknown keys, the allowed ones).
        message: String,
    },
    /// A value that parses but is out of range or inconsistent.
    #[error("{origin}: field `{field}` = {value}: expected {expected}")]
    Invalid {
        /// The file.
        origin: String,
        /// The field path, e.g. `road.cells` or `av[1].alpha`.
        field: String,
        /// The offending value as written.
        value: String,
        /// What would have been accepted.
        expected: String,
    },
}
