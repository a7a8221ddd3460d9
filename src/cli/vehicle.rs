//! The emulated vehicle behind `dslv emulate` and `dslv drive --bus loopback`: the
//! simulator as the CAN emulator's plant, and the configurations both commands load once.

use std::path::PathBuf;

use anyhow::{Context, Result};
use dslv_can::{
    CanError, FaultSpec, GatewayConfig, Plant, PlantReading, TrackMotion, VehicleEmulator,
};
use dslv_sim::{Scenario, SimConfig, Simulator};
use dslv_types::{DriveForces, RadiansPerSecond, Seconds, TrackCommand};

/// [`Plant`] over the dslv-sim simulator: forces (drives in a torque mode) or belt speeds
/// (drives in cyclic synchronous velocity, held by the simulator's force-limited speed
/// servos), as a `TrackCommand` to `Simulator::step`, in; state, sprocket
/// motion and the forces applied out. Which one the drives use is decided on the bus, by
/// the mode the gateway writes, whatever the simulator config's `drive.unit`.
pub struct SimPlant {
    sim: Simulator,
    radius_m: f64,
}

impl SimPlant {
    /// A plant simulating `config` from rest.
    pub fn new(config: &SimConfig) -> Result<Self> {
        Ok(Self {
            sim: Simulator::new(config).context("creating the simulator")?,
            radius_m: config.tracks.sprocket_radius_m,
        })
    }

    /// The simulator's fixed step.
    pub fn dt(&self) -> Seconds {
        self.sim.dt()
    }
}

impl Plant for SimPlant {
    fn step(&mut self, command: TrackCommand, dt: Seconds) -> Result<PlantReading, CanError> {
        let steps = (dt.0 / self.sim.dt().0).round().max(1.0) as usize;
        let plant_err = |e: dslv_sim::SimError| CanError::Plant(e.to_string());
        let mut applied = DriveForces::default();
        for _ in 0..steps {
            applied = self.sim.step(command).map_err(plant_err)?;
        }
        let tracks = self.sim.tracks();
        let motion = |t: &dslv_types::TrackTelemetry| TrackMotion {
            angle: t.sprocket_angle,
            speed: RadiansPerSecond(t.belt_speed.0 / self.radius_m),
        };
        Ok(PlantReading {
            state: self.sim.state(),
            left: motion(&tracks.left),
            right: motion(&tracks.right),
            forces: applied,
        })
    }
}

/// Load the gateway config and the simulator config the emulator needs.
pub fn sim_config(sim_config: Option<&PathBuf>, scenario: Option<&Scenario>) -> Result<SimConfig> {
    Ok(match (sim_config, scenario) {
        (Some(p), _) => SimConfig::load(p).with_context(|| format!("reading {}", p.display()))?,
        (None, Some(s)) => s.config.clone(),
        (None, None) => SimConfig::default(),
    })
}

/// The gateway (and emulated vehicle) configuration: `--config`, or the built-in 2:1
/// prototype for the `prototype` scenario, or the built-in full-scale vehicle.
pub fn gateway_config(
    config: Option<&PathBuf>,
    scenario: Option<&Scenario>,
) -> Result<GatewayConfig> {
    Ok(match config {
        Some(p) => GatewayConfig::load(p)?,
        None if scenario.is_some_and(|s| s.name == "prototype") => GatewayConfig::prototype(),
        None => GatewayConfig::default(),
    })
}

/// Build the emulated vehicle: the plant steps at the simulator's own step.
pub fn emulated(
    cfg: &GatewayConfig,
    sim: &SimConfig,
    faults: &[String],
) -> Result<VehicleEmulator<SimPlant>> {
    let faults = faults
        .iter()
        .map(|f| FaultSpec::parse(f))
        .collect::<Result<Vec<_>, _>>()?;
    let plant = SimPlant::new(sim)?;
    let mut cfg = cfg.clone();
    cfg.emulator.plant_step_us = (plant.dt().0 * 1e6).round() as u32;
    Ok(VehicleEmulator::new(&cfg, plant, &faults)?)
}
