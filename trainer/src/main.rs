//! `dronedar-train`: the command-line layer over the `dronedar_trainer`
//! library. Every subcommand parses its arguments, calls one library
//! function and prints what it returns.

use std::process::ExitCode;

use clap::{Parser, Subcommand};
use dronedar_trainer::Result;

/// Writes to stdout for [`outln!`] and [`out!`], flushed at once so a
/// closed reader is noticed at the line that met it.
///
/// Rust starts every program with SIGPIPE ignored, so a write into a pipe
/// whose reader has gone (`dronedar-train … | head -1`) fails with
/// `BrokenPipe`, and `println!` turns that into a panic ("failed printing
/// to stdout", exit 101). A reader that closed the pipe wants nothing
/// more, so that error ends the process quietly with status 0, as `head`
/// expects of the commands it reads; any other stdout error is said on
/// stderr and ends it with status 1. This is done at each write rather
/// than by restoring SIGPIPE's default action, which would end the process
/// by the signal (status 141 under `set -o pipefail`). Files are written
/// through `std::fs` and are not concerned; clap's `--help` ignores a
/// failed write itself and exits 0.
pub(crate) fn write_stdout(args: std::fmt::Arguments<'_>) {
    use std::io::Write;
    let mut out = std::io::stdout().lock();
    let Err(e) = out.write_fmt(args).and_then(|()| out.flush()) else {
        return;
    };
    if e.kind() == std::io::ErrorKind::BrokenPipe {
        std::process::exit(0);
    }
    eprintln!("dronedar-train: writing to stdout: {e}");
    std::process::exit(1);
}

/// `println!` that ends the process with status 0 when stdout's reader
/// has gone ([`write_stdout`]); every stdout line of the binary goes
/// through it or [`out!`].
macro_rules! outln {
    () => {
        $crate::write_stdout(format_args!("\n"))
    };
    ($($arg:tt)*) => {
        $crate::write_stdout(format_args!("{}\n", format_args!($($arg)*)))
    };
}

/// `print!` as [`outln!`] is `println!`.
macro_rules! out {
    ($($arg:tt)*) => {
        $crate::write_stdout(format_args!($($arg)*))
    };
}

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
    /// Copy an exported anchored model with metadata declaring the span
    /// its graph assumes (dronedar.span, dronedar.span_prior_m).
    DeclareSpan(cli::export::DeclareSpanArgs),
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
        Command::DeclareSpan(a) => cli::export::declare_span(&a),
        Command::Compare(a) => cli::compare::run(&a),
        Command::Eval(a) => cli::eval::run(&a),
        Command::Ablate(a) => cli::ablate::run(&a),
    }
}

fn main() -> ExitCode {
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
