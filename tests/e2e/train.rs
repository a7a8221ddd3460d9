//! `dslv train`, `dslv evaluate` and `dslv predict` end to end, and the committed training
//! configurations.

use dslv_svr::{EvalBlock, MotionModel, TrainConfig, evaluate};
use dslv_types::Trajectory;

use crate::common::{fails_in, ok_in, repo_path, s, tempdir};

/// Simulates `seconds` with `dslv simulate` and `drive` (`--scenario NAME` or
/// `--left EXPR --right EXPR`) into `dir/run.msgpack` (the simulator records every 0.1 s)
/// and reads it back.
fn simulated_run(dir: &std::path::Path, drive: &[&str], seconds: u32) -> Trajectory {
    let run = dir.join("run.msgpack");
    let duration = seconds.to_string();
    let mut args = vec!["simulate"];
    args.extend_from_slice(drive);
    args.extend_from_slice(&["--duration", &duration, "-o", s(&run)]);
    ok_in(dir, &args);
    Trajectory::read(&run).expect("the simulated run reads back")
}

/// A field engineer's excitation run: the seed's variable-scenario start (50 and 100 deg/s),
/// then both sprocket speeds stepped every 10 s (over 1 s, to 20–90 deg/s), so the test
/// block (the last 30 %, 42–60 s) holds a speed change. With constant drives the belts
/// are held at constant speed and persistence is exact to ≈ 1e-6 m/s on vx and ω after
/// the ramp: no model can beat it there (docs/learning.md).
const EXCITATION: [&str; 4] = [
    "--left",
    "STEP(Time,0,0,0.01,50)+STEP(Time,10,0,11,30)+STEP(Time,20,0,21,-40)+STEP(Time,30,0,31,40)+STEP(Time,40,0,41,-30)+STEP(Time,50,0,51,30)",
    "--right",
    "STEP(Time,0,0,0.01,100)+STEP(Time,10,0,11,-30)+STEP(Time,20,0,21,20)+STEP(Time,30,0,31,-40)+STEP(Time,40,0,41,30)+STEP(Time,50,0,51,-20)",
];

fn config(name: &str) -> TrainConfig {
    let path = repo_path(&format!("configs/train/{name}.toml"));
    let text = std::fs::read_to_string(&path).expect("the config file exists");
    TrainConfig::from_toml(&text).expect("the config parses")
}

/// The committed files are exactly the library's presets.
#[test]
fn committed_train_configs_are_the_presets() {
    assert_eq!(config("paper"), TrainConfig::paper());
    assert_eq!(config("default"), TrainConfig::default());
    assert_eq!(config("quick"), TrainConfig::quick());
}

/// Train (configs/train/quick.toml with `features = "forces"`: the honest default with a
/// 12-particle swarm and a hold-out) on a
/// short simulated run — 60 s of the excitation profile from `dslv simulate`, 601
/// samples, 420 training pairs — then the model beats persistence on the states that
/// move in the test block (measured 2026-12-17 on the sliding-velocity soil: skill x 1.0000,
/// y 1.0000, θ 0.9996, ω 0.35; vx, vy one-step RMS 1.1 and 0.3 mm/s), its free runs stay
/// near the truth, `evaluate` prints the table and `predict` writes one row per sample.
#[test]
fn a_quick_model_of_the_commands_beats_persistence_and_free_runs_near_the_truth() {
    let dir = tempdir();
    let run = dir.path().join("run.msgpack");
    let traj = simulated_run(dir.path(), &EXCITATION, 60);
    assert_eq!(traj.samples.len(), 601);
    let model = dir.path().join("model.msgpack");
    // The quick config with its `auto` features: the track commands, as this run records
    // them (speed-commanded).
    let out = ok_in(
        dir.path(),
        &[
            "train",
            "--data",
            s(&run),
            "--config",
            s(&repo_path("configs/train/quick.toml")),
            "-o",
            s(&model),
        ],
    );
    assert!(
        out.stderr.contains(&format!("wrote {}", model.display())),
        "{}",
        out.stderr
    );

    let m = MotionModel::load(&model).expect("the model loads");
    let e = evaluate(&m, std::slice::from_ref(&traj), EvalBlock::Test).expect("it evaluates");
    for st in &e.states {
        match st.state.as_str() {
            // The test block (42–60 s) holds the belts but for one step at 50 s, and the
            // sliding-velocity soil settles the hull within a second: vx and vy change by
            // about 1e-4 m/s a step there, so persistence is all but exact on them (issue
            // 15's point about single-run test blocks). What is asked of the model is a
            // one-step error below 3 mm/s RMS; its rollouts are checked below.
            "vx" | "vy" => assert!(
                st.mse < 1e-5,
                "{}: MSE {} (m/s)^2 vs persistence {}",
                st.state,
                st.mse,
                st.persistence_mse
            ),
            _ => assert!(
                st.skill > 0.0,
                "{}: MSE {} vs persistence {}",
                st.state,
                st.mse,
                st.persistence_mse
            ),
        }
    }
    // Free run from recorded states: after 10 s the model's position is much nearer the
    // truth than a vehicle assumed to stand still (measured 0.02 m against 1.7 m).
    let whole = evaluate(&m, std::slice::from_ref(&traj), EvalBlock::Whole).expect("whole");
    let p10 = whole
        .pose
        .iter()
        .find(|p| p.horizon_s == 10.0)
        .expect("a 10 s horizon");
    let (model_m, persistence_m) = (
        p10.position_median_m.expect("10 s windows"),
        p10.persistence_position_median_m.expect("10 s windows"),
    );
    assert!(
        model_m < 0.25 * persistence_m,
        "10 s position error {model_m} m vs persistence {persistence_m} m"
    );

    let table = ok_in(
        dir.path(),
        &["evaluate", "--model", s(&model), "--data", s(&run)],
    );
    for name in ["x", "y", "theta", "vx", "vy", "omega", "skill", "fit@50"] {
        assert!(
            table.stdout.contains(name),
            "{name} missing:\n{}",
            table.stdout
        );
    }

    for free in [false, true] {
        let csv = dir.path().join("pred.csv");
        let mut args = vec![
            "predict",
            "--model",
            s(&model),
            "--data",
            s(&run),
            "-o",
            s(&csv),
        ];
        if free {
            args.push("--free-run");
        }
        ok_in(dir.path(), &args);
        let text = std::fs::read_to_string(&csv).expect("the predictions exist");
        let mut lines = text.lines();
        // The trajectory CSV header: the predictions read back as a trajectory.
        assert_eq!(
            lines.next(),
            Some("t_s,x_m,y_m,theta_rad,vx_mps,vy_mps,omega_radps,f_left_n,f_right_n")
        );
        assert_eq!(lines.count(), traj.samples.len());
        ok_in(dir.path(), &["dataset", "info", s(&csv)]);
    }
}

