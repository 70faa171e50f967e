//! Scenario specs from Python: a built-in name, a path, or TOML text, plus keyword overrides.

use pyo3::prelude::*;
use sim::{ConfigError, EpisodeSummary, Scenario, StepMetrics};

use crate::ScenarioError;

/// Origin named in errors for a scenario given as TOML text.
const TEXT_ORIGIN: &str = "<scenario TOML text>";

fn scenario_err(e: ConfigError) -> PyErr {
    ScenarioError::new_err(e.to_string())
}

/// True when `spec` is TOML text rather than a name or a path: a name or a path has no newline
/// and no `=`, and every scenario file has at least one `key = value` line.
fn is_toml_text(spec: &str) -> bool {
    spec.contains('\n') || spec.contains('=')
}

/// Loads `spec` (built-in name, path or TOML text; data-driven scenarios included, through
/// `run::scenario::load` as the `learner` tool does), then applies `overrides_json`, a JSON
/// object of scenario keys: a table (`road`, `time`, `control`, ...) given as an object is merged
/// key by key into the scenario's table, anything else replaces the key. The result is validated
/// again, so an override out of range gets the same message a file would.
pub fn load(spec: &str, overrides_json: Option<&str>) -> PyResult<Scenario> {
    let scenario = if is_toml_text(spec) {
        let is_data = spec
            .parse::<toml::Table>()
            .map(|t| t.contains_key("data"))
            .unwrap_or(false);
        if is_data {
            run::scenario::resolve_str(spec, TEXT_ORIGIN).map(|r| r.scenario)
        } else {
            Scenario::from_toml_str(spec, TEXT_ORIGIN)
        }
    } else {
        run::scenario::load(spec)
    }
    .map_err(scenario_err)?;
    match overrides_json {
        None => Ok(scenario),
        Some(json) => apply_overrides(&scenario, json),
    }
}

fn apply_overrides(scenario: &Scenario, json: &str) -> PyResult<Scenario> {
    let overrides: serde_json::Value = serde_json::from_str(json)
        .map_err(|e| ScenarioError::new_err(format!("overrides: {e}")))?;
    let serde_json::Value::Object(overrides) = overrides else {
        return Err(ScenarioError::new_err(
            "overrides: expected keyword arguments naming scenario keys",
        ));
    };
    let mut table: toml::Table = scenario
        .to_toml_string()
        .parse()
        .map_err(|e| ScenarioError::new_err(format!("{}: {e}", scenario.origin())))?;
    for (key, value) in overrides {
        let value = json_to_toml(&value).ok_or_else(|| {
            ScenarioError::new_err(format!("override `{key}`: null is not a value"))
        })?;
        match (table.get_mut(&key), value) {
            (Some(toml::Value::Table(old)), toml::Value::Table(new)) => {
                for (k, v) in new {
                    old.insert(k, v);
                }
            }
            (_, v) => {
                table.insert(key, v);
            }
        }
    }
    let text =
        toml::to_string(&table).map_err(|e| ScenarioError::new_err(format!("overrides: {e}")))?;
    let origin = format!("{} with overrides", scenario.origin());
    Scenario::from_toml_str(&text, &origin).map_err(scenario_err)
}

fn json_to_toml(v: &serde_json::Value) -> Option<toml::Value> {
    use serde_json::Value as J;
    Some(match v {
        J::Null => return None,
        J::Bool(b) => toml::Value::Boolean(*b),
        J::Number(n) => match n.as_i64() {
            Some(i) => toml::Value::Integer(i),
            None => toml::Value::Float(n.as_f64()?),
        },
        J::String(s) => toml::Value::String(s.clone()),
        J::Array(a) => toml::Value::Array(a.iter().map(json_to_toml).collect::<Option<_>>()?),
        J::Object(o) => {
            let mut t = toml::Table::new();
            for (k, v) in o {
                t.insert(k.clone(), json_to_toml(v)?);
            }
            toml::Value::Table(t)
        }
    })
}

/// The built-in scenario names: sim's, then the data-driven ones (`ngsim-*`).
#[pyfunction]
pub fn builtin_scenarios() -> Vec<String> {
    Scenario::builtin_names()
        .iter()
        .copied()
        .chain(run::scenario::BUILTINS.iter().map(|(n, _)| *n))
        .map(str::to_string)
        .collect()
}

/// The resolved scenario as TOML text (what a worker receives; data scenarios resolved).
#[pyfunction]
#[pyo3(signature = (scenario, overrides_json=None))]
pub fn scenario_toml(scenario: &str, overrides_json: Option<&str>) -> PyResult<String> {
    Ok(load(scenario, overrides_json)?.to_toml_string())
}

/// The names of the step metrics (`sim::StepMetrics`'s fields, in order).
#[pyfunction]
pub fn metric_names() -> PyResult<Vec<&'static str>> {
    crate::flat::names(&StepMetrics::default())
        .map_err(|e| pyo3::exceptions::PyRuntimeError::new_err(e.to_string()))
}

/// The names of the episode summary's fields (`sim::EpisodeSummary`'s, in order).
#[pyfunction]
pub fn summary_names() -> PyResult<Vec<&'static str>> {
    crate::flat::names(&EpisodeSummary::default())
        .map_err(|e| pyo3::exceptions::PyRuntimeError::new_err(e.to_string()))
}

/// Flattens `value` into a Python dict of floats (the step metrics or the episode summary).
pub fn to_dict<'py, T: serde::Serialize>(
    py: Python<'py>,
    value: &T,
) -> PyResult<Bound<'py, pyo3::types::PyDict>> {
    let err = |e: crate::flat::FlatError| pyo3::exceptions::PyRuntimeError::new_err(e.to_string());
    let names = crate::flat::names(value).map_err(err)?;
    let mut vals = vec![0.0; names.len()];
    crate::flat::write(value, &mut vals, 1).map_err(err)?;
    let d = pyo3::types::PyDict::new(py);
    for (n, v) in names.iter().zip(vals) {
        d.set_item(n, v)?;
    }
    Ok(d)
}

/// Scenario facts the Python layer needs for spaces, metadata and docs.
pub fn describe<'py>(py: Python<'py>, s: &Scenario) -> PyResult<Bound<'py, pyo3::types::PyDict>> {
    let d = pyo3::types::PyDict::new(py);
    d.set_item("name", s.name())?;
    d.set_item("origin", s.origin())?;
    d.set_item("obs_dim", s.obs_dim())?;
    d.set_item("act_dim", s.act_dim())?;
    d.set_item("n_avs", s.n_avs())?;
    d.set_item("sensors", s.sensors())?;
    d.set_item("frame", s.obs_frame().as_str())?;
    d.set_item("cells", s.cells())?;
    d.set_item("length", s.length())?;
    d.set_item("v_max", s.v_max())?;
    d.set_item("rho_max", s.rho_max())?;
    d.set_item("ring", s.is_ring())?;
    d.set_item("episode_steps", s.episode_steps())?;
    d.set_item("control_interval", s.control_interval())?;
    d.set_item("substeps", s.substeps())?;
    d.set_item("dt", s.dt())?;
    d.set_item("horizon", s.horizon())?;
    d.set_item("reward_weights", s.reward_weights().to_vec())?;
    let reward = s.reward();
    d.set_item("deviation", reward.deviation.as_str())?;
    d.set_item("delay_weight", reward.delay)?;
    d.set_item("fuel_weight", reward.fuel)?;
    d.set_item("model", s.model_kind().as_str())?;
    d.set_item("av_speeds", s.av_speeds())?;
    d.set_item("toml", s.to_toml_string())?;
    Ok(d)
}
