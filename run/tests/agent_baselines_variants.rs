//! The baselines run on every `highway-waves` variant (issue 24: 2/5/10% AVs, alpha 0.6 and 0,
//! the smooth "do no harm" demand, the agent-observed road), each AV driven in its own frame.
//!
//! Each built-in is read from scenarios/ and shortened (warm-up 6, horizon 3: 6 decisions) so
//! that the test is quick; the road, the demand, the arrivals and the AVs' alpha are the
//! built-in's. The evaluation goes through `evaluate_baselines_with_progress`, the path of
//! `learner eval`.

use run::eval::agent_baselines::{agent_scenario, per_av};
use run::eval::baselines::{Baseline, PiParams, RuleParams};
use run::progress::Progress;

/// The highway-waves built-ins (2/5/10% AVs, alpha 0.6 and 0, the smooth demand, the agent
/// observation).
fn variants() -> Vec<&'static str> {
    sim::Scenario::builtin_names()
        .iter()
        .copied()
        .filter(|n| n.starts_with("highway-waves"))
        .collect()
}

fn shortened(name: &str) -> sim::Scenario {
    let path = format!("{}/../scenarios/{name}.toml", env!("CARGO_MANIFEST_DIR"));
    let text = std::fs::read_to_string(&path).unwrap();
    let warm = text.lines().find(|l| l.starts_with("warmup =")).unwrap();
    let horizon = text.lines().find(|l| l.starts_with("horizon =")).unwrap();
    let text = text
        .replace(warm, "warmup = 6.0")
        .replace(horizon, "horizon = 3.0");
    sim::Scenario::from_toml_str(&text, &path).unwrap_or_else(|e| panic!("{e}"))
}

fn baselines() -> Vec<Baseline> {
    vec![
        Baseline::NoControl,
        Baseline::Constant(0.76),
        Baseline::Rule(RuleParams::default()),
        Baseline::FollowerStopper,
        Baseline::Pi(PiParams::default()),
    ]
}

#[test]
fn every_baseline_runs_on_every_highway_waves_variant_driving_each_av() {
    let variants = variants();
    assert_eq!(variants.len(), 8, "{variants:?}");
    for name in variants {
        let sc = shortened(name);
        assert!(per_av(&sc), "{name}: AVs arrive with the traffic");
        let agents = agent_scenario(&sc);
        assert!(agents.agent_obs_dim() > 0, "{name}");
        // Every baseline drives the AVs present: the controller is called once per decision
        // with one action per AV, and some AVs are on the road after the warm-up.
        for b in baselines() {
            let mut controller = b.agent_controller(&agents).unwrap();
            let (mut calls, mut rows) = (0usize, 0usize);
            let mut counted = |a: &sim::Agents<'_>, act: &mut [f32]| {
                assert_eq!(act.len(), a.len());
                controller(a, act);
                assert!(
                    act.iter().all(|x| x.is_finite() && (0.0..=1.0).contains(x)),
                    "{name}, {}: {act:?}",
                    b.name()
                );
                calls += 1;
                rows += a.len();
            };
            let rec = sim::run_agent_episode(&agents, 1, &mut counted).unwrap();
            assert_eq!(
                calls,
                agents.episode_steps() as usize,
                "{name}, {}",
                b.name()
            );
            assert!(rows >= calls, "{name}, {}: {rows} AV-decisions", b.name());
            let s = rec.summary;
            for (k, v) in [
                ("throughput", s.throughput),
                ("speed_std", s.speed_std),
                ("fuel_per_100km", s.fuel_per_100km),
                ("queue_growth", s.queue_growth),
            ] {
                assert!(v.is_finite(), "{name}, {}: {k} = {v}", b.name());
            }
        }
        // The path of `learner eval`: five rows of one finite episode each.
        let evals = run::eval::evaluate_baselines_with_progress(
            &sc,
            &baselines(),
            &[2],
            &Progress::hidden(),
        )
        .unwrap();
        assert_eq!(evals.len(), 5, "{name}");
        for e in &evals {
            assert_eq!(e.episodes.len(), 1);
            assert!(e.episodes[0].avg_speed.is_finite(), "{name}, {}", e.name);
        }
    }
}
