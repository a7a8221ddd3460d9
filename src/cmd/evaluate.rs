//! `dslv evaluate`: score motion models on trajectories (one-step MSE and R² per state,
//! skill against persistence, free-run fit %).

use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use dslv_svr::{EvalBlock, MotionModel, comparison_table, evaluate};

use crate::cli::files::{self, FilePlan};

/// The fewest one-step pairs a block is scored on: with one, MSE ratios and R² are 0/0.
const MIN_PAIRS: usize = 2;

/// Arguments of `dslv evaluate`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// A model written by `dslv train`; repeat to compare several side by side.
    #[arg(long = "model", required = true, value_name = "MODEL")]
    pub models: Vec<PathBuf>,
    /// A trajectory to evaluate on (.msgpack or .csv); repeat for several runs.
    #[arg(long = "data", required = true, value_name = "RUN")]
    pub data: Vec<PathBuf>,
    /// Which samples of each run: `test` = the chronological test block after the model's
    /// training fraction (the honest choice for a run it was trained on); `whole` = every
    /// sample (for a run it never saw).
    #[arg(long, value_enum, default_value = "test")]
    pub block: Block,
    /// Resample the runs to the (first) model's step first (linear interpolation).
    #[arg(long)]
    pub resample: bool,
    /// Read MessagePack runs that were cut short: keep their complete records.
    #[arg(long)]
    pub recover: bool,
}

/// The evaluated block.
#[derive(Debug, Clone, Copy, clap::ValueEnum)]
pub enum Block {
    /// The test block.
    Test,
    /// Every sample.
    Whole,
}

/// Runs `dslv evaluate`.
pub fn run(a: Args) -> Result<()> {
    FilePlan::new()
        .inputs("--model", &a.models)
        .inputs("--data", &a.data)
        .check()?;
    let step = if a.resample {
        let first = MotionModel::load(&a.models[0])
            .with_context(|| format!("cannot load the model {}", a.models[0].display()))?;
        Some(first.sample_interval_s())
    } else {
        None
    };
    let trajectories = files::read_trajectories(&a.data, step, a.recover)?;
    let block = match a.block {
        Block::Test => EvalBlock::Test,
        Block::Whole => EvalBlock::Whole,
    };
    let mut evaluations = Vec::new();
    for path in &a.models {
        let model = MotionModel::load(path)
            .with_context(|| format!("cannot load the model {}", path.display()))?;
        if block == EvalBlock::Whole {
            for (t, p) in trajectories.iter().zip(&a.data) {
                if model.was_trained_on(t) {
                    tracing::warn!(
                        "{} was trained on {}: its training block is scored too (use --block test)",
                        path.display(),
                        p.display()
                    );
                }
            }
        }
        let e = evaluate(&model, &trajectories, block)
            .context(files::runs_context(&a.data, "--resample"))
            .with_context(|| format!("cannot evaluate {}", path.display()))?;
        if e.pairs < MIN_PAIRS {
            bail!(
                "{}: the {} block of the --data runs has {} one-step pair(s): too few to score \
                 (at least {MIN_PAIRS}); use --block whole, or a longer run",
                path.display(),
                match block {
                    EvalBlock::Test => "test",
                    EvalBlock::Whole => "whole",
                },
                e.pairs
            );
        }
        evaluations.push((label(path), e));
    }
    match evaluations.as_slice() {
        [(_, e)] => print!("{e}"),
        many => {
            let rows: Vec<(&str, &dslv_svr::Evaluation)> =
                many.iter().map(|(l, e)| (l.as_str(), e)).collect();
            print!("{}", comparison_table(&rows));
        }
    }
    println!(
        "MSE in SI units squared; skill = 1 - MSE/persistence MSE (> 0 beats x(t+1) = x(t)); \
         fit% = 100(1 - |y - yhat|/|y - mean y|) of free runs over {:?} steps and the whole block",
        dslv_svr::HORIZONS
    );
    Ok(())
}

fn label(path: &std::path::Path) -> String {
    path.file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_else(|| path.display().to_string())
}
