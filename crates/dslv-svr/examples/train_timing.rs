//! Times a motion-model training run and prints, per state model, the best fitness, the
//! fits and SMO iterations it took and its best-fitness history, to compare tuners and
//! budgets on the same data without building the whole `dslv` binary (the numbers in
//! docs/learning.md, "Tuners and budgets").
//!
//! Usage: `train_timing DATA.msgpack CONFIG.toml [THREADS]`; prints one line per model
//! `target best_fitness evaluations fits smo_iterations unconverged seconds` and then
//! `history target f0 f1 ...`, and a last line `total seconds`.

use std::time::Instant;

use dslv_svr::{MotionModel, TrainConfig};
use dslv_types::Trajectory;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().collect();
    if !(3..=4).contains(&args.len()) {
        return Err("usage: train_timing DATA.msgpack CONFIG.toml [THREADS]".into());
    }
    let data = Trajectory::read(&args[1])?;
    let config = TrainConfig::from_toml(&std::fs::read_to_string(&args[2])?)?;
    let threads: usize = args.get(3).map_or(Ok(2), |t| t.parse())?;
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()?;
    let t0 = Instant::now();
    let (_, report) = pool.install(|| MotionModel::train(&[data], &config, &mut |_| {}))?;
    for s in &report.states {
        println!(
            "{} {:.6e} {} {} {} {} {:.2}",
            s.target,
            s.best_fitness,
            s.evaluations,
            s.fits,
            s.smo_iterations,
            s.unconverged,
            s.elapsed_s
        );
    }
    for s in &report.states {
        let h: Vec<String> = s.history.iter().map(|f| format!("{f:.6e}")).collect();
        println!("history {} {}", s.target, h.join(" "));
    }
    println!("total {:.2}", t0.elapsed().as_secs_f64());
    Ok(())
}
