//! The built-in scenarios, embedded from `scenarios/*.toml`.

use crate::scenario::validated::Scenario;

/// Built-in scenarios, embedded from `scenarios/*.toml`; the first is the default.
pub(super) const BUILTINS: &[(&str, &str)] = &[
    (
        "shockwave",
        include_str!("../../../scenarios/shockwave.toml"),
    ),
    ("ring", include_str!("../../../scenarios/ring.toml")),
    (
        "bottleneck",
        include_str!("../../../scenarios/bottleneck.toml"),
    ),
    (
        "peak-hour",
        include_str!("../../../scenarios/peak-hour.toml"),
    ),
    ("incident", include_str!("../../../scenarios/incident.toml")),
    (
        "variable-demand",
        include_str!("../../../scenarios/variable-demand.toml"),
    ),
    (
        "ring-stopgo",
        include_str!("../../../scenarios/ring-stopgo.toml"),
    ),
    (
        "highway-stopgo",
        include_str!("../../../scenarios/highway-stopgo.toml"),
    ),
    (
        "highway-waves",
        include_str!("../../../scenarios/highway-waves.toml"),
    ),
    (
        "highway-waves-2",
        include_str!("../../../scenarios/highway-waves-2.toml"),
    ),
    (
        "highway-waves-10",
        include_str!("../../../scenarios/highway-waves-10.toml"),
    ),
    (
        "highway-waves-2-single",
        include_str!("../../../scenarios/highway-waves-2-single.toml"),
    ),
    (
        "highway-waves-5-single",
        include_str!("../../../scenarios/highway-waves-5-single.toml"),
    ),
    (
        "highway-waves-10-single",
        include_str!("../../../scenarios/highway-waves-10-single.toml"),
    ),
    (
        "highway-waves-smooth",
        include_str!("../../../scenarios/highway-waves-smooth.toml"),
    ),
    (
        "highway-waves-agents",
        include_str!("../../../scenarios/highway-waves-agents.toml"),
    ),
];

/// The built-in names, in the order of [`BUILTINS`].
pub(super) const BUILTIN_NAMES: &[&str] = &[
    "shockwave",
    "ring",
    "bottleneck",
    "peak-hour",
    "incident",
    "variable-demand",
    "ring-stopgo",
    "highway-stopgo",
    "highway-waves",
    "highway-waves-2",
    "highway-waves-10",
    "highway-waves-2-single",
    "highway-waves-5-single",
    "highway-waves-10-single",
    "highway-waves-smooth",
    "highway-waves-agents",
];

impl Scenario {
    /// The built-in scenario names; "shockwave" first, the default.
    pub fn builtin_names() -> &'static [&'static str] {
        BUILTIN_NAMES
    }
}
