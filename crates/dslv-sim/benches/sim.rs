//! Speed of the virtual prototype: one step of the default vehicle (2 × 12/24/32 shoes) with
//! drive forces, and with the default speed servos (the default moving shoes, welded shoes, terrain
//! memory, bulldozing, and everything of issue 14 at once; that again over a bumpy height
//! field instead of the plane slope, with grousers), and whole scenarios (with `constant`
//! also with everything on, and with everything on over the height field). The real-time factor is simulated seconds per
//! wall second; the `constant` scenario (180 s) should run at least 100× faster than real
//! time on one core.

use std::hint::black_box;
use std::time::Instant;

use criterion::{Criterion, criterion_group, criterion_main};
use dslv_sim::{
    Generator, HeightField, RandomSteps, Scenario, ShoeMotion, SimConfig, Simulator, simulate,
};
use dslv_types::{DriveExpr, DriveForces, Newtons, Seconds, TrackCommand};

fn one_step(c: &mut Criterion) {
    let mut group = c.benchmark_group("step");
    for shoes in [12usize, 24, 32] {
        let mut config = SimConfig::default();
        config.tracks.shoes_per_track = shoes;
        let mut sim = Simulator::new(&config).expect("default config");
        let drive = TrackCommand::Forces(DriveForces {
            left: Newtons(50.0),
            right: Newtons(80.0),
        });
        for _ in 0..1000 {
            sim.step(drive).expect("warm-up");
        }
        group.bench_function(format!("2x{shoes}_shoes"), |b| {
            b.iter(|| sim.step(black_box(drive)).expect("step"))
        });
    }
    // The default speed reading: belts at 50 and 80 deg/s held by the speed servos.
    let config = SimConfig::default();
    let mut sim = Simulator::new(&config).expect("default config");
    let speeds = config
        .program(DriveExpr::constant(50.0), DriveExpr::constant(80.0))
        .command(Seconds(0.0));
    for _ in 0..1000 {
        sim.step(speeds).expect("warm-up");
    }
    group.bench_function("2x24_shoes_speed_servo", |b| {
        b.iter(|| sim.step(black_box(speeds)).expect("step"))
    });
    // The same with the shoes welded to the hull (`tracks.shoes = "welded"`, the default
    // until commit 1789cb6; the default rides them on their belts).
    let mut welded = config.clone();
    welded.tracks.shoes = ShoeMotion::Welded;
    let mut sim = Simulator::new(&welded).expect("welded shoes");
    for _ in 0..1000 {
        sim.step(speeds).expect("warm-up");
    }
    group.bench_function("2x24_welded_shoes_speed_servo", |b| {
        b.iter(|| sim.step(black_box(speeds)).expect("step"))
    });
    // The same with terrain memory (`terrain.memory_cell_m`, the 0.1 m cells of
    // configs/vehicle/terrain_memory.toml) and with bulldozing (`soil.bulldozing`).
    let mut memory = config.clone();
    memory.terrain.memory_cell_m = 0.1;
    let mut bulldozing = config.clone();
    bulldozing.soil.bulldozing = true;
    for (name, c) in [
        ("2x24_terrain_memory_speed_servo", memory),
        ("2x24_bulldozing_speed_servo", bulldozing),
        ("2x24_everything_speed_servo", everything(config.clone())),
        (
            "2x24_everything_height_field_grousers_speed_servo",
            everything_over_bumps(config.clone()),
        ),
    ] {
        let mut sim = Simulator::new(&c).expect(name);
        for _ in 0..1000 {
            sim.step(speeds).expect("warm-up");
        }
        group.bench_function(name, |b| {
            b.iter(|| sim.step(black_box(speeds)).expect("step"))
        });
    }
    group.finish();
}

/// `config` with every opt-in physics of issue 14 on: moving shoes, terrain memory (0.1 m
/// cells), bulldozing, a 10° slope (steepest ascent 30° off +X), the soil-strength
/// variation field (0.2), and sensor noise with encoder quantisation.
fn everything(mut config: SimConfig) -> SimConfig {
    config.tracks.shoes = ShoeMotion::Moving;
    config.terrain.memory_cell_m = 0.1;
    config.terrain.slope_deg = 10.0;
    config.terrain.slope_azimuth_deg = 30.0;
    config.soil.bulldozing = true;
    config.soil.strength_variation = 0.2;
    config.sensors.position_sigma_m = 0.05;
    config.sensors.heading_sigma_rad = 0.01;
    config.sensors.speed_sigma_mps = 0.02;
    config.sensors.yaw_rate_sigma_radps = 0.005;
    config.sensors.encoder_counts_per_rev = 12;
    config
}