/// A corrupt model and a misspelt configuration key are clear errors, not panics.
#[test]
fn corrupt_model_and_bad_config_are_clear_errors() {
    let dir = tempdir();
    let run = dir.path().join("run.msgpack");
    simulated_run(dir.path(), &["--scenario", "constant"], 6);
    let bad_model = dir.path().join("bad.msgpack");
    std::fs::write(&bad_model, b"\x93\x01\x02").expect("written");
    let r = fails_in(
        dir.path(),
        &["evaluate", "--model", s(&bad_model), "--data", s(&run)],
    );
    assert!(
        r.stderr.contains("not a valid dslv motion model"),
        "{}",
        r.stderr
    );

    let bad_config = dir.path().join("bad.toml");
    std::fs::write(&bad_config, "[pso]\npopulaton = 3\n").expect("written");
    let model = dir.path().join("m.msgpack");
    let r = fails_in(
        dir.path(),
        &[
            "train",
            "--data",
            s(&run),
            "--config",
            s(&bad_config),
            "-o",
            s(&model),
        ],
    );
    assert!(r.stderr.contains("populaton"), "{}", r.stderr);
    assert!(!model.exists(), "no model is written on failure");
}

/// A learner's complaint about one sample names the file, the CSV line, the column and the
/// flag that mends it, for `train` and `evaluate` alike (datasets/examples/gappy.csv
/// misses the samples from 3.0 to 4.4 s: its line 32 follows 2.9 s with 4.5 s).
#[test]
fn a_gap_in_a_csv_run_is_reported_by_file_line_column_and_flag() {
    let dir = tempdir();
    let gappy = repo_path("datasets/examples/gappy.csv");
    let model = dir.path().join("m.msgpack");
    let r = fails_in(
        dir.path(),
        &[
            "train",
            "--kind",
            "arx",
            "--data",
            s(&gappy),
            "-o",
            s(&model),
        ],
    );
    let e = &r.stderr;
    assert!(
        e.contains("gappy.csv, line 32 (t = 4.5 s), column t_s"),
        "{e}"
    );
    assert!(e.contains("1.6 s since the previous sample"), "{e}");
    assert!(e.contains("--resample-s S"), "{e}");
    assert!(!model.exists(), "no model is written on failure");

    let turn = repo_path("datasets/examples/turn.csv");
    ok_in(
        dir.path(),
        &[
            "train",
            "--kind",
            "arx",
            "--data",
            s(&turn),
            "-o",
            s(&model),
        ],
    );
    let r = fails_in(
        dir.path(),
        &["evaluate", "--model", s(&model), "--data", s(&gappy)],
    );
    let e = &r.stderr;
    assert!(
        e.contains("gappy.csv, line 32 (t = 4.5 s), column t_s"),
        "{e}"
    );
    assert!(e.contains("--resample"), "{e}");
}
