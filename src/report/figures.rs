//! The report's figures: which plots of one experiment, with which series and axes.

use super::ExperimentResult;
use super::paper::{PLOT_LABELS, STATE_NAMES};
use super::plot::{CYCLE, FREE_RUN, FigureSpec, Panel, Series, Stroke, TEST, TRAIN, TRUTH};

const GRID_SIZE: (u32, u32) = (1500, 860);

/// The figures of one experiment: (file stem, caption, spec).
pub fn figure_specs(exp: &ExperimentResult) -> Vec<(String, String, FigureSpec)> {
    let mut out = Vec::new();
    let path: Vec<(f64, f64)> = exp
        .trajectory
        .samples
        .iter()
        .map(|s| (s.state.x.0, s.state.y.0))
        .collect();
    let mut series = vec![Series::line("simulated path", path.clone(), TRUTH)];
    if let Some(&start) = path.first() {
        series.push(Series::line("start", vec![start], TRAIN).with_stroke(Stroke::Dots));
    }
    if let Some(&end) = path.last() {
        series.push(Series::line("end", vec![end], TEST).with_stroke(Stroke::Dots));
    }
    out.push((
        format!("{}-trajectory", exp.name),
        format!(
            "Trajectory of the `{}` experiment in the ground plane (cf. the paper's Figure 10)",
            exp.name
        ),
        FigureSpec {
            title: format!("{}: trajectory ({} s)", exp.name, exp.duration_s),
            panels: vec![Panel {
                title: String::new(),
                x_label: "X (m)".into(),
                y_label: "Y (m)".into(),
                series,
                vlines: Vec::new(),
                equal_aspect: true,
                focus: None,
            }],
            columns: 1,
            size: (900, 820),
        },
    ));
    let paper_fig = match exp.name.as_str() {
        "constant" => "Figure 11",
        "variable" => "Figure 12",
        "prototype" => "Figure 14",
        _ => "the paper's figures",
    };
    for m in &exp.methods {
        let tr = &m.traces;
        let split_t = tr.times.get(tr.split_index).copied();
        let panels = (0..6)
            .map(|k| {
                let truth: Vec<(f64, f64)> = tr
                    .times
                    .iter()
                    .zip(&tr.truth)
                    .map(|(t, s)| (*t, s[k]))
                    .collect();
                let pred = |range: std::ops::Range<usize>| -> Vec<(f64, f64)> {
                    range
                        .filter_map(|i| Some((*tr.times.get(i)?, tr.one_step.get(i)?[k])))
                        .collect()
                };
                let n = tr.times.len();
                let split = tr.split_index.min(n);
                Panel {
                    title: STATE_NAMES[k].into(),
                    x_label: "t (s)".into(),
                    y_label: PLOT_LABELS[k].into(),
                    series: vec![
                        Series::line("simulated", truth, TRUTH),
                        Series::line("training (one step)", pred(0..split), TRAIN)
                            .with_stroke(Stroke::Dashed),
                        Series::line("prediction (one step)", pred(split..n), TEST)
                            .with_stroke(Stroke::Dashed),
                    ],
                    vlines: split_t.into_iter().collect(),
                    equal_aspect: false,
                    focus: Some(0),
                }
            })
            .collect();
        out.push((
            format!("{}-onestep-{}", exp.name, m.key),
            format!(
                "{}: training and one-step prediction against the simulated truth, {} \
                 (cf. the paper's {paper_fig}); the grey line marks the 70/30 split",
                exp.name, m.label
            ),
            FigureSpec {
                title: format!("{}: {}, one-step", exp.name, m.label),
                panels,
                columns: 3,
                size: GRID_SIZE,
            },
        ));
    }
    let free_panels = (0..6)
        .map(|k| {
            let mut series = Vec::new();
            if let Some(m) = exp.methods.first() {
                let tr = &m.traces;
                let truth: Vec<(f64, f64)> = tr
                    .times
                    .iter()
                    .zip(&tr.truth)
                    .skip(tr.split_index)
                    .map(|(t, s)| (*t, s[k]))
                    .collect();
                series.push(Series::line("simulated", truth, TRUTH));
            }
            for (j, m) in exp.methods.iter().enumerate() {
                let pts = m.traces.free_run.iter().map(|(t, s)| (*t, s[k])).collect();
                let color = if j == 0 {
                    FREE_RUN
                } else {
                    CYCLE[(j + 1) % CYCLE.len()]
                };
                let stroke = if j == 0 {
                    Stroke::Dashed
                } else {
                    Stroke::Solid
                };
                series.push(
                    Series::line(format!("free run, {}", m.label), pts, color).with_stroke(stroke),
                );
            }
            Panel {
                title: STATE_NAMES[k].into(),
                x_label: "t (s)".into(),
                y_label: PLOT_LABELS[k].into(),
                series,
                vlines: Vec::new(),
                equal_aspect: false,
                focus: Some(0),
            }
        })
        .collect();
    out.push((
        format!("{}-freerun", exp.name),
        format!(
            "{}: free-run (recursive) rollouts over the test block, each model fed its own \
             predictions from the first test sample on; a rollout leaving the plotted \
             range is drawn along its edge",
            exp.name
        ),
        FigureSpec {
            title: format!("{}: free-run rollouts over the test block", exp.name),
            panels: free_panels,
            columns: 3,
            size: GRID_SIZE,
        },
    ));
    let pso_panels = exp
        .methods
        .iter()
        .map(|m| {
            let all_positive = m
                .states
                .iter()
                .flat_map(|s| &s.hyper.convergence)
                .all(|f| *f > 0.0);
            let series = m
                .states
                .iter()
                .enumerate()
                .map(|(k, s)| {
                    let pts = s
                        .hyper
                        .convergence
                        .iter()
                        .enumerate()
                        .map(|(i, f)| (i as f64, if all_positive { f.log10() } else { *f }))
                        .collect();
                    Series::line(STATE_NAMES[k], pts, CYCLE[k])
                })
                .collect();
            Panel {
                title: m.label.clone(),
                x_label: "iteration".into(),
                y_label: if all_positive {
                    "log10 best fitness".into()
                } else {
                    "best fitness".into()
                },
                series,
                vlines: Vec::new(),
                equal_aspect: false,
                focus: None,
            }
        })
        .collect();
    out.push((
        format!("{}-pso", exp.name),
        format!(
            "{}: PSO convergence, the swarm's best fitness after each iteration for each \
             of the six models (fitness as each method defines it)",
            exp.name
        ),
        FigureSpec {
            title: format!("{}: PSO convergence", exp.name),
            panels: pso_panels,
            columns: 2,
            size: (1500, 600),
        },
    ));
    out
}

#[cfg(test)]
mod tests {
    use super::super::testing;
    use super::*;

    #[test]
    fn figure_specs_cover_trajectory_both_methods_free_run_and_pso() {
        let run = testing::run();
        let stems: Vec<String> = figure_specs(&run.experiments[0])
            .into_iter()
            .map(|(s, _, _)| s)
            .collect();
        assert_eq!(
            stems,
            [
                "constant-trajectory",
                "constant-onestep-paper",
                "constant-onestep-default",
                "constant-freerun",
                "constant-pso"
            ]
        );
    }

    #[test]
    fn one_step_panels_split_training_and_test_at_the_split_index() {
        let run = testing::run();
        let specs = figure_specs(&run.experiments[0]);
        let panel = &specs[1].2.panels[0];
        let split = run.experiments[0].methods[0].traces.split_index;
        assert_eq!(panel.series[1].points.len(), split);
        assert_eq!(panel.series[2].points.len(), 60 - split);
    }
}
