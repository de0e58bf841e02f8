//! Helpers of the workspace's tests and benchmarks (a dev-dependency only, never of a library):
//!
//! - [`planes`]: textured planes rendered exactly into pinhole views (stereo, backbone, refine);
//! - [`bench_views`]: the five-view plane scene of the backbone and refine benches;
//! - [`quads`]: planar rectangles with exact depth maps (fusion);
//! - [`room`]: the box room of the evaluation benches;
//! - [`shared_dir`]: the reference data folder `../shared` beside the repository;
//! - [`proptest_config`]: the one seeded proptest configuration.

pub mod bench_views;
pub mod planes;
pub mod quads;
pub mod room;

use std::path::{Path, PathBuf};

/// The reference data folder `../shared` beside the repository. Panics with a message saying
/// what is missing (a test that needs it fails, never skips).
#[track_caller]
pub fn shared_dir() -> PathBuf {
    let p = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../../shared");
    assert!(
        p.join("data").is_dir() && p.join("eth3d-reference").is_dir(),
        "the reference data folder {} is missing (or lacks data/ and eth3d-reference/): these \
         tests need ../shared beside the repository",
        p.display()
    );
    p.canonicalize().unwrap_or(p)
}

/// The seed of every property test.
pub const PROPTEST_SEED: u64 = 0x2b_7e_7f_17;

/// The proptest configuration of every property test: a fixed RNG seed (whatever
/// `PROPTEST_RNG_SEED` says), `cases` cases, and no failure files written into the source tree
/// (a failure prints its minimal input; add it to the test as a case).
pub fn proptest_config(cases: u32) -> proptest::test_runner::Config {
    proptest::test_runner::Config {
        cases,
        rng_seed: proptest::test_runner::RngSeed::Fixed(PROPTEST_SEED),
        failure_persistence: None,
        ..proptest::test_runner::Config::default()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::strategy::{Strategy, ValueTree};
    use proptest::test_runner::TestRunner;

    #[test]
    fn the_config_draws_the_same_values_every_time() {
        let draw = || {
            let mut r = TestRunner::new(proptest_config(8));
            (0..8)
                .map(|_| {
                    (0u64..u64::MAX)
                        .new_tree(&mut r)
                        .map(|t| t.current())
                        .unwrap_or(0)
                })
                .collect::<Vec<_>>()
        };
        let a = draw();
        assert_eq!(a, draw());
        assert!(a.iter().any(|&x| x != a[0]), "{a:?}");
    }

    #[test]
    fn shared_dir_holds_the_reference_data() {
        let d = shared_dir();
        assert!(d.join("eth3d-reference/small").is_dir(), "{}", d.display());
    }
}
