//! `dslv track` over SocketCAN: `dslv emulate` is the vehicle, `dslv track --bus
//! socketcan:IFACE` the gateway whose cycle runs the MPC on a learned (ICR) model, along
//! the built-in `square`.

use std::path::Path;
use std::process::Command;
use std::time::Duration;

use crate::support::{EMULATOR_DT_MS, PROMPT, Proc, Vcan, WorkDir, relaxed_gateway_config};

/// The `dslv` binary cargo built for these tests.
const DSLV: &str = env!("CARGO_BIN_EXE_dslv");

/// Control cycle over vcan [µs]: 50 Hz, as the other vcan tests (TCG).
const CYCLE_US: i64 = 20_000;
/// Speed along the square [m/s]: 40 m and four corners in about two minutes.
const SPEED: &str = "0.4";
/// The longest one MPC solve may take in the VM [ms]: under TCG a solve that takes 1 ms
/// natively takes tens of ms; over 400 ms the gateway would stop the vehicle.
const MAX_SOLVE_MS: &str = "400";
/// Limit for the tracking run (boot, the square, the stop sequence).
const TRACK_LIMIT: Duration = Duration::from_secs(400);
/// The bound on the cross-track RMS over vcan [m].
const MAX_RMS_M: f64 = 0.2;

fn run(dir: &WorkDir, label: &str, args: &[&str], limit: Duration) -> String {
    let mut cmd = Command::new(DSLV);
    cmd.args(args);
    let mut p = Proc::spawn(cmd, dir, label);
    let status = p.wait_exit(limit);
    assert!(
        status.success(),
        "dslv {args:?} failed: {status}\n--- stdout\n{}\n--- stderr\n{}",
        p.stdout(),
        p.stderr()
    );
    p.stdout()
}

#[test]
#[ignore = "needs a vcan interface: run scripts/vcan-tests"]
fn mpc_on_a_learned_model_drives_the_square_over_socketcan() {
    let vcan = Vcan::take();
    let dir = WorkDir::new("mpc_drives_the_square_over_socketcan");
    let physics = Path::new(env!("CARGO_MANIFEST_DIR")).join("configs/vehicle/sliding_shear.toml");
    let physics = physics.to_str().expect("UTF-8 path");
    // The committed excitation run (seed 1, 600 s, the default physics: datasets/README.md)
    // is the training data: simulating one inside the VM's software emulation took a
    // minute of the suite.
    let exc = Path::new(env!("CARGO_MANIFEST_DIR")).join("datasets/excitation.msgpack");
    let model = dir.file("icr.msgpack");
    let s = |p: &Path| p.to_str().expect("UTF-8 path").to_string();
    run(
        &dir,
        "train",
        &[
            "train",
            "--kind",
            "icr",
            "--data",
            &s(&exc),
            "-o",
            &s(&model),
        ],
        Duration::from_secs(60),
    );

    let config = relaxed_gateway_config(&dir, CYCLE_US, &[]);
    let mut emulate = Command::new(DSLV);
    emulate
        .arg("emulate")
        .arg("--bus")
        .arg(vcan.bus_arg())
        .arg("--dt-ms")
        .arg(EMULATOR_DT_MS)
        .arg("--config")
        .arg(&config)
        .arg("--sim-config")
        .arg(physics);
    let mut emulator = Proc::spawn(emulate, &dir, "emulate");
    assert!(
        emulator.wait_stdout(PROMPT, |s| s.contains("emulate: vehicle on")),
        "dslv emulate did not come up\n--- stdout\n{}\n--- stderr\n{}",
        emulator.stdout(),
        emulator.stderr()
    );
    let metrics = dir.file("square.json");
    let mut track = Command::new(DSLV);
    track.args([
        "track",
        "--model",
        &s(&model),
        "--path",
        "square",
        "--speed",
        SPEED,
        "--bus",
        &vcan.bus_arg(),
        "--config",
        &s(&config),
        "--max-solve-ms",
        MAX_SOLVE_MS,
        "--record",
        &s(&dir.file("square.msgpack")),
        "--metrics",
        &s(&metrics),
    ]);
    let mut tracker = Proc::spawn(track, &dir, "track");
    let status = tracker.wait_exit(TRACK_LIMIT);
    let out = tracker.stdout();
    emulator.signal("TERM");
    emulator.wait_exit(PROMPT);
    assert!(
        status.success() && out.contains("drive: stop-reason=completed"),
        "dslv track did not complete the square: {status}\n--- stdout\n{out}\n--- stderr\n{}\n--- emulate stdout\n{}\n--- emulate stderr\n{}",
        tracker.stderr(),
        emulator.stdout(),
        emulator.stderr()
    );
    eprintln!("track: {out}");
    let text = std::fs::read_to_string(&metrics).expect("metrics JSON");
    let m: serde_json::Value = serde_json::from_str(&text).expect("metrics JSON parses");
    assert_eq!(m["completed"], true, "{m}");
    let rms = m["cross_track_rms_m"].as_f64().expect("cross_track_rms_m");
    assert!(
        rms <= MAX_RMS_M,
        "cross-track RMS {rms} m over vcan (limit {MAX_RMS_M} m): {m}"
    );
}
