//! `dslv drive` against CiA 402 drives built on a third-party CANopen stack:
//! `cia402_peer.py` on python-canopen (object dictionary, SDO server, NMT slave, EMCY
//! producer), written from CiA 301/402 and not from dslv-can's emulator, so the master is
//! never tested only against itself. `scripts/vcan-tests` installs python-canopen into its
//! cache (`--prepare`) and names the interpreter and the package folder in
//! `DSLV_VCAN_PYTHON` and `DSLV_VCAN_PYTHONPATH`.

use std::path::Path;
use std::process::Command;
use std::time::Duration;

use dslv_types::Trajectory;

use crate::canopen::{CW_QUICK_STOP, Co, LEFT, RIGHT};
use crate::drive::{
    EXIT_SAFETY_STOP, Rig, STOP_LIMIT, assert_enable_sequence, assert_ramp_ended_before_disable,
    assert_safe_stop, assert_stop_reason, controlwords, end, test_config,
};
use crate::support::{Proc, Vcan, WorkDir, edit_config, section, start_candump};

/// The interpreter that runs the peer (set by scripts/vcan-tests).
const PYTHON_VAR: &str = "DSLV_VCAN_PYTHON";
/// The folder python-canopen is installed in (set by scripts/vcan-tests).
const PYTHONPATH_VAR: &str = "DSLV_VCAN_PYTHONPATH";
/// How long the peer may take to start: Python imports python-canopen and python-can,
/// which under software emulation takes seconds.
const PEER_START: Duration = Duration::from_secs(60);

/// Control cycle against the peer \[µs\]: 10 Hz. Python in the VM (software emulation,
/// two emulated cores shared with `dslv drive` and candump) handled SYNCs up to 85 ms
/// after they arrived: at the 50 Hz of the other tests, and at 20 Hz, most came after the
/// synchronous window (¾ of the cycle) and it rightly sent no TPDO for them.
const PEER_CYCLE_US: i64 = 100_000;

/// The peer's drives report velocity in 0.1 rpm (0x60A9 = 0xFFB44700).
const PEER_UNITS_PER_RPM: f64 = 10.0;

/// Starts candump, then the python-canopen drives (nodes 1 and 2) with `faults`
/// (`KIND:NODE@SECONDS`, see cia402_peer.py), on a test config without a navigation
/// node (the peer has none: dead reckoning).
fn start_peer(test: &str, faults: &[&str]) -> Rig {
    let python = std::env::var(PYTHON_VAR).unwrap_or_else(|_| {
        panic!("{PYTHON_VAR} is not set: run scripts/vcan-tests, which installs python-canopen")
    });
    let packages = std::env::var(PYTHONPATH_VAR)
        .unwrap_or_else(|_| panic!("{PYTHONPATH_VAR} is not set: run scripts/vcan-tests"));
    let vcan = Vcan::take();
    let dir = WorkDir::new(test);
    let config = test_config(
        &dir,
        &[
            ("cycle_period_us", PEER_CYCLE_US),
            ("navigation_heartbeat_ms", 0),
            ("navigation_heartbeat_timeout_ms", 0),
        ],
    );
    edit_config(&config, |cfg| {
        section(cfg, "nodes").remove("navigation");
    });
    let dump = start_candump(&vcan, &dir, "candump", 0x7FD);
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/vcan/cia402_peer.py");
    let mut cmd = Command::new(python);
    cmd.env("PYTHONPATH", packages)
        .env("PYTHONDONTWRITEBYTECODE", "1")
        .env("PYTHONUNBUFFERED", "1")
        .arg(script)
        .arg("--channel")
        .arg(vcan.name());
    for f in faults {
        cmd.arg("--fault").arg(f);
    }
    let peer = Proc::spawn(cmd, &dir, "peer");
    let ready = peer.wait_stdout(PEER_START, |s| s.contains("peer: ready"));
    assert!(
        ready,
        "the python-canopen drives did not come up\n--- stdout\n{}\n--- stderr\n{}",
        peer.stdout(),
        peer.stderr()
    );
    Rig::around(peer, dump, dir, config, vcan)
}

