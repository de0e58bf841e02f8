//! The `retrofit` CLI, built inside this package so that the end-to-end tests can run it
//! (`CARGO_BIN_EXE_retrofit-e2e`); it is the same code as the `retrofit` binary.

fn main() -> std::process::ExitCode {
    retrofit_cli::main()
}
