//! `learner eval`: a trained policy against the baselines on fixed held-out seeds (the library
//! is `run::eval`: held-out seeds, checkpoint loading, the baselines, the reports).
//!
//! Output (in `--out DIR`): `metrics.csv` (one row per controller, mean and standard deviation
//! over episodes of every metric), `metrics.md` (the same as a Markdown table, Table 1's columns
//! first), `eval.json` (what was run: checkpoint, scenario, seeds, mode, baselines, and the
//! reward every return was computed with). Returns are computed under the reward the checkpoint
//! was trained with (its TrainConfig's `reward_weights`/`deviation`/... applied to the scenario,
//! as training did) unless `--reward-weights`/`--deviation` say otherwise.
//! Standard output gets the Markdown table; progress (one unit per episode of each controller)
//! goes to standard error, a bar on a terminal and plain lines otherwise (`run::progress`).

use std::path::PathBuf;

use anyhow::Context as _;
use learner::ActMode;
use run::eval::baselines::{self, Baseline, PiParams, RuleParams};
use run::eval::{
    DEFAULT_EPISODES, HELD_OUT_SEED_BASE, Select, check_compatible,
    evaluate_baselines_with_progress, evaluate_policy_with_progress, held_out_seeds, load_policy,
    report, resolve_reward, resolve_scenario,
};
use run::progress::Progress;

use crate::UsageError;

/// Flags of the baselines, shared by `learner eval` and `learner paper`.
#[derive(clap::Args, Debug, Clone)]
pub struct BaselineArgs {
    /// Speed of the constant-speed baseline, as a fraction of V_max.
    #[arg(long, default_value_t = baselines::DEFAULT_CONSTANT_SPEED)]
    pub constant_speed: f64,
    /// Density rule: fraction of the road looked at ahead of the AV.
    #[arg(long, default_value_t = RuleParams::default().lookahead)]
    pub rule_lookahead: f64,
    /// Density rule: density (fraction of rho_max) above which the AV slows down.
    #[arg(long, default_value_t = RuleParams::default().threshold)]
    pub rule_threshold: f64,
    /// Density rule: speed commanded while slowing down, as a fraction of V_max.
    #[arg(long, default_value_t = RuleParams::default().slow)]
    pub rule_slow: f64,
    /// PI with saturation: length of the running mean of the AV's speed (time units).
    #[arg(long, default_value_t = PiParams::default().window)]
    pub pi_window: f64,
    /// PI with saturation: filter gain per control step, in (0, 1].
    #[arg(long, default_value_t = PiParams::default().gain)]
    pub pi_gain: f64,
    /// PI with saturation: largest catch-up speed, as a fraction of V_max.
    #[arg(long, default_value_t = PiParams::default().catch_up)]
    pub pi_catch_up: f64,
    /// PI with saturation: fraction of the road ahead whose density sets the catch-up.
    #[arg(long, default_value_t = PiParams::default().lookahead)]
    pub pi_lookahead: f64,
}

impl BaselineArgs {
    /// The three baselines (no control, constant speed, rule), validated.
    pub fn baselines(&self) -> Result<Vec<Baseline>, UsageError> {
        baselines::validate_constant(self.constant_speed).map_err(|e| UsageError(e.to_string()))?;
        let rule = RuleParams {
            lookahead: self.rule_lookahead,
            threshold: self.rule_threshold,
            slow: self.rule_slow,
        };
        rule.validate().map_err(|e| UsageError(e.to_string()))?;
        let pi = PiParams {
            window: self.pi_window,
            gain: self.pi_gain,
            catch_up: self.pi_catch_up,
            lookahead: self.pi_lookahead,
        };
        pi.validate().map_err(|e| UsageError(e.to_string()))?;
        Ok(vec![
            Baseline::NoControl,
            Baseline::Constant(self.constant_speed),
            Baseline::Rule(rule),
            Baseline::FollowerStopper,
            Baseline::Pi(pi),
        ])
    }
}

/// Flags of `learner eval`.
#[derive(clap::Args, Debug, Clone)]
pub struct EvalArgs {
    /// A checkpoint directory (`ckpt-*`), a checkpoint store, or a training run directory.
    /// Without it only the baselines are evaluated, on `--scenario` (required then).
    #[arg(long, required_unless_present = "scenario")]
    pub checkpoint: Option<PathBuf>,
    /// Which checkpoint of a store to evaluate.
    #[arg(long, value_parser = parse_select, default_value = "latest", value_name = "latest|best")]
    pub select: Select,
    /// Scenario (built-in name or TOML path). Default: the one the checkpoint was trained on.
    #[arg(long)]
    pub scenario: Option<String>,
    /// Held-out episodes per controller.
    #[arg(long, default_value_t = DEFAULT_EPISODES)]
    pub episodes: usize,
    /// Act with the Gaussian's mean (the default).
    #[arg(long, conflicts_with = "stochastic")]
    pub deterministic: bool,
    /// Sample actions from the policy's Gaussian (noise seeded by --seed).
    #[arg(long)]
    pub stochastic: bool,
    /// First held-out seed: episode i starts from seed + i.
    #[arg(long, default_value_t = HELD_OUT_SEED_BASE)]
    pub seed: u64,
    /// Reward weights W1,W2,W3 the returns are computed with. Default: the weights the checkpoint
    /// was trained with (its run's TrainConfig applied to the scenario), else the scenario's.
    #[arg(long, value_delimiter = ',', value_name = "W1,W2,W3")]
    pub reward_weights: Option<Vec<f64>>,
    /// Deviation term of the returns, `std` or `tv`. Default: as for --reward-weights.
    #[arg(long, value_parser = parse_deviation)]
    pub deviation: Option<sim::Deviation>,
    /// Baseline parameters.
    #[command(flatten)]
    pub baselines: BaselineArgs,
    /// Output directory (metrics.csv, metrics.md, eval.json).
    #[arg(long)]
    pub out: PathBuf,
}

