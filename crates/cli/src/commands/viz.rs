//! `--rrd FILE` and `--report FILE.html`: the flags shared by `reconstruct`, `demo` and `eval`,
//! and the glue to `retrofit-viz`.

use super::out;
use crate::exit::BadInput;
use anyhow::Result;
use retrofit_viz::plot::Curves;
use std::path::{Path, PathBuf};

/// What to write for people to look at.
#[derive(Debug, Clone, clap::Args)]
pub struct VizArgs {
    /// Write a Rerun recording of the run here (open it with `rerun FILE.rrd`): cameras,
    /// per-view maps, the fused cloud and the sparse points (`eval`: the accurate / inaccurate /
    /// unobserved points per tolerance).
    #[arg(long, value_name = "FILE.rrd")]
    pub rrd: Option<PathBuf>,
    /// At most this many points of each cloud in the recording (thinned evenly).
    #[arg(long, value_name = "N", default_value_t = 5_000_000)]
    pub rrd_max_points: usize,
    /// Per-view maps in the recording have at most this many pixels on the longer side.
    #[arg(long, value_name = "PIXELS", default_value_t = 1536)]
    pub rrd_max_image_side: usize,
    /// Write a self-contained HTML report here (summary, timings, score plot, per-view
    /// thumbnails); it opens in any browser without network.
    #[arg(long, value_name = "FILE.html")]
    pub report: Option<PathBuf>,
}

fn bad(e: impl std::fmt::Display) -> anyhow::Error {
    anyhow::Error::new(BadInput(e.to_string()))
}

impl VizArgs {
    /// Whether the run must keep its per-view maps.
    pub fn keeps_maps(&self) -> bool {
        self.rrd.is_some() || self.report.is_some()
    }

    fn rrd_options(&self) -> retrofit_viz::RrdOptions {
        retrofit_viz::RrdOptions {
            max_points: self.rrd_max_points,
            max_image_side: self.rrd_max_image_side,
        }
    }

    /// Checks the options and that the outputs can be written, before any work starts.
    pub fn check(&self) -> Result<()> {
        if let Some(p) = &self.rrd {
            self.rrd_options().validate().map_err(bad)?;
            retrofit_viz::check_writable(p).map_err(bad)?;
            if !cfg!(feature = "rerun") {
                return Err(bad(format!(
                    "--rrd {}: this retrofit was built without the `rerun` feature \
                     (cargo build --release -p retrofit-cli --features rerun)",
                    p.display()
                )));
            }
        }
        if let Some(p) = &self.report {
            retrofit_viz::check_writable(p).map_err(bad)?;
        }
        Ok(())
    }
}

/// Written files, as `(what, path, bytes)`, for the summary.
pub type Written = Vec<(&'static str, PathBuf, u64)>;

fn size_of(p: &Path) -> u64 {
    std::fs::metadata(p).map(|m| m.len()).unwrap_or(0)
}

/// The recording and the report of a reconstruction (`curves`: its evaluation, if any).
pub fn write_reconstruction(
    viz: &VizArgs,
    scene: &retrofit_io::eth3d::Eth3dScene,
    rec: &retrofit_pipeline::Reconstruction,
    title: &str,
    curves: Vec<Curves>,
) -> Result<Written> {
    let mut written = Written::new();
    if !viz.keeps_maps() {
        return Ok(written);
    }
    let errors = retrofit_viz::layers::gt_errors(scene, &rec.maps);
    #[cfg(feature = "rerun")]
    if let Some(p) = &viz.rrd {
        let s = retrofit_viz::rrd::write_reconstruction(
            p,
            &scene.model,
            rec,
            &errors.per_view,
            &viz.rrd_options(),
        )?;
        written.push(("recording", p.clone(), s.bytes));
    }
    if let Some(p) = &viz.report {
        let mut r = retrofit_viz::layers::reconstruction_report(title, rec, &errors)?;
        r.summary
            .insert(0, ("scene".into(), scene.root.display().to_string()));
        r.curves = curves;
        retrofit_viz::report::write(p, &r)?;
        written.push(("report", p.clone(), size_of(p)));
    }
    Ok(written)
}

/// An ETH3D evaluation's points and their per-tolerance classes.
pub type EvalClasses<'a> = (&'a [[f32; 3]], &'a [Vec<retrofit_eval::AccuracyClass>]);

/// The recording (ETH3D classes) and the report (curves) of an evaluation.
pub fn write_eval(
    viz: &VizArgs,
    title: &str,
    summary: Vec<(String, String)>,
    curves: Curves,
    #[allow(unused_variables)] classes: Option<EvalClasses<'_>>,
) -> Result<Written> {
    let mut written = Written::new();
    #[cfg(feature = "rerun")]
    if let Some(p) = &viz.rrd {
        let (recon, classes) = classes.ok_or_else(|| {
            bad("--rrd needs the per-point classes of --metric eth3d".to_string())
        })?;
        let s = retrofit_viz::rrd::write_eval(
            p,
            recon,
            &curves.tolerances,
            classes,
            &viz.rrd_options(),
        )?;
        written.push(("recording", p.clone(), s.bytes));
    }
    if let Some(p) = &viz.report {
        let r = retrofit_viz::report::Report {
            title: title.to_string(),
            summary,
            curves: vec![curves],
            ..Default::default()
        };
        retrofit_viz::report::write(p, &r)?;
        written.push(("report", p.clone(), size_of(p)));
    }
    Ok(written)
}

/// One `wrote` line per file.
pub fn print_written(w: &Written) {
    for (what, p, bytes) in w {
        out(format!(
            "{what:<13} {} ({:.1} MB)",
            p.display(),
            *bytes as f64 / 1e6
        ));
    }
}

/// The files as JSON: `{"recording": path, "report": path}`.
pub fn written_json(w: &Written) -> serde_json::Value {
    let mut m = serde_json::Map::new();
    for (what, p, bytes) in w {
        m.insert(
            (*what).to_string(),
            serde_json::json!({"path": p, "bytes": bytes}),
        );
    }
    serde_json::Value::Object(m)
}
