//! Test helper for the kill test: writes a large PLY through `retrofit_io::ply::write_ply`
//! (atomic: temporary file, then rename), so the test can SIGKILL it mid-write.
//!
//! Usage: write-big-ply OUT.ply NUM_POINTS

fn main() -> std::process::ExitCode {
    let args: Vec<String> = std::env::args().collect();
    let (Some(path), Some(n)) = (
        args.get(1),
        args.get(2).and_then(|s| s.parse::<usize>().ok()),
    ) else {
        return std::process::ExitCode::from(1);
    };
    let positions: Vec<[f32; 3]> = (0..n)
        .map(|i| [i as f32, (i % 7) as f32, (i % 13) as f32])
        .collect();
    let cloud = retrofit_io::ply::PointCloud {
        positions,
        colors: Some(vec![[1, 2, 3]; n]),
        normals: None,
        confidence: Some(vec![0.5; n]),
    };
    match retrofit_io::ply::write_ply(std::path::Path::new(path), &cloud) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(_) => std::process::ExitCode::from(1),
    }
}
