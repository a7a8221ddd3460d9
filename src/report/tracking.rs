//! The report's "tracking" section: the learned models put to work. Each controller of
//! `dslv track` drives the survey transects on the simulator, closing the loop with the
//! models of the generalisation section; the section tabulates the tracking metrics and
//! draws every driven path over the reference.

use dslv_control::TrackingMetrics;

use super::doc::{Block, Figure, Table};
use super::format::secs;
use super::plot::{CYCLE, FigureSpec, Series, Stroke, TRUTH, ground_plane};

/// What the tracking experiment measured.
#[derive(Clone, Debug)]
pub struct Tracking {
    /// The path's name (`survey`, or `line` in `--tiny`).
    pub path: String,
    /// Its length \[m\].
    pub path_length_m: f64,
    /// The speed along it \[m/s\].
    pub speed_mps: f64,
    /// The simulated vehicle and sea, in words.
    pub conditions: String,
    /// The reference path in the ground plane (anchored at the start pose).
    pub path_xy: Vec<(f64, f64)>,
    /// One run per controller and model, in table order.
    pub runs: Vec<TrackRun>,
}

/// One closed-loop run.
#[derive(Clone, Debug)]
pub struct TrackRun {
    /// The controller and the model it predicts with, e.g. `mpc on svr`, `pure pursuit`.
    pub label: String,
    /// The model file, relative to the report directory (none for pure pursuit).
    pub model_file: Option<String>,
    /// The recording, relative to the report directory.
    pub record_file: String,
    /// The run's metrics.
    pub metrics: TrackingMetrics,
    /// Wall time of the run \[s\].
    pub seconds: f64,
    /// Where the vehicle went, in the ground plane.
    pub driven_xy: Vec<(f64, f64)>,
}

/// The section's text, table and figure.
pub fn blocks(t: &Tracking, figures: Vec<Figure>) -> Vec<Block> {
    let mut b = vec![Block::Heading(
        2,
        "Tracking: the models steer the vehicle along a survey".into(),
    )];
    b.push(Block::Paragraph(format!(
        "`dslv track --bus sim` closes the loop on the simulator ({}) along the built-in \
         `{}` path ({:.1} m at {} m/s). `mpc on K` is the nonlinear model-predictive \
         controller predicting with the generalisation section's model K (trained on \
         excitation seed 1; docs/control.md), re-planned every model step with an offset-free \
         estimate of the current's drift; `pure pursuit` steers geometrically on the nominal \
         track gauge and needs no model. Cross-track error is the distance from the path, \
         heading error the angle to its tangent; solve time is the wall time of one command \
         on this machine; energy is ∫ Σ|F·v| dt of both tracks.",
        t.conditions, t.path, t.path_length_m, t.speed_mps
    )));
    let rows = t
        .runs
        .iter()
        .map(|r| {
            let m = &r.metrics;
            vec![
                format!("`{}`", r.label),
                if m.completed { "yes" } else { "no" }.into(),
                format!("{:.1}", m.duration_s),
                format!("{:.3}", m.cross_track_rms_m),
                format!("{:.3}", m.cross_track_max_m),
                format!("{:.1}", m.heading_rms_deg),
                format!("{:.2}", m.solve_ms_median),
                format!("{:.2}", m.solve_ms_p99),
                format!("{:.1}", m.energy_j / 1e3),
                secs(r.seconds),
            ]
        })
        .collect();
    b.push(Block::Table(Table {
        caption: format!("Tracking the `{}` path", t.path),
        header: [
            "controller",
            "completed",
            "duration [s]",
            "cross-track RMS [m]",
            "cross-track max [m]",
            "heading RMS [°]",
            "solve median [ms]",
            "solve p99 [ms]",
            "energy [kJ]",
            "wall time",
        ]
        .iter()
        .map(|s| s.to_string())
        .collect(),
        rows,
    }));
    b.push(Block::List(
        t.runs
            .iter()
            .map(|r| match &r.model_file {
                Some(f) => format!("`{}`: model `{f}`, recording `{}`", r.label, r.record_file),
                None => format!("`{}`: recording `{}`", r.label, r.record_file),
            })
            .collect(),
    ));
    for f in figures {
        b.push(Block::Figure(f));
    }
    b
}

/// One ground-plane figure: the reference path and every controller's driven path.
pub fn figure_spec(t: &Tracking) -> (String, String, FigureSpec) {
    let mut series = vec![Series::line("path", t.path_xy.clone(), TRUTH)];
    for (i, r) in t.runs.iter().enumerate() {
        series.push(
            Series::line(r.label.clone(), r.driven_xy.clone(), CYCLE[i % CYCLE.len()])
                .with_stroke(Stroke::Dashed),
        );
    }
    let caption = format!(
        "The `{}` path and where each controller drove the simulated vehicle along it, in \
         the ground plane (X, Y in m)",
        t.path
    );
    let spec = ground_plane(format!("tracking the {} path", t.path), series);
    ("tracking".into(), caption, spec)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn metrics(rms: f64, completed: bool) -> TrackingMetrics {
        TrackingMetrics {
            controller: "mpc".into(),
            path: "line".into(),
            completed,
            duration_s: 80.0,
            path_length_m: 20.0,
            cross_track_rms_m: rms,
            cross_track_max_m: 2.0 * rms,
            heading_rms_deg: 1.5,
            solve_ms_median: 0.25,
            solve_ms_p99: 0.5,
            energy_j: 12_345.0,
        }
    }

    #[test]
    fn every_run_is_a_row_and_a_line_of_the_figure() {
        let t = Tracking {
            path: "line".into(),
            path_length_m: 20.0,
            speed_mps: 0.25,
            conditions: "default vehicle".into(),
            path_xy: vec![(0.0, 0.0), (20.0, 0.0)],
            runs: vec![
                TrackRun {
                    label: "mpc on icr".into(),
                    model_file: Some("models/generalisation-icr.msgpack".into()),
                    record_file: "data/track-mpc-icr.msgpack".into(),
                    metrics: metrics(0.004, true),
                    seconds: 1.5,
                    driven_xy: vec![(0.0, 0.0), (20.0, 0.01)],
                },
                TrackRun {
                    label: "pure pursuit".into(),
                    model_file: None,
                    record_file: "data/track-pure-pursuit.msgpack".into(),
                    metrics: metrics(0.08, false),
                    seconds: 1.0,
                    driven_xy: vec![(0.0, 0.0), (19.0, 0.2)],
                },
            ],
        };
        let b = blocks(&t, Vec::new());
        let Some(Block::Table(table)) = b.iter().find(|x| matches!(x, Block::Table(_))) else {
            panic!("no table in {b:?}");
        };
        assert_eq!(table.rows.len(), 2);
        assert!(table.rows.iter().all(|r| r.len() == table.header.len()));
        assert_eq!(table.rows[0][1], "yes");
        assert_eq!(table.rows[1][1], "no");
        assert_eq!(table.rows[0][3], "0.004");
        assert_eq!(table.rows[1][8], "12.3");
        let (stem, _, spec) = figure_spec(&t);
        assert_eq!(stem, "tracking");
        assert_eq!(spec.panels[0].series.len(), 3);
    }
}
