//! `dslv profile`: evaluate a RecurDyn drive expression on a time grid and write CSV.

use std::io::Write;
use std::path::PathBuf;

use anyhow::{Context, Result, bail};

use crate::cli::files::{self, FilePlan};
use crate::cli::parse_expr;

/// The most rows `dslv profile` writes (a guard against a mistyped `--step`).
const MAX_ROWS: f64 = 1e8;

/// The long help of `dslv profile`.
pub const LONG_ABOUT: &str = "Evaluate a drive profile expression in RecurDyn's syntax at the times \
--from, --from + --step, ... up to --to (inclusive) and write CSV with the header \
`t_s,value` (time in seconds; the value in the expression's own unit: deg/s of sprocket \
speed for the default drive reading, N for a drive force) to stdout or to -o FILE. A value \
that is not finite (a division by zero) is an error naming the time.\n\nSyntax: numbers, \
Time (any case), + - * /, unary minus, parentheses, STEP(x,x0,h0,x1,h1) (cubic) and \
STEP5(x,x0,h0,x1,h1) (quintic).\n\n\
Example: dslv profile 'STEP(Time,0,0,0.01,50) + STEP(Time,0.1,0,20,30)' --from 0 --to 30 --step 0.5";

/// Evaluate a drive expression over time and write CSV `t_s,value`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// The expression, for example 'STEP(Time,0,0,0.01,50)' (may start with '-').
    #[arg(allow_hyphen_values = true)]
    pub expr: String,
    /// First time [s].
    #[arg(long, default_value_t = 0.0, allow_negative_numbers = true)]
    pub from: f64,
    /// Last time [s] (included when it lies on the grid).
    #[arg(long, allow_negative_numbers = true)]
    pub to: f64,
    /// Time step [s], > 0.
    #[arg(long)]
    pub step: f64,
    /// Output CSV file (written atomically); stdout when absent.
    #[arg(short, long)]
    pub output: Option<PathBuf>,
}

/// The time grid `from + k·step`, k = 0..=n. When `1/step` and `from/step` are whole
/// numbers (steps such as 0.1 or 0.01), times are computed as `(m + k)/r` so they print as
/// the short decimals the user typed rather than accumulating rounding.
pub fn time_grid(from: f64, to: f64, step: f64) -> Result<Vec<f64>> {
    for (name, v) in [("--from", from), ("--to", to), ("--step", step)] {
        if !v.is_finite() {
            bail!("{name} {v}: expected a finite number of seconds");
        }
    }
    if step <= 0.0 {
        bail!("--step {step}: expected a time step > 0 s");
    }
    if to < from {
        bail!("--to {to} is before --from {from}: expected --to >= --from");
    }
    let span = (to - from) / step;
    let n = (span * (1.0 + 1e-12) + 1e-9).floor();
    if n + 1.0 > MAX_ROWS {
        bail!(
            "{} rows from --from {from} to --to {to} at --step {step}: expected at most {MAX_ROWS:e}",
            n + 1.0
        );
    }
    let n = n as u64;
    let r = 1.0 / step;
    let whole = |v: f64| (v - v.round()).abs() <= 1e-9 * v.abs().max(1.0);
    let m = from * r;
    let nice = whole(r) && whole(m) && r.round() > 0.0;
    Ok((0..=n)
        .map(|k| {
            let t = if nice {
                (m.round() + k as f64) / r.round()
            } else {
                from + k as f64 * step
            };
            t.min(to.max(from))
        })
        .collect())
}

/// Runs `dslv profile`.
pub fn run(args: Args) -> Result<()> {
    let expr = parse_expr(&args.expr)?;
    if let Some(path) = &args.output {
        FilePlan::new()
            .output("-o", path, files::CSV, "the profile")
            .check()?;
    }
    let times = time_grid(args.from, args.to, args.step)?;
    let mut out = String::with_capacity(times.len() * 24 + 16);
    out.push_str("t_s,value\n");
    for t in times {
        let v = expr.eval(t);
        if !v.is_finite() {
            bail!(
                "the expression is {v} at t = {t} s: a drive profile must be finite over the \
                 whole run (a division by zero?)"
            );
        }
        out.push_str(&format!("{t:?},{v:?}\n"));
    }
    match &args.output {
        Some(path) => {
            files::write_atomic(path, out.as_bytes())?;
            eprintln!("wrote {}", path.display());
        }
        None => {
            let stdout = std::io::stdout();
            let mut lock = stdout.lock();
            lock.write_all(out.as_bytes())
                .and_then(|()| lock.flush())
                .context("cannot write the profile to stdout")?;
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn grid_of_tenths_prints_short_decimals() {
        let g = time_grid(0.0, 0.3, 0.1).unwrap();
        assert_eq!(g, vec![0.0, 0.1, 0.2, 0.3]);
    }

    #[test]
    fn grid_includes_the_end_on_the_grid_only() {
        assert_eq!(time_grid(0.0, 1.0, 0.3).unwrap().len(), 4);
        assert_eq!(time_grid(1.0, 1.0, 0.5).unwrap(), vec![1.0]);
    }

    #[test]
    fn grid_rejects_bad_steps() {
        assert!(time_grid(0.0, 1.0, 0.0).is_err());
        assert!(time_grid(0.0, 1.0, -1.0).is_err());
        assert!(time_grid(1.0, 0.0, 0.1).is_err());
        assert!(time_grid(0.0, f64::INFINITY, 0.1).is_err());
        assert!(time_grid(0.0, 1e9, 1e-3).is_err());
    }

    #[test]
    fn caret_sits_under_the_column() {
        let e = dslv_types::DriveExpr::parse("STEP(Time,0,0,,50)").unwrap_err();
        let m = crate::cli::caret_message("STEP(Time,0,0,,50)", &e);
        let lines: Vec<&str> = m.lines().collect();
        let caret = lines[2].find('^').unwrap();
        assert_eq!(caret - 4, e.column - 1);
    }
}
