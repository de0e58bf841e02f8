//! The `retrofit` command-line tool (library half; `main.rs` is one line).
//!
//! `retrofit`: the command-line tool. A thin binary: argument parsing, progress bars, printing
//! for people (`--json` for machines), and mapping errors to exit codes. The work is done by the
//! library crates.

mod args;
mod commands;
mod exit;
mod output;
pub mod procstat;
mod progress;

use clap::{Parser, Subcommand};
use std::process::ExitCode;

/// High-resolution multi-view reconstruction (2K Retrofit) and ETH3D-style evaluation.
#[derive(Debug, Parser)]
#[command(name = "retrofit", version, about, long_about = None)]
struct Cli {
    #[command(flatten)]
    global: GlobalArgs,
    #[command(subcommand)]
    command: Command,
}

/// The flags of every command (and of the tools built on [`harness::main`]).
#[derive(Debug, clap::Args)]
struct GlobalArgs {
    /// Print results as one JSON object on stdout (logs go to stderr).
    #[arg(long, global = true)]
    json: bool,
    /// More logging (-v: debug, -vv: trace). RUST_LOG overrides.
    #[arg(short, long, action = clap::ArgAction::Count, global = true)]
    verbose: u8,
    /// Only warnings and errors, no progress bars.
    #[arg(short, long, global = true)]
    quiet: bool,
}

impl GlobalArgs {
    /// Starts logging as the flags say and returns the commands' context.
    fn init(&self) -> commands::Context {
        progress::init_logging(self.verbose, self.quiet);
        commands::Context { json: self.json }
    }
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Summarise a scene in ETH3D layout: views, resolution, camera model, depth range.
    Info(commands::info::Args),
    /// Generate a synthetic scene with exact ground truth, in ETH3D layout.
    Synth(commands::synth::Args),
    /// Score a reconstruction: ETH3D (default), nearest-neighbour, or depth metrics.
    Eval(commands::eval::Args),
    /// Reconstruct a scene into one fused point cloud (plane-sweep or ONNX backbone).
    Reconstruct(commands::reconstruct::Args),
    /// Fuse a depth folder (`reconstruct --depth-dir`) into one point cloud.
    Fuse(commands::fuse::Args),
    /// The main job: synthetic scene → sparse reconstruction → ETH3D evaluation.
    Demo(commands::demo::Args),
    /// Fit the learned selector and the fusion gate on synthetic scenes with ground truth.
    TrainGate(commands::train::Args),
    /// Run a manifest of scenes × configurations (sharded: --shard I/N|auto); `bench merge DIR`
    /// writes the leaderboard.
    Bench(commands::bench::Args),
}

/// The command-line parser (for the help snapshots of the tests).
pub fn command() -> clap::Command {
    <Cli as clap::CommandFactory>::command()
}

/// What a tool built on this CLI needs (the benchmarks' `retrofit-bench-recon`, which is not part
/// of the product binary): the typed pipeline arguments, the output and progress helpers, the
/// `/proc` readers, and [`harness::main`], which gives it the same global flags, logging, exit
/// codes and stdout handling as `retrofit`.
pub mod harness {
    pub use crate::args::{PipelineArgs, PresetArg, parse_number, read_weights};
    pub use crate::commands::reconstruct::with_oracle_depths;
    pub use crate::commands::synth::{Args as SynthArgs, options as synth_options};
    pub use crate::commands::{Context, out, print_json};
    pub use crate::procstat;
    pub use crate::progress::Bars;
    use std::process::ExitCode;

    #[derive(Debug, clap::Parser)]
    struct Tool<A: clap::Args> {
        #[command(flatten)]
        global: crate::GlobalArgs,
        #[command(flatten)]
        args: A,
    }

    /// Parse `A` (named `name`, described by `about`) with the global flags of `retrofit`, run
    /// `run`, report an error once and return the exit code, exactly as `retrofit` does.
    pub fn main<A: clap::Args>(
        name: &'static str,
        about: &'static str,
        run: impl FnOnce(&Context, A) -> anyhow::Result<()>,
    ) -> ExitCode {
        use clap::{CommandFactory, FromArgMatches};
        let cmd = Tool::<A>::command().name(name).bin_name(name).about(about);
        let tool = match cmd
            .try_get_matches()
            .and_then(|m| Tool::<A>::from_arg_matches(&m))
        {
            Ok(t) => t,
            Err(e) => return crate::exit::usage(&e),
        };
        let ctx = tool.global.init();
        let result =
            run(&ctx, tool.args).and_then(|()| crate::output::finish().map_err(anyhow::Error::new));
        match result {
            Ok(()) => ExitCode::SUCCESS,
            Err(err) => crate::exit::report(&err),
        }
    }
}

/// Parse the arguments, run the command, report an error once and return the exit code.
///
/// Usage errors exit 1 (bad input), `--help` and `--version` 0; a closed stdout ends quietly
/// (see [`output`]).
pub fn main() -> ExitCode {
    let cli = match Cli::try_parse() {
        Ok(cli) => cli,
        Err(e) => return exit::usage(&e),
    };
    let ctx = cli.global.init();
    let result = match cli.command {
        Command::Info(a) => commands::info::run(&ctx, a),
        Command::Synth(a) => commands::synth::run(&ctx, a),
        Command::Eval(a) => commands::eval::run(&ctx, a),
        Command::Reconstruct(a) => commands::reconstruct::run(&ctx, a),
        Command::Fuse(a) => commands::fuse::run(&ctx, a),
        Command::Demo(a) => commands::demo::run(&ctx, a),
        Command::TrainGate(a) => commands::train::run(&ctx, a),
        Command::Bench(a) => commands::bench::run(&ctx, a),
    };
    // The command's own error first; else how writing its results went.
    let result = result.and_then(|()| output::finish().map_err(anyhow::Error::new));
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(err) => exit::report(&err),
    }
}
