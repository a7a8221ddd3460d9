//! Fixtures shared by the dslv-svr benches.

/// Rows and last-column targets of a fixture CSV with a header.
pub fn read_csv(path: &str) -> (Vec<Vec<f64>>, Vec<f64>) {
    let text = std::fs::read_to_string(path).expect("fixture");
    let mut x = Vec::new();
    let mut y = Vec::new();
    for line in text.lines().skip(1) {
        let v: Vec<f64> = line
            .split(',')
            .map(|s| s.parse().expect("number"))
            .collect();
        let (t, f) = v.split_last().expect("columns");
        y.push(*t);
        x.push(f.to_vec());
    }
    (x, y)
}

/// The 1,260-pair vehicle fixture of the LIBSVM parity tests.
pub fn vehicle() -> (Vec<Vec<f64>>, Vec<f64>) {
    read_csv(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/tests/fixtures/libsvm/vehicle.csv"
    ))
}
