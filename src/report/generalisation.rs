//! The report's "generalisation" section: every model kind trained on one excitation run,
//! then driven in free run over programs it never saw, scored by position and heading
//! error at 10, 30 and 60 s, and drawn over the truth in the ground plane.

use dslv_svr::PoseError;

use super::doc::{Block, Figure, Table};
use super::format::secs;
use super::plot::{CYCLE, FigureSpec, Series, Stroke, TRUTH, ground_plane};

/// What the generalisation experiment measured.
#[derive(Clone, Debug)]
pub struct Generalisation {
    /// The training run, in words (e.g. "excitation, seed 1, 600 s").
    pub train_run: String,
    /// Its dataset file, relative to the report directory.
    pub train_file: String,
    /// The models, in column order.
    pub models: Vec<GenModel>,
    /// The held-out runs, in row order.
    pub tests: Vec<GenTest>,
}

/// One model of the generalisation experiment.
#[derive(Clone, Debug)]
pub struct GenModel {
    /// Column label (`svr`, `icr`, `arx`).
    pub label: String,
    /// Model file, relative to the report directory.
    pub model_file: String,
    /// Wall time of training \[s\].
    pub train_seconds: f64,
}

/// One held-out run and how every model and reference did on it.
#[derive(Clone, Debug)]
pub struct GenTest {
    /// Run name (`variable`, `excitation-2`, …).
    pub name: String,
    /// What it is, in words.
    pub description: String,
    /// Dataset file, relative to the report directory.
    pub dataset_file: String,
    /// Pose errors per model, in the order of [`Generalisation::models`].
    pub pose: Vec<Vec<PoseError>>,
    /// Dead reckoning on the commands (no slip), when the run allows it.
    pub dead_reckoning: Option<Vec<PoseError>>,
    /// The recorded path in the ground plane.
    pub truth_xy: Vec<(f64, f64)>,
    /// Each model's free run over the whole run from its first recorded state.
    pub free_runs_xy: Vec<Vec<(f64, f64)>>,
}

fn cell(v: Option<f64>, digits: usize) -> String {
    match v {
        Some(v) if v.is_finite() => format!("{v:.digits$}"),
        Some(_) => "diverged".into(),
        None => "n/a".into(),
    }
}

/// The section's tables (one per quantity and horizon) and its text.
pub fn blocks(g: &Generalisation, figures: Vec<Figure>) -> Vec<Block> {
    let mut b = vec![Block::Heading(
        2,
        "Generalisation: runs the models never saw".into(),
    )];
    b.push(Block::Paragraph(format!(
        "Every model kind is trained on one run, {} (`{}`), and then predicts other drive \
         programs in free run: from a recorded state, only the recorded track commands, for \
         10, 30 and 60 s. Windows start every {} s of each held-out run; the tables give the \
         median over windows of the distance between predicted and recorded position (m) \
         and of the heading error (°), with the worst window in brackets. `svr` is the \
         PSO-SVR model of the default configuration, `icr` the tracked-vehicle kinematic \
         model with identified instantaneous centres of rotation and a drift for the current \
         (Martínez et al. 2005), `arx` a linear model of the same features; dead reckoning \
         integrates the commanded belt speeds without slip, persistence assumes the vehicle \
         stays put. Training times: {}.",
        g.train_run,
        g.train_file,
        dslv_svr::POSE_WINDOW_STRIDE_S,
        g.models
            .iter()
            .map(|m| format!("{} {} (`{}`)", m.label, secs(m.train_seconds), m.model_file))
            .collect::<Vec<_>>()
            .join(", ")
    )));
    let mut header = vec!["held-out run".to_string()];
    header.extend(g.models.iter().map(|m| m.label.clone()));
    header.push("dead reckoning".into());
    header.push("persistence".into());
    for (k, h) in dslv_svr::POSE_HORIZONS_S.iter().enumerate() {
        for heading in [false, true] {
            let pick = |p: &PoseError| {
                if heading {
                    (p.heading_median_deg, p.heading_max_deg)
                } else {
                    (p.position_median_m, p.position_max_m)
                }
            };
            let fmt = |p: Option<&PoseError>| match p {
                Some(p) if p.windows > 0 => {
                    let (med, max) = pick(p);
                    let d = if heading { 1 } else { 2 };
                    format!("{} ({})", cell(med, d), cell(max, d))
                }
                _ => "n/a".into(),
            };
            let rows = g
                .tests
                .iter()
                .map(|t| {
                    let mut r = vec![format!("`{}`", t.name)];
                    r.extend(t.pose.iter().map(|p| fmt(p.get(k))));
                    r.push(fmt(t.dead_reckoning.as_ref().and_then(|d| d.get(k))));
                    r.push(match t.pose.first().and_then(|p| p.get(k)) {
                        Some(p) if p.windows > 0 => {
                            let v = if heading {
                                p.persistence_heading_median_deg
                            } else {
                                p.persistence_position_median_m
                            };
                            cell(v, if heading { 1 } else { 2 })
                        }
                        _ => "n/a".into(),
                    });
                    r
                })
                .collect();
            b.push(Block::Table(Table {
                caption: format!(
                    "{} error after {h} s of free run, median (worst) over windows [{}]",
                    if heading { "Heading" } else { "Position" },
                    if heading { "°" } else { "m" }
                ),
                header: header.clone(),
                rows,
            }));
        }
    }
    b.push(Block::List(
        g.tests
            .iter()
            .map(|t| format!("`{}`: {} (`{}`)", t.name, t.description, t.dataset_file))
            .collect(),
    ));
    for f in figures {
        b.push(Block::Figure(f));
    }
    b
}

/// One ground-plane figure per held-out run: the recorded path and every model's free run
/// over the whole run.
pub fn figure_specs(g: &Generalisation) -> Vec<(String, String, FigureSpec)> {
    g.tests
        .iter()
        .map(|t| {
            let mut series = vec![Series::line("recorded", t.truth_xy.clone(), TRUTH)];
            for (i, (m, xy)) in g.models.iter().zip(&t.free_runs_xy).enumerate() {
                series.push(
                    Series::line(
                        format!("{} free run", m.label),
                        xy.clone(),
                        CYCLE[i % CYCLE.len()],
                    )
                    .with_stroke(Stroke::Dashed),
                );
            }
            let stem = format!("generalisation-{}", t.name);
            let caption = format!(
                "Held-out run `{}`: the recorded path and each model's free run over the whole \
                 run from its first state, in the ground plane (X, Y in m)",
                t.name
            );
            let spec = ground_plane(format!("{} in the ground plane", t.name), series);
            (stem, caption, spec)
        })
        .collect()
}
