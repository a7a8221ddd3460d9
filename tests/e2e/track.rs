//! Issue 16 end to end: `dslv track` closes the loop on the simulator and, through the
//! CAN gateway, on the emulated vehicle; the recording, the tracking table, the metrics
//! JSON and the plot; and the refusals.

use std::path::Path;

use crate::common::{fails_in, ok_in, run_in};

/// An ICR model of a 120 s excitation run (least squares: trains in milliseconds).
fn icr_model(dir: &Path) {
    ok_in(
        dir,
        &[
            "simulate",
            "--scenario",
            "excitation",
            "--seed",
            "1",
            "--duration",
            "120",
            "-o",
            "exc.msgpack",
        ],
    );
    ok_in(
        dir,
        &[
            "train",
            "--kind",
            "icr",
            "--data",
            "exc.msgpack",
            "-o",
            "icr.msgpack",
        ],
    );
}

fn metrics(dir: &Path, name: &str) -> serde_json::Value {
    let text = std::fs::read_to_string(dir.join(name)).expect("metrics file");
    serde_json::from_str(&text).expect("metrics JSON")
}

#[test]
fn both_controllers_drive_a_line_in_the_simulator_and_write_every_output() {
    let dir = crate::common::tempdir();
    let d = dir.path();
    icr_model(d);
    for controller in ["mpc", "pure-pursuit"] {
        let r = ok_in(
            d,
            &[
                "track",
                "--model",
                "icr.msgpack",
                "--path",
                "line",
                "--controller",
                controller,
                "--bus",
                "sim",
                "--record",
                &format!("{controller}.msgpack"),
                "--metrics",
                &format!("{controller}.json"),
                "--plot",
                &format!("{controller}.svg"),
            ],
        );
        assert!(r.stdout.contains("completed"), "{}", r.stdout);
        let m = metrics(d, &format!("{controller}.json"));
        for field in [
            "controller",
            "path",
            "completed",
            "duration_s",
            "path_length_m",
            "cross_track_rms_m",
            "cross_track_max_m",
            "heading_rms_deg",
            "solve_ms_median",
            "solve_ms_p99",
            "energy_j",
        ] {
            assert!(m.get(field).is_some(), "{controller}: no {field} in {m}");
        }
        assert_eq!(m["controller"], controller);
        assert_eq!(m["path"], "line");
        assert_eq!(m["completed"], true, "{m}");
        assert!((m["path_length_m"].as_f64().unwrap() - 20.0).abs() < 1e-6);
        let rms = m["cross_track_rms_m"].as_f64().unwrap();
        assert!(
            rms < 0.5,
            "{controller} strays {rms} m from a straight line"
        );
        assert!(m["energy_j"].as_f64().unwrap() > 0.0);
        // 20 m at 0.25 m/s: about 80 s, and well under the 2x + 60 s limit.
        let t = m["duration_s"].as_f64().unwrap();
        assert!((60.0..140.0).contains(&t), "{controller}: {t} s");

        // The recording is an ordinary trajectory with the commands it sent.
        let info = ok_in(d, &["dataset", "info", &format!("{controller}.msgpack")]);
        assert!(
            info.stdout.contains("every sample: belt speeds"),
            "{}",
            info.stdout
        );
        let table = std::fs::read_to_string(d.join(format!("{controller}.tracking.csv"))).unwrap();
        let mut lines = table.lines();
        assert!(
            lines
                .next()
                .unwrap()
                .starts_with("t_s,x_m,y_m,ref_x_m,ref_y_m,ref_s_m,cross_track_m"),
            "{table:.200}"
        );
        assert!(lines.count() > 200);
        assert!(d.join(format!("{controller}.png")).is_file());
        let svg = std::fs::read_to_string(d.join(format!("{controller}.svg"))).unwrap();
        assert!(svg.starts_with("<svg"), "{svg:.80}");
    }
}

/// The MPC's online disturbance estimate is in the tracking table, and
/// `--no-disturbance-estimate` switches it off (its effect on a plant with a drift the
/// model does not know is tested in dslv-control's closed-loop tests).
#[test]
fn the_disturbance_estimate_is_recorded_and_can_be_switched_off() {
    let dir = crate::common::tempdir();
    let d = dir.path();
    icr_model(d);
    let physics = crate::common::repo_path("configs/vehicle/sliding_shear.toml");
    let mut largest = Vec::new();
    for extra in [&[][..], &["--no-disturbance-estimate"][..]] {
        let mut args = vec![
            "track",
            "--model",
            "icr.msgpack",
            "--path",
            "line",
            "--bus",
            "sim",
            "--sim-config",
            crate::common::s(&physics),
            "--current-deg",
            "270",
            "--record",
            "r.msgpack",
            "--metrics",
            "m.json",
        ];
        args.extend_from_slice(extra);
        ok_in(d, &args);
        let m = metrics(d, "m.json");
        assert_eq!(m["completed"], true, "{extra:?}: {m}");
        assert!(
            m["cross_track_rms_m"].as_f64().unwrap() < 0.05,
            "{extra:?}: {m}"
        );
        let table = std::fs::read_to_string(d.join("r.tracking.csv")).unwrap();
        let header: Vec<&str> = table.lines().next().unwrap().split(',').collect();
        let col = |name: &str| header.iter().position(|h| *h == name).unwrap();
        let (dx, dy) = (col("disturbance_x_mps"), col("disturbance_y_mps"));
        let max = table
            .lines()
            .skip(1)
            .map(|l| {
                let f: Vec<f64> = l.split(',').map(|v| v.parse().unwrap()).collect();
                f[dx].hypot(f[dy])
            })
            .fold(0.0, f64::max);
        largest.push(max);
        for f in ["r.msgpack", "r.tracking.csv", "m.json"] {
            std::fs::remove_file(d.join(f)).unwrap();
        }
    }
    assert!(largest[0] > 1e-4, "the estimate never moved: {largest:?}");
    assert_eq!(largest[1], 0.0, "switched off, the estimate stays zero");
}