/// [`everything`] over a bumpy height field (a 5° tilt towards +Y with bumps of ±0.05 m
/// every 3 m on 0.5 m cells over x −10…10 m, y −6…14 m: the `bumps` grid of
/// `examples/height_field.rs`, written to the temporary folder) instead of the plane slope,
/// with 50 mm grousers.
fn everything_over_bumps(config: SimConfig) -> SimConfig {
    let rows = (0..41)
        .map(|i| {
            let y = -6.0 + 0.5 * i as f64;
            (0..41)
                .map(|j| {
                    let x = -10.0 + 0.5 * j as f64;
                    let tau = std::f64::consts::TAU;
                    5f64.to_radians().tan() * y
                        + 0.05 * (tau * x / 3.0).sin() * (tau * y / 3.0).cos()
                })
                .collect()
        })
        .collect();
    let grid = HeightField::new([-10.0, -6.0], 0.5, rows).expect("bumps");
    let path = std::env::temp_dir().join(format!("dslv-bench-{}-bumps.csv", std::process::id()));
    std::fs::write(&path, grid.to_text()).expect("write the height field");
    let mut config = everything(config);
    config.terrain.slope_deg = 0.0;
    config.terrain.height_field = Some(path);
    config.tracks.grouser_height_m = 0.05;
    config
}

fn whole_scenario(c: &mut Criterion) {
    let mut group = c.benchmark_group("scenario");
    group.sample_size(10);
    let mut all = Scenario::named("constant").expect("built-in scenario");
    all.name = "constant_everything".into();
    all.config = everything(all.config);
    let mut bumps = Scenario::named("constant").expect("built-in scenario");
    bumps.name = "constant_everything_height_field_grousers".into();
    bumps.config = everything_over_bumps(bumps.config);
    let scenarios = Scenario::NAMES
        .iter()
        .map(|name| Scenario::named(name).expect("built-in scenario"))
        .chain([all, bumps]);
    for s in scenarios {
        let name = s.name.clone();
        let t0 = Instant::now();
        simulate(&s.config, &s.left, &s.right, s.duration, &mut |_| {}).expect("run");
        let wall = t0.elapsed().as_secs_f64();
        eprintln!(
            "{name}: {:.0} s simulated in {wall:.3} s wall = {:.0}x real time (dt {} ms)",
            s.duration.0,
            s.duration.0 / wall,
            s.config.integration.dt_ms
        );
        group.bench_function(format!("{name}_20s"), |b| {
            b.iter(|| {
                simulate(&s.config, &s.left, &s.right, Seconds(20.0), &mut |_| {}).expect("run")
            })
        });
    }
    group.finish();
}

/// One evaluation of a generated excitation program (the default random steps, seed 3) at
/// times spread over the run: 10 min and 10 h long. Cut into pieces at its breakpoints,
/// the cost grows with the logarithm of the length; walking the whole expression grew
/// with the length (a 10 h run simulated in O(duration²)).
fn drive_program(c: &mut Criterion) {
    let mut group = c.benchmark_group("drive_program");
    for (name, duration) in [("excitation_600s", 600.0), ("excitation_36000s", 36_000.0)] {
        let generator = Generator::RandomSteps(RandomSteps {
            seed: 3,
            ..RandomSteps::default()
        });
        let (left, _) = generator.generate(Seconds(duration)).expect("program");
        let times: Vec<f64> = (0..1000)
            .map(|k| duration * (k as f64 + 0.37) / 1000.0)
            .collect();
        let mut k = 0;
        group.bench_function(name, |b| {
            b.iter(|| {
                k = (k + 1) % times.len();
                left.eval(black_box(times[k]))
            })
        });
    }
    group.finish();
}

criterion_group!(benches, one_step, whole_scenario, drive_program);
criterion_main!(benches);
