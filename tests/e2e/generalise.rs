//! Issue 15 end to end: an excitation run, the three model kinds trained on it, and the
//! whole-run evaluation of a held-out program with position and heading errors as JSON.

use std::path::Path;

use crate::common::{fails_in, ok_in, s, tempdir};

/// configs/train/quick.toml with a smaller swarm, so the SVR trains in seconds.
fn tiny_train() -> String {
    std::fs::read_to_string(crate::common::repo_path("configs/train/quick.toml"))
        .expect("configs/train/quick.toml")
        .replace("population = 12", "population = 4")
        .replace("iterations = 8", "iterations = 2")
}

fn simulate(dir: &Path, args: &[&str], out: &str) {
    let mut a = vec!["simulate"];
    a.extend_from_slice(args);
    a.extend_from_slice(&["-o", out]);
    ok_in(dir, &a);
}

#[test]
fn every_kind_trains_on_an_excitation_run_and_is_scored_on_a_program_it_never_saw() {
    let dir = tempdir();
    let d = dir.path();
    simulate(
        d,
        &[
            "--scenario",
            "excitation",
            "--seed",
            "1",
            "--duration",
            "90",
        ],
        "exc.msgpack",
    );
    simulate(
        d,
        &["--scenario", "variable", "--duration", "40"],
        "var.msgpack",
    );
    let tiny = tiny_train();
    assert!(tiny.contains("population = 4"), "{tiny}");
    std::fs::write(d.join("tiny.toml"), tiny).unwrap();
    for kind in ["svr", "icr", "arx"] {
        let r = ok_in(
            d,
            &[
                "train",
                "--kind",
                kind,
                "--data",
                "exc.msgpack",
                "--config",
                "tiny.toml",
                "-o",
                &format!("{kind}.msgpack"),
            ],
        );
        assert!(
            r.stdout.contains("commands"),
            "{kind} takes the commands:\n{}",
            r.stdout
        );
    }
    let r = ok_in(
        d,
        &[
            "evaluate",
            "--model",
            "svr.msgpack",
            "--model",
            "icr.msgpack",
            "--model",
            "arx.msgpack",
            "--data",
            "var.msgpack",
            "--block",
            "whole",
            "--json",
            "eval.json",
        ],
    );
    assert!(r.stdout.contains("pos.med"), "{}", r.stdout);
    assert!(r.stdout.contains("dead-reck"), "{}", r.stdout);
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(d.join("eval.json")).unwrap()).unwrap();
    let rows = json.as_array().expect("an array");
    // One row per model and run, then persistence and dead reckoning for the run.
    assert_eq!(rows.len(), 5, "{json:#}");
    let kinds: Vec<&str> = rows.iter().map(|r| r["kind"].as_str().unwrap()).collect();
    assert_eq!(
        kinds,
        ["svr", "icr", "arx", "persistence", "dead-reckoning"]
    );
    for row in rows {
        assert_eq!(row["run"], "var.msgpack");
        assert_eq!(row["block"], "whole");
        // 40 s: the 10 s and 30 s horizons have windows, the 60 s one has none.
        let p10 = row["position_error_m"]["10"].as_f64().expect("10 s error");
        assert!(p10.is_finite() && p10 >= 0.0, "{row:#}");
        assert!(row["heading_error_deg"]["30"].as_f64().is_some(), "{row:#}");
        assert!(row["position_error_m"]["60"].is_null(), "{row:#}");
        assert!(row["mse"]["x"].as_f64().is_some(), "{row:#}");
    }
    assert_eq!(rows[0]["model"], "svr.msgpack");
    assert!(rows[0]["r2"]["theta"].as_f64().is_some());
    assert!(rows[0]["skill"]["omega"].as_f64().is_some());
    // A JSON output beside a model input of the same name is refused before any work.
    let r = fails_in(
        d,
        &[
            "evaluate",
            "--model",
            "svr.msgpack",
            "--data",
            "var.msgpack",
            "--json",
            "svr.msgpack",
        ],
    );
    assert!(
        r.stderr.contains("json") || r.stderr.contains("same file"),
        "{}",
        r.stderr
    );
}

#[test]
fn the_baselines_and_commands_models_refuse_data_without_what_they_take() {
    let dir = tempdir();
    let d = dir.path();
    // Force-commanded runs: the ICR model needs belt speeds.
    let force = crate::common::repo_path("configs/scenarios/variable_force.toml");
    simulate(
        d,
        &["--scenario", s(&force), "--duration", "30"],
        "force.msgpack",
    );
    let r = fails_in(
        d,
        &[
            "train",
            "--kind",
            "icr",
            "--data",
            "force.msgpack",
            "-o",
            "icr.msgpack",
        ],
    );
    assert!(r.stderr.contains("belt speeds"), "{}", r.stderr);
    assert!(!d.join("icr.msgpack").exists());
    // A commands model on a run without recorded commands (a version 2 example).
    simulate(
        d,
        &["--scenario", "constant", "--duration", "30"],
        "c.msgpack",
    );
    ok_in(
        d,
        &[
            "train",
            "--kind",
            "arx",
            "--data",
            "c.msgpack",
            "-o",
            "arx.msgpack",
        ],
    );
    let old = crate::common::repo_path("datasets/examples/turn.csv");
    let r = fails_in(
        d,
        &[
            "evaluate",
            "--model",
            "arx.msgpack",
            "--data",
            s(&old),
            "--block",
            "whole",
        ],
    );
    assert!(r.stderr.contains("no recorded command"), "{}", r.stderr);
    let r = fails_in(
        d,
        &[
            "predict",
            "--model",
            "arx.msgpack",
            "--data",
            s(&old),
            "-o",
            "p.csv",
        ],
    );
    assert!(r.stderr.contains("no recorded command"), "{}", r.stderr);
}
