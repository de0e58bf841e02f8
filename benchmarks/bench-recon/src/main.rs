//! `retrofit-bench-recon`: the reconstruction benchmark, a tool of `benchmarks/` built on the
//! CLI's library (its typed pipeline arguments and its exit codes) but not part of the product
//! binary. `benchmarks/recon.sh` runs it; see [`recon`] for what it measures.

mod recon;

fn main() -> std::process::ExitCode {
    retrofit_cli::harness::main(
        "retrofit-bench-recon",
        "The reconstruction benchmark: coarse / sparse / dense, ablations and selector curves.",
        recon::run,
    )
}
