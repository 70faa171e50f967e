//! Scenario files: the TOML schema, its validation into [`Scenario`], and the built-in scenarios.
//!
//! A scenario is parsed with serde (`deny_unknown_fields` everywhere) into a raw mirror of the
//! file, then validated once into a [`Config`](config::Config) whose fields the solver uses without re-checking.
//! The raw mirror is kept so that [`Scenario::to_toml_string`] round-trips. Every validation
//! error names the file, the field path, the offending value and what was expected. The schema
//! is documented field by field in `docs/scenarios.md`.
//!
//! # Layout
//! - `schema`: the raw mirror of the file (the `Raw*` structs), [`BoundaryKind`], [`ModelKind`]
//!   and the defaults of optional keys.
//! - `validate`: the raw file into a [`Config`](config::Config), one function per table.
//! - `config`: the runtime configuration the solver reads ([`Config`](config::Config): plain data, at the
//!   bottom of the crate's module graph).
//! - `profile`: the boundary time profiles (`[inflow]`, `[outflow]`).
//! - `validated`: [`Scenario`], its variants and accessors; `reward_range`: the bounds of one
//!   step's reward.
//! - `load`: parsing and file reading ([`Scenario::load`]); `builtins`: the embedded scenarios.
//! - `error`: [`ConfigError`].

mod builtins;
pub(crate) mod config;
pub(crate) mod error;
mod load;
pub(crate) mod profile;
mod reward_range;
pub(crate) mod schema;
pub(crate) mod validate;
pub(crate) mod validated;

pub use error::ConfigError;
pub use schema::{AvMode, BoundaryKind, DEFAULT_SENSORS, DEFAULT_SUBSTEPS, ModelKind};
pub use validate::MAX_PROFILE_BINS;
pub use validated::{AGENT_WINDOW, Scenario};

pub use crate::metrics::reward::DEFAULT_REWARD_WEIGHTS;
