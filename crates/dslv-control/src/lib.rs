//! Path tracking for the deep-sea tracked vehicle: reference paths, a pure pursuit
//! controller and a nonlinear model predictive controller on any one-step motion model of
//! `dslv-svr` (the PSO-SVR model, the ICR kinematic model, the ARX model), with an online
//! estimate of a ground-frame disturbance velocity (a current) that makes it offset-free.
//!
//! Both controllers implement [`Controller`]: call [`Controller::command`] once per
//! control period with the measured state, send [`ControlStep::drive`] in
//! [`Controller::mode`], and feed each step to a [`MetricsRecorder`].
//!
//! ```
//! use dslv_control::{Controller, Mpc, MpcOptions, Path, track_on_model};
//! use dslv_svr::IcrModel;
//! use dslv_types::VehicleState;
//!
//! // The controller's model: no-slip kinematics of a 1.3 m gauge at 0.1 s.
//! let model = IcrModel::nominal(1.3, 0.1);
//! // The plant: the same vehicle in a 0.03 m/s cross current.
//! let mut plant = model.clone();
//! plant.drift_mps = [0.0, 0.03];
//! let start = VehicleState::default();
//! let path = Path::builtin("line", 0.3)?.anchored(&start);
//! let mut mpc = Mpc::new(&model, path, MpcOptions::default())?;
//! let run = track_on_model(&mut mpc, &plant, &start, 120.0)?;
//! assert!(run.metrics.completed);
//! assert!(run.metrics.cross_track_max_m < 0.3, "{}", run.metrics);
//! # Ok::<(), dslv_control::ControlError>(())
//! ```

#![deny(missing_docs)]

mod controller;
mod error;
mod metrics;
mod mpc;
mod path;
mod plant;
mod pursuit;

pub use controller::{ControlStep, Controller, commandable_mode};
pub use error::{ControlError, PathError};
pub use metrics::{MetricsRecorder, TrackingMetrics};
pub use mpc::{DisturbanceOptions, InputLimits, Mpc, MpcOptions, MpcWeights};
pub use path::{BUILTIN_PATHS, Path, PathPoint, Projection};
pub use plant::{ModelRun, track_on_model};
pub use pursuit::{PurePursuit, PursuitOptions};
