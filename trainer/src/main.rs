//! `dronedar-train`: the command-line layer over the `dronedar_trainer`
//! library. Every subcommand parses its arguments, calls one library
//! function and prints what it returns.

use std::process::ExitCode;

use clap::{Parser, Subcommand};
use dronedar_trainer::Result;

mod cli;

#[derive(Parser)]
#[command(
    name = "dronedar-train",
    version,
    about = "Datasets, training, evaluation and export of DroneDAR range models"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Generate a synthetic long-range drone dataset in the LRDDv3 layout.
    Synth(cli::synth::SynthArgs),
    /// Look at a dataset.
    #[command(subcommand)]
    Data(cli::data::DataCommand),
    /// Decode every frame once and write the memory-mapped crop cache(s).
    Prepare(cli::prepare::PrepareArgs),
    /// The pinhole baseline (f_px × mean span / box width) per range regime.
    Pinhole(cli::pinhole::PinholeArgs),
    /// Train a model on a prepared crop cache, then evaluate it on the test split.
    Train(cli::train::TrainArgs),
    /// Export a finished run's best checkpoint as ONNX for the server.
    Export(cli::export::ExportArgs),
    /// Evaluate runs and the pinhole baseline side by side on one split:
    /// table, CSV, error-by-range plot.
    Compare(cli::compare::CompareArgs),
    /// Evaluate exported ONNX models through onnxruntime on a dataset root,
    /// with the pinhole row and optional box-jitter levels.
    Eval(cli::eval::EvalArgs),
    /// Train and test every cell of a backbone × loss × size × gate grid
    /// and write one combined table (resumable: finished cells are reused).
    Ablate(cli::ablate::AblateArgs),
}

fn run(cli: Cli) -> Result<()> {
    match cli.command {
        Command::Synth(a) => cli::synth::run(&a),
        Command::Data(c) => cli::data::run(c),
        Command::Prepare(a) => cli::prepare::run(&a),
        Command::Pinhole(a) => cli::pinhole::run(&a),
        Command::Train(a) => cli::train::run(&a),
        Command::Export(a) => cli::export::run(&a),
        Command::Compare(a) => cli::compare::run(&a),
        Command::Eval(a) => cli::eval::run(&a),
        Command::Ablate(a) => cli::ablate::run(&a),
    }
}

/// Rust ignores SIGPIPE, so a `println!` into a closed pipe
/// (`dronedar-train … | head`) panics with "failed printing to stdout:
/// Broken pipe" and exit 101. Restoring the default action makes the
/// process end quietly when its reader goes away, as every Unix filter
/// does, and covers every print site (ours, clap's help, indicatif) in one
/// place; catching `BrokenPipe` instead would mean replacing each
/// `println!` with a fallible write, or a panic hook matching message text.
/// Files are written through `std::fs`, which SIGPIPE does not concern.
fn restore_default_sigpipe() {
    #[cfg(unix)]
    // SAFETY: called first thing in main, before any thread exists;
    // SIG_DFL is a valid disposition for SIGPIPE.
    unsafe {
        libc::signal(libc::SIGPIPE, libc::SIG_DFL);
    }
}

fn main() -> ExitCode {
    restore_default_sigpipe();
    match run(Cli::parse()) {
        Ok(()) => ExitCode::SUCCESS,
        // 128 + SIGINT, as a shell reports a process Ctrl-C ended.
        Err(e @ dronedar_trainer::Error::Interrupted { .. }) => {
            eprintln!("dronedar-train: {e}");
            ExitCode::from(130)
        }
        Err(e) => {
            eprintln!("dronedar-train: {e}");
            ExitCode::FAILURE
        }
    }
}
