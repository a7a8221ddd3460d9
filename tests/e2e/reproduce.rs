//! `dslv reproduce`: the whole pipeline (simulate, train twice, evaluate, report) in its
//! hidden `--tiny` configuration, plus the output directory's safety rules.

use std::fs;
use std::path::Path;
use std::process::{Command, Output};

const EXPERIMENTS: [&str; 3] = ["constant", "variable", "prototype"];
const METHODS: [&str; 2] = ["paper", "default"];

fn dslv(args: &[&str], out: &Path) -> Output {
    Command::new(env!("CARGO_BIN_EXE_dslv"))
        .args(args)
        .arg("--out")
        .arg(out)
        .output()
        .expect("dslv runs")
}

fn text(o: &Output) -> String {
    format!(
        "status {:?}\nstdout:\n{}\nstderr:\n{}",
        o.status,
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    )
}

/// A tiny run writes every table, plot, dataset and model, replaces a stale partial
/// directory, and leaves files that `dslv evaluate` accepts.
#[test]
fn reproduce_tiny_writes_a_complete_report_with_datasets_and_models() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let out = tmp.path().join("rep");
    let stale = tmp.path().join("rep.partial");
    fs::create_dir(&stale).expect("stale dir");
    fs::write(stale.join("INCOMPLETE"), "interrupted").expect("marker");
    fs::write(stale.join("half-written.svg"), "<svg").expect("junk");

    let o = dslv(&["reproduce", "--tiny"], &out);
    assert!(o.status.success(), "{}", text(&o));
    assert!(!stale.exists(), "the stale partial run is gone");
    assert!(out.join(".dslv-report").is_file());
    assert!(!out.join("INCOMPLETE").exists());

    let md = fs::read_to_string(out.join("report.md")).expect("report.md");
    let html = fs::read_to_string(out.join("report.html")).expect("report.html");
    for table in ["Table 2", "Table 3", "Table 4"] {
        assert!(md.contains(table), "{table} in the report");
    }
    assert!(md.contains("paper (published)"));
    assert!(md.contains("0.5351"), "a published value of Table 2");
    assert!(md.contains("skill vs persistence"));
    assert!(md.contains("free-run fit %"));
    assert!(html.starts_with("<!DOCTYPE html>"));
    // Provenance: the commit the binary was built from (build.rs) and the tree state, in
    // both documents and in the saved training configurations.
    let commit = env!("DSLV_GIT_COMMIT");
    let tree = env!("DSLV_GIT_TREE");
    assert!(
        commit == "unknown"
            || (commit.len() == 40 && commit.bytes().all(|b| b.is_ascii_hexdigit())),
        "commit {commit:?}"
    );
    assert!(
        ["clean", "dirty", "unknown"].contains(&tree),
        "tree {tree:?}"
    );
    let line = format!("git commit: `{commit}` (work tree at build time: {tree})");
    assert!(md.contains(&line), "{line} in report.md");
    assert!(html.contains(commit), "the commit in report.html");
    for m in METHODS {
        let cfg = fs::read_to_string(out.join(format!("configs/train-{m}.toml")))
            .expect("saved training configuration");
        assert!(
            cfg.lines().next().is_some_and(
                |l| l.starts_with('#') && l.contains(&format!("commit {commit}, tree {tree}"))
            ),
            "provenance comment in train-{m}.toml:\n{cfg}"
        );
    }
    for exp in EXPERIMENTS {
        assert!(
            out.join(format!("data/{exp}.msgpack")).is_file(),
            "{exp} dataset"
        );
        let mut stems = vec![
            format!("{exp}-trajectory"),
            format!("{exp}-freerun"),
            format!("{exp}-pso"),
        ];
        for m in METHODS {
            assert!(
                out.join(format!("models/{exp}-{m}.msgpack")).is_file(),
                "{exp}-{m} model"
            );
            stems.push(format!("{exp}-onestep-{m}"));
        }
        for stem in stems {
            for ext in ["svg", "png"] {
                let p = out.join(format!("plots/{stem}.{ext}"));
                let bytes = fs::read(&p).unwrap_or_else(|e| panic!("{}: {e}", p.display()));
                assert!(bytes.len() > 1000, "{} has content", p.display());
            }
            assert!(md.contains(&format!("plots/{stem}.svg")), "{stem} linked");
        }
    }
    // The generalisation section: three kinds trained on excitation seed 1, four
    // held-out runs with a ground-plane plot each, position and heading tables.
    assert!(
        md.contains("Generalisation: runs the models never saw"),
        "{md}"
    );
    for kind in ["svr", "icr", "arx"] {
        assert!(
            out.join(format!("models/generalisation-{kind}.msgpack"))
                .is_file(),
            "{kind} generalisation model"
        );
    }
    let held_out = [
        "constant-program",
        "variable-program",
        "prototype-program",
        "excitation-2",
    ];
    for run in held_out.iter().chain(&["excitation-1"]) {
        assert!(
            out.join(format!("data/{run}.msgpack")).is_file(),
            "{run} dataset"
        );
    }
    for run in held_out {
        assert!(
            md.contains(&format!("plots/generalisation-{run}.svg")),
            "{run} plot"
        );
    }
    for h in ["10", "30", "60"] {
        assert!(
            md.contains(&format!("Position error after {h} s")),
            "{h} s table"
        );
        assert!(
            md.contains(&format!("Heading error after {h} s")),
            "{h} s table"
        );
    }
    // The tracking section (`--tiny`: the 20 m line): MPC on each generalisation model
    // and pure pursuit, each with its recording and tracking table, one row each, and one
    // ground-plane plot.
    assert!(
        md.contains("Tracking: the models steer the vehicle along a survey"),
        "{md}"
    );
    assert!(md.contains("plots/tracking.svg"), "the tracking plot");
    for key in ["mpc-svr", "mpc-icr", "mpc-arx", "pure-pursuit"] {
        let record = out.join(format!("data/track-{key}.msgpack"));
        let t = dslv_types::Trajectory::read(&record).expect("the tracking recording reads");
        assert!(t.len() > 100, "{key}: {} samples", t.len());
        assert!(
            out.join(format!("data/track-{key}.tracking.csv")).is_file(),
            "{key} tracking table"
        );
    }
    let row = |label: &str| {
        md.lines()
            .find(|l| l.starts_with(&format!("| `{label}` |")))
            .unwrap_or_else(|| panic!("no tracking row for {label}:\n{md}"))
            .to_string()
    };
    // The ICR model's MPC follows a straight line closely whatever the soil model.
    let icr: Vec<String> = row("mpc on icr")
        .split('|')
        .map(|c| c.trim().to_string())
        .collect();
    assert_eq!(icr[2], "yes", "mpc on icr completes the line: {icr:?}");
    let rms: f64 = icr[4].parse().expect("cross-track RMS");
    assert!(rms < 0.2, "mpc on icr: cross-track RMS {rms} m");
    row("pure pursuit");
    assert_eq!(
        html.matches("<svg").count(),
        16 + held_out.len(),
        "every plot inline in the HTML"
    );

    let csv = fs::read_to_string(out.join("metrics.csv")).expect("metrics.csv");
    let header: Vec<&str> = csv.lines().next().expect("header").split(',').collect();
    assert_eq!(header.last(), Some(&"model_train_s"), "{header:?}");
    let rows: Vec<&str> = csv.lines().skip(1).collect();
    for row in &rows {
        let fields: Vec<&str> = row.split(',').collect();
        assert_eq!(fields.len(), header.len(), "{row}");
        let t: f64 = fields[header.len() - 1].parse().expect("model_train_s");
        assert!(t > 0.0, "each model's training time is measured: {row}");
    }
    assert_eq!(rows.len(), EXPERIMENTS.len() * METHODS.len() * 6);
    for row in rows {
        let mse: f64 = row
            .split(',')
            .nth(3)
            .and_then(|v| v.parse().ok())
            .expect("mse");
        assert!(mse.is_finite() && mse >= 0.0, "{row}");
    }

    let model = out.join("models/constant-default.msgpack");
    let data = out.join("data/constant.msgpack");
    let e = Command::new(env!("CARGO_BIN_EXE_dslv"))
        .arg("evaluate")
        .arg("--model")
        .arg(&model)
        .arg("--data")
        .arg(&data)
        .output()
        .expect("dslv evaluate runs");
    assert!(e.status.success(), "{}", text(&e));
}

/// An existing directory that is not a report is never overwritten.
#[test]
fn reproduce_refuses_to_replace_a_foreign_directory() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let out = tmp.path().join("thesis");
    fs::create_dir(&out).expect("dir");
    fs::write(out.join("chapter1.tex"), "precious").expect("file");
    let o = dslv(&["reproduce", "--tiny"], &out);
    assert!(!o.status.success(), "{}", text(&o));
    assert!(String::from_utf8_lossy(&o.stderr).contains("not a `dslv reproduce` report"));
    assert_eq!(
        fs::read_to_string(out.join("chapter1.tex")).expect("kept"),
        "precious"
    );
}

/// `--quick` and `--paper` exclude each other.
#[test]
fn reproduce_rejects_quick_with_paper() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let o = dslv(&["reproduce", "--quick", "--paper"], &tmp.path().join("r"));
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("cannot be used with"));
}
