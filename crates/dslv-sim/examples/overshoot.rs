//! Counts the samples of an excitation run in which the hull outruns its belts: |vx| more
//! than 0.05 m/s above the faster belt's |V| (docs/simulator.md, "Hull overshoot after fast
//! reversals"), and prints the worst one with the belt speeds around it.
//!
//! `cargo run --release -p dslv-sim --example overshoot -- [seed] [displacement]`
//! (default seed 1, the default physics; `displacement` selects the model of before
//! issue 14, as `configs/vehicle/displacement.toml` does).

use dslv_sim::{Scenario, ShearModel, simulate};

/// Margin by which |vx| must exceed the faster belt to count \[m/s\].
const MARGIN_MPS: f64 = 0.05;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut args = std::env::args().skip(1);
    let seed: u64 = args.next().map(|s| s.parse()).transpose()?.unwrap_or(1);
    let mut s = Scenario::named("excitation")?.with_seed(seed)?;
    if args.next().as_deref() == Some("displacement") {
        s.config.soil.shear_model = ShearModel::Displacement;
        s.config.tracks.lateral_shear_factor = 0.025;
    }
    let traj = simulate(&s.config, &s.left, &s.right, s.duration, &mut |_| {})?;
    let mut count = 0usize;
    let mut worst = (0.0f64, 0usize);
    let mut max_force = 0.0f64;
    for (i, smp) in traj.samples.iter().enumerate() {
        let tr = smp.tracks.ok_or("no telemetry")?;
        let belt = tr.left.belt_speed.0.abs().max(tr.right.belt_speed.0.abs());
        let excess = smp.state.vx.0.abs() - belt;
        if excess > MARGIN_MPS {
            count += 1;
        }
        if excess > worst.0 {
            worst = (excess, i);
        }
        max_force = max_force.max(smp.drive.left.0.abs().max(smp.drive.right.0.abs()));
    }
    let n = traj.samples.len();
    println!(
        "excitation seed {seed}, {:?}: {count} of {n} samples ({:.2} %) with |vx| > faster belt + {MARGIN_MPS} m/s; largest drive force {max_force:.1} N",
        s.config.soil.shear_model,
        100.0 * count as f64 / n as f64
    );
    let (excess, i) = worst;
    println!(
        "worst excess {excess:.4} m/s at t = {:.1} s:",
        traj.samples[i].t.0
    );
    for smp in &traj.samples[i.saturating_sub(15)..(i + 5).min(n)] {
        let tr = smp.tracks.ok_or("no telemetry")?;
        println!(
            "  t {:6.1}  vx {:7.4}  belts {:7.4} {:7.4}  drives {:8.1} {:8.1}",
            smp.t.0,
            smp.state.vx.0,
            tr.left.belt_speed.0,
            tr.right.belt_speed.0,
            smp.drive.left.0,
            smp.drive.right.0
        );
    }
    Ok(())
}
