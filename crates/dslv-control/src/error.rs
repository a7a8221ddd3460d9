//! The crate's errors: a reference path that cannot be built, and a controller that
//! cannot be built or cannot compute a command.

use std::path::PathBuf;

/// Why a reference path could not be built or read.
#[derive(Debug, thiserror::Error)]
pub enum PathError {
    /// `Path::builtin` was given a name it does not know.
    #[error("unknown built-in path {name:?}: the built-in paths are {valid}")]
    UnknownBuiltin {
        /// The name asked for.
        name: String,
        /// The valid names, comma-separated.
        valid: String,
    },
    /// The waypoint file could not be read.
    #[error("cannot read the waypoint file {}: {source}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// The header lacks a required column or has an unknown one.
    #[error(
        "{}: bad header: {reason} (expected columns x_m,y_m and optionally speed_mps)",
        path.display()
    )]
    Header {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        reason: String,
    },
    /// A row that does not parse.
    #[error("{} line {line}: {reason}", path.display())]
    BadRow {
        /// The file.
        path: PathBuf,
        /// The 1-based line in the file (the header is line 1).
        line: u64,
        /// What is wrong.
        reason: String,
    },
    /// A value that is NaN or infinite (or a speed that is not > 0).
    #[error("{} line {line}: {column} = {value} is not a finite{}", path.display(), if *column == "speed_mps" { " speed > 0" } else { " number" })]
    NonFinite {
        /// The file.
        path: PathBuf,
        /// The 1-based line in the file.
        line: u64,
        /// The column.
        column: &'static str,
        /// The value read.
        value: f64,
    },
    /// A waypoint equal to the one before it (a zero-length segment has no direction).
    #[error(
        "{} line {line}: waypoint ({x}, {y}) repeats the previous one; remove the duplicate",
        path.display()
    )]
    DuplicatePoint {
        /// The file.
        path: PathBuf,
        /// The 1-based line of the repeated point.
        line: u64,
        /// Its x \[m\].
        x: f64,
        /// Its y \[m\].
        y: f64,
    },
    /// Fewer than two waypoints.
    #[error("{origin}: {found} waypoint(s), a path needs at least 2")]
    TooFewPoints {
        /// The file or the caller's name for the points.
        origin: String,
        /// How many there were.
        found: usize,
    },
    /// A speed or a length that is not finite and > 0.
    #[error("{what} must be finite and > 0, got {value}")]
    InvalidValue {
        /// Which value.
        what: &'static str,
        /// The value.
        value: f64,
    },
}

/// Why a controller could not be built or could not compute a command.
#[derive(Debug, thiserror::Error)]
pub enum ControlError {
    /// The reference path.
    #[error(transparent)]
    Path(#[from] PathError),
    /// The model's drive inputs are not commands, so a controller cannot set them.
    #[error(
        "the model takes {features} as drive inputs, which cannot be commanded: train it with \
         `features = \"commands\"` on a recording with commands"
    )]
    NotACommandsModel {
        /// The model's feature set name.
        features: &'static str,
    },
    /// An option out of range; names the field.
    #[error("invalid controller option {field}: {reason}")]
    InvalidOption {
        /// The option's name.
        field: &'static str,
        /// What is wrong with it.
        reason: String,
    },
    /// A measured state with a NaN or infinite component.
    #[error("the measured state at t = {t} s is not finite: {state:?}")]
    NonFiniteState {
        /// The time of the measurement \[s\].
        t: f64,
        /// The state.
        state: [f64; 6],
    },
    /// The model predicted a non-finite state during the solve: the command is unsafe.
    #[error(
        "the model predicted a non-finite state from a finite one; the command would be unsafe"
    )]
    ModelDiverged,
}
