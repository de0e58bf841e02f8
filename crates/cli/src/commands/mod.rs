//! One module per subcommand.

pub mod bench;
pub mod bench_recon;
pub mod demo;
pub mod eval;
pub mod info;
pub mod reconstruct;
pub mod synth;
pub mod train;

/// Options shared by every command.
#[derive(Debug, Clone, Copy)]
pub struct Context {
    pub json: bool,
}

/// Print one JSON value on stdout.
pub fn print_json(value: &serde_json::Value) -> anyhow::Result<()> {
    let s = serde_json::to_string_pretty(value)?;
    #[allow(clippy::print_stdout)]
    {
        println!("{s}");
    }
    Ok(())
}

/// Print a line for people on stdout.
#[allow(clippy::print_stdout)]
pub fn out(line: impl std::fmt::Display) {
    println!("{line}");
}
