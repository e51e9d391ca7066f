//! Plain-text tables for the terminal, from rows or from a column list (header and cell
//! together); the run summary printed after `run` and `compare`.

use super::metrics::RunSummary;
use super::DetectionSummary;
use crate::math::Real;

/// One column of a table: its header and how it reads a row's cell, side by side so that the
/// two cannot drift apart.
pub type Column<'a, R> = (&'a str, &'a dyn Fn(&R) -> String);

/// Formats rows as an aligned text table ([`render`]), one column per entry of `columns`.
pub fn render_columns<R>(columns: &[Column<R>], rows: &[R]) -> String {
    let header: Vec<&str> = columns.iter().map(|(header, _)| *header).collect();
    let cells: Vec<Vec<String>> = rows
        .iter()
        .map(|r| columns.iter().map(|(_, cell)| cell(r)).collect())
        .collect();
    render(&header, &cells)
}

/// Formats rows as an aligned text table with a header.
pub fn render(header: &[&str], rows: &[Vec<String>]) -> String {
    let cols = header.len();
    let mut width: Vec<usize> = header.iter().map(|h| h.chars().count()).collect();
    for r in rows {
        for (w, c) in width.iter_mut().zip(r) {
            *w = (*w).max(c.chars().count());
        }
    }
    // Numbers align right; prose (any cell longer than 16 characters) and the first column
    // align left.
    let prose: Vec<bool> = (0..cols)
        .map(|i| {
            i == 0
                || rows
                    .iter()
                    .any(|r| r.get(i).is_some_and(|c| c.chars().count() > 16))
        })
        .collect();
    let line = |cells: Vec<&str>| -> String {
        let mut s = String::new();
        for (i, c) in cells.iter().enumerate().take(cols) {
            if i > 0 {
                s.push_str("  ");
            }
            let pad = width[i].saturating_sub(c.chars().count());
            if prose[i] {
                s.push_str(c);
                s.push_str(&" ".repeat(pad));
            } else {
                s.push_str(&" ".repeat(pad));
                s.push_str(c);
            }
        }
        s.trim_end().to_string()
    };
    let mut out = line(header.to_vec());
    out.push('\n');
    out.push_str(
        &width
            .iter()
            .map(|w| "-".repeat(*w))
            .collect::<Vec<_>>()
            .join("  "),
    );
    out.push('\n');
    for r in rows {
        out.push_str(&line(r.iter().map(String::as_str).collect()));
        out.push('\n');
    }
    out
}

fn num(x: Real, digits: usize) -> String {
    if x.is_finite() {
        format!("{x:.digits$}")
    } else {
        "-".to_string()
    }
}

/// The summary table of runs, sorted by final error (best first). With the rendered camera
/// (any run with a detector), two more columns before the timings: the detector's RMS error
/// against the truth and its feature-steps without a detection.
pub fn summary_table(runs: &[RunSummary]) -> String {
    let mut sorted: Vec<&RunSummary> = runs.iter().collect();
    sorted.sort_by(|a, b| a.final_error_px.total_cmp(&b.final_error_px));
    let detection = |r: &&RunSummary, cell: fn(&DetectionSummary) -> String| {
        r.detection.as_ref().map_or("-".to_string(), cell)
    };
    let mut columns: Vec<Column<&RunSummary>> = vec![
        ("controller", &|r: &&RunSummary| r.controller.clone()),
        ("converged", &|r| {
            if r.converged { "yes" } else { "no" }.to_string()
        }),
        ("final px", &|r| num(r.final_error_px, 3)),
        ("settle s", &|r| {
            r.settle_time_secs.map_or("-".to_string(), |t| num(t, 2))
        }),
        ("max|τ| N·m", &|r| {
            num(r.max_abs_torque.iter().copied().fold(0.0, Real::max), 2)
        }),
        ("saturations", &|r| r.saturation_count.to_string()),
        ("violations", &|r| r.constraint_violations.to_string()),
        ("vis. losses", &|r| r.visibility_losses.to_string()),
    ];
    let rms = |r: &&RunSummary| detection(r, |d| num(d.error_px_rms, 3));
    let lost = |r: &&RunSummary| detection(r, |d| d.lost_steps.to_string());
    if runs.iter().any(|r| r.detection.is_some()) {
        columns.push(("det. RMS px", &rms));
        columns.push(("det. lost", &lost));
    }
    columns.extend([
        ("step µs med", &|r: &&RunSummary| {
            num(r.step_time_us.median, 1)
        }),
        ("step µs p99", &|r: &&RunSummary| {
            num(r.step_time_us.p99, 1)
        }),
        ("speed", &|r: &&RunSummary| {
            format!("{}x", num(r.realtime_factor, 0))
        }),
    ] as [Column<&RunSummary>; 3]);
    render_columns(&columns, &sorted)
}