fn parse_select(s: &str) -> Result<Select, String> {
    s.parse()
}

fn parse_deviation(s: &str) -> Result<sim::Deviation, String> {
    s.parse()
}

/// What `eval.json` records.
#[derive(serde::Serialize)]
struct EvalManifest<'a> {
    /// None: baselines only.
    checkpoint: Option<String>,
    policy_version: Option<u64>,
    env_steps: Option<u64>,
    scenario: &'a str,
    mode: &'a str,
    seeds: &'a [u64],
    baselines: Vec<String>,
    /// The reward every `return` in metrics.csv/metrics.md was computed with.
    reward: sim::RewardSpec,
    /// Where it came from: "checkpoint's training run", "scenario" or "--reward-weights".
    reward_source: String,
}

/// Runs `learner eval`.
pub fn run(args: &EvalArgs) -> anyhow::Result<()> {
    if args.episodes == 0 {
        return Err(UsageError("--episodes 0: expected at least 1 episode".into()).into());
    }
    let list = args.baselines.baselines()?;
    // A scenario given on the command line is checked before the checkpoint, so that a typo in
    // it is reported as such.
    if let Some(s) = &args.scenario {
        run::scenario::load(s)?;
    }
    let loaded = match &args.checkpoint {
        Some(c) => Some(load_policy(c, args.select).map_err(|e| UsageError(e.to_string()))?),
        None => None,
    };
    let (scenario, reward_source) = match &loaded {
        Some(loaded) => {
            let scenario = resolve_scenario(args.scenario.as_deref(), loaded)?;
            check_compatible(&loaded.policy, &scenario, &loaded.checkpoint)
                .map_err(|e| UsageError(e.to_string()))?;
            resolve_reward(
                scenario,
                loaded,
                args.reward_weights.as_deref(),
                args.deviation,
            )?
        }
        None => {
            // clap requires --scenario without --checkpoint.
            let name = args.scenario.as_deref().unwrap_or_default();
            run::eval::apply_reward_flags(
                run::scenario::load(name)?,
                "scenario".to_string(),
                args.reward_weights.as_deref(),
                args.deviation,
            )?
        }
    };
    tracing::info!(reward = %scenario.reward(), source = %reward_source, "returns under this reward");
    let mode = if args.stochastic {
        ActMode::Stochastic
    } else {
        ActMode::Deterministic
    };
    let mode_name = if args.stochastic {
        "stochastic"
    } else {
        "deterministic"
    };
    let seeds = held_out_seeds(args.seed, args.episodes);
    let checkpoint = loaded.as_ref().map(|l| l.checkpoint.display().to_string());
    tracing::info!(
        checkpoint = checkpoint.as_deref().unwrap_or("none (baselines only)"),
        scenario = scenario.name(),
        episodes = seeds.len(),
        mode = mode_name,
        "evaluating"
    );

    // Every baseline and the policy, one unit per episode.
    let controllers = list.len() + usize::from(loaded.is_some());
    let progress = Progress::new("eval", (controllers * seeds.len()) as u64, "episodes");
    let mut rows = evaluate_baselines_with_progress(&scenario, &list, &seeds, &progress)?;
    if let Some(loaded) = &loaded {
        let name = format!("ppo-{mode_name}");
        let per_av = if scenario.for_control().is_agent_mode() {
            ", shared by every AV"
        } else {
            ""
        };
        let description = format!(
            "policy v{} from {}{per_av}",
            loaded.weights.version,
            loaded.checkpoint.display()
        );
        rows.push(evaluate_policy_with_progress(
            &scenario,
            &name,
            &description,
            &loaded.policy,
            mode,
            args.seed,
            &seeds,
            &progress,
        )?);
    }
    progress.finish();

    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("creating output directory {}", args.out.display()))?;
    let who = match &loaded {
        Some(_) => format!("policy {mode_name}"),
        None => "baselines only".to_string(),
    };
    let per_av = if run::eval::agent_baselines::per_av(&scenario) {
        " (baselines on every AV, in its own frame)"
    } else {
        ""
    };
    let title = format!(
        "{}: {} episodes on held-out seeds {}..{}, {who}{per_av}; returns under {} ({reward_source})",
        scenario.name(),
        seeds.len(),
        args.seed,
        args.seed + seeds.len() as u64 - 1,
        scenario.reward()
    );
    report::write(&args.out.join("metrics.csv"), &report::metrics_csv(&rows))?;
    let md = report::metrics_md(&title, &rows);
    report::write(&args.out.join("metrics.md"), &md)?;
    let manifest = EvalManifest {
        checkpoint,
        policy_version: loaded.as_ref().map(|l| l.meta.policy_version),
        env_steps: loaded.as_ref().map(|l| l.meta.env_steps),
        scenario: scenario.name(),
        mode: mode_name,
        seeds: &seeds,
        baselines: list.iter().map(|b| b.describe()).collect(),
        reward: scenario.reward(),
        reward_source,
    };
    report::write(
        &args.out.join("eval.json"),
        &serde_json::to_string_pretty(&manifest)?,
    )?;
    print!("{md}");
    println!("wrote {}", args.out.display());
    Ok(())
}
