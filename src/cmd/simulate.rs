//! `dslv simulate`: run the virtual prototype on a named scenario or on two drive
//! expressions, stream the trajectory to MessagePack (and optionally CSV), print a summary.

use std::path::PathBuf;
use std::time::Instant;

use anyhow::{Context, Result, bail};
use dslv_sim::{Scenario, SimConfig, SimError, simulate_each, trajectory_meta};
use dslv_types::{DriveExpr, Sample, Seconds, Trajectory, TrajectoryWriter};
use indicatif::{ProgressBar, ProgressStyle};

use crate::cmd::profile::parse_expr;

/// Default run length for custom drives \[s\].
const DEFAULT_DURATION_S: f64 = 60.0;

/// Simulate the vehicle and write its trajectory.
#[derive(Debug, clap::Args)]
#[command(
    group(clap::ArgGroup::new("drives").required(true).args(["scenario", "left"])),
    long_about = "Simulate the deep-sea tracked vehicle (rapier2d track shoes on Bekker / \
Janosi-Hanamoto soil, quadratic drag, constant current) and write the trajectory.\n\n\
Either --scenario NAME (constant, variable, prototype, or a scenario .toml file) or \
--left EXPR --right EXPR (RecurDyn drive expressions; the left track is the inner one of \
the seed's turns). Drive values are read by the config's [drive] unit (default: track \
drive force in N). --config FILE overrides the scenario's configuration key by key; \
--dt-ms, --duration and --seed override the file.\n\n\
Example: dslv simulate --scenario constant -o constant.msgpack --csv constant.csv"
)]
pub struct Args {
    /// Named scenario (constant, variable, prototype) or a scenario TOML file.
    #[arg(long, conflicts_with_all = ["left", "right"])]
    pub scenario: Option<String>,
    /// Left (inner) track drive expression, e.g. 'STEP(Time,0,0,0.01,50)'. Its values are
    /// read by the config's drive.unit: sprocket speed in deg/s by default (held by the speed
    /// servo), track force in N with --config configs/vehicle/force_drive.toml.
    #[arg(long, requires = "right", allow_hyphen_values = true)]
    pub left: Option<String>,
    /// Right (outer) track drive expression, read like --left.
    #[arg(long, requires = "left", allow_hyphen_values = true)]
    pub right: Option<String>,
    /// Run length \[s\] (default: the scenario's, or 60 s for --left/--right).
    #[arg(long, allow_negative_numbers = true)]
    pub duration: Option<f64>,
    /// Integration step \[ms\] (default 5).
    #[arg(long)]
    pub dt_ms: Option<f64>,
    /// TOML config over the scenario's (any subset of \[vehicle\], \[tracks\], \[soil\], \[water\],
    /// \[drive\], \[integration\]; see configs/).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Seed of the soil strength variation field (only matters when
    /// soil.strength_variation > 0).
    #[arg(long)]
    pub seed: Option<u64>,
    /// Output trajectory (.msgpack), recorded sample by sample.
    #[arg(short, long)]
    pub output: PathBuf,
    /// Also write the trajectory as CSV.
    #[arg(long)]
    pub csv: Option<PathBuf>,
}

/// What a run did, for the end summary.
struct Summary {
    distance_m: f64,
    mean_speed_mps: f64,
    heading_change_rad: f64,
}

fn summarise(samples: &[Sample]) -> Summary {
    let distance_m: f64 = samples
        .windows(2)
        .map(|w| {
            let (a, b) = (&w[0].state, &w[1].state);
            (b.x.0 - a.x.0).hypot(b.y.0 - a.y.0)
        })
        .sum();
    let duration = match (samples.first(), samples.last()) {
        (Some(a), Some(b)) => b.t.0 - a.t.0,
        _ => 0.0,
    };
    let heading_change_rad = match (samples.first(), samples.last()) {
        (Some(a), Some(b)) => b.state.theta.0 - a.state.theta.0,
        _ => 0.0,
    };
    Summary {
        distance_m,
        mean_speed_mps: if duration > 0.0 {
            distance_m / duration
        } else {
            0.0
        },
        heading_change_rad,
    }
}

