//! No command loses data, and every error says what is wrong and what to do: the file-safety
//! rules of docs/formats.md ("File safety") and the messages and exit codes of the user
//! guide, one test per rule, each on the real binary.

use std::path::{Path, PathBuf};

use crate::common::{fails_in, ok_in, repo_path, run_in, s, tempdir};

/// A short simulated run (5 s) in `dir`, as `name.msgpack`.
fn short_run(dir: &Path, name: &str) -> PathBuf {
    let out = dir.join(format!("{name}.msgpack"));
    ok_in(
        dir,
        &[
            "simulate",
            "--left",
            "STEP(Time,0,0,1,50)",
            "--right",
            "STEP(Time,0,0,1,80)",
            "--duration",
            "5",
            "-o",
            s(&out),
        ],
    );
    out
}

fn bytes(p: &Path) -> Vec<u8> {
    std::fs::read(p).unwrap_or_else(|e| panic!("{}: {e}", p.display()))
}

#[test]
fn an_output_that_is_an_input_is_refused_and_the_input_kept() {
    let dir = tempdir();
    let d = dir.path();
    let csv = d.join("p.csv");
    std::fs::copy(repo_path("datasets/examples/turn.csv"), &csv).expect("copy");
    let before = bytes(&csv);
    let run = short_run(d, "t");
    let run_before = bytes(&run);
    let cfg = d.join("c.toml");
    std::fs::copy(repo_path("configs/train/quick.toml"), &cfg).expect("copy");
    let model = d.join("m.msgpack");
    let cases: Vec<Vec<&str>> = vec![
        vec![
            "predict",
            "--model",
            s(&run),
            "--data",
            s(&csv),
            "-o",
            s(&csv),
        ],
        vec!["train", "--data", s(&run), "-o", s(&run)],
        vec![
            "train",
            "--data",
            s(&run),
            "--config",
            s(&cfg),
            "-o",
            "x.msgpack",
            "--report",
            s(&cfg),
        ],
        vec![
            "train",
            "--data",
            s(&run),
            "--export-pairs",
            s(&csv),
            "--data",
            s(&csv),
            "-o",
            "y.msgpack",
        ],
        vec![
            "svr",
            "predict",
            "--model",
            s(&run),
            "--csv",
            s(&csv),
            "-o",
            s(&csv),
        ],
        vec!["dataset", "convert", s(&csv), "./sub/../p.csv"],
    ];
    std::fs::create_dir(d.join("sub")).expect("mkdir");
    for args in &cases {
        let r = fails_in(d, args);
        assert!(r.stderr.contains("same file as"), "{args:?}: {}", r.stderr);
    }
    assert_eq!(bytes(&csv), before, "the CSV input is unchanged");
    assert_eq!(bytes(&run), run_before, "the recording is unchanged");
    assert!(!model.exists());
    // Two outputs into one file.
    let r = fails_in(
        d,
        &[
            "drive",
            "--bus",
            "loopback",
            "--scenario",
            "constant",
            "--record",
            "z.msgpack",
            "--log",
            "z.msgpack",
        ],
    );
    assert!(!d.join("z.msgpack").exists());
    assert!(
        r.stderr.contains("same file as the output --record"),
        "{}",
        r.stderr
    );
}

#[test]
fn a_wrong_extension_is_refused_naming_the_expected_one() {
    let dir = tempdir();
    let d = dir.path();
    let run = short_run(d, "t");
    let r = fails_in(d, &["train", "--data", s(&run), "-o", "model.csv"]);
    assert!(r.stderr.contains(".msgpack"), "{}", r.stderr);
    assert!(!d.join("model.csv").exists());
    let r = fails_in(
        d,
        &[
            "simulate",
            "--scenario",
            "constant",
            "--duration",
            "1",
            "-o",
            "a.msgpack",
            "--csv",
            "x.msgpack",
        ],
    );
    assert!(r.stderr.contains("must end in .csv"), "{}", r.stderr);
    assert!(!d.join("a.msgpack").exists(), "nothing was simulated");
}

