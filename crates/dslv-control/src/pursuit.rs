//! Pure pursuit (Coulter, "Implementation of the pure pursuit path tracking algorithm",
//! CMU-RI-TR-92-01, 1992) with a skid-steer split of the commanded curvature into belt
//! speeds.

use std::time::Instant;

use dslv_svr::AnyModel;
use dslv_types::{CommandMode, VehicleState};
use serde::{Deserialize, Serialize};

use crate::controller::{
    ControlStep, Controller, Progress, check_state, commandable_mode, non_negative, positive,
    speed_at,
};
use crate::error::ControlError;
use crate::path::Path;

/// Options of [`PurePursuit`].
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PursuitOptions {
    /// Look-ahead distance at standstill L₀ \[m\] (> 0, default 1.0).
    pub lookahead_m: f64,
    /// Look-ahead growth with speed \[s\] (≥ 0, default 0): L_d = L₀ + k·v.
    pub lookahead_per_speed_s: f64,
    /// The track gauge B used to split the yaw rate into belt speeds \[m\] (> 0, default
    /// 1.3, dslv-sim's vehicle); with an identified ICR model, its effective gauge
    /// y_l − y_r.
    pub track_gauge_m: f64,
    /// Belt speed limit \[m/s\] (> 0, default 0.45): both belts are scaled down together
    /// so the faster one meets it, which keeps the curvature.
    pub max_belt_speed_mps: f64,
    /// Distance before the end over which the speed ramps down \[m\] (≥ 0, default 2.0).
    pub slow_distance_m: f64,
    /// The slowest speed of that ramp \[m/s\] (> 0, default 0.05), so the end is reached.
    pub min_speed_mps: f64,
    /// Done within this distance of the end \[m\] (> 0, default 0.5).
    pub goal_tolerance_m: f64,
    /// How far ahead of the previous progress the projection searches \[m\] (> 0,
    /// default 3.0).
    pub search_window_m: f64,
}

impl Default for PursuitOptions {
    fn default() -> Self {
        Self {
            lookahead_m: 1.0,
            lookahead_per_speed_s: 0.0,
            track_gauge_m: 1.3,
            max_belt_speed_mps: 0.45,
            slow_distance_m: 2.0,
            min_speed_mps: 0.05,
            goal_tolerance_m: 0.5,
            search_window_m: 3.0,
        }
    }
}

impl PursuitOptions {
    /// Checks every field; the error names the first bad one.
    ///
    /// Errors: [`ControlError::InvalidOption`].
    pub fn validate(&self) -> Result<(), ControlError> {
        positive("lookahead_m", self.lookahead_m)?;
        non_negative("lookahead_per_speed_s", self.lookahead_per_speed_s)?;
        positive("track_gauge_m", self.track_gauge_m)?;
        positive("max_belt_speed_mps", self.max_belt_speed_mps)?;
        non_negative("slow_distance_m", self.slow_distance_m)?;
        positive("min_speed_mps", self.min_speed_mps)?;
        positive("goal_tolerance_m", self.goal_tolerance_m)?;
        positive("search_window_m", self.search_window_m)
    }
}

/// The pure pursuit controller: belt speeds from the look-ahead point's bearing.
///
/// α = bearing of the look-ahead point in the body frame, L = its distance; curvature
/// κ = 2 sin α / L, yaw rate ω = v·κ, belt speeds V_l,r = v ∓ ω·B/2.
#[derive(Clone, Debug)]
pub struct PurePursuit {
    path: Path,
    options: PursuitOptions,
    progress: Progress,
}

impl PurePursuit {
    /// A pure pursuit controller of `path` (in the ground frame).
    ///
    /// Errors: [`ControlError::InvalidOption`].
    pub fn new(path: Path, options: PursuitOptions) -> Result<Self, ControlError> {
        options.validate()?;
        let progress = Progress::new(options.search_window_m, options.goal_tolerance_m);
        Ok(Self {
            path,
            options,
            progress,
        })
    }

    /// A pure pursuit controller for the vehicle `model` describes: its effective track
    /// gauge y_l − y_r in place of `options.track_gauge_m` when it is an ICR model (the
    /// identified slip widens it), the options' gauge otherwise.
    ///
    /// Errors: [`ControlError::NotACommandsModel`], [`ControlError::InvalidOption`] for a
    /// model commanded in track forces (pure pursuit commands belt speeds) or bad options.
    pub fn for_model(
        model: &AnyModel,
        path: Path,
        options: PursuitOptions,
    ) -> Result<Self, ControlError> {
        if commandable_mode(model.as_model())? != CommandMode::Velocity {
            return Err(ControlError::InvalidOption {
                field: "model",
                reason: "pure pursuit commands belt speeds; this model is commanded in track \
                         forces (use the MPC)"
                    .into(),
            });
        }
        let track_gauge_m = match model {
            AnyModel::Icr(icr) => icr.effective_gauge_m(),
            _ => options.track_gauge_m,
        };
        Self::new(
            path,
            PursuitOptions {
                track_gauge_m,
                ..options
            },
        )
    }