#[test]
fn the_gateway_closes_the_loop_on_the_emulated_vehicle_and_stops_at_the_end() {
    let dir = crate::common::tempdir();
    let d = dir.path();
    std::fs::write(d.join("short.csv"), "x_m,y_m\n0,0\n2.5,0\n").unwrap();
    let r = ok_in(
        d,
        &[
            "track",
            "--path",
            "short.csv",
            "--controller",
            "pure-pursuit",
            "--speed",
            "0.35",
            "--bus",
            "loopback",
            "--record",
            "gw.msgpack",
            "--metrics",
            "gw.json",
        ],
    );
    assert!(
        r.stdout.contains("drive: stop-reason=completed"),
        "{}",
        r.stdout
    );
    assert!(
        r.stdout.contains("drive: stop: drive 1: disabled"),
        "{}",
        r.stdout
    );
    let m = metrics(d, "gw.json");
    assert_eq!(m["completed"], true, "{m}");
    assert!(m["cross_track_rms_m"].as_f64().unwrap() < 0.2, "{m}");
    let info = ok_in(d, &["dataset", "info", "gw.msgpack"]);
    assert!(info.stdout.contains("vehicle"), "{}", info.stdout);
}

#[test]
fn bad_tracking_inputs_are_clear_errors_before_anything_moves() {
    let dir = crate::common::tempdir();
    let d = dir.path();
    icr_model(d);
    let base = ["--bus", "sim", "--record", "r.msgpack"];
    let cases: Vec<(Vec<&str>, &str)> = vec![
        (vec!["--path", "line"], "needs --model"),
        (vec!["--model", "icr.msgpack", "--path", "zigzag"], "line"),
        (
            vec!["--model", "icr.msgpack", "--path", "missing.csv"],
            "missing.csv",
        ),
        (
            vec!["--model", "icr.msgpack", "--path", "line", "--speed", "0"],
            "--speed",
        ),
        (
            vec!["--model", "exc.msgpack", "--path", "line"],
            "trajectory",
        ),
        (
            vec![
                "--model",
                "icr.msgpack",
                "--path",
                "line",
                "--metrics",
                "m.csv",
            ],
            "json",
        ),
    ];
    for (args, needle) in cases {
        let mut a = vec!["track"];
        a.extend_from_slice(&args);
        a.extend_from_slice(&base);
        let r = fails_in(d, &a);
        assert!(r.stderr.contains(needle), "{a:?}: {}", r.stderr);
        assert!(!d.join("r.msgpack").exists(), "{a:?} wrote a recording");
    }
    std::fs::write(d.join("bad.csv"), "x_m,y_m\n0,0\n1,nope\n").unwrap();
    let r = fails_in(
        d,
        &[
            "track",
            "--model",
            "icr.msgpack",
            "--path",
            "bad.csv",
            "--bus",
            "sim",
            "--record",
            "r.msgpack",
        ],
    );
    assert!(
        r.stderr.contains("bad.csv") && r.stderr.contains('3'),
        "{}",
        r.stderr
    );
    // A model of the developed forces cannot be commanded.
    let quick = std::fs::read_to_string(crate::common::repo_path("configs/train/quick.toml"))
        .unwrap()
        .replace("population = 12", "population = 4")
        .replace("iterations = 8", "iterations = 1")
        .replace("features = \"auto\"", "features = \"forces\"");
    assert!(quick.contains("features = \"forces\""), "{quick}");
    std::fs::write(d.join("forces.toml"), quick).unwrap();
    let t = run_in(
        d,
        &[
            "train",
            "--kind",
            "arx",
            "--data",
            "exc.msgpack",
            "--config",
            "forces.toml",
            "-o",
            "forces.msgpack",
        ],
    );
    assert_eq!(t.code, Some(0), "{}", t.stderr);
    let r = fails_in(
        d,
        &[
            "track",
            "--model",
            "forces.msgpack",
            "--path",
            "line",
            "--bus",
            "sim",
            "--record",
            "r.msgpack",
        ],
    );
    assert!(r.stderr.contains("commands"), "{}", r.stderr);
}
