//! Shared helpers of the end-to-end tests (`tests/tests/*.rs`).

use std::path::{Path, PathBuf};

/// `../shared` next to the repository, or a clear panic saying it is missing.
pub fn shared_dir() -> PathBuf {
    let p = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../shared");
    assert!(
        p.join("data").is_dir(),
        "the reference data folder {} is missing: these tests need ../shared next to the repository",
        p.display()
    );
    p
}
