//! Whole runs: drive expressions in, a sampled trajectory out.

use dslv_types::{
    DriveExpr, DriveForces, MetresPerSecond, Newtons, Sample, Seconds, Source, Trajectory,
    TrajectoryMeta,
};

use crate::config::{DriveUnit, SimConfig};
use crate::error::SimError;
use crate::simulator::Simulator;

impl SimConfig {
    /// Reads a raw drive-expression value as a track drive force \[N\] by `drive.unit`:
    /// force as is, torque \[N·m\] over the sprocket radius, or torque \[N·mm\] / 1000 over it.
    ///
    /// `None` under `sprocket_speed_degps`: the value is a speed, not a force, and the force
    /// is whatever the speed servo needs at the moment, which only a running [`Simulator`]
    /// knows ([`Simulator::step_speeds`] returns it). Use [`SimConfig::belt_speed`] there.
    pub fn drive_force(&self, raw: f64) -> Option<Newtons> {
        let r = self.tracks.sprocket_radius_m;
        match self.drive.unit {
            DriveUnit::SprocketForceN => Some(Newtons(raw)),
            DriveUnit::SprocketTorqueNm => Some(Newtons(raw / r)),
            DriveUnit::SprocketTorqueNmm => Some(Newtons(raw * 1e-3 / r)),
            DriveUnit::SprocketSpeedDegps => None,
        }
    }

    /// Reads a raw drive-expression value as a sprocket speed in deg/s (the
    /// `sprocket_speed_degps` reading) and returns the belt speed it commands \[m/s\]:
    /// value in rad/s × `tracks.sprocket_radius_m`. 50 deg/s at the 0.15 m sprocket is
    /// 0.1309 m/s.
    pub fn belt_speed(&self, raw: f64) -> MetresPerSecond {
        MetresPerSecond(raw.to_radians() * self.tracks.sprocket_radius_m)
    }

    /// Both tracks' drive forces \[N\] from the expressions at time `t` \[s\]; `None` under
    /// the speed reading (see [`SimConfig::drive_force`]).
    pub fn drive_forces(&self, left: &DriveExpr, right: &DriveExpr, t: f64) -> Option<DriveForces> {
        Some(DriveForces {
            left: self.drive_force(left.eval(t))?,
            right: self.drive_force(right.eval(t))?,
        })
    }
}

/// Runs the simulator for `duration` with the two drive expressions and returns the
/// trajectory sampled every `config.integration.sample_interval_s` (first sample at t = 0,
/// last at the last whole interval ≤ duration).
///
/// Each step applies the drives evaluated at its start time (the leapfrog's force instant,
/// see [`Simulator::step`]); samples record the drives at the sample time. Under the
/// `sprocket_speed_degps` reading the values are belt speeds held by the speed servos
/// ([`Simulator::step_speeds`]) and a sample records the forces the servos apply in the
/// step starting at the sample time. `progress`
/// receives the fraction done (0..=1) after each sample. The metadata carries the config
/// as TOML and the seed; `scenario` is left empty for the caller to fill.
///
/// Errors: invalid config or duration, non-finite drive values, divergence.
pub fn simulate(
    config: &SimConfig,
    left: &DriveExpr,
    right: &DriveExpr,
    duration: Seconds,
    progress: &mut dyn FnMut(f64),
) -> Result<Trajectory, SimError> {
    let mut traj = Trajectory::new(trajectory_meta(config, ""));
    simulate_each(config, left, right, duration, &mut |sample, fraction| {
        traj.samples.push(*sample);
        progress(fraction);
        Ok(())
    })?;
    Ok(traj)
}

/// The metadata [`simulate`] gives its trajectory: simulation source, `scenario`, the
/// sampling interval, the config as TOML and the seed.
pub fn trajectory_meta(config: &SimConfig, scenario: &str) -> TrajectoryMeta {
    let mut meta = TrajectoryMeta::new(Source::Simulation, scenario);
    meta.sample_interval = Some(Seconds(config.integration.sample_interval_s));
    meta.config = Some(config.to_toml());
    meta.seed = Some(config.seed);
    meta
}

/// Like [`simulate`], but hands each sample to `on_sample` as soon as it is computed,
/// with the fraction done, for streaming recorders. An `Err` from `on_sample` stops the
/// run and is returned.
pub fn simulate_each(
    config: &SimConfig,
    left: &DriveExpr,
    right: &DriveExpr,
    duration: Seconds,
    on_sample: &mut dyn FnMut(&Sample, f64) -> Result<(), SimError>,
) -> Result<(), SimError> {
    if !(duration.0.is_finite() && duration.0 >= 0.0) {
        return Err(SimError::InvalidDuration(duration.0));
    }
    let mut sim = Simulator::new(config)?;
    let dt = sim.dt().0;
    let interval = config.integration.sample_interval_s;
    let per_sample = (interval / dt).round() as u64;
    let n_samples = (duration.0 / interval + 1e-9).floor() as u64;
    // What the drives command at `t`: forces, or (speed reading) belt speeds.
    let command = |t: f64| -> Result<Command, SimError> {
        if let Some(forces) = config.drive_forces(left, right, t) {
            return Ok(Command::Forces(forces));
        }
        let (l, r) = (
            config.belt_speed(left.eval(t)),
            config.belt_speed(right.eval(t)),
        );
        if l.0.is_finite() && r.0.is_finite() {
            Ok(Command::Speeds(l, r))
        } else {
            Err(SimError::NonFiniteDrive {
                t_s: t,
                left: l.0,
                right: r.0,
            })
        }
    };
    let sample = |sim: &Simulator, t: f64| -> Result<Sample, SimError> {
        let drive = match command(t)? {
            Command::Forces(forces) => forces,
            Command::Speeds(l, r) => sim.servo_forces(l.0, r.0),
        };
        if !drive.is_finite() {
            return Err(SimError::NonFiniteDrive {
                t_s: t,
                left: drive.left.0,
                right: drive.right.0,
            });
        }
        Ok(Sample {
            t: Seconds(t),
            state: sim.state(),
            drive,
            tracks: Some(sim.tracks()),
        })
    };
    on_sample(&sample(&sim, 0.0)?, if n_samples == 0 { 1.0 } else { 0.0 })?;
    let mut step = 0u64;
    for i in 1..=n_samples {
        for _ in 0..per_sample {
            match command(step as f64 * dt)? {
                Command::Forces(forces) => sim.step(forces)?,
                Command::Speeds(l, r) => {
                    sim.step_speeds(l, r)?;
                }
            }
            step += 1;
        }
        on_sample(
            &sample(&sim, step as f64 * dt)?,
            i as f64 / n_samples as f64,
        )?;
    }
    Ok(())
}

/// A step's drive command under the config's reading.
enum Command {
    /// Track drive forces.
    Forces(DriveForces),
    /// Belt speeds for the speed servos (left, right).
    Speeds(MetresPerSecond, MetresPerSecond),
}
