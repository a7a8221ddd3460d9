//! `dslv train`: learn a six-SVR motion model from trajectories with PSO, or identify one
//! of the physics baselines (ICR kinematics, ARX) from the same data.

use std::path::{Path, PathBuf};
use std::time::Duration;

use anyhow::{Context, Result};
use dslv_svr::{
    AnyModel, ArxModel, BaselineReport, IcrModel, KernelModel, LandmarkChoice, LinearLoss,
    ModelKind, MotionModel, TrainConfig, TrainReport,
};
use indicatif::{ProgressBar, ProgressStyle};

use crate::cli;
use crate::cli::files::{self, FilePlan};

/// Arguments of `dslv train`.
#[derive(Debug, clap::Args)]
#[command(allow_negative_numbers = true)]
pub struct Args {
    /// A trajectory to train on (.msgpack or .csv); repeat for several runs. The first
    /// `train_fraction` of each run's samples is its training block; pairs never join two
    /// runs.
    #[arg(long = "data", required = true, value_name = "RUN")]
    pub data: Vec<PathBuf>,
    /// Training configuration (TOML, see configs/train/); default: the honest default
    /// (configs/train/default.toml). Use configs/train/paper.toml for the seed's method.
    #[arg(long, value_name = "TOML")]
    pub config: Option<PathBuf>,
    /// Which model: `svr` (six ε-SVRs tuned by the search of --config), `icr` (the
    /// tracked-vehicle kinematic model with instantaneous centres of rotation and a
    /// ground-frame drift, identified by least squares; needs speed-commanded runs) or
    /// `arx` (a linear model of the config's features, least squares). All three are
    /// trained on the same training blocks (`train_fraction` of --config) and read by
    /// evaluate, predict and track alike.
    #[arg(long, value_enum, default_value = "svr")]
    pub kind: Kind,
    /// Where to write the model (MessagePack).
    #[arg(short = 'o', long = "output", value_name = "MODEL")]
    pub output: PathBuf,
    /// Also write the training report (hyperparameters, fitness history, work counts,
    /// timings) as TOML to this path.
    #[arg(long, value_name = "TOML")]
    pub report: Option<PathBuf>,
    /// Resample every run to this fixed interval [s] first (linear interpolation), e.g. a
    /// simulator's 1 ms output to the seed's 0.1 s. The model's step is the data's step.
    #[arg(long, value_name = "S", visible_alias = "resample")]
    pub resample_s: Option<f64>,
    /// Read MessagePack runs that were cut short (a recording that stopped early): keep
    /// their complete records and say what was dropped.
    #[arg(long)]
    pub recover: bool,
    /// Override the swarm's seed.
    #[arg(long)]
    pub seed: Option<u64>,
    /// Worker threads for the particle evaluations (default: all cores; at most the cores
    /// available). The result does not depend on it.
    #[arg(long)]
    pub threads: Option<usize>,
    /// Write the scaled training pairs (inputs and the six targets) to this CSV and stop,
    /// without training: the exact design matrix the swarm sees (for comparisons with
    /// other tools, see scripts/bench-pso).
    #[arg(long, value_name = "CSV")]
    pub export_pairs: Option<PathBuf>,
}

/// The model kinds of `--kind`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Kind {
    /// Six ε-SVRs, hyperparameters by PSO (or the config's search).
    Svr,
    /// ICR kinematic model, least squares.
    Icr,
    /// Linear model of the features, least squares.
    Arx,
}

impl Kind {
    fn kind(self) -> ModelKind {
        match self {
            Self::Svr => ModelKind::Svr,
            Self::Icr => ModelKind::Icr,
            Self::Arx => ModelKind::Arx,
        }
    }
}

/// The training configuration of `--config` (`TrainConfig::load`: read, parsed and
/// validated), or the honest default.
pub fn load_config(path: Option<&Path>) -> Result<TrainConfig> {
    match path {
        None => Ok(TrainConfig::default()),
        Some(p) => TrainConfig::load(p)
            .with_context(|| format!("invalid training configuration {}", p.display())),
    }
}

