//! One self-contained HTML page: inline CSS, the tolerance plot as inline SVG, thumbnails as
//! `data:` PNGs, no script and no network.
//!
//! The page is built from a plain [`Report`] so that any command can fill one in: `reconstruct`,
//! `demo` and `eval` do (see `layers` for the per-view part), and a benchmark merge can pass its
//! own rows and curves.

use crate::VizError;
use crate::plot::{Curves, tolerance_label};
use base64::Engine as _;
use std::fmt::Write as _;
use std::path::Path;

/// Everything the page shows. Every part is optional: empty parts are left out.
#[derive(Debug, Clone, Default)]
pub struct Report {
    /// The page's title and heading.
    pub title: String,
    /// Key–value rows of the summary table (views, resolution, points, selected fraction...).
    pub summary: Vec<(String, String)>,
    /// Seconds per stage, in order (the last row is usually the total).
    pub timings: Vec<(String, f64)>,
    /// Score curves against tolerance: a plot and a table each.
    pub curves: Vec<Curves>,
    /// Remarks shown in a box above the thumbnails (e.g. "no GT depth: no error layers").
    pub notes: Vec<String>,
    /// Column headings of the thumbnail grid.
    pub thumb_columns: Vec<String>,
    /// One row of thumbnails per view.
    pub views: Vec<ViewRow>,
}

/// One view's thumbnails, in the order of [`Report::thumb_columns`].
#[derive(Debug, Clone)]
pub struct ViewRow {
    pub name: String,
    pub cells: Vec<Cell>,
}

/// One thumbnail: an encoded PNG, or the reason there is none.
#[derive(Debug, Clone)]
pub enum Cell {
    Png(Vec<u8>),
    Missing(String),
}

fn esc(s: &str) -> String {
    let mut o = String::with_capacity(s.len());
    for c in s.chars() {
        match c {
            '&' => o.push_str("&amp;"),
            '<' => o.push_str("&lt;"),
            '>' => o.push_str("&gt;"),
            '"' => o.push_str("&quot;"),
            '\'' => o.push_str("&#39;"),
            c => o.push(c),
        }
    }
    o
}

const CSS: &str = "body{font-family:sans-serif;margin:24px;color:#222;background:#fff}\
h1{font-size:22px}h2{font-size:18px;margin-top:28px}\
table{border-collapse:collapse;margin:8px 0}\
td,th{border:1px solid #ccc;padding:4px 8px;text-align:left;vertical-align:top}\
th{background:#f2f2f2}td.num{text-align:right;font-variant-numeric:tabular-nums}\
.notes{background:#fff6d5;border:1px solid #e0c060;padding:8px 12px;margin:12px 0}\
.plot svg{max-width:100%;height:auto;border:1px solid #ddd}\
.thumbs img{display:block;max-width:220px;height:auto}\
.thumbs td.missing{color:#888;font-style:italic;width:120px}\
footer{margin-top:32px;color:#888;font-size:12px}";

