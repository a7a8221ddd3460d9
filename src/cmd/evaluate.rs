//! `dslv evaluate`: score motion models of any kind on trajectories (one-step MSE and R²
//! per state, skill against persistence, free-run fit %, free-run position and heading
//! errors at 10, 30 and 60 s beside persistence and dead reckoning on the commands).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use dslv_svr::{
    AnyModel, EvalBlock, Evaluation, IcrModel, comparison_table, evaluate, evaluate_each,
    pose_table,
};
use dslv_types::{CommandMode, Trajectory};
use serde::Serialize;

use crate::cli;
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
    /// Write every number as JSON: an array with one object per model and run (`model`,
    /// `run`, `kind`, `block`, `position_error_m` and `heading_error_deg` keyed by horizon
    /// in seconds, their worst windows, per-state `mse`, `r2`, `skill`, `fit_pct`), plus
    /// rows for the references persistence and dead reckoning.
    #[arg(long, value_name = "JSON")]
    pub json: Option<PathBuf>,
    /// Track gauge B [m] for dead reckoning on the commanded belt speeds (no slip).
    /// Default: read from the run's recorded configuration (simulator `centre_distance_m`
    /// or gateway `track_gauge_m`); without either, dead reckoning is left out.
    #[arg(long, value_name = "M")]
    pub track_gauge: Option<f64>,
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
    let mut plan = FilePlan::new()
        .inputs("--model", &a.models)
        .inputs("--data", &a.data);
    plan = plan.output_opt(
        "--json",
        a.json.as_ref(),
        files::JSON,
        "the evaluation (JSON)",
    );
    plan.check()?;
    if let Some(g) = a.track_gauge
        && !(g.is_finite() && g > 0.0)
    {
        bail!("--track-gauge {g}: expected a finite gauge in metres > 0");
    }
    let mut models = Vec::new();
    for path in &a.models {
        let m = AnyModel::load(path)
            .with_context(|| format!("cannot load the model {}", path.display()))?;
        models.push(m);
    }
    let step = a.resample.then(|| models[0].as_model().sample_interval_s());
    let trajectories = files::read_trajectories(&a.data, step, a.recover)?;
    let runs = files::Runs {
        paths: &a.data,
        trajectories: &trajectories,
        resampled: step.is_some(),
        resample_flag: "--resample",
    };
    let block = match a.block {
        Block::Test => EvalBlock::Test,
        Block::Whole => EvalBlock::Whole,
    };
    let mut pooled = Vec::new();
    let mut rows = Vec::new();
    // The first model's evaluation of each run: persistence's numbers come from it.
    let mut first_runs: Vec<Evaluation> = Vec::new();
    for (mi, (path, model)) in a.models.iter().zip(&models).enumerate() {
        let model = model.as_model();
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
        // Pooled and per run in one pass.
        let (e, each) = evaluate_each(model, &trajectories, block)
            .map_err(|e| runs.explain(e))
            .with_context(|| format!("cannot evaluate {}", path.display()))?;
        if e.pairs < MIN_PAIRS {
            bail!(
                "{}: the {} block of the --data runs has {} one-step pair(s): too few to score \
                 (at least {MIN_PAIRS}); use --block whole, or a longer run",
                path.display(),
                block_name(block),
                e.pairs
            );
        }
        for (one, run) in each.into_iter().zip(&a.data) {
            let one = one.with_context(|| {
                format!("cannot evaluate {} on {}", path.display(), run.display())
            })?;
            rows.push(Row::new(
                &path.display().to_string(),
                one.kind.name(),
                run,
                &one,
            ));
            if mi == 0 {
                first_runs.push(one);
            }
        }
        pooled.push((label(path), e));
    }
    // The references, on each run that allows them.
    let mut references: Vec<(String, Evaluation)> = Vec::new();
    let dt = models[0].as_model().sample_interval_s();
    for ((t, run), first) in trajectories.iter().zip(&a.data).zip(&first_runs) {
        rows.push(Row::persistence(run, first));
        let speeds = t
            .samples
            .iter()
            .all(|s| s.command.is_some_and(|c| c.mode() == CommandMode::Velocity));
        let gauge = a.track_gauge.or_else(|| track_gauge(t));
        if let (true, Some(g)) = (speeds, gauge) {
            let dr = IcrModel::nominal(g, dt);
            if let Ok(e) = evaluate(&dr, std::slice::from_ref(t), block) {
                rows.push(Row::new("dead-reckoning", "dead-reckoning", run, &e));
                references.push((format!("dead-reck:{}", label(run)), e));
            }
        }
    }
    match pooled.as_slice() {
        [(_, e)] => print!("{e}"),
        many => {
            let table: Vec<(&str, &Evaluation)> =
                many.iter().map(|(l, e)| (l.as_str(), e)).collect();
            print!("{}", comparison_table(&table));
            let mut poses = table.clone();
            poses.extend(references.iter().map(|(l, e)| (l.as_str(), e)));
            print!("{}", pose_table(&poses));
        }
    }
    if pooled.len() == 1 && !references.is_empty() {
        let refs: Vec<(&str, &Evaluation)> =
            references.iter().map(|(l, e)| (l.as_str(), e)).collect();
        print!("{}", pose_table(&refs));
    }
    println!(
        "MSE in SI units squared; skill = 1 - MSE/persistence MSE (> 0 beats x(t+1) = x(t)); \
         fit% = 100(1 - |y - yhat|/|y - mean y|) of free runs over {:?} steps and the whole block; \
         position and heading errors: medians (and worst) over free runs of {:?} s started \
         every {} s from recorded states",
        dslv_svr::HORIZONS,
        dslv_svr::POSE_HORIZONS_S,
        dslv_svr::POSE_WINDOW_STRIDE_S
    );
    if let Some(path) = &a.json {
        let text = serde_json::to_string_pretty(&rows).context("cannot encode the evaluation")?;
        files::write_atomic(path, text.as_bytes())?;
        cli::wrote(path);
    }
    Ok(())
}

