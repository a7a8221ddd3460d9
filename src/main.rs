//! `dslv`: simulate a deep-sea tracked vehicle, learn its motion with PSO-SVR, and drive it
//! over CAN. Each subcommand lives in its own module under `cmd/` and only wires
//! configuration to library calls.

// The doc comments of the CLI are its --help text, which shows units in brackets
// ("Run length [s]"); rustdoc must not read those as links.
#![allow(rustdoc::broken_intra_doc_links)]

mod cli;
mod cmd;
mod report;

use std::process::ExitCode;

use clap::{Parser, Subcommand};

/// Deep-sea landing vehicle toolkit.
#[derive(Debug, Parser)]
#[command(name = "dslv", version, about, long_about = None)]
struct Cli {
    /// Log level: error, warn, info, debug or trace (or a tracing filter such as
    /// `dslv_sim=debug`).
    #[arg(long, global = true, default_value = "info")]
    log_level: String,

    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Evaluate a RecurDyn drive expression over time and write `t_s,value` CSV.
    #[command(long_about = cmd::profile::LONG_ABOUT)]
    Profile(cmd::profile::Args),
    /// Inspect or convert trajectory files (MessagePack and CSV).
    #[command(subcommand)]
    Dataset(cmd::dataset::Command),
    /// Reproduce the seed paper's section 4: simulate, train both methods, write a report.
    #[command(long_about = cmd::reproduce::LONG_ABOUT)]
    Reproduce(cmd::reproduce::Args),
    /// Learn a six-SVR motion model (PSO-tuned ε-SVRs) from trajectories.
    Train(cmd::train::Args),
    /// Score motion models on trajectories: MSE, R², skill vs persistence, free-run fit %.
    Evaluate(cmd::evaluate::Args),
    /// Write a motion model's one-step or free-run predictions along a trajectory as CSV.
    Predict(cmd::predict::Args),
    /// Simulate the vehicle on a named scenario or two drive expressions; write the trajectory.
    #[command(long_about = cmd::simulate::LONG_ABOUT)]
    Simulate(cmd::simulate::Args),
    /// A general ε-SVR regressor for any CSV (fit, predict), the same solver as `train`.
    #[command(subcommand)]
    Svr(cmd::svr::Command),
    /// Drive the two tracks over CAN (CiA 402) with a profile and record the run;
    /// `--bus loopback` runs against the emulated vehicle in this process.
    Drive(cmd::drive::Args),
    /// Steer the vehicle along a path (MPC on a learned model, or pure pursuit) in the
    /// simulator or over CAN, and record the run with its tracking errors.
    Track(cmd::track::Args),
    /// Run the emulated vehicle (two CiA 402 drives and a navigation node, moved by the
    /// simulator in real time) on a CAN bus.
    Emulate(cmd::emulate::Args),
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    if let Err(e) = cli::logging::init(&cli.log_level) {
        eprintln!("error: {e:#}");
        return ExitCode::from(cli::EXIT_USAGE);
    }
    let result = match cli.command {
        Command::Profile(a) => cmd::profile::run(a),
        Command::Dataset(c) => match cmd::dataset::run(c) {
            Ok(code) => return code,
            Err(e) => Err(e),
        },
        Command::Reproduce(a) => cmd::reproduce::run(a),
        Command::Train(a) => cmd::train::run(a),
        Command::Evaluate(a) => cmd::evaluate::run(a),
        Command::Predict(a) => cmd::predict::run(a),
        Command::Simulate(a) => cmd::simulate::run(a),
        Command::Svr(c) => cmd::svr::run(c),
        Command::Drive(a) => match cmd::drive::run(a) {
            Ok(code) => return code,
            Err(e) => Err(e),
        },
        Command::Track(a) => match cmd::track::run(a) {
            Ok(code) => return code,
            Err(e) => Err(e),
        },
        Command::Emulate(a) => cmd::emulate::run(a),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            for cause in e.chain().skip(1) {
                eprintln!("  caused by: {cause}");
            }
            ExitCode::from(cli::EXIT_FAILURE)
        }
    }
}
