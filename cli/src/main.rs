//! The `learner` command: the central wavebreak training service and its tools.
//!
//! This binary is glue: it parses flags, sets up logging and calls into the `run`, `server` and `worker` libraries,
//! mapping errors to exit codes (2 for bad input, 1 for anything else).

use clap::{Parser, Subcommand};

/// wavebreak: train autonomous vehicles to break stop-and-go waves.
#[derive(Parser, Debug)]
#[command(name = "learner", version, about, long_about = None)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Run one episode of a scenario and write density.csv, av.csv, metrics.json, time_space.png.
    Simulate(learner_cli::simulate::SimulateArgs),
    /// Train a policy: the learner service with local or remote workers (or --local, in-process).
    Train(learner_cli::train::TrainArgs),
    /// Evaluate a checkpoint against the baselines on held-out seeds (metrics.csv, metrics.md).
    Eval(learner_cli::eval::EvalArgs),
    /// Reproduce the paper: train Table 1's configurations, evaluate, write a report folder.
    Paper(learner_cli::paper::PaperArgs),
    /// Probe a gRPC health service (exit 0 when SERVING): the container healthcheck.
    Health(learner_cli::health::HealthArgs),
    /// Fit a Greenshields fundamental diagram to measured NGSIM data; print it, draw it (PNG).
    FitFd(learner_cli::fit_fd::FitFdArgs),
    /// Run the model without control against a measured field (data scenario): errors vs persistence.
    Replay(learner_cli::replay::ReplayArgs),
}

fn main() -> std::process::ExitCode {
    let cli = Cli::parse();
    // With `train --log-format json` every stderr line is JSON, the fatal error too.
    let json_errors = matches!(
        &cli.command,
        Command::Train(a) if a.log_format == learner_cli::logging::LogFormat::Json
    );
    // `WAVEBREAK_SIMD` (sim::simd) is checked before any simulation runs; `train` checks it
    // after installing its logger, so that with JSON logs its refusal is a JSON line too.
    let simd = || {
        sim::simd::check_env()
            .map(|_| ())
            .map_err(anyhow::Error::from)
    };
    let result = match cli.command {
        Command::Simulate(args) => {
            learner_cli::logging::init_cli();
            simd().and_then(|()| learner_cli::simulate::run(&args))
        }
        Command::Train(args) => learner_cli::train::run_cli(args),
        Command::Eval(args) => {
            learner_cli::logging::init_cli();
            simd().and_then(|()| learner_cli::eval::run(&args))
        }
        Command::Paper(args) => {
            learner_cli::logging::init_cli();
            simd().and_then(|()| learner_cli::paper::run(&args))
        }
        Command::Health(args) => learner_cli::health::run(&args),
        Command::FitFd(args) => simd().and_then(|()| learner_cli::fit_fd::run(&args)),
        Command::Replay(args) => {
            learner_cli::logging::init_cli();
            simd().and_then(|()| learner_cli::replay::run(&args))
        }
    };
    match result {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(err) => {
            let code = learner_cli::exit_code(&err);
            if json_errors {
                // The JSON subscriber is installed by `train` before anything can fail.
                tracing::error!(error = %format!("{err:#}"), exit_code = code, "fatal error");
            } else {
                eprintln!("error: {err:#}");
            }
            std::process::ExitCode::from(code)
        }
    }
}
