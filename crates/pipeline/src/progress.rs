/// Progress callbacks, so that the library shows no UI of its own (the CLI draws bars).
pub trait Progress: Sync {
    /// A new stage with `total` steps begins.
    fn stage(&self, name: &str, total: u64);
    /// `n` steps of the current stage are done.
    fn advance(&self, n: u64);
    /// The current stage is done.
    fn finish(&self);
}

/// Progress that reports nothing.
#[derive(Debug, Default, Clone, Copy)]
pub struct NoProgress;

impl Progress for NoProgress {
    fn stage(&self, _: &str, _: u64) {}
    fn advance(&self, _: u64) {}
    fn finish(&self) {}
}