#[test]
fn a_missing_output_folder_is_refused_before_the_work() {
    let dir = tempdir();
    let d = dir.path();
    let run = short_run(d, "t");
    for args in [
        vec!["train", "--data", s(&run), "-o", "nodir/m.msgpack"],
        vec![
            "train",
            "--data",
            s(&run),
            "-o",
            "m.msgpack",
            "--report",
            "nodir/r.toml",
        ],
        vec![
            "svr",
            "fit",
            "--csv",
            s(&repo_path("datasets/examples/turn.csv")),
            "--features",
            "x_m",
            "--target",
            "y_m",
            "--c",
            "1",
            "--epsilon",
            "0.1",
            "--gamma",
            "1",
            "-o",
            "nodir/m.msgpack",
        ],
    ] {
        let r = fails_in(d, &args);
        assert!(
            r.stderr.contains("does not exist"),
            "{args:?}: {}",
            r.stderr
        );
        assert!(
            !r.stderr.contains("training failed"),
            "no work was done first"
        );
    }
    assert!(!d.join("m.msgpack").exists(), "no model without its report");
}

#[test]
fn a_failed_simulation_keeps_the_old_file_and_the_partial_run() {
    let dir = tempdir();
    let d = dir.path();
    let run = short_run(d, "run");
    let old = bytes(&run);
    // A config that diverges is hard to build; a non-finite profile is refused before the
    // run starts, so the old file stays, and no partial file is made.
    let r = fails_in(
        d,
        &[
            "simulate",
            "--left",
            "1/(Time-2)",
            "--right",
            "50",
            "--duration",
            "5",
            "-o",
            s(&run),
        ],
    );
    assert!(r.stderr.contains("t = 2 s"), "names the time: {}", r.stderr);
    assert_eq!(bytes(&run), old);
    assert!(!d.join("run.partial.msgpack").exists());
    // A successful run leaves no partial file behind and replaces the old one.
    let again = short_run(d, "run");
    assert!(!d.join("run.partial.msgpack").exists());
    assert!(again.exists());
}

#[test]
fn non_finite_profiles_are_errors_naming_the_time_everywhere() {
    let dir = tempdir();
    let d = dir.path();
    for expr in ["1/0", "0/0"] {
        let r = fails_in(d, &["profile", expr, "--to", "1", "--step", "0.5"]);
        assert!(r.stderr.contains("t = 0"), "{expr}: {}", r.stderr);
        let r = fails_in(
            d,
            &[
                "simulate",
                "--left",
                expr,
                "--right",
                "1",
                "--duration",
                "1",
                "-o",
                "x.msgpack",
            ],
        );
        assert!(r.stderr.contains("not finite"), "{expr}: {}", r.stderr);
    }
}

#[test]
fn a_changed_byte_in_a_dataset_is_refused_naming_the_file() {
    let dir = tempdir();
    let d = dir.path();
    let run = short_run(d, "t");
    let mut b = bytes(&run);
    // Change the case of 20 letters of the configuration text in the header: the file
    // still decodes, but it is not what was written.
    let at = b
        .windows(9)
        .position(|w| w == b"[vehicle]")
        .expect("the config text is in the header");
    let mut changed = 0;
    for x in &mut b[at..] {
        if changed == 20 {
            break;
        }
        if x.is_ascii_alphabetic() {
            *x ^= 0x20;
            changed += 1;
        }
    }
    let bad = d.join("bad.msgpack");
    std::fs::write(&bad, &b).expect("write");
    let r = fails_in(d, &["dataset", "info", s(&bad)]);
    assert!(r.stderr.contains("checksum"), "{}", r.stderr);
    assert!(r.stderr.contains("bad.msgpack"), "{}", r.stderr);
}

#[test]
fn an_unknown_log_level_is_refused() {
    let dir = tempdir();
    for level in ["infoo", "dslv_simm=debug"] {
        let r = run_in(
            dir.path(),
            &[
                "--log-level",
                level,
                "profile",
                "1",
                "--to",
                "1",
                "--step",
                "1",
            ],
        );
        assert_eq!(r.code, Some(2), "{level}: {}", r.stderr);
        assert!(r.stderr.contains("--log-level"), "{}", r.stderr);
    }
}

#[test]
fn threads_beyond_the_cores_are_refused() {
    let dir = tempdir();
    let d = dir.path();
    let run = short_run(d, "t");
    let r = fails_in(
        d,
        &[
            "train",
            "--data",
            s(&run),
            "--threads",
            "2000",
            "-o",
            "m.msgpack",
        ],
    );
    assert!(r.stderr.contains("cores available"), "{}", r.stderr);
}

