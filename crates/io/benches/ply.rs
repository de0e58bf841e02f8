//! PLY read/write throughput (filled in below).
fn main() {}
