//! `dslv profile`: drive expressions evaluated on a time grid.

use crate::common::{fails, fails_in, ok, ok_in, s, tempdir};

fn rows(csv: &str) -> Vec<(f64, f64)> {
    csv.lines()
        .skip(1)
        .map(|l| {
            let (t, v) = l.split_once(',').expect("two columns");
            (t.parse().expect("t"), v.parse().expect("value"))
        })
        .collect()
}

#[test]
fn profile_writes_t_s_value_csv_to_stdout() {
    let r = ok(&[
        "profile",
        "STEP(Time,0,0,0.01,50) + STEP(Time,0.1,0,20,30)",
        "--from",
        "0",
        "--to",
        "30",
        "--step",
        "0.5",
    ]);
    assert_eq!(r.stdout.lines().next(), Some("t_s,value"));
    let rows = rows(&r.stdout);
    assert_eq!(rows.len(), 61);
    assert_eq!(rows[0], (0.0, 0.0));
    assert_eq!(rows[1].0, 0.5);
    assert_eq!(rows[60], (30.0, 80.0));
    // Between the ends the sum is monotone.
    assert!(rows.windows(2).all(|w| w[1].1 >= w[0].1));
}

#[test]
fn profile_matches_the_step_formula_at_midpoint() {
    // STEP at the middle of its transition is (h0 + h1)/2.
    let r = ok(&[
        "profile",
        "step(TIME, 1, 10, 3, 20)",
        "--from",
        "2",
        "--to",
        "2",
        "--step",
        "1",
    ]);
    assert_eq!(rows(&r.stdout), vec![(2.0, 15.0)]);
    let r = ok(&[
        "profile",
        "STEP5(time,0,0,1,1)",
        "--from",
        "0.25",
        "--to",
        "0.25",
        "--step",
        "1",
    ]);
    let want = 0.25f64.powi(3) * (10.0 - 15.0 * 0.25 + 6.0 * 0.0625);
    assert_eq!(rows(&r.stdout), vec![(0.25, want)]);
}

#[test]
fn profile_accepts_negative_start_times() {
    let r = ok(&[
        "profile", "-Time", "--from", "-1", "--to", "0", "--step", "0.5",
    ]);
    assert_eq!(rows(&r.stdout), vec![(-1.0, 1.0), (-0.5, 0.5), (0.0, -0.0)]);
}

#[test]
fn profile_writes_a_file_with_dash_o() {
    let dir = tempdir();
    let out = dir.path().join("drive.csv");
    let r = ok_in(
        dir.path(),
        &[
            "profile",
            "50",
            "--to",
            "1",
            "--step",
            "0.25",
            "-o",
            s(&out),
        ],
    );
    assert!(r.stdout.is_empty());
    let text = std::fs::read_to_string(&out).unwrap();
    assert_eq!(
        text,
        "t_s,value\n0.0,50.0\n0.25,50.0\n0.5,50.0\n0.75,50.0\n1.0,50.0\n"
    );
}

#[test]
fn bad_expression_shows_a_caret_under_the_column() {
    let r = fails(&["profile", "STEP(Time,0,0,,50)", "--to", "1", "--step", "1"]);
    let lines: Vec<&str> = r.stderr.lines().collect();
    let expr_line = lines
        .iter()
        .position(|l| l.trim() == "STEP(Time,0,0,,50)")
        .expect("the expression is echoed");
    let caret = lines[expr_line + 1].find('^').expect("a caret line");
    let start = lines[expr_line].find('S').unwrap();
    assert_eq!(
        caret - start,
        14,
        "caret under the second comma:\n{}",
        r.stderr
    );
    assert!(r.stderr.contains("column 15"), "{}", r.stderr);
}

#[test]
fn unknown_function_is_an_error() {
    let r = fails(&["profile", "TAN(Time)", "--to", "1", "--step", "1"]);
    assert!(r.stderr.contains("column 1"), "{}", r.stderr);
}

#[test]
fn sin_and_cos_take_radians_and_point_at_a_missing_parenthesis() {
    let r = ok(&[
        "profile",
        "30*SIN(0.5*TIME) + COS(0)",
        "--to",
        "6.283185307179586",
        "--step",
        "3.141592653589793",
    ]);
    let rows = rows(&r.stdout);
    assert_eq!(rows.len(), 3);
    assert_eq!(rows[0].1, 1.0);
    assert!((rows[1].1 - 31.0).abs() < 1e-9, "{rows:?}");
    let r = fails(&["profile", "30*SIN(0.5*TIME", "--to", "1", "--step", "1"]);
    assert!(
        r.stderr.contains("column 16") && r.stderr.contains("^ here"),
        "{}",
        r.stderr
    );
}

#[test]
fn bad_time_grid_is_an_error() {
    for args in [
        ["--to", "1", "--step", "0"],
        ["--to", "1", "--step", "-0.1"],
        ["--to", "-1", "--step", "0.1"],
        ["--to", "inf", "--step", "0.1"],
        ["--to", "1e12", "--step", "1e-3"],
    ] {
        let mut a = vec!["profile", "Time"];
        a.extend(args);
        let r = fails(&a);
        assert!(r.stderr.contains("expected"), "{args:?}: {}", r.stderr);
    }
}

#[test]
fn unwritable_output_is_an_error_and_leaves_nothing() {
    let dir = tempdir();
    let out = dir.path().join("missing-folder").join("p.csv");
    let r = fails_in(
        dir.path(),
        &["profile", "1", "--to", "1", "--step", "1", "-o", s(&out)],
    );
    assert!(r.stderr.contains("does not exist"), "{}", r.stderr);
    assert!(!out.exists());
}
