//! Accuracy (precision), completeness (recall) and F1 against tolerance, on a log axis that is
//! labelled at exactly the evaluated tolerances.

use crate::VizError;
use plotters::coord::Shift;
use plotters::coord::ranged1d::{KeyPointHint, NoDefaultFormatting, Ranged, ValueFormatter};
use plotters::prelude::*;
use std::ops::Range;
use std::path::Path;

/// The curves of one evaluation: one value per tolerance, tolerances in metres.
#[derive(Debug, Clone, PartialEq)]
pub struct Curves {
    /// What was evaluated, e.g. "ETH3D" or "nearest neighbour".
    pub title: String,
    pub tolerances: Vec<f64>,
    /// Accuracy in ETH3D's words.
    pub precision: Vec<f64>,
    /// Completeness in ETH3D's words.
    pub recall: Vec<f64>,
    pub f1: Vec<f64>,
}

/// A tolerance as the result tables print it (`{:.3}`, metres): "0.010", "0.300".
pub fn tolerance_label(t: f64) -> String {
    format!("{t:.3}")
}

/// The plot's size in pixels.
pub const SIZE: (u32, u32) = (800, 520);

/// A log-scale axis over `range` whose key points (ticks, grid lines and labels) are the given
/// tolerances, deduplicated, with those too close to the previous label left out so that labels
/// never run into each other.
#[derive(Debug, Clone)]
struct ToleranceAxis {
    lo: f64,
    hi: f64,
    ticks: Vec<f64>,
}

/// Labels closer than this share of the axis (in log space) to the previous one are left out.
const MIN_LABEL_GAP: f64 = 0.075;

impl ToleranceAxis {
    fn new(tolerances: &[f64]) -> Self {
        let mut t: Vec<f64> = tolerances
            .iter()
            .copied()
            .filter(|t| t.is_finite() && *t > 0.0)
            .collect();
        t.sort_by(f64::total_cmp);
        t.dedup_by(|a, b| tolerance_label(*a) == tolerance_label(*b));
        let (lo, hi) = match (t.first(), t.last()) {
            (Some(&a), Some(&b)) => (a * 0.8, b * 1.25),
            _ => (0.001, 1.0),
        };
        let span = (hi / lo).ln();
        let mut ticks: Vec<f64> = Vec::with_capacity(t.len());
        for x in t {
            match ticks.last() {
                Some(&p) if (x / p).ln() / span < MIN_LABEL_GAP => {}
                _ => ticks.push(x),
            }
        }
        Self { lo, hi, ticks }
    }
}

impl Ranged for ToleranceAxis {
    type FormatOption = NoDefaultFormatting;
    type ValueType = f64;

    fn map(&self, value: &f64, limit: (i32, i32)) -> i32 {
        let f = (value.ln() - self.lo.ln()) / (self.hi.ln() - self.lo.ln());
        limit.0 + (f * f64::from(limit.1 - limit.0)).round() as i32
    }

    fn key_points<Hint: KeyPointHint>(&self, hint: Hint) -> Vec<f64> {
        // Light (fine) mesh lines are not wanted: only the bold key points are the tolerances.
        if hint.weight().allow_light_points() {
            return Vec::new();
        }
        self.ticks.clone()
    }

    fn range(&self) -> Range<f64> {
        self.lo..self.hi
    }
}

impl ValueFormatter<f64> for ToleranceAxis {
    fn format(value: &f64) -> String {
        tolerance_label(*value)
    }
}

/// What the drawing helpers return: plotters' errors, boxed.
pub type DrawResult = Result<(), Box<dyn std::error::Error>>;

/// Named curves on `chart`, each a 2 px line with a dot of radius `dot` pixels at every point,
/// and their legend in the lower right corner on a translucent white background.
pub fn draw_curves<'a, 'n, DB, X, Y>(
    chart: &mut ChartContext<'a, DB, Cartesian2d<X, Y>>,
    curves: impl IntoIterator<Item = (&'n str, Vec<(f64, f64)>, RGBColor)>,
    dot: i32,
) -> DrawResult
where
    DB: DrawingBackend + 'a,
    DB::ErrorType: 'static,
    X: Ranged<ValueType = f64>,
    Y: Ranged<ValueType = f64>,
{
    for (name, pts, colour) in curves {
        chart
            .draw_series(LineSeries::new(pts.clone(), colour.stroke_width(2)))?
            .label(name)
            .legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 20, y)], colour.stroke_width(2))
            });
        chart.draw_series(
            pts.into_iter()
                .map(|p| Circle::new(p, dot, colour.filled())),
        )?;
    }
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .position(SeriesLabelPosition::LowerRight)
        .draw()?;
    Ok(())
}

fn draw<DB: DrawingBackend>(root: &DrawingArea<DB, Shift>, c: &Curves) -> DrawResult
where
    DB::ErrorType: 'static,
{
    root.fill(&WHITE)?;
    let mut chart = ChartBuilder::on(root)
        .caption(
            format!("{}: accuracy / completeness / F1", c.title),
            ("sans-serif", 24),
        )
        .margin(16)
        .x_label_area_size(44)
        .y_label_area_size(54)
        .build_cartesian_2d(ToleranceAxis::new(&c.tolerances), 0.0..1.0f64)?;
    chart
        .configure_mesh()
        .x_desc("tolerance (m)")
        .y_desc("score")
        .y_label_formatter(&|v| format!("{v:.1}"))
        .draw()?;
    let curves = [
        ("accuracy (precision)", &c.precision, BLUE),
        ("completeness (recall)", &c.recall, RED),
        ("F1", &c.f1, BLACK),
    ]
    .map(|(name, ys, colour)| {
        let pts: Vec<(f64, f64)> = c
            .tolerances
            .iter()
            .copied()
            .zip(ys.iter().copied())
            .filter(|(t, y)| t.is_finite() && *t > 0.0 && y.is_finite())
            .collect();
        (name, pts, colour)
    });
    draw_curves(&mut chart, curves, 4)?;
    root.present()?;
    Ok(())
}

