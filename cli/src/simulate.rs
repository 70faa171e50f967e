//! `learner simulate`: run one episode of a scenario and write what a traffic engineer looks at.
//!
//! Output files (in `--out DIR`, created if needed):
//! - `speed.csv` (second-order models only): the speed field, same layout as density.csv without
//!   the queue column; `speed_time_space.png` draws it.
//! - `density.csv`: header `t,c0,c1,...,queue`, one row per saved time, cell averages in the
//!   scenario's units, and last the vehicles waiting in the entrance queue (density x length
//!   units; 0 without an `[inflow]` demand);
//! - `av.csv`: header `t,av,position,speed,id`, one row per AV present per saved time (`av` is
//!   its index among the AVs present, upstream first; `id` is the AV's, stable over the
//!   episode: with AVs arriving with the traffic, read trajectories by `id`);
//! - `av_tracks.csv`: header `id,entry,exit`, each AV's entry and exit time (exit empty while
//!   it is on the road at the end);
//! - `vehicles.csv`: header `t,vehicle,position,queued`, one row per vehicle label
//!   (`sim::vehicles`: Newell's cumulative count from the scheme's face fluxes) per saved time,
//!   position wrapped onto the road, `queued` 1 for a vehicle waiting in the entrance queue;
//! - `metrics.json`: the episode summary ([`sim::EpisodeSummary`]: the paper's metrics, the
//!   speed spreads, travel time, delay, vehicles served, queue and fuel) plus what was run and
//!   the reward its return was computed with;
//! - `time_space.png`: the density heatmap (time on x, position on y, labelled colour bar) with
//!   every k-th vehicle's trajectory (thin grey lines, about 10 of them) and the AV
//!   trajectories drawn over it.
//!
//! Progress (one unit per control step) goes to standard error: a bar on a terminal, plain
//! lines otherwise ([`run::progress`]); standard output only gets the summary.

use std::path::{Path, PathBuf};

use crate::UsageError;
use run::progress::Progress;

/// Flags of `learner simulate`.
#[derive(clap::Args, Debug, Clone)]
pub struct SimulateArgs {
    /// A built-in scenario name (see `docs/scenarios.md`) or a path to a scenario TOML file.
    #[arg(long, default_value = "shockwave")]
    pub scenario: String,
    /// Drive every AV at this constant desired speed, in the scenario's speed units
    /// (a fraction of V_max in normalized units). Default: each AV's `speed` from the scenario.
    #[arg(long, conflicts_with = "no_av")]
    pub av_speed: Option<f64>,
    /// Remove the AVs: pure human traffic on the same road and initial data.
    #[arg(long)]
    pub no_av: bool,
    /// Who drives the AVs: `checkpoint:DIR` (a trained policy, its mean action unless
    /// --stochastic; DIR as for `learner eval --checkpoint`), `no-control` (V_max), `constant:V`
    /// (V a fraction of V_max), `rule` (the density rule of `learner eval`, default parameters),
    /// `follower-stopper` (V_eq of the mean density) or `pi` (the PI controller with saturation).
    #[arg(long, conflicts_with_all = ["no_av", "av_speed"])]
    pub policy: Option<String>,
    /// With `--policy checkpoint:DIR`: sample the actions (noise seeded by --seed).
    #[arg(long, requires = "policy")]
    pub stochastic: bool,
    /// Seed of the episode's initial data (the same seed gives the same episode, bit for bit).
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Output directory.
    #[arg(long)]
    pub out: PathBuf,
}

