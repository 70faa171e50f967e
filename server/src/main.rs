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
}

fn main() -> std::process::ExitCode {
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Simulate(args) => {
            server::logging::init_cli();
            server::simulate::run(&args)
        }
        Command::Train(args) => server::train::run_cli(args),
    };
    match result {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(err) => {
            eprintln!("error: {err:#}");
            std::process::ExitCode::from(server::exit_code(&err))
        }
    }
}