/// `dslv drive` enables two python-canopen drives, records a torque run and stops them
/// cleanly: SDO set-up accepted by a third-party SDO server, the enable sequence, target
/// torques turned into motor speed (velocity actual in the drives' 0.1 rpm, read through
/// 0x60A9), the quick stop left to end its ramp before disable voltage, and the drives'
/// own account at the end: no ramp cut short.
#[test]
#[ignore = "needs a vcan interface: run scripts/vcan-tests"]
fn python_canopen_drives_enable_record_and_stop_cleanly() {
    let mut rig = start_peer("python_canopen_drives_enable_record_and_stop_cleanly", &[]);
    let mut drive = rig.drive(&["--left", "800", "--right", "400", "--duration", "3"]);
    let (code, out) = rig.finish(&mut drive, Duration::from_secs(60));
    let frames = rig.frames();
    end(&mut rig);
    let summary = rig.emulator.stdout();
    let out = format!("{out}--- peer\n{summary}{}", rig.emulator.stderr());
    assert_stop_reason(code, &out, 0, &["completed"]);
    for node in [LEFT, RIGHT] {
        assert_enable_sequence(&frames, node);
        let cws = controlwords(&frames, node, 0);
        let quick = cws
            .iter()
            .rev()
            .find(|(_, c)| *c == CW_QUICK_STOP)
            .map(|(i, _)| *i)
            .unwrap_or_else(|| panic!("drive {node}: no quick stop: {cws:04x?}"));
        assert_ramp_ended_before_disable(&frames, &cws, node, quick, &out);
        let last_torque = frames
            .iter()
            .rposition(|(_, c)| matches!(c, Co::Rpdo1 { node: n, torque, .. } if *n == node && *torque != 0))
            .unwrap_or_else(|| panic!("drive {node}: no torque commanded"));
        assert_safe_stop(&frames, node, last_torque);
        let line = summary
            .lines()
            .find(|l| l.starts_with(&format!("peer: drive {node}:")))
            .unwrap_or_else(|| panic!("no summary of drive {node}\n{summary}"));
        assert!(line.contains(" 0 ramps cut short"), "{line}");
    }
    // Torque 800 N and 400 N: the peer's motors (1.2 N·m rated, b = 0.01 N·m s/rad) run at
    // T/b, so the left one at about twice the right one's speed.
    let top = |node: u8| {
        frames
            .iter()
            .filter_map(|(_, c)| match c {
                Co::Tpdo2 {
                    node: n, velocity, ..
                } if *n == node => Some(*velocity),
                _ => None,
            })
            .max()
            .unwrap_or(0)
    };
    let (l, r) = (top(LEFT), top(RIGHT));
    assert!(
        r > 0 && (f64::from(l) / f64::from(r) - 2.0).abs() < 0.1,
        "top speeds {l} / {r}"
    );
    let traj = Trajectory::read(rig.record()).expect("recording");
    traj.validate().expect("a valid recording");
    assert!(traj.len() >= 10, "{} samples\n{out}", traj.len());
    // The recorded belt speed is the velocity actual read in the drives' own unit.
    let last = traj.samples.last().expect("a sample");
    let tracks = last.tracks.expect("track telemetry");
    let rpm = tracks.left.belt_speed.0 / 0.15 * 160.0 * 60.0 / std::f64::consts::TAU;
    let fastest_rpm = f64::from(l) / PEER_UNITS_PER_RPM;
    assert!(
        rpm > 0.2 * fastest_rpm && rpm < 1.05 * fastest_rpm,
        "left belt at {rpm:.0} motor rpm, top TPDO speed {fastest_rpm:.0} rpm"
    );
}

/// A python-canopen drive that faults (EMCY 0x2310 from python-canopen's EMCY producer)
/// stops both drives safely, and the report names the code.
#[test]
#[ignore = "needs a vcan interface: run scripts/vcan-tests"]
fn python_canopen_drive_fault_stops_the_drives_safely() {
    let mut rig = start_peer(
        "python_canopen_drive_fault_stops_the_drives_safely",
        &["drive-fault:2@1"],
    );
    let mut drive = rig.drive(&["--left", "800", "--right", "800", "--duration", "30"]);
    let from = rig.wait_enabled(&drive, 1);
    let (code, out) = rig.finish(&mut drive, STOP_LIMIT + PEER_START);
    let frames = rig.frames();
    end(&mut rig);
    let out = format!(
        "{out}--- peer\n{}{}",
        rig.emulator.stdout(),
        rig.emulator.stderr()
    );
    assert_stop_reason(code, &out, EXIT_SAFETY_STOP, &["drive-fault"]);
    let emcy = frames
        .iter()
        .any(|(_, c)| matches!(c, Co::Emcy { node, code: 0x2310, .. } if *node == RIGHT));
    assert!(emcy, "EMCY 0x2310 from drive {RIGHT} on the wire");
    assert!(out.contains("2310"), "report names the code\n{out}");
    for node in [LEFT, RIGHT] {
        assert_safe_stop(&frames, node, from);
    }
}