/// Runs `dslv train`.
pub fn run(a: Args) -> Result<()> {
    let mut plan = FilePlan::new().inputs("--data", &a.data);
    if let Some(c) = &a.config {
        plan = plan.input("--config", c);
    }
    plan.output("-o", &a.output, files::MSGPACK, "a model (MessagePack)")
        .output_opt(
            "--report",
            a.report.as_ref(),
            files::TOML,
            "the training report (TOML)",
        )
        .output_opt(
            "--export-pairs",
            a.export_pairs.as_ref(),
            files::CSV,
            "the training pairs (CSV)",
        )
        .check()?;
    let mut config = load_config(a.config.as_deref())?;
    if let Some(s) = a.seed {
        config.pso.seed = s;
    }
    let pool = cli::worker_pool(a.threads)?;
    let trajectories = files::read_trajectories(&a.data, a.resample_s, a.recover)?;
    let runs = files::Runs {
        paths: &a.data,
        trajectories: &trajectories,
        resampled: a.resample_s.is_some(),
        resample_flag: "--resample-s S",
    };
    if let Some(path) = &a.export_pairs {
        let csv = dslv_svr::training_pairs_csv(&trajectories, &config)
            .map_err(|e| runs.explain(e))
            .context("cannot build the training pairs")?;
        files::write_atomic(path, csv.as_bytes())?;
        cli::wrote(path);
        return Ok(());
    }
    if a.kind != Kind::Svr {
        return run_baseline(&a, runs, &config, &pool);
    }
    let stages: u64 = if matches!(config.fitness, dslv_svr::FitnessMode::FreeRun { .. }) {
        2
    } else {
        1
    };
    let total = stages * 6 * (config.pso.iterations as u64 + 1);
    let bar = ProgressBar::new(total);
    bar.set_style(
        ProgressStyle::with_template(
            "{spinner} [{elapsed_precise}] {bar:30} {pos}/{len} swarm iterations  {msg}",
        )
        .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    bar.enable_steady_tick(Duration::from_millis(250));
    let names = config.features.target_names();
    let iterations = config.pso.iterations;
    let (model, report) = pool
        .install(|| {
            MotionModel::train(&trajectories, &config, &mut |p| {
                bar.set_position(
                    ((p.stage * 6 + p.model) * (iterations + 1) + p.iteration + 1) as u64,
                );
                bar.set_message(if p.stage == 0 {
                    format!(
                        "model {}/6 {}: best fitness {:.4e}",
                        p.model + 1,
                        names[p.model],
                        p.best_fitness
                    )
                } else {
                    format!(
                        "free run, model {}/6 {}: rollout error {:.4} m",
                        p.model + 1,
                        names[p.model],
                        p.best_fitness
                    )
                });
            })
        })
        .map_err(|e| runs.explain(e))
        .context("training failed")?;
    bar.finish_and_clear();
    model
        .save(&a.output)
        .with_context(|| format!("cannot write the model {}", a.output.display()))?;
    for m in report.states.iter().filter(|m| m.n_support == 0) {
        tracing::warn!(
            "the {} model has no support vectors: its target varies less than epsilon over the \
             training block (constant data?), so it predicts a constant",
            m.target
        );
    }
    print!("{}", summary(&report));
    cli::wrote(&a.output);
    write_report(a.report.as_deref(), &report)
}

/// Writes the training report as TOML to `--report`, if given.
fn write_report(path: Option<&Path>, report: &impl serde::Serialize) -> Result<()> {
    if let Some(path) = path {
        let text = toml::to_string(report).context("cannot encode the training report")?;
        files::write_atomic(path, text.as_bytes())?;
        cli::wrote(path);
    }
    Ok(())
}

/// `dslv train --kind icr|arx`: identify, save, summarise.
fn run_baseline(
    a: &Args,
    runs: files::Runs<'_>,
    config: &TrainConfig,
    pool: &rayon::ThreadPool,
) -> Result<()> {
    let fraction = config.train_fraction;
    let trajectories = runs.trajectories;
    let (model, report) = pool
        .install(|| match a.kind {
            Kind::Icr => {
                IcrModel::identify(trajectories, fraction).map(|(m, r)| (AnyModel::Icr(m), r))
            }
            _ => ArxModel::fit(trajectories, config.features, fraction)
                .map(|(m, r)| (AnyModel::Arx(m), r)),
        })
        .map_err(|e| runs.explain(e))
        .with_context(|| format!("cannot identify the {} model", a.kind.kind()))?;
    model
        .save(&a.output)
        .with_context(|| format!("cannot write the model {}", a.output.display()))?;
    print!("{}", baseline_summary(&report));
    cli::wrote(&a.output);
    write_report(a.report.as_deref(), &report)
}

/// "2nd", "3rd", "11th", "21st": the English ordinal of `n`.
fn ordinal(n: usize) -> String {
    let suffix = match (n % 10, n % 100) {
        (_, 11..=13) => "th",
        (1, _) => "st",
        (2, _) => "nd",
        (3, _) => "rd",
        _ => "th",
    };
    format!("{n}{suffix}")
}

/// The summary printed after identifying a baseline.
pub fn baseline_summary(r: &BaselineReport) -> String {
    let mut s = format!(
        "{} model ({} inputs) identified on {} {}, {} rows, {:.2} s\n",
        r.kind,
        r.features.name(),
        r.trajectories,
        if r.trajectories == 1 {
            "trajectory"
        } else {
            "trajectories"
        },
        r.rows,
        r.elapsed_s
    );
    for (name, v) in &r.parameters {
        s.push_str(&format!("  {name:<14} {v:>12.5}\n"));
    }
    s.push_str("residual RMS (SI units):\n");
    for (name, v) in &r.residual_rms {
        s.push_str(&format!("  {name:<14} {v:>12.4e}\n"));
    }
    s
}

/// The per-model summary printed after training.
pub fn summary(r: &TrainReport) -> String {
    let mut s = format!(
        "trained on {} {}, {} training pairs{} (dt {} s), {} features, {} threads, {:.1} s\n",
        r.trajectories,
        if r.trajectories == 1 {
            "trajectory"
        } else {
            "trajectories"
        },
        r.training_pairs,
        if r.search_stride > 1 || r.final_stride > 1 {
            format!(
                " (the search on every {}, the final fits on {} with C x {} / {})",
                ordinal(r.search_stride),
                if r.final_stride > 1 {
                    format!("every {}", ordinal(r.final_stride))
                } else {
                    "all".to_string()
                },
                r.final_stride,
                r.search_stride
            )
        } else {
            String::new()
        },
        cli::fmt_seconds(r.sample_interval_s),
        r.features.name(),
        r.threads,
        r.elapsed_s
    );
    let model = &r.config.model;
    if model.kernel != KernelModel::Exact {
        s.push_str(&format!(
            "kernel model: {}, {} landmarks ({}), linear epsilon-SVR with {} loss; SVs counts \
             the landmarks\n",
            model.kernel.name(),
            model.features,
            match model.landmarks {
                LandmarkChoice::KMeansPlusPlus => "k-means++",
                LandmarkChoice::Stride => "stride",
            },
            match model.loss {
                LinearLoss::L1 => "L1",
                LinearLoss::L2 => "L2",
            },
        ));
    }
    s.push_str(&format!(
        "{:<8} {:>10} {:>10} {:>8} {:>11} {:>7} {:>7} {:>6} {:>8}\n",
        "target", "C", "epsilon", "sigma", "fitness", "evals", "reused", "SVs", "time_s"
    ));
    for m in &r.states {
        s.push_str(&format!(
            "{:<8} {:>10.4} {:>10.3e} {:>8.4} {:>11.4e} {:>7} {:>7} {:>6} {:>8.1}\n",
            m.target,
            m.hyperparameters.c,
            m.hyperparameters.epsilon,
            m.hyperparameters.sigma,
            m.best_fitness,
            m.evaluations,
            m.reused,
            m.n_support,
            m.elapsed_s
        ));
    }
    s
}

#[cfg(test)]
mod tests {
    use super::ordinal;

    #[test]
    fn ordinals_read_as_english() {
        let got: Vec<String> = [1, 2, 3, 4, 11, 12, 13, 21, 22, 23, 101, 111]
            .into_iter()
            .map(ordinal)
            .collect();
        assert_eq!(
            got,
            [
                "1st", "2nd", "3rd", "4th", "11th", "12th", "13th", "21st", "22nd", "23rd",
                "101st", "111th"
            ]
        );
    }
}
