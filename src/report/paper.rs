//! The seed paper's published accuracy tables, the only numbers the report does not
//! compute. Source: the seed paper's section 4 (PSO-SVR black-box motion model of a
//! deep-sea landing vehicle), Tables 2, 3 and 4; states in the order x (m), y (m), θ (°),
//! vx (m/s), vy (m/s), ω (rad/s). The paper does not say on which scale (physical or
//! normalised to \[0, 1\]) its MSE values are; the report prints them as published.

/// One of the paper's published accuracy tables.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PublishedTable {
    /// The table's number in the paper.
    pub number: u8,
    /// The table's title in the paper.
    pub title: &'static str,
    /// Mean squared error per state, as published.
    pub mse: [f64; 6],
    /// Coefficient of determination R² per state, as published.
    pub r2: [f64; 6],
}

/// Table 2: constant driving force (the `constant` scenario).
pub const TABLE_2: PublishedTable = PublishedTable {
    number: 2,
    title: "Prediction accuracy results for constant driving force modes",
    mse: [0.0394, 0.0301, 0.0174, 0.0269, 0.0337, 0.0254],
    r2: [0.9305, 0.9751, 0.9520, 0.9703, 0.9381, 0.5351],
};

/// Table 3: variable driving force (the `variable` scenario).
pub const TABLE_3: PublishedTable = PublishedTable {
    number: 3,
    title: "Prediction accuracy results for variable driving force modes",
    mse: [0.0942, 0.0104, 0.0109, 0.0174, 0.0204, 0.0286],
    r2: [0.9982, 0.9935, 0.9722, 0.9904, 0.9946, 0.7348],
};

/// Table 4: the 2:1 scaled test prototype (the `prototype` scenario).
pub const TABLE_4: PublishedTable = PublishedTable {
    number: 4,
    title: "Results of prediction accuracy of scaled test prototype",
    mse: [0.0091, 0.0032, 0.0988, 0.0285, 0.0492, 0.0115],
    r2: [0.8850, 0.9960, 0.9805, 0.9909, 0.8892, 0.8351],
};

/// The published table for a scenario name, if the paper has one.
pub fn published_for(scenario: &str) -> Option<&'static PublishedTable> {
    match scenario {
        "constant" => Some(&TABLE_2),
        "variable" => Some(&TABLE_3),
        "prototype" => Some(&TABLE_4),
        _ => None,
    }
}

/// The paper's column headings for the six states, in `VehicleState::NAMES` order.
pub const STATE_LABELS: [&str; 6] = [
    "x (m)",
    "y (m)",
    "θ (°)",
    "vx (m/s)",
    "vy (m/s)",
    "ω (rad/s)",
];

/// Short names of the six states, in the order of `VehicleState::to_array`.
pub const STATE_NAMES: [&str; 6] = ["x", "y", "θ", "vx", "vy", "ω"];

/// Axis labels of the six states in plots (θ in radians, as computed).
pub const PLOT_LABELS: [&str; 6] = [
    "x (m)",
    "y (m)",
    "θ (rad)",
    "vx (m/s)",
    "vy (m/s)",
    "ω (rad/s)",
];

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_experiment_has_its_table() {
        assert_eq!(published_for("constant").map(|t| t.number), Some(2));
        assert_eq!(published_for("variable").map(|t| t.number), Some(3));
        assert_eq!(published_for("prototype").map(|t| t.number), Some(4));
        assert!(published_for("other").is_none());
    }

    #[test]
    fn published_r2_values_are_probabilities() {
        for t in [TABLE_2, TABLE_3, TABLE_4] {
            assert!(t.r2.iter().all(|r| (0.0..=1.0).contains(r)));
            assert!(t.mse.iter().all(|m| *m > 0.0));
        }
    }
}