/// The page as HTML text.
pub fn render(r: &Report) -> Result<String, VizError> {
    let mut h = String::new();
    // `write!` into a String cannot fail.
    let _ = write!(
        h,
        "<!DOCTYPE html>\n<html lang=\"en\">\n<head>\n<meta charset=\"utf-8\">\n\
         <meta name=\"viewport\" content=\"width=device-width, initial-scale=1\">\n\
         <title>{}</title>\n<style>{CSS}</style>\n</head>\n<body>\n<h1>{}</h1>\n",
        esc(&r.title),
        esc(&r.title)
    );
    if !r.summary.is_empty() {
        h.push_str("<h2>Summary</h2>\n<table class=\"summary\">\n");
        for (k, v) in &r.summary {
            let _ = writeln!(h, "<tr><th>{}</th><td>{}</td></tr>", esc(k), esc(v));
        }
        h.push_str("</table>\n");
    }
    if !r.timings.is_empty() {
        h.push_str("<h2>Timings</h2>\n<table class=\"timings\">\n<tr><th>stage</th><th>seconds</th></tr>\n");
        for (k, s) in &r.timings {
            let _ = writeln!(
                h,
                "<tr><td>{}</td><td class=\"num\">{s:.2}</td></tr>",
                esc(k)
            );
        }
        h.push_str("</table>\n");
    }
    for c in &r.curves {
        let _ = writeln!(h, "<h2>{}: scores against tolerance</h2>", esc(&c.title));
        h.push_str("<table class=\"scores\">\n<tr><th>tolerance (m)</th><th>completeness</th><th>accuracy</th><th>F1</th></tr>\n");
        for i in 0..c.tolerances.len() {
            let g = |v: &[f64]| v.get(i).map_or_else(String::new, |x| format!("{x:.4}"));
            let _ = writeln!(
                h,
                "<tr><td class=\"num\">{}</td><td class=\"num\">{}</td><td class=\"num\">{}</td><td class=\"num\">{}</td></tr>",
                tolerance_label(c.tolerances[i]),
                g(&c.recall),
                g(&c.precision),
                g(&c.f1)
            );
        }
        h.push_str("</table>\n<div class=\"plot\">\n");
        h.push_str(&crate::plot::svg(c)?);
        h.push_str("\n</div>\n");
    }
    if !r.notes.is_empty() {
        h.push_str("<div class=\"notes\">\n");
        for n in &r.notes {
            let _ = writeln!(h, "<p>{}</p>", esc(n));
        }
        h.push_str("</div>\n");
    }
    if !r.views.is_empty() {
        h.push_str("<h2>Views</h2>\n<table class=\"thumbs\">\n<tr><th>view</th>");
        for c in &r.thumb_columns {
            let _ = write!(h, "<th>{}</th>", esc(c));
        }
        h.push_str("</tr>\n");
        let b64 = base64::engine::general_purpose::STANDARD;
        for v in &r.views {
            let _ = write!(h, "<tr><td>{}</td>", esc(&v.name));
            for (i, c) in v.cells.iter().enumerate() {
                let alt = r.thumb_columns.get(i).map_or("", String::as_str);
                match c {
                    Cell::Png(png) => {
                        let _ = write!(
                            h,
                            "<td><img alt=\"{} {}\" src=\"data:image/png;base64,{}\"></td>",
                            esc(&v.name),
                            esc(alt),
                            b64.encode(png)
                        );
                    }
                    Cell::Missing(why) => {
                        let _ = write!(h, "<td class=\"missing\">{}</td>", esc(why));
                    }
                }
            }
            h.push_str("</tr>\n");
        }
        h.push_str("</table>\n");
    }
    h.push_str("<footer>written by retrofit</footer>\n</body>\n</html>\n");
    Ok(h)
}

/// Render and write the page (temporary file, then rename).
pub fn write(path: &Path, r: &Report) -> Result<(), VizError> {
    let html = render(r)?;
    retrofit_io::atomic::write_bytes_atomic(path, html.as_bytes())?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_page_is_self_contained_and_escapes_text() {
        let png =
            crate::thumbs::png_rgb(&retrofit_core::Map2::filled(2, 2, [9u8, 9, 9])).expect("png");
        let r = Report {
            title: "a <b> & c".into(),
            summary: vec![("views".into(), "5".into())],
            timings: vec![("total".into(), 1.5)],
            curves: vec![Curves {
                title: "ETH3D".into(),
                tolerances: vec![0.01, 0.02],
                precision: vec![0.5, 0.6],
                recall: vec![0.4, 0.5],
                f1: vec![0.45, 0.55],
            }],
            notes: vec!["no GT depth".into()],
            thumb_columns: vec!["image".into(), "error".into()],
            views: vec![ViewRow {
                name: "v0".into(),
                cells: vec![Cell::Png(png), Cell::Missing("no GT depth".into())],
            }],
        };
        let h = render(&r).expect("render");
        assert!(h.contains("<title>a &lt;b&gt; &amp; c</title>"));
        assert!(h.contains("<svg"), "inline SVG");
        assert!(
            h.contains("src=\"data:image/png;base64,iVBORw0KGgo"),
            "PNG data URI"
        );
        assert!(h.contains("<td class=\"num\">0.010</td>"));
        assert!(h.contains("<td class=\"num\">1.50</td>"));
        for banned in ["<script", "http://", "https://", "<link", "@import"] {
            // The SVG's xmlns names a namespace, not a resource; nothing is fetched.
            let n = h.matches(banned).count();
            let allowed = if banned == "http://" {
                h.matches("xmlns=\"http://www.w3.org/2000/svg\"").count()
            } else {
                0
            };
            assert_eq!(n, allowed, "{banned} in the page");
        }
    }
}
