//! One module per subcommand.

pub mod bench;
pub mod demo;
pub mod depth_folder;
pub mod eval;
pub mod fuse;
pub mod info;
pub mod reconstruct;
pub mod synth;
pub mod train;
pub mod viz;

/// Options shared by every command.
#[derive(Debug, Clone, Copy)]
pub struct Context {
    pub json: bool,
}

/// Print one JSON value on stdout (through [`crate::output`]).
pub fn print_json(value: &serde_json::Value) -> anyhow::Result<()> {
    crate::output::line(serde_json::to_string_pretty(value)?);
    Ok(())
}

/// Print a line for people on stdout (through [`crate::output`]).
pub fn out(line: impl std::fmt::Display) {
    crate::output::line(line);
}
