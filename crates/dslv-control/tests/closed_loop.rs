//! Closing the loop on pure-Rust plants (ICR models with and without slip and current),
//! and the waypoint file's errors.

use std::io::Write;

use dslv_control::{
    ControlError, Controller, DisturbanceOptions, Mpc, MpcOptions, Path, PathError, PurePursuit,
    PursuitOptions, track_on_model,
};
use dslv_svr::{ArxModel, FeatureChoice, IcrModel, OneStepModel};
use dslv_types::{
    BeltSpeeds, DriveForces, MetresPerSecond, Sample, Seconds, Source, TrackCommand, Trajectory,
    TrajectoryMeta, VehicleState,
};

const DT: f64 = 0.1;
const GAUGE_M: f64 = 1.3;
const SPEED_MPS: f64 = 0.3;
const TIMEOUT_S: f64 = 900.0;

fn nominal() -> IcrModel {
    IcrModel::nominal(GAUGE_M, DT)
}

/// The vehicle slipping in turns (effective gauge 1.7 m instead of 1.3 m, turning about a
/// point 5 cm ahead) in a cross current.
fn slipping_in_current(drift: [f64; 2]) -> IcrModel {
    let mut m = nominal();
    m.y_left_m = 0.85;
    m.y_right_m = -0.85;
    m.x_icr_m = 0.05;
    m.drift_mps = drift;
    m
}

fn path(name: &str) -> Path {
    Path::builtin(name, SPEED_MPS).expect("builtin")
}

fn pursuit(name: &str) -> PurePursuit {
    PurePursuit::new(path(name), PursuitOptions::default()).expect("pursuit")
}

fn mpc<'m>(model: &'m dyn OneStepModel, name: &str, estimate: bool) -> Mpc<'m> {
    Mpc::new(
        model,
        path(name),
        MpcOptions {
            disturbance: DisturbanceOptions {
                enabled: estimate,
                ..DisturbanceOptions::default()
            },
            ..MpcOptions::default()
        },
    )
    .expect("mpc")
}

/// Mean |cross-track| over the second half of a run: the steady error.
fn steady(ct: &[f64]) -> f64 {
    let half = &ct[ct.len() / 2..];
    half.iter().map(|v| v.abs()).sum::<f64>() / half.len().max(1) as f64
}

#[test]
fn report_numbers() {
    let start = VehicleState::default();
    for name in ["line", "square", "survey", "circle"] {
        for (label, plant) in [
            ("nominal", nominal()),
            ("slip+current", slipping_in_current([0.0, 0.04])),
        ] {
            let model = nominal();
            let r = track_on_model(&mut pursuit(name), &plant, &start, TIMEOUT_S).expect("pp");
            println!("{label} {}", r.metrics);
            let r = track_on_model(&mut mpc(&model, name, true), &plant, &start, TIMEOUT_S)
                .expect("mpc");
            println!("{label} {}", r.metrics);
            let r = track_on_model(&mut mpc(&model, name, false), &plant, &start, TIMEOUT_S)
                .expect("mpc");
            println!("{label} no-estimate {} steady {:.3}", r.metrics, steady(&r.cross_track_m));
        }
    }
}
