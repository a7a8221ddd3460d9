//! `dslv emulate`: the emulated vehicle (two CiA 402 drives and a navigation node) on a CAN
//! bus, moved in real time by the dslv-sim simulator (hardware in the loop).

use std::path::PathBuf;
use std::time::Duration;

use anyhow::{Context, Result, bail};
use dslv_can::{
    BusSpec, CanError, FaultSpec, GatewayConfig, Plant, PlantReading, SocketCanBus, TrackMotion,
    VehicleEmulator,
};
use dslv_sim::{Scenario, SimConfig, Simulator};
use dslv_types::{DriveForces, RadiansPerSecond, Seconds, TrackCommand};

/// Arguments of `dslv emulate`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// The bus: `socketcan:IFACE` (for example `socketcan:vcan0`). On `loopback` use
    /// `dslv drive --bus loopback`, which runs the emulator in the same process.
    #[arg(long)]
    pub bus: String,
    /// Gateway/vehicle configuration (node ids, drive train, rated torque); default: the
    /// built-in full-scale vehicle, as configs/can/vehicle.toml.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Simulator configuration of a named scenario (`constant`, `variable`: full scale;
    /// `prototype`: the 2:1 vehicle). Default: full scale.
    #[arg(long, conflicts_with = "sim_config")]
    pub scenario: Option<String>,
    /// Simulator configuration file (dslv-sim TOML) instead of a scenario's.
    #[arg(long)]
    pub sim_config: Option<PathBuf>,
    /// Inject a fault: `KIND[:left|right][@SECONDS]`, SECONDS after the drive is first
    /// enabled. KIND: drive-fault, heartbeat-stop, silence, stale-feedback, no-heartbeat,
    /// wrong-sdo, sdo-silent, bus-off. Repeatable.
    #[arg(long = "fault")]
    pub faults: Vec<String>,
    /// Stop after this many seconds (default: run until Ctrl-C or SIGTERM).
    #[arg(long)]
    pub duration: Option<f64>,
}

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
pub fn configs(
    config: Option<&PathBuf>,
    scenario: Option<&str>,
    sim_config: Option<&PathBuf>,
) -> Result<(GatewayConfig, SimConfig)> {
    let sim = match (sim_config, scenario) {
        (Some(p), _) => SimConfig::load(p).with_context(|| format!("reading {}", p.display()))?,
        (None, Some(name)) => Scenario::named(name)?.config,
        (None, None) => SimConfig::default(),
    };
    let cfg = match config {
        Some(p) => GatewayConfig::load(p)?,
        None if scenario == Some("prototype") => GatewayConfig::prototype(),
        None => GatewayConfig::default(),
    };
    Ok((cfg, sim))
}

/// Build the emulated vehicle: the plant steps at the simulator's own step.
pub fn vehicle(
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

/// Run `dslv emulate`.
pub fn run(args: Args) -> Result<()> {
    let iface = match BusSpec::parse(&args.bus)? {
        BusSpec::SocketCan(i) => i,
        BusSpec::Loopback => bail!(
            "`dslv emulate --bus loopback` would have no gateway to talk to; \
             `dslv drive --bus loopback` runs the gateway and the emulated vehicle together"
        ),
    };
    let (cfg, sim) = configs(
        args.config.as_ref(),
        args.scenario.as_deref(),
        args.sim_config.as_ref(),
    )?;
    let emu = vehicle(&cfg, &sim, &args.faults)?;
    let duration = match args.duration {
        Some(d) if d.is_finite() && d > 0.0 => Some(Duration::from_secs_f64(d)),
        Some(d) => bail!("--duration {d} must be positive"),
        None => None,
    };
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .context("starting the async runtime")?;
    let report = rt.block_on(async {
        let bus = SocketCanBus::open(&iface, &[dslv_can::Filter::ALL])?;
        println!(
            "emulate: vehicle on {iface}: drives {} (left) and {} (right){}; faults: {}",
            cfg.nodes.left,
            cfg.nodes.right,
            cfg.nodes
                .navigation
                .map_or(String::new(), |n| format!(", navigation {n}")),
            if args.faults.is_empty() {
                "none".to_string()
            } else {
                args.faults.join(" ")
            }
        );
        dslv_can::run_emulator(bus, emu, duration, crate::cli::shutdown_signal()).await
    })?;
    println!(
        "emulate: stopped after {:.1} s ({} frames received, {} sent, {} wake-ups)",
        report.seconds, report.received, report.sent, report.wakeups
    );
    Ok(())
}