/// Runs `dslv simulate`.
pub fn run(args: Args) -> Result<()> {
    let (name, left, right, mut duration, mut config) = match &args.scenario {
        Some(s) if s.ends_with(".toml") => {
            let sc = Scenario::load(std::path::Path::new(s))
                .with_context(|| format!("loading scenario file {s}"))?;
            (sc.name, sc.left, sc.right, sc.duration.0, sc.config)
        }
        Some(s) => {
            let sc = Scenario::named(s)?;
            (sc.name, sc.left, sc.right, sc.duration.0, sc.config)
        }
        None => {
            let (Some(l), Some(r)) = (&args.left, &args.right) else {
                bail!("give --scenario NAME, or both --left EXPR and --right EXPR");
            };
            let left: DriveExpr = parse_expr(l).context("--left")?;
            let right: DriveExpr = parse_expr(r).context("--right")?;
            (
                "custom".to_string(),
                left,
                right,
                DEFAULT_DURATION_S,
                SimConfig::default(),
            )
        }
    };
    if let Some(path) = &args.config {
        config = config
            .merged_with_file(path)
            .with_context(|| format!("loading config {}", path.display()))?;
    }
    if let Some(dt) = args.dt_ms {
        config.integration.dt_ms = dt;
    }
    if let Some(seed) = args.seed {
        config.seed = seed;
    }
    if let Some(d) = args.duration {
        duration = d;
    }
    config.validate().context("checking the configuration")?;
    if !(duration.is_finite() && duration >= 0.0) {
        bail!("--duration {duration}: must be a finite number of seconds >= 0");
    }

    let meta = trajectory_meta(&config, &name);
    let mut writer = TrajectoryWriter::create(&args.output, &meta)
        .with_context(|| format!("creating {}", args.output.display()))?;
    let bar = ProgressBar::new(1000);
    bar.set_style(
        ProgressStyle::with_template(
            "{spinner} simulating {msg} [{bar:40}] {percent:>3}% ({elapsed}, eta {eta})",
        )
        .unwrap_or_else(|_| ProgressStyle::default_bar())
        .progress_chars("=> "),
    );
    bar.set_message(format!("{name} ({duration} s)"));
    let mut samples = Vec::new();
    let t0 = Instant::now();
    let result = simulate_each(
        &config,
        &left,
        &right,
        Seconds(duration),
        &mut |sample, fraction| {
            writer
                .append(sample)
                .map_err(|e| SimError::Sink(e.to_string()))?;
            samples.push(*sample);
            bar.set_position((fraction * 1000.0) as u64);
            Ok(())
        },
    );
    let wall = t0.elapsed().as_secs_f64();
    bar.finish_and_clear();
    let recorded = writer
        .finish()
        .with_context(|| format!("closing {}", args.output.display()))?;
    result.with_context(|| {
        format!(
            "simulation stopped; {recorded} samples up to the failure are in {}",
            args.output.display()
        )
    })?;
    if let Some(csv) = &args.csv {
        let mut traj = Trajectory::new(meta);
        traj.samples = samples.clone();
        traj.write(csv)
            .with_context(|| format!("writing {}", csv.display()))?;
    }

    let s = summarise(&samples);
    println!("scenario        {name}");
    println!(
        "simulated       {duration} s, dt {} ms, {recorded} samples",
        config.integration.dt_ms
    );
    println!("distance        {:.3} m", s.distance_m);
    println!("mean speed      {:.4} m/s", s.mean_speed_mps);
    println!(
        "heading change  {:.3} rad ({:.1} deg, {:.2} turns)",
        s.heading_change_rad,
        s.heading_change_rad.to_degrees(),
        s.heading_change_rad / std::f64::consts::TAU
    );
    println!(
        "real-time       {:.0}x ({wall:.2} s wall)",
        if wall > 0.0 {
            duration / wall
        } else {
            f64::INFINITY
        }
    );
    println!("wrote           {}", args.output.display());
    if let Some(csv) = &args.csv {
        println!("wrote           {}", csv.display());
    }
    Ok(())
}