/// Runs `learner simulate`.
pub fn run(args: &SimulateArgs) -> anyhow::Result<()> {
    let scenario = run::scenario::load(&args.scenario)?;
    let scenario = if args.no_av {
        scenario.without_avs()
    } else {
        scenario
    };
    let (controller_name, speeds) = match args.av_speed {
        Some(v) => {
            if !v.is_finite() || v < 0.0 || v > scenario.v_max() {
                return Err(UsageError(format!(
                    "--av-speed {v}: expected a speed in [0, {}] (the scenario's v_max)",
                    scenario.v_max()
                ))
                .into());
            }
            (
                format!("constant speed {v}"),
                vec![v / scenario.v_max(); scenario.n_avs()],
            )
        }
        None if scenario.n_avs() == 0 => match scenario.arrival_speed() {
            // AVs arriving with the traffic drive at their command (`[inflow] av_speed`).
            Some(v) => (
                format!(
                    "{:.0}% AVs arriving at {v:.2} V_max",
                    100.0 * scenario.av_share()
                ),
                Vec::new(),
            ),
            None => ("no AV".to_string(), Vec::new()),
        },
        None => ("scenario speeds".to_string(), scenario.av_speeds()),
    };
    let loaded = match args
        .policy
        .as_deref()
        .and_then(|p| p.strip_prefix("checkpoint:"))
    {
        Some(dir) => {
            let loaded = run::eval::load_policy(Path::new(dir), run::eval::Select::Latest)
                .map_err(|e| UsageError(e.to_string()))?;
            run::eval::check_compatible(&loaded.policy, &scenario, &loaded.checkpoint)
                .map_err(|e| UsageError(e.to_string()))?;
            Some(loaded)
        }
        None => None,
    };
    // A baseline on a road where AVs arrive with the traffic drives every AV present, each in
    // its own frame (run::eval::agent_baselines).
    let per_av = match (args.policy.as_deref(), &loaded) {
        (Some(p), None) if run::eval::agent_baselines::per_av(&scenario) => {
            Some(parse_baseline(p)?)
        }
        _ => None,
    };
    if let Some(b) = per_av {
        let sc = run::eval::agent_baselines::agent_scenario(&scenario);
        let mut driver = b
            .agent_controller(&sc)
            .expect("agent_scenario observes agents");
        let name = format!("{} on every AV, in its own frame", b.name());
        return per_av_episode(args, &scenario, &sc, &name, &mut driver);
    }
    // A shared policy on a road observed per AV (or where AVs arrive with the traffic): every
    // AV present acts on its own row (sim::Scenario::for_control).
    if let Some(l) = &loaded
        && scenario.for_control().is_agent_mode()
    {
        let sc = scenario.for_control();
        let (mode, name) = policy_mode(args, l);
        let name = format!("{name} on every AV");
        let mut driver = run::eval::policy_agent_controller(&l.policy, mode, args.seed);
        return per_av_episode(args, &scenario, &sc, &name, &mut driver);
    }
    let (controller_name, mut driver): (String, run::eval::baselines::Controller<'_>) =
        match (args.policy.as_deref(), &loaded) {
            (_, Some(l)) => {
                let (mode, name) = policy_mode(args, l);
                (
                    name,
                    Box::new(run::eval::policy_controller(&l.policy, mode, args.seed)),
                )
            }
            (Some(p), None) => {
                let b = parse_baseline(p)?;
                (b.describe(), b.controller(&scenario))
            }
            (None, None) => (
                controller_name,
                Box::new(move |_obs: &[f32], actions: &mut [f32]| {
                    for (a, &s) in actions.iter_mut().zip(&speeds) {
                        *a = s as f32;
                    }
                }),
            ),
        };
    tracing::info!(scenario = scenario.name(), seed = args.seed, controller = %controller_name, "simulating");
    // One unit per control step: the driver is called once per step.
    let progress = Progress::new(
        "simulate",
        u64::from(scenario.episode_steps()),
        "control steps",
    );
    let mut counted = |obs: &[f32], actions: &mut [f32]| {
        driver(obs, actions);
        progress.inc(1);
    };
    let record = sim::run_episode(&scenario, args.seed, &mut counted)?;
    progress.finish();
    finish(args, &scenario, &record, &controller_name)
}

/// The action mode `--stochastic` asks for and the policy's name in the outputs.
fn policy_mode(args: &SimulateArgs, l: &run::eval::LoadedPolicy) -> (learner::ActMode, String) {
    let (mode, word) = if args.stochastic {
        (learner::ActMode::Stochastic, "stochastic")
    } else {
        (learner::ActMode::Deterministic, "deterministic")
    };
    (mode, format!("policy v{} ({word})", l.weights.version))
}

/// One episode of `sc` (`scenario` observed per AV) with `driver` on every AV present, written
/// as `finish` writes it.
fn per_av_episode(
    args: &SimulateArgs,
    scenario: &sim::Scenario,
    sc: &sim::Scenario,
    name: &str,
    driver: &mut dyn FnMut(&sim::Agents<'_>, &mut [f32]),
) -> anyhow::Result<()> {
    tracing::info!(scenario = scenario.name(), seed = args.seed, controller = %name, "simulating");
    let progress = Progress::new("simulate", u64::from(sc.episode_steps()), "control steps");
    let mut counted = |agents: &sim::Agents<'_>, actions: &mut [f32]| {
        driver(agents, actions);
        progress.inc(1);
    };
    let record = sim::run_agent_episode(sc, args.seed, &mut counted)?;
    progress.finish();
    finish(args, scenario, &record, name)
}

/// Writes the episode's outputs and prints its summary.
fn finish(
    args: &SimulateArgs,
    scenario: &sim::Scenario,
    record: &sim::EpisodeRecord,
    controller_name: &str,
) -> anyhow::Result<()> {
    run::render::write_outputs(&args.out, scenario, record, args.seed, controller_name)?;
    let s = &record.summary;
    println!(
        "{}: avg flux {:.4}, min flux {:.4}, ego speed {:.4}, avg speed {:.4}, speed std {:.4} (cells {:.4}), speed TV {:.4}, throughput {:.4}",
        scenario.name(),
        s.avg_flux,
        s.min_flux,
        s.ego_speed,
        s.avg_speed,
        s.speed_std,
        s.cell_speed_std,
        s.speed_tv,
        s.throughput
    );
    println!(
        "  travel time {:.4}, delay {:.4}, vehicles served {:.4}, queue at the end {:.4}, fuel {:.3} L ({:.2} L/100 km); return {:.4} under {}",
        s.travel_time,
        s.delay,
        s.vehicles_served,
        s.queue_end,
        s.fuel,
        s.fuel_per_100km,
        s.episode_return,
        scenario.reward()
    );
    println!("wrote {}", args.out.display());
    Ok(())
}

/// Parses `--policy` values other than `checkpoint:DIR`.
fn parse_baseline(p: &str) -> Result<run::eval::baselines::Baseline, UsageError> {
    use run::eval::baselines::{Baseline, PiParams, RuleParams};
    let bad = || {
        UsageError(format!(
            "--policy {p}: expected checkpoint:DIR, no-control, constant:V (V in [0, 1]), rule, follower-stopper or pi"
        ))
    };
    match p {
        "no-control" => Ok(Baseline::NoControl),
        "rule" => Ok(Baseline::Rule(RuleParams::default())),
        "follower-stopper" => Ok(Baseline::FollowerStopper),
        "pi" => Ok(Baseline::Pi(PiParams::default())),
        _ => {
            let v: f64 = p
                .strip_prefix("constant:")
                .ok_or_else(bad)?
                .parse()
                .map_err(|_| bad())?;
            run::eval::baselines::validate_constant(v).map_err(|_| bad())?;
            Ok(Baseline::Constant(v))
        }
    }
}