    /// The options in use.
    pub fn options(&self) -> &PursuitOptions {
        &self.options
    }
}

impl Controller for PurePursuit {
    fn command(&mut self, t: f64, measured: &VehicleState) -> Result<ControlStep, ControlError> {
        let started = Instant::now();
        check_state(t, measured)?;
        let o = &self.options;
        let proj = self.progress.update(&self.path, measured);
        let s = proj.point.s;
        let v = speed_at(&self.path, s, o.slow_distance_m, o.min_speed_mps);
        let ld = o.lookahead_m + o.lookahead_per_speed_s * v;
        let goal = self.path.lookahead(s, ld);
        let (sin, cos) = measured.theta.0.sin_cos();
        let (dx, dy) = (goal.x - measured.x.0, goal.y - measured.y.0);
        let (bx, by) = (cos * dx + sin * dy, -sin * dx + cos * dy);
        let l = bx.hypot(by);
        let drive = if self.progress.done {
            [0.0, 0.0]
        } else {
            // Near the end the look-ahead point is the end itself, at distance l ≤ L_d.
            let kappa = if l > 1e-9 { 2.0 * by / (l * l) } else { 0.0 };
            let w = v * kappa;
            let half = 0.5 * w * o.track_gauge_m;
            let (vl, vr) = (v - half, v + half);
            let peak = vl.abs().max(vr.abs());
            let k = if peak > o.max_belt_speed_mps {
                o.max_belt_speed_mps / peak
            } else {
                1.0
            };
            [vl * k, vr * k]
        };
        Ok(ControlStep {
            drive,
            reference: goal,
            cross_track_m: proj.cross_track,
            heading_error_rad: proj.heading_error,
            progress_m: s,
            done: self.progress.done,
            solve_time_s: started.elapsed().as_secs_f64(),
            iterations: 0,
            disturbance_mps: [0.0, 0.0],
        })
    }

    fn mode(&self) -> CommandMode {
        CommandMode::Velocity
    }

    fn name(&self) -> &'static str {
        "pure-pursuit"
    }

    fn path(&self) -> &Path {
        &self.path
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn pose(x: f64, y: f64, theta: f64) -> VehicleState {
        VehicleState::from_array([x, y, theta, 0.0, 0.0, 0.0])
    }

    #[test]
    fn a_vehicle_left_of_the_path_turns_right() {
        let path = Path::builtin("line", 0.3).expect("line");
        let mut pp = PurePursuit::new(path, PursuitOptions::default()).expect("pp");
        let step = pp.command(0.0, &pose(2.0, 0.5, 0.0)).expect("step");
        let [l, r] = step.drive;
        assert!(l > r, "{l} {r}");
        assert!((step.cross_track_m - 0.5).abs() < 1e-9);
    }

    #[test]
    fn on_the_path_it_drives_straight_at_the_path_speed() {
        let path = Path::builtin("line", 0.3).expect("line");
        let mut pp = PurePursuit::new(path, PursuitOptions::default()).expect("pp");
        let [l, r] = pp.command(0.0, &pose(2.0, 0.0, 0.0)).expect("step").drive;
        assert!((l - 0.3).abs() < 1e-12 && (r - 0.3).abs() < 1e-12);
    }

    #[test]
    fn belt_speeds_respect_the_limit_and_keep_the_curvature() {
        let path = Path::builtin("line", 0.44).expect("line");
        let mut pp = PurePursuit::new(path, PursuitOptions::default()).expect("pp");
        let [l, r] = pp.command(0.0, &pose(2.0, -0.8, 0.0)).expect("step").drive;
        assert!(l.abs().max(r.abs()) <= 0.45 + 1e-12, "{l} {r}");
        assert!(r > l);
    }

    #[test]
    fn for_an_icr_model_it_splits_with_the_effective_gauge() {
        let mut icr = dslv_svr::IcrModel::nominal(1.3, 0.1);
        icr.y_left_m = 0.9;
        icr.y_right_m = -0.8;
        let path = Path::builtin("line", 0.3).expect("line");
        let pp = PurePursuit::for_model(&AnyModel::Icr(icr), path, PursuitOptions::default())
            .expect("pp");
        assert!((pp.options().track_gauge_m - 1.7).abs() < 1e-12);
    }

    #[test]
    fn bad_options_name_the_field() {
        let path = Path::builtin("line", 0.3).expect("line");
        let e = PurePursuit::new(
            path,
            PursuitOptions {
                lookahead_m: f64::NAN,
                ..PursuitOptions::default()
            },
        )
        .expect_err("nan");
        assert!(e.to_string().contains("lookahead_m"), "{e}");
    }
}