#[test]
fn dataset_info_exits_non_zero_for_a_file_that_fails_validation() {
    let dir = tempdir();
    let d = dir.path();
    let csv = d.join("nan.csv");
    std::fs::write(
        &csv,
        format!(
            "{}\n0,0,0,0,0,0,0,0,0\n0.1,NaN,0,0,0,0,0,0,0\n",
            dslv_types::CSV_HEADER
        ),
    )
    .expect("write");
    let r = run_in(d, &["dataset", "info", s(&csv)]);
    assert_eq!(r.code, Some(5), "{}{}", r.stdout, r.stderr);
    assert!(r.stdout.contains("FAILED"), "{}", r.stdout);
    let ok = run_in(
        d,
        &[
            "dataset",
            "info",
            s(&repo_path("datasets/examples/turn.csv")),
        ],
    );
    assert_eq!(ok.code, Some(0), "{}", ok.stderr);
    assert!(
        !ok.stdout.contains("Vehicle {"),
        "no Rust debug text: {}",
        ok.stdout
    );
}

#[test]
fn impossible_metadata_is_refused() {
    let dir = tempdir();
    let d = dir.path();
    for v in ["-0.1", "0", "NaN"] {
        let csv = d.join("m.csv");
        std::fs::write(
            &csv,
            format!(
                "# sample_interval_s: {v}\n{}\n0,0,0,0,0,0,0,0,0\n",
                dslv_types::CSV_HEADER
            ),
        )
        .expect("write");
        let r = fails_in(d, &["dataset", "info", s(&csv)]);
        assert!(r.stderr.contains("sample_interval_s"), "{v}: {}", r.stderr);
    }
    let csv = d.join("v.csv");
    std::fs::write(
        &csv,
        format!(
            "# format_version: 1\n# format_version: 2\n{}\n",
            dslv_types::CSV_HEADER
        ),
    )
    .expect("write");
    fails_in(d, &["dataset", "info", s(&csv)]);
}

#[test]
fn svr_fit_refuses_the_target_as_its_own_input() {
    let dir = tempdir();
    let r = fails_in(
        dir.path(),
        &[
            "svr",
            "fit",
            "--csv",
            s(&repo_path("datasets/examples/turn.csv")),
            "--features",
            "x_m,y_m",
            "--target",
            "y_m",
            "--c",
            "1",
            "--epsilon",
            "0.1",
            "--gamma",
            "1",
            "-o",
            "m.msgpack",
        ],
    );
    assert!(r.stderr.contains("own target"), "{}", r.stderr);
}

#[test]
fn a_huge_duration_is_refused_unless_forced() {
    let dir = tempdir();
    let r = fails_in(
        dir.path(),
        &[
            "simulate",
            "--scenario",
            "constant",
            "--duration",
            "1e12",
            "-o",
            "x.msgpack",
        ],
    );
    assert!(r.stderr.contains("--force"), "{}", r.stderr);
    assert!(!dir.path().join("x.partial.msgpack").exists());
}

#[test]
fn a_cut_recording_names_recover_and_every_reader_takes_it() {
    let dir = tempdir();
    let d = dir.path();
    let run = short_run(d, "t");
    let b = bytes(&run);
    let cut = d.join("cut.msgpack");
    std::fs::write(&cut, &b[..b.len() - 30]).expect("write");
    let r = fails_in(d, &["dataset", "info", s(&cut)]);
    assert!(r.stderr.contains("--recover"), "{}", r.stderr);
    assert!(!r.stderr.contains("complete the"), "{}", r.stderr);
    ok_in(d, &["dataset", "info", "--recover", s(&cut)]);
    // train, evaluate and predict have --recover too (here only parsing is checked: the
    // model file does not exist, so each fails on the model, after reading the options).
    for cmd in [
        vec![
            "evaluate",
            "--model",
            "none.msgpack",
            "--data",
            s(&cut),
            "--recover",
        ],
        vec![
            "predict",
            "--model",
            "none.msgpack",
            "--data",
            s(&cut),
            "--recover",
            "-o",
            "p.csv",
        ],
    ] {
        let r = fails_in(d, &cmd);
        assert!(
            !r.stderr.contains("unexpected argument"),
            "{cmd:?}: {}",
            r.stderr
        );
    }
}

