//! `metrics.csv` of the report: every number of the tables as one machine-readable table.

use std::fmt::Write as _;

use super::RunReport;

/// `metrics.csv`: one row per experiment, method and state.
pub fn metrics_csv(run: &RunReport) -> String {
    let mut out = String::from(
        "experiment,method,state,mse,r2,skill,fit10_pct,fit50_pct,fit200_pct,fit_all_pct,\
         c,epsilon,sigma,best_fitness,n_support,train_s,model_train_s\n",
    );
    let f = |v: f64| {
        if v.is_finite() {
            format!("{v}")
        } else {
            String::new()
        }
    };
    for exp in &run.experiments {
        for m in &exp.methods {
            for (k, s) in m.states.iter().enumerate() {
                let name = dslv_types::VehicleState::NAMES
                    .get(k)
                    .copied()
                    .unwrap_or("?");
                let _ = writeln!(
                    out,
                    "{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{}",
                    exp.name,
                    m.key,
                    name,
                    f(s.mse),
                    f(s.r2),
                    f(s.skill),
                    f(s.fit[0]),
                    f(s.fit[1]),
                    f(s.fit[2]),
                    f(s.fit[3]),
                    f(s.hyper.c),
                    f(s.hyper.epsilon),
                    f(s.hyper.sigma),
                    f(s.hyper.fitness),
                    s.hyper.n_support,
                    f(m.train_seconds),
                    f(s.hyper.seconds)
                );
            }
        }
    }
    out
}