fn block_name(b: EvalBlock) -> &'static str {
    match b {
        EvalBlock::Test => "test",
        EvalBlock::Whole => "whole",
    }
}

/// The track gauge recorded in a run's configuration: the simulator's
/// `[tracks] centre_distance_m` or the gateway's `[vehicle] track_gauge_m`.
fn track_gauge(t: &Trajectory) -> Option<f64> {
    let table: toml::Table = t.meta.config.as_deref()?.parse().ok()?;
    let get = |section: &str, key: &str| {
        table
            .get(section)?
            .get(key)?
            .as_float()
            .filter(|g| g.is_finite() && *g > 0.0)
    };
    get("tracks", "centre_distance_m").or_else(|| get("vehicle", "track_gauge_m"))
}

/// One object of `--json`.
#[derive(Serialize)]
struct Row {
    model: String,
    run: String,
    kind: String,
    block: &'static str,
    /// Median over windows, keyed by horizon in seconds ("10", "30", "60").
    position_error_m: BTreeMap<String, Option<f64>>,
    heading_error_deg: BTreeMap<String, Option<f64>>,
    position_error_max_m: BTreeMap<String, Option<f64>>,
    heading_error_max_deg: BTreeMap<String, Option<f64>>,
    windows: BTreeMap<String, usize>,
    mse: BTreeMap<String, f64>,
    r2: BTreeMap<String, f64>,
    skill: BTreeMap<String, f64>,
    /// Free-run fit % over the whole block, per state.
    fit_pct: BTreeMap<String, Option<f64>>,
}

fn key(h: f64) -> String {
    format!("{h}")
}

impl Row {
    fn new(model: &str, kind: &str, run: &Path, e: &Evaluation) -> Self {
        let by_horizon = |f: fn(&dslv_svr::PoseError) -> Option<f64>| {
            e.pose.iter().map(|p| (key(p.horizon_s), f(p))).collect()
        };
        let per_state = |f: &dyn Fn(&dslv_svr::StateScore) -> f64| {
            e.states.iter().map(|s| (s.state.clone(), f(s))).collect()
        };
        Row {
            model: model.to_string(),
            run: run.display().to_string(),
            kind: kind.to_string(),
            block: block_name(e.block),
            position_error_m: by_horizon(|p| p.position_median_m),
            heading_error_deg: by_horizon(|p| p.heading_median_deg),
            position_error_max_m: by_horizon(|p| p.position_max_m),
            heading_error_max_deg: by_horizon(|p| p.heading_max_deg),
            windows: e
                .pose
                .iter()
                .map(|p| (key(p.horizon_s), p.windows))
                .collect(),
            mse: per_state(&|s| s.mse),
            r2: per_state(&|s| s.r2),
            skill: per_state(&|s| s.skill),
            fit_pct: e
                .states
                .iter()
                .map(|s| {
                    (
                        s.state.clone(),
                        s.free_run.last().and_then(|f| f.fit_percent),
                    )
                })
                .collect(),
        }
    }

    /// Persistence on one run: the pose errors of holding the window's first pose, and
    /// its one-step MSE (skill 0 by definition).
    fn persistence(run: &Path, e: &Evaluation) -> Self {
        let mut r = Row {
            model: "persistence".into(),
            run: run.display().to_string(),
            kind: "persistence".into(),
            block: block_name(e.block),
            position_error_m: BTreeMap::new(),
            heading_error_deg: BTreeMap::new(),
            position_error_max_m: BTreeMap::new(),
            heading_error_max_deg: BTreeMap::new(),
            windows: BTreeMap::new(),
            mse: BTreeMap::new(),
            r2: BTreeMap::new(),
            skill: BTreeMap::new(),
            fit_pct: BTreeMap::new(),
        };
        for p in &e.pose {
            r.position_error_m
                .insert(key(p.horizon_s), p.persistence_position_median_m);
            r.heading_error_deg
                .insert(key(p.horizon_s), p.persistence_heading_median_deg);
            r.windows.insert(key(p.horizon_s), p.windows);
        }
        for s in &e.states {
            r.mse.insert(s.state.clone(), s.persistence_mse);
            r.skill.insert(s.state.clone(), 0.0);
            r.fit_pct.insert(
                s.state.clone(),
                s.free_run.last().and_then(|f| f.persistence_fit_percent),
            );
        }
        r
    }
}

fn label(path: &std::path::Path) -> String {
    path.file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_else(|| path.display().to_string())
}
