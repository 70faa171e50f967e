//! The `learner` command: the central wavebreak training service and its tools.
//!
//! This binary is glue: it parses flags, sets up logging and calls into the `server` library,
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
    Simulate(server::simulate::SimulateArgs),
    /// Train a policy: the learner service with local or remote workers (or --local, in-process).
    Train(server::train::TrainArgs),
    /// Evaluate a checkpoint against the baselines on held-out seeds (metrics.csv, metrics.md).
    Eval(server::eval::EvalArgs),
    /// Reproduce the paper: train Table 1's configurations, evaluate, write a report folder.
    Paper(server::paper::PaperArgs),
    /// Probe a gRPC health service (exit 0 when SERVING): the container healthcheck.
    Health(server::health::HealthArgs),
    /// Fit a Greenshields fundamental diagram to measured NGSIM data; print it, draw it (PNG).
    FitFd(server::fit_fd::FitFdArgs),
    /// Run the model without control against a measured field (data scenario): errors vs persistence.
    Replay(server::replay::ReplayArgs),
}

fn main() -> std::process::ExitCode {
    let cli = Cli::parse();
    // Data-driven scenarios (`[data]`, e.g. ngsim-us101) resolve wherever a scenario is loaded.
    server::ngsim_scenario::install();
    // With `train --log-format json` every stderr line is JSON, the fatal error too.
    let json_errors = matches!(
        &cli.command,
        Command::Train(a) if a.log_format == server::logging::LogFormat::Json
    );
    let result = match cli.command {
        Command::Simulate(args) => {
            server::logging::init_cli();
            server::simulate::run(&args)
        }
        Command::Train(args) => server::train::run_cli(args),
        Command::Eval(args) => {
            server::logging::init_cli();
            server::eval::run(&args)
        }
        Command::Paper(args) => {
            server::logging::init_cli();
            server::paper::run(&args)
        }
        Command::Health(args) => server::health::run(&args),
        Command::FitFd(args) => server::fit_fd::run(&args),
        Command::Replay(args) => {
            server::logging::init_cli();
            server::replay::run(&args)
        }
    };
    match result {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(err) => {
            let code = server::exit_code(&err);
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
