//! The `retrofit` binary: everything is in the library, so that end-to-end tests can run the
//! same code (`tests/`).

fn main() -> std::process::ExitCode {
    retrofit_cli::main()
}