fn check(c: &Curves, path: &Path) -> Result<(), VizError> {
    let n = c.tolerances.len();
    if n == 0 || c.precision.len() != n || c.recall.len() != n || c.f1.len() != n {
        return Err(VizError::Plot {
            path: path.to_path_buf(),
            message: format!(
                "{} tolerances but {} / {} / {} scores",
                n,
                c.precision.len(),
                c.recall.len(),
                c.f1.len()
            ),
        });
    }
    Ok(())
}

/// The plot as SVG text (text stays text; the page's fonts draw it).
pub fn svg(c: &Curves) -> Result<String, VizError> {
    let path = Path::new("<report plot>");
    check(c, path)?;
    let mut s = String::new();
    {
        let root = SVGBackend::with_string(&mut s, SIZE).into_drawing_area();
        draw(&root, c).map_err(|e| VizError::Plot {
            path: path.to_path_buf(),
            message: e.to_string(),
        })?;
    }
    Ok(s)
}

/// The plot as a PNG file (text through the system fonts). Written to a temporary file, then
/// renamed.
pub fn png(path: &Path, c: &Curves) -> Result<(), VizError> {
    check(c, path)?;
    let (w, h) = SIZE;
    let mut buf = vec![0u8; w as usize * h as usize * 3];
    {
        let root = BitMapBackend::with_buffer(&mut buf, SIZE).into_drawing_area();
        draw(&root, c).map_err(|e| VizError::Plot {
            path: path.to_path_buf(),
            message: e.to_string(),
        })?;
    }
    let img = retrofit_core::Map2::from_vec(
        w as usize,
        h as usize,
        buf.chunks_exact(3).map(|p| [p[0], p[1], p[2]]).collect(),
    )
    .map_err(|e| VizError::Encode(e.to_string()))?;
    let bytes = crate::thumbs::png_rgb(&img)?;
    retrofit_io::atomic::write_bytes_atomic(path, &bytes)?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn curves(t: &[f64]) -> Curves {
        let n = t.len();
        Curves {
            title: "ETH3D".into(),
            tolerances: t.to_vec(),
            precision: (0..n).map(|i| 0.5 + 0.05 * i as f64).collect(),
            recall: (0..n).map(|i| 0.4 + 0.05 * i as f64).collect(),
            f1: (0..n).map(|i| 0.45 + 0.05 * i as f64).collect(),
        }
    }

    /// The text of every `<text>` element of an SVG.
    fn texts(svg: &str) -> Vec<String> {
        svg.split("<text")
            .skip(1)
            .filter_map(|s| {
                let body = &s[s.find('>')? + 1..];
                Some(body[..body.find("</text>")?].trim().to_string())
            })
            .collect()
    }

    #[test]
    fn the_axis_is_labelled_at_exactly_the_tolerances_as_the_table_prints_them() {
        let t = [0.01, 0.02, 0.05, 0.1, 0.2, 0.5];
        let s = svg(&curves(&t)).expect("svg");
        let labels = texts(&s);
        for x in t {
            let want = tolerance_label(x);
            // The table prints `{:>8.3} m`.
            assert_eq!(format!("{x:>8.3}").trim(), want);
            assert_eq!(
                labels.iter().filter(|l| **l == want).count(),
                1,
                "{want} once in {labels:?}"
            );
        }
        assert!(
            !labels
                .iter()
                .any(|l| l.contains("0000000") || l.contains("0.10.1")),
            "raw floats in {labels:?}"
        );
        // No other numeric x labels: the y axis labels are 0.0 ... 1.0 with one decimal.
        let numeric: Vec<&String> = labels
            .iter()
            .filter(|l| l.parse::<f64>().is_ok() && l.len() > 3)
            .collect();
        assert_eq!(numeric.len(), t.len(), "{numeric:?}");
    }

    #[test]
    fn labels_too_close_to_the_previous_one_are_left_out_and_duplicates_once() {
        let axis = ToleranceAxis::new(&[0.01, 0.0101, 0.02, 0.02, 0.5]);
        assert_eq!(axis.ticks, vec![0.01, 0.02, 0.5]);
    }

    #[test]
    fn mismatched_lengths_are_an_error_not_a_panic() {
        let mut c = curves(&[0.01, 0.02]);
        c.f1.pop();
        let e = svg(&c).expect_err("mismatch");
        assert!(e.to_string().contains("2 tolerances"), "{e}");
    }

    #[test]
    fn png_writes_a_non_blank_image() {
        let dir = tempfile::tempdir().expect("tempdir");
        let p = dir.path().join("plot.png");
        png(&p, &curves(&[0.01, 0.02, 0.05])).expect("png");
        let img = image::open(&p).expect("decode").to_rgb8();
        assert_eq!(img.dimensions(), SIZE);
        let dark = img
            .pixels()
            .filter(|p| p.0.iter().all(|&c| c < 100))
            .count();
        let red = img
            .pixels()
            .filter(|p| p.0[0] > 200 && p.0[1] < 60 && p.0[2] < 60)
            .count();
        assert!(dark > 1000 && red > 100, "dark {dark}, red {red}");
    }
}
