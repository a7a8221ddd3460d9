//! What every tracking controller offers, and what one control period gives back.

use dslv_svr::{FeatureSet, OneStepModel};
use dslv_types::{CommandMode, VehicleState};

use crate::error::ControlError;
use crate::path::{Path, PathPoint, Projection};

/// The result of one control period.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ControlStep {
    /// The two drive inputs `[left, right]` to send now, in the controller's
    /// [`Controller::mode`]: belt speeds \[m/s\] or track forces \[N\]. Zero once `done`.
    pub drive: [f64; 2],
    /// The path point the controller steers to (pure pursuit: the look-ahead point;
    /// MPC: the reference one period ahead).
    pub reference: PathPoint,
    /// Signed cross-track error of the measured pose \[m\], positive left of the path.
    pub cross_track_m: f64,
    /// Measured heading minus the path's heading, wrapped \[rad\].
    pub heading_error_rad: f64,
    /// Arc length of the measured pose's projection \[m\].
    pub progress_m: f64,
    /// True once the vehicle has reached the path's end within the goal tolerance.
    pub done: bool,
    /// Wall time spent computing this command \[s\].
    pub solve_time_s: f64,
    /// Solver iterations (0 for pure pursuit).
    pub iterations: usize,
    /// The ground-frame disturbance velocity estimate (dX, dY) \[m/s\] in use (zero for
    /// pure pursuit or with the estimate off).
    pub disturbance_mps: [f64; 2],
}

/// A path-tracking controller: called once per control period with the measured state.
pub trait Controller {
    /// The command for the measured state at time `t` \[s\] (monotonic, the caller's
    /// clock).
    ///
    /// Errors: [`ControlError::NonFiniteState`], [`ControlError::ModelDiverged`].
    fn command(&mut self, t: f64, measured: &VehicleState) -> Result<ControlStep, ControlError>;

    /// The drive quantity of [`ControlStep::drive`].
    fn mode(&self) -> CommandMode;

    /// A short name for reports (`pure-pursuit`, `mpc`).
    fn name(&self) -> &'static str;

    /// The path being tracked.
    fn path(&self) -> &Path;
}

/// The command mode of a model a controller may drive: one whose drive inputs are
/// commands.
///
/// Errors: [`ControlError::NotACommandsModel`] for a model of developed forces (or the
/// paper's features), which a controller cannot set.
pub fn commandable_mode(model: &dyn OneStepModel) -> Result<CommandMode, ControlError> {
    match (model.features(), model.command_mode()) {
        (FeatureSet::Commands, Some(mode)) => Ok(mode),
        (f, _) => Err(ControlError::NotACommandsModel { features: f.name() }),
    }
}

/// Progress bookkeeping shared by the controllers: the projection with a forward hint,
/// and the end test.
#[derive(Clone, Debug)]
pub(crate) struct Progress {
    pub hint: f64,
    pub window_m: f64,
    pub goal_tolerance_m: f64,
    pub done: bool,
}

impl Progress {
    pub(crate) fn new(window_m: f64, goal_tolerance_m: f64) -> Self {
        Self {
            hint: 0.0,
            window_m,
            goal_tolerance_m,
            done: false,
        }
    }

    /// Projects the pose and updates the hint and the end test: done once within the
    /// goal tolerance of the end point with the projection in the path's last stretch
    /// (a closed path starts at its end).
    pub(crate) fn update(&mut self, path: &Path, measured: &VehicleState) -> Projection {
        let p = path.project(measured, self.hint, self.window_m);
        self.hint = p.point.s;
        let end = path.end();
        let to_end = (measured.x.0 - end.x).hypot(measured.y.0 - end.y);
        if to_end <= self.goal_tolerance_m
            && p.point.s >= path.length() - 2.0 * self.goal_tolerance_m
        {
            self.done = true;
        }
        p
    }
}

/// Checks a measured state.
pub(crate) fn check_state(t: f64, s: &VehicleState) -> Result<(), ControlError> {
    if s.is_finite() && t.is_finite() {
        Ok(())
    } else {
        Err(ControlError::NonFiniteState {
            t,
            state: s.to_array(),
        })
    }
}

/// The speed the path asks for at `s`, slowed linearly over the last `slow_m` metres to
/// `min_speed` at the end.
pub(crate) fn speed_at(path: &Path, s: f64, slow_m: f64, min_speed: f64) -> f64 {
    let v = path.at(s).speed;
    let remaining = (path.length() - s).max(0.0);
    if slow_m > 0.0 && remaining < slow_m {
        (v * remaining / slow_m).max(min_speed.min(v))
    } else {
        v
    }
}

/// Checks that an option is finite and > 0.
pub(crate) fn positive(field: &'static str, v: f64) -> Result<(), ControlError> {
    if v.is_finite() && v > 0.0 {
        Ok(())
    } else {
        Err(ControlError::InvalidOption {
            field,
            reason: format!("must be finite and > 0, got {v}"),
        })
    }
}

/// Checks that an option is finite and ≥ 0.
pub(crate) fn non_negative(field: &'static str, v: f64) -> Result<(), ControlError> {
    if v.is_finite() && v >= 0.0 {
        Ok(())
    } else {
        Err(ControlError::InvalidOption {
            field,
            reason: format!("must be finite and >= 0, got {v}"),
        })
    }
}
