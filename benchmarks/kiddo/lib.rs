//! Empty: the benchmark is `benches/kiddo.rs`.