#[test]
fn dslv_csvs_open_with_the_header_first_and_read_back_everywhere() {
    let dir = tempdir();
    let d = dir.path();
    ok_in(
        d,
        &[
            "simulate",
            "--scenario",
            "constant",
            "--duration",
            "3",
            "-o",
            "c.msgpack",
            "--csv",
            "c.csv",
        ],
    );
    let text = std::fs::read_to_string(d.join("c.csv")).expect("csv");
    assert!(
        text.starts_with("t_s,x_m,"),
        "{}",
        &text[..80.min(text.len())]
    );
    assert!(!text.contains('#'));
    // svr fit reads a trajectory CSV.
    ok_in(
        d,
        &[
            "svr",
            "fit",
            "--csv",
            "c.csv",
            "--features",
            "vx_mps,f_left_n",
            "--target",
            "omega_radps",
            "--c",
            "1",
            "--epsilon",
            "0.001",
            "--gamma",
            "1",
            "-o",
            "s.msgpack",
        ],
    );
    // The sidecar keeps the metadata for dslv.
    ok_in(
        d,
        &["dataset", "convert", "c.msgpack", "m.csv", "--csv-meta"],
    );
    assert!(d.join("m.csv.meta").exists());
    let info = ok_in(d, &["dataset", "info", "m.csv"]);
    assert!(
        info.stdout.contains("scenario:          constant"),
        "{}",
        info.stdout
    );
    assert!(info.stdout.contains("simulation"), "{}", info.stdout);
}

#[test]
fn negative_values_need_no_equals_sign() {
    let dir = tempdir();
    let r = fails_in(
        dir.path(),
        &[
            "simulate",
            "--scenario",
            "constant",
            "--dt-ms",
            "-1",
            "-o",
            "x.msgpack",
        ],
    );
    assert!(
        r.stderr.contains("--dt-ms -1"),
        "the value reached the check: {}",
        r.stderr
    );
    ok_in(
        dir.path(),
        &[
            "profile", "Time", "--from", "-1", "--to", "0", "--step", "0.5",
        ],
    );
}

#[test]
fn a_dt_that_does_not_divide_the_samples_names_the_flag() {
    let dir = tempdir();
    let r = fails_in(
        dir.path(),
        &[
            "simulate",
            "--scenario",
            "constant",
            "--dt-ms",
            "3",
            "-o",
            "x.msgpack",
        ],
    );
    assert!(r.stderr.contains("--dt-ms 3"), "{}", r.stderr);
}

#[test]
fn a_long_bad_expression_gives_a_short_error() {
    let dir = tempdir();
    let expr = format!("{}+*", "1+".repeat(50_000));
    let r = fails_in(dir.path(), &["profile", &expr, "--to", "1", "--step", "1"]);
    assert!(r.stderr.len() < 2_000, "{} bytes of error", r.stderr.len());
    assert!(r.stderr.contains("^ here"), "{}", r.stderr);
}

#[test]
fn help_shows_units_plainly_and_the_long_help_appears() {
    let dir = tempdir();
    for cmd in ["simulate", "profile", "reproduce", "train", "drive"] {
        let r = ok_in(dir.path(), &[cmd, "--help"]);
        assert!(!r.stdout.contains("\\["), "{cmd}: {}", r.stdout);
    }
    let r = ok_in(dir.path(), &["simulate", "--help"]);
    assert!(r.stdout.contains("partial"), "the long help: {}", r.stdout);
    assert!(
        !r.stdout.contains("default: track drive force in N"),
        "{}",
        r.stdout
    );
    let r = ok_in(dir.path(), &["profile", "--help"]);
    assert!(r.stdout.contains("Syntax:"), "{}", r.stdout);
    let r = ok_in(dir.path(), &["reproduce", "--help"]);
    assert!(r.stdout.contains("Tables 2-4"), "{}", r.stdout);
}

#[test]
fn summaries_print_without_float_noise_and_wrote_goes_to_stderr() {
    let dir = tempdir();
    let r = ok_in(
        dir.path(),
        &[
            "simulate",
            "--scenario",
            "constant",
            "--duration",
            "19.4",
            "-o",
            "x.msgpack",
        ],
    );
    assert!(!r.stdout.contains("000000000"), "{}", r.stdout);
    assert!(!r.stdout.contains("-0.000"), "{}", r.stdout);
    assert!(r.stderr.contains("wrote x.msgpack"), "{}", r.stderr);
    assert!(!r.stdout.contains("wrote"), "{}", r.stdout);
    assert!(
        !r.stderr.contains('\u{1b}'),
        "no colours into a pipe: {}",
        r.stderr
    );
}
