//! The CANopen master and gateway: boot, configure and enable the two track drives, run
//! the torque or velocity cycle, estimate the state, and stop safely. Sans-I/O: frames and
//! time go in, frames and samples come out, so tests drive time explicitly.

use std::f64::consts::TAU;
use std::fmt;
use std::time::Duration;

use dslv_types::{
    BeltSpeeds, CommandMode, DriveForces, DriveProgram, Metres, MetresPerSecond, Newtons,
    PoseSource, Radians, RadiansPerSecond, Sample, Seconds, TrackCommand, TrackPair,
    TrackTelemetry, VehicleState,
};

use crate::config::{GatewayConfig, TorqueMode, velocity_unit_rpm};
use crate::error::{CanError, ConfigError, SdoAbortCode, SdoError, TransportError};
use crate::protocol::canopen::{
    DriveCommand, DriveMotion, DriveStatus, Emcy, Message, NavRaw, NmtCommand, NmtState,
    VelocityCommand,
};
use crate::protocol::cia402::{Cia402State, Goal, MODE_CSV, Sequencer, StatusWord};
use crate::protocol::frame::{Frame, NodeId};
use crate::protocol::sdo::{SdoClient, SdoDone, SdoOp};

/// Most fault-reset edges the enable sequence tries before giving up.
pub(crate) const MAX_FAULT_RESETS: u32 = 3;
/// Quiet time after the last boot-up before configuring: a power-on boot-up and the one
/// after our reset may both arrive, and SDO replies must not straddle them.
pub(crate) const BOOT_SETTLE: Duration = Duration::from_millis(20);
/// Most times one drive's configuration restarts because it booted again.
pub(crate) const MAX_CONFIG_RESTARTS: u32 = 3;
/// Quick stop option code (0x605A) the gateway writes: 2, the quick-stop ramp (0x6085),
/// then switch on disabled.
pub(crate) const QUICK_STOP_OPTION_RAMP: i16 = 2;
/// Motor speed under which a drive in "quick stop active" counts as stopped \[rpm\]
/// (for drives that hold standstill in quick stop, option codes 5–8).
pub(crate) const STANDSTILL_RPM: f64 = 1.0;
/// The synchronous window 0x1007 written to the drives: three quarters of the cycle
/// \[µs\], leaving the last quarter for their TPDOs to reach the gateway before the next
/// SYNC.
pub(crate) fn sync_window_us(cycle_period_us: u32) -> u32 {
    cycle_period_us / 4 * 3
}

/// An NMT state as the stop log names it.
fn nmt_name(state: NmtState) -> &'static str {
    match state {
        NmtState::BootUp => "boot-up",
        NmtState::Stopped => "stopped",
        NmtState::Operational => "operational",
        NmtState::PreOperational => "pre-operational",
    }
}

/// CiA 402 device profile number in the low 16 bits of 0x1000.
const PROFILE_402: u32 = 402;

/// `v` clamped to ±`max`; a non-finite value becomes 0 (the safe command).
fn clamp_finite(v: f64, max: f64) -> f64 {
    if v.is_finite() {
        v.clamp(-max, max)
    } else {
        0.0
    }
}

/// The drives' commands as a function of time since the drives were enabled.
///
/// A closure `t -> DriveForces` is a torque-mode profile; wrap a closure
/// `t -> BeltSpeeds` in [`BeltSpeedProfile`] for velocity mode; a
/// [`DriveProgram`](dslv_types::DriveProgram) reads its expressions by its
/// [`DriveReading`](dslv_types::DriveReading). The gateway refuses a profile whose
/// [`DriveProfile::mode`] differs from a set `drive.command`
/// ([`CanError::ProfileMismatch`]), and stops with an error if a profile returns a
/// command of the other kind during the run.
pub trait DriveProfile: Send {
    /// What the profile gives: track forces (torque) or belt speeds (velocity).
    fn mode(&self) -> CommandMode;
    /// The command at `t`.
    fn setpoint(&mut self, t: Seconds) -> TrackCommand;
}

impl<F: FnMut(Seconds) -> DriveForces + Send> DriveProfile for F {
    fn mode(&self) -> CommandMode {
        CommandMode::Torque
    }

    fn setpoint(&mut self, t: Seconds) -> TrackCommand {
        TrackCommand::Forces(self(t))
    }
}

/// A velocity-mode profile from a closure `t -> BeltSpeeds`.
pub struct BeltSpeedProfile<F>(pub F);

impl<F: FnMut(Seconds) -> BeltSpeeds + Send> DriveProfile for BeltSpeedProfile<F> {
    fn mode(&self) -> CommandMode {
        CommandMode::Velocity
    }

    fn setpoint(&mut self, t: Seconds) -> TrackCommand {
        TrackCommand::BeltSpeeds((self.0)(t))
    }
}

impl DriveProfile for DriveProgram {
    fn mode(&self) -> CommandMode {
        DriveProgram::mode(self)
    }

    fn setpoint(&mut self, t: Seconds) -> TrackCommand {
        self.command(t)
    }
}

/// Why the gateway stopped.
#[derive(Debug)]
pub enum StopReason {
    /// The requested duration elapsed.
    Completed,
    /// The shutdown signal fired (Ctrl-C).
    Shutdown,
    /// A drive's heartbeat stopped, or never started.
    HeartbeatLost {
        /// The drive.
        node: NodeId,
        /// True when no heartbeat was ever received.
        never_received: bool,
    },
    /// The navigation node's heartbeat stopped, or never started (watched when
    /// `timing.navigation_heartbeat_ms` is set). Kind `heartbeat-lost`, as for a drive.
    NavigationHeartbeatLost {
        /// The navigation node.
        node: NodeId,
        /// True when no heartbeat was ever received.
        never_received: bool,
    },
    /// A drive reported an emergency or a fault state.
    DriveFault {
        /// The drive.
        node: NodeId,
        /// The EMCY error code.
        code: u16,
        /// The error register.
        register: u8,
    },
    /// A drive's statusword reported a fault and no EMCY came with it (kind
    /// `drive-fault`, like an EMCY fault).
    DriveFaultStatus {
        /// The drive.
        node: NodeId,
        /// The statusword (0x6041) that showed the fault.
        statusword: u16,
        /// The drive's error code 0x603F, read by SDO during the stop (`None` when the
        /// read failed or did not happen).
        error_code: Option<u16>,
    },
    /// A drive left "operation enabled" on its own (for example its own quick stop).
    DriveDisabled {
        /// The drive.
        node: NodeId,
        /// The state it reported.
        state: Cia402State,
    },
    /// A drive's NMT state changed under us (reset, pre-operational).
    DriveNmt {
        /// The drive.
        node: NodeId,
        /// The state reported.
        state: NmtState,
    },
    /// A node's PDO feedback is older than the configured limit.
    StaleFeedback {
        /// The node.
        node: NodeId,
        /// Age of the newest feedback.
        age: Duration,
    },
    /// The CAN controller went bus-off.
    BusOff,
    /// Start-up (boot, SDO configuration, enable) failed.
    SetupFailed(CanError),
    /// Any other error during the run (recording, malformed feedback, the bus).
    Error(String),
}

impl StopReason {
    /// A short machine-readable name: `completed`, `shutdown`, `heartbeat-lost`,
    /// `drive-fault`, `drive-disabled`, `drive-nmt`, `stale-feedback`, `bus-off`,
    /// `setup-failed`, `error`.
    pub fn kind(&self) -> &'static str {
        match self {
            Self::Completed => "completed",
            Self::Shutdown => "shutdown",
            Self::HeartbeatLost { .. } | Self::NavigationHeartbeatLost { .. } => "heartbeat-lost",
            Self::DriveFault { .. } | Self::DriveFaultStatus { .. } => "drive-fault",
            Self::DriveDisabled { .. } => "drive-disabled",
            Self::DriveNmt { .. } => "drive-nmt",
            Self::StaleFeedback { .. } => "stale-feedback",
            Self::BusOff => "bus-off",
            Self::SetupFailed(_) => "setup-failed",
            Self::Error(_) => "error",
        }
    }

    /// True for the normal ends (completed, shutdown).
    pub fn is_normal(&self) -> bool {
        matches!(self, Self::Completed | Self::Shutdown)
    }
}

impl fmt::Display for StopReason {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Completed => write!(f, "the requested duration elapsed"),
            Self::Shutdown => write!(f, "shutdown requested (Ctrl-C)"),
            Self::HeartbeatLost {
                node,
                never_received: true,
            } => write!(f, "drive {node} never sent a heartbeat"),
            Self::HeartbeatLost { node, .. } => write!(f, "drive {node} heartbeat lost"),
            Self::NavigationHeartbeatLost {
                node,
                never_received: true,
            } => write!(f, "navigation node {node} never sent a heartbeat"),
            Self::NavigationHeartbeatLost { node, .. } => {
                write!(f, "navigation node {node} heartbeat lost")
            }
            Self::DriveFault {
                node,
                code,
                register,
            } => {
                let desc = Emcy {
                    node: *node,
                    code: *code,
                    register: *register,
                    vendor: [0; 5],
                }
                .describe();
                write!(
                    f,
                    "drive {node} fault: EMCY {code:#06x} ({desc}), error register {register:#04x}"
                )
            }
            Self::DriveFaultStatus {
                node,
                statusword,
                error_code,
            } => {
                let state = StatusWord(*statusword).state();
                write!(
                    f,
                    "drive {node} fault: statusword {statusword:#06x} ({state}), no EMCY received"
                )?;
                match error_code {
                    Some(code) => {
                        let desc = Emcy {
                            node: *node,
                            code: *code,
                            register: 0,
                            vendor: [0; 5],
                        }
                        .describe();
                        write!(f, "; error code 0x603F = {code:#06x} ({desc})")
                    }
                    None => Ok(()),
                }
            }
            Self::DriveDisabled { node, state } => {
                write!(f, "drive {node} left operation enabled: {state}")
            }
            Self::DriveNmt { node, state } => {
                write!(f, "drive {node} changed NMT state to {state:?}")
            }
            Self::StaleFeedback { node, age } => {
                write!(
                    f,
                    "feedback from node {node} is stale ({} ms old)",
                    age.as_millis()
                )
            }
            Self::BusOff => write!(f, "CAN controller bus-off"),
            Self::SetupFailed(e) => write!(f, "start-up failed: {e}"),
            Self::Error(e) => write!(f, "error: {e}"),
        }
    }
}

/// The summary of a run.
#[derive(Debug)]
pub struct DriveReport {
    /// Why the run ended.
    pub reason: StopReason,
    /// Control cycles run with the drives enabled.
    pub cycles: u64,
    /// Samples recorded.
    pub samples: u64,
    /// Cycles in which a command was clamped to the configured limits.
    pub clamped_cycles: u64,
    /// Cycles without complete fresh feedback.
    pub missed_feedback: u64,
    /// Where the pose came from.
    pub pose: PoseSource,
    /// What each step of the stop sequence achieved, one line per step and drive.
    pub stop_log: Vec<String>,
    /// Device names read from the drives (0x1008), left then right.
    pub device_names: Vec<String>,
    /// Rated torques read from the drives (0x6076) \[mN·m\], left then right.
    pub rated_torque_mnm: [u32; 2],
}

/// The gateway's phase, for diagnostics.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Phase {
    /// Waiting for boot-up after NMT reset.
    Boot,
    /// SDO configuration in pre-operational.
    Configure,
    /// CiA 402 enable sequence.
    Enable,
    /// The control cycle (torque or velocity).
    Run,
    /// Safe stop in progress.
    Stopping,
    /// Finished.
    Done,
}

/// What the gateway tells one drive each cycle: controlword and target (per mille of
/// rated torque in torque mode, velocity units in velocity mode).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
struct Command {
    controlword: u16,
    target: i32,
}

impl Command {
    fn new(controlword: u16) -> Self {
        Self {
            controlword,
            target: 0,
        }
    }

    fn encode(self, node: NodeId, mode: CommandMode) -> Frame {
        match mode {
            CommandMode::Torque => DriveCommand {
                controlword: self.controlword,
                // Torque targets are computed as i16 (clamped to 0x6072).
                target_torque: self.target.clamp(i32::from(i16::MIN), i32::from(i16::MAX)) as i16,
            }
            .encode(node),
            CommandMode::Velocity => VelocityCommand {
                controlword: self.controlword,
                target_velocity: self.target,
            }
            .encode(node),
        }
    }
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum StopStep {
    /// Zero torque (torque mode) or zero velocity (velocity mode).
    ZeroTarget,
    QuickStop,
    Disable,
    /// SDO after the disable: read 0x603F of a drive whose fault only its statusword
    /// showed, disarm the heartbeat consumer (0x1016) of each drive that is off.
    Farewell,
}

#[derive(Debug)]
struct Drive {
    node: NodeId,
    invert: bool,
    sdo: SdoClient,
    script: Vec<SdoOp>,
    next_op: usize,
    configured: bool,
    booted: bool,
    reboots: u32,
    /// Booted again while an SDO request was outstanding: restart the configuration once
    /// that request is answered or times out.
    restart_pending: bool,
    rated_mnm: u32,
    /// Motor rpm per unit of velocity actual: from 0x60A9 when the drive has it, else
    /// the configured `drive.velocity_unit_rpm`.
    velocity_rpm_per_unit: f64,
    /// The drive's 0x60A9 value, `None` when it has no such object.
    si_unit_velocity: Option<u32>,
    name: String,
    heartbeat_watch_from: Option<Duration>,
    last_heartbeat: Option<Duration>,
    status: Option<(StatusWord, Duration)>,
    torque_actual: i16,
    motion: Option<(DriveMotion, Duration)>,
    /// How many TPDO1 (statusword) and TPDO2 (motion) arrived since the last SYNC: a
    /// sample needs exactly one of each, or it could mix two SYNCs.
    tpdo_count: [u8; 2],
    position_base: Option<i32>,
    position_acc: i64,
    sequencer: Sequencer,
    state_since: (Cia402State, Duration),
    command: Command,
    stop_confirmed: Vec<String>,
    /// The stop sequence saw this drive in "quick stop active".
    quick_stop_seen: bool,
    /// The drive's quick stop is over: its ramp ended (switch on disabled by itself, or
    /// standstill in quick stop active), or it never ramped (fault, already disabled).
    quick_stop_over: bool,
    /// The SDO requests of the stop's last step, and how many are done.
    farewell: Vec<SdoOp>,
    farewell_next: usize,
    /// A stop-step request is outstanding (not one left from the configuration).
    farewell_pending: bool,
    /// The NMT state of the drive's last heartbeat.
    nmt: Option<NmtState>,
}

impl Drive {
    fn new(node: NodeId, invert: bool, timeout: Duration) -> Self {
        Self {
            node,
            invert,
            sdo: SdoClient::new(node, timeout),
            script: Vec::new(),
            next_op: 0,
            configured: false,
            booted: false,
            reboots: 0,
            restart_pending: false,
            rated_mnm: 0,
            velocity_rpm_per_unit: 1.0,
            si_unit_velocity: None,
            name: String::new(),
            heartbeat_watch_from: None,
            last_heartbeat: None,
            status: None,
            torque_actual: 0,
            motion: None,
            tpdo_count: [0; 2],
            position_base: None,
            position_acc: 0,
            sequencer: Sequencer::new(Goal::Enable),
            state_since: (Cia402State::Unknown, Duration::ZERO),
            command: Command::new(0),
            stop_confirmed: Vec::new(),
            quick_stop_seen: false,
            quick_stop_over: false,
            farewell: Vec::new(),
            farewell_next: 0,
            farewell_pending: false,
            nmt: None,
        }
    }

    fn state(&self) -> Cia402State {
        self.status.map_or(Cia402State::Unknown, |(s, _)| s.state())
    }

    fn feedback_time(&self) -> Option<Duration> {
        match (self.status, self.motion) {
            (Some((_, a)), Some((_, b))) => Some(a.min(b)),
            _ => None,
        }
    }
}

/// Everything the gateway needs from outside besides the configuration.
pub struct GatewayIo {
    /// Frames to send, in order.
    pub frames: Vec<Frame>,
    /// Samples to record, in order.
    pub samples: Vec<Sample>,
    /// Set when the gateway asks for a controller restart after bus-off.
    pub restart_bus: bool,
}

/// The CANopen master for the two track drives (and the navigation node).
pub struct Gateway {
    cfg: GatewayConfig,
    mode: CommandMode,
    profile: Box<dyn DriveProfile>,
    duration: Option<Seconds>,
    drives: [Drive; 2],
    nav: Option<NodeId>,
    nav_booted: bool,
    /// SDO client for the navigation node's heartbeat configuration (0x1017).
    nav_sdo: Option<SdoClient>,
    nav_configured: bool,
    /// When the navigation heartbeat watch started (its 0x1017 was written).
    nav_watch_from: Option<Duration>,
    nav_last_heartbeat: Option<Duration>,
    last_bootup: Duration,
    nav_raw: NavRaw,
    /// How many of each navigation TPDO (1..3) arrived since the last SYNC.
    nav_count: [u8; 3],
    nav_time: Option<Duration>,
    phase: Phase,
    phase_since: Duration,
    started: bool,
    next_cycle: Duration,
    next_heartbeat: Duration,
    run_start: Duration,
    cycles: u64,
    samples: u64,
    clamped: u64,
    missed: u64,
    /// The sample of the last SYNC: its time and, in torque mode, the forces sent (in
    /// velocity mode the forces come from the torque actual of that SYNC's feedback).
    pending_sample: Option<(Seconds, Option<DriveForces>)>,
    estimate: VehicleState,
    last_estimate_t: Option<Seconds>,
    stop_reason: Option<StopReason>,
    stop_step: StopStep,
    stop_step_since: Duration,
    bus_off_since: Option<Duration>,
    restart_requested: bool,
    out: Vec<Frame>,
    out_samples: Vec<Sample>,
    report: Option<DriveReport>,
}

impl Gateway {
    /// A gateway for `cfg` that will drive `profile` for `duration` (`None` = until the
    /// shutdown signal). The command mode is `drive.command`, or the profile's when that
    /// is not set; a profile of the other kind is [`CanError::ProfileMismatch`].
    pub fn new(
        cfg: &GatewayConfig,
        profile: Box<dyn DriveProfile>,
        duration: Option<Seconds>,
    ) -> Result<Self, CanError> {
        cfg.validate()?;
        let mode = profile.mode();
        if let Some(config) = cfg.drive.command
            && config != mode
        {
            return Err(CanError::ProfileMismatch {
                profile: mode,
                config,
            });
        }
        let mut cfg = cfg.clone();
        cfg.drive.command = Some(mode);
        let cfg = &cfg;
        if let Some(d) = duration
            && !(d.0.is_finite() && d.0 > 0.0)
        {
            return Err(CanError::Config(ConfigError::Field {
                field: "duration",
                reason: "must be positive and finite".into(),
            }));
        }
        let t = cfg.sdo_timeout();
        let drives = [
            Drive::new(cfg.left(), cfg.drive.invert_left, t),
            Drive::new(cfg.right(), cfg.drive.invert_right, t),
        ];
        let mut g = Self {
            mode,
            profile,
            duration,
            drives,
            nav: cfg.navigation(),
            nav_booted: false,
            nav_sdo: None,
            nav_configured: cfg.navigation().is_none() || cfg.timing.navigation_heartbeat_ms == 0,
            nav_watch_from: None,
            nav_last_heartbeat: None,
            last_bootup: Duration::ZERO,
            nav_raw: NavRaw::default(),
            nav_count: [0; 3],
            nav_time: None,
            phase: Phase::Boot,
            phase_since: Duration::ZERO,
            started: false,
            next_cycle: Duration::ZERO,
            next_heartbeat: Duration::ZERO,
            run_start: Duration::ZERO,
            cycles: 0,
            samples: 0,
            clamped: 0,
            missed: 0,
            pending_sample: None,
            estimate: VehicleState::default(),
            last_estimate_t: None,
            stop_reason: None,
            stop_step: StopStep::ZeroTarget,
            stop_step_since: Duration::ZERO,
            bus_off_since: None,
            restart_requested: false,
            out: Vec::new(),
            out_samples: Vec::new(),
            report: None,
            cfg: cfg.clone(),
        };
        for d in &mut g.drives {
            d.script = configuration_script(&g.cfg, d.node);
        }
        Ok(g)
    }

    /// The receive filters the gateway needs (for kernel filtering on SocketCAN).
    pub fn filters(&self) -> Vec<crate::transport::bus::Filter> {
        use crate::transport::bus::Filter;
        let mut nodes: Vec<u32> = self
            .drives
            .iter()
            .map(|d| u32::from(d.node.get()))
            .collect();
        if let Some(n) = self.nav {
            nodes.push(u32::from(n.get()));
        }
        let mut f = Vec::new();
        for n in nodes {
            for base in [0x080, 0x180, 0x280, 0x380, 0x580, 0x700] {
                f.push(Filter {
                    id: base + n,
                    mask: 0x7FF,
                });
            }
        }
        f
    }

    /// The configuration in use, with `drive.command` set to the command mode.
    pub fn config(&self) -> &GatewayConfig {
        &self.cfg
    }

    /// What the gateway commands: torque or velocity.
    pub fn command_mode(&self) -> CommandMode {
        self.mode
    }

    /// Where the pose comes from.
    pub fn pose_source(&self) -> PoseSource {
        if self.nav.is_some() {
            PoseSource::Navigation
        } else {
            PoseSource::DeadReckoning
        }
    }

    /// The phase.
    pub fn phase(&self) -> Phase {
        self.phase
    }

    /// True when the run is over and [`Gateway::take_report`] has the report.
    pub fn is_done(&self) -> bool {
        self.phase == Phase::Done
    }

    /// The report, once done.
    pub fn take_report(&mut self) -> Option<DriveReport> {
        self.report.take()
    }

    /// The latest state estimate.
    pub fn estimate(&self) -> VehicleState {
        self.estimate
    }

    /// The CiA 402 state of a drive as last reported (0 = left, 1 = right).
    pub fn drive_state(&self, i: usize) -> Cia402State {
        self.drives
            .get(i)
            .map_or(Cia402State::Unknown, Drive::state)
    }

    /// The earliest time at which [`Gateway::poll`] has something to do.
    pub fn next_wakeup(&self) -> Duration {
        let mut t = self.next_cycle.min(self.next_heartbeat);
        for d in &self.drives {
            if let Some(dl) = d.sdo.deadline() {
                t = t.min(dl);
            }
        }
        if let Some(dl) = self.nav_sdo.as_ref().and_then(SdoClient::deadline) {
            t = t.min(dl);
        }
        t
    }

    /// Request a stop (Ctrl-C, an outside error). Idempotent; the first reason wins.
    pub fn stop(&mut self, now: Duration, reason: StopReason) {
        if self.stop_reason.is_some() || self.phase == Phase::Done {
            return;
        }
        tracing::warn!("stopping: {reason}");
        self.emit_pending_sample();
        let enabled = matches!(self.phase, Phase::Enable | Phase::Run);
        self.stop_reason = Some(reason);
        self.phase = Phase::Stopping;
        self.phase_since = now;
        self.stop_step = if enabled {
            StopStep::ZeroTarget
        } else {
            StopStep::Disable
        };
        self.stop_step_since = now;
        for d in &mut self.drives {
            d.sequencer.set_goal(Goal::Disable);
        }
        if enabled {
            for i in 0..2 {
                self.restart_for_stop(i);
            }
        }
        if !enabled {
            self.finish(now);
        }
    }

    /// Take what the gateway wants sent and recorded.
    pub fn drain(&mut self) -> GatewayIo {
        GatewayIo {
            frames: std::mem::take(&mut self.out),
            samples: std::mem::take(&mut self.out_samples),
            restart_bus: std::mem::take(&mut self.restart_requested),
        }
    }

    /// Tell the gateway a send failed (bus-off refusals are expected while bus-off).
    pub fn on_send_error(&mut self, now: Duration, err: &CanError) {
        match err {
            CanError::Transport(TransportError::BusOff) => {
                if self.bus_off_since.is_none() {
                    self.bus_off_since = Some(now);
                }
                self.stop(now, StopReason::BusOff);
            }
            e => self.stop(now, StopReason::Error(format!("sending a frame: {e}"))),
        }
    }

    fn fail_setup(&mut self, now: Duration, e: CanError) {
        self.stop(now, StopReason::SetupFailed(e));
    }

    fn drive_index(&self, node: NodeId) -> Option<usize> {
        self.drives.iter().position(|d| d.node == node)
    }

    /// Handle one received frame at `now`.
    pub fn handle(&mut self, now: Duration, frame: &Frame) {
        if self.phase == Phase::Done {
            return;
        }
        let msg = match Message::decode(frame) {
            Ok(m) => m,
            Err(e) => {
                let ours = |id: u32| {
                    self.drives
                        .iter()
                        .any(|d| id & 0x7F == u32::from(d.node.get()))
                        || self.nav.is_some_and(|n| id & 0x7F == u32::from(n.get()))
                };
                if ours(frame.id()) && matches!(self.phase, Phase::Enable | Phase::Run) {
                    self.stop(now, StopReason::Error(e.to_string()));
                } else {
                    tracing::debug!("ignoring malformed frame {frame}: {e}");
                }
                return;
            }
        };
        match msg {
            Message::BusError(f) => self.on_bus_error(now, &f),
            Message::Heartbeat { node, state } => self.on_heartbeat(now, node, state),
            Message::Emcy(e) => self.on_emcy(now, e),
            Message::SdoReply(node, reply) => {
                if let Some(i) = self.drive_index(node) {
                    let step = self.drives[i].sdo.on_reply(now, &reply);
                    self.on_sdo_step(now, i, step);
                } else if Some(node) == self.nav
                    && let Some(c) = self.nav_sdo.as_mut()
                {
                    let step = c.on_reply(now, &reply);
                    self.on_nav_sdo_step(now, step);
                }
            }
            Message::Tpdo { n, node, frame } => self.on_tpdo(now, n, node, &frame),
            _ => {}
        }
    }

    fn on_bus_error(&mut self, now: Duration, f: &Frame) {
        if f.is_bus_off() {
            tracing::error!("bus-off reported by the controller");
            if self.bus_off_since.is_none() {
                self.bus_off_since = Some(now);
            }
            self.stop(now, StopReason::BusOff);
        } else if f.is_restarted() {
            tracing::warn!("CAN controller restarted after bus-off");
            self.bus_off_since = None;
        } else {
            tracing::warn!("CAN error frame {f}");
        }
    }

    fn on_heartbeat(&mut self, now: Duration, node: NodeId, state: NmtState) {
        if Some(node) == self.nav {
            if state == NmtState::BootUp {
                self.nav_booted = true;
                self.last_bootup = self.last_bootup.max(now);
            } else {
                self.nav_last_heartbeat = Some(now);
            }
            return;
        }
        let Some(i) = self.drive_index(node) else {
            return;
        };
        if state == NmtState::BootUp {
            match self.phase {
                Phase::Boot => {
                    self.drives[i].booted = true;
                    self.last_bootup = now;
                }
                Phase::Configure => {
                    // A boot-up while configuring (for example the power-on boot-up and
                    // the one after our reset crossing): the drive lost its settings, so
                    // configure it again from the start, a bounded number of times.
                    let d = &mut self.drives[i];
                    d.reboots += 1;
                    if d.reboots > MAX_CONFIG_RESTARTS {
                        self.stop(now, StopReason::DriveNmt { node, state });
                        return;
                    }
                    tracing::info!("node {node} booted again; restarting its configuration");
                    d.next_op = 0;
                    d.configured = false;
                    d.heartbeat_watch_from = None;
                    if d.sdo.is_busy() {
                        // The request sent before the boot-up may still be answered (a
                        // drive that takes it after rebooting). A new request for the same
                        // object now would take that late answer as its own and the next
                        // request would get the wrong reply: let the old one be answered
                        // or time out first, keeping one request per node at a time.
                        d.restart_pending = true;
                    } else {
                        self.restart_config(now, i);
                    }
                }
                Phase::Enable | Phase::Run => self.stop(now, StopReason::DriveNmt { node, state }),
                Phase::Stopping | Phase::Done => {}
            }
            return;
        }
        self.drives[i].last_heartbeat = Some(now);
        self.drives[i].nmt = Some(state);
        if self.phase == Phase::Stopping
            && matches!(self.stop_step, StopStep::ZeroTarget | StopStep::QuickStop)
        {
            // It left operational during the stop (after an EMCY, say): its RPDOs matter.
            self.restart_for_stop(i);
        }
        if self.phase == Phase::Run && state != NmtState::Operational {
            self.stop(now, StopReason::DriveNmt { node, state });
        }
    }

    /// The stop runs on RPDOs, which a drive out of NMT operational ignores (and it may
    /// still be enabled): start such a drive again so that they reach it, and say so.
    fn restart_for_stop(&mut self, i: usize) {
        let d = &mut self.drives[i];
        if let Some(state @ (NmtState::PreOperational | NmtState::Stopped)) = d.nmt {
            self.out.push(
                Message::Nmt {
                    command: NmtCommand::Start,
                    node: Some(d.node),
                }
                .encode(),
            );
            d.stop_confirmed.push(format!(
                "drive {}: NMT {} ignores RPDOs: NMT start sent to run the stop sequence",
                d.node,
                nmt_name(state)
            ));
            d.nmt = Some(NmtState::Operational);
        }
    }

    fn on_emcy(&mut self, now: Duration, e: Emcy) {
        if e.is_cleared() {
            tracing::info!("node {}: EMCY 0x0000, errors cleared", e.node);
            return;
        }
        tracing::warn!(
            "node {}: EMCY {:#06x} ({}), register {:#04x}",
            e.node,
            e.code,
            e.describe(),
            e.register
        );
        if self.drive_index(e.node).is_some() && matches!(self.phase, Phase::Run | Phase::Configure)
        {
            self.stop(
                now,
                StopReason::DriveFault {
                    node: e.node,
                    code: e.code,
                    register: e.register,
                },
            );
        }
    }

    fn on_tpdo(&mut self, now: Duration, n: u8, node: NodeId, frame: &Frame) {
        if Some(node) == self.nav {
            match self.nav_raw.merge(n, frame) {
                Ok(()) => {
                    if let Some(c) = self.nav_count.get_mut(usize::from(n).wrapping_sub(1)) {
                        *c = c.saturating_add(1);
                    }
                    if self.nav_count.iter().all(|&c| c > 0) {
                        self.nav_time = Some(now);
                    }
                }
                Err(e) => self.stop(now, StopReason::Error(e.to_string())),
            }
            return;
        }
        let Some(i) = self.drive_index(node) else {
            return;
        };
        let result = match n {
            1 => DriveStatus::decode(frame).map(|s| {
                let d = &mut self.drives[i];
                let st = StatusWord(s.statusword).state();
                if st != d.state_since.0 {
                    d.state_since = (st, now);
                }
                d.status = Some((StatusWord(s.statusword), now));
                d.torque_actual = s.torque_actual;
                d.tpdo_count[0] = d.tpdo_count[0].saturating_add(1);
            }),
            2 => DriveMotion::decode(frame).map(|m| {
                let d = &mut self.drives[i];
                d.motion = Some((m, now));
                d.tpdo_count[1] = d.tpdo_count[1].saturating_add(1);
                if d.position_base.is_none() {
                    d.position_base = Some(m.position)
                }
            }),
            _ => Ok(()),
        };
        if let Err(e) = result
            && matches!(self.phase, Phase::Enable | Phase::Run)
        {
            self.stop(now, StopReason::Error(e.to_string()));
        }
        if self.phase == Phase::Run {
            self.check_run_state(now, i);
        }
    }

    fn check_run_state(&mut self, now: Duration, i: usize) {
        let d = &self.drives[i];
        let st = d.state();
        let node = d.node;
        match st {
            Cia402State::OperationEnabled => {}
            Cia402State::Fault | Cia402State::FaultReactionActive => {
                let statusword = d.status.map_or(0, |(s, _)| s.0);
                self.stop(
                    now,
                    StopReason::DriveFaultStatus {
                        node,
                        statusword,
                        error_code: None,
                    },
                );
            }
            s => self.stop(now, StopReason::DriveDisabled { node, state: s }),
        }
    }

    fn on_nav_sdo_step(&mut self, now: Duration, step: crate::protocol::sdo::SdoStep) {
        if let Some(f) = step.send {
            self.out.push(f);
        }
        match step.done {
            None => {}
            Some(Err(e)) => self.fail_setup(now, e),
            Some(Ok(_)) => {
                self.nav_sdo = None;
                self.nav_configured = true;
                self.nav_watch_from = Some(now);
                if self.phase == Phase::Configure && self.drives.iter().all(|d| d.configured) {
                    self.start_drives(now);
                }
            }
        }
    }

    fn restart_config(&mut self, now: Duration, i: usize) {
        let timeout = self.cfg.sdo_timeout();
        let d = &mut self.drives[i];
        d.restart_pending = false;
        d.sdo = SdoClient::new(d.node, timeout);
        self.next_sdo(now, i);
    }

    fn on_sdo_step(&mut self, now: Duration, i: usize, step: crate::protocol::sdo::SdoStep) {
        if let Some(f) = step.send {
            self.out.push(f);
        }
        if self.phase == Phase::Stopping {
            match step.done {
                Some(done) if self.drives[i].farewell_pending => {
                    self.drives[i].farewell_pending = false;
                    self.on_farewell_sdo(now, i, done);
                }
                // A configuration request answered after the stop began: nothing to do.
                _ => {}
            }
            if self.stop_step == StopStep::Farewell && !self.drives[i].farewell_pending {
                self.next_farewell(now, i);
            }
            return;
        }
        if self.drives[i].restart_pending {
            // Whatever ended the request from before the boot-up (its late answer, an
            // abort, a timeout) no longer matters: start the configuration again.
            if step.done.is_some() {
                self.restart_config(now, i);
            }
            return;
        }
        match step.done {
            None => {}
            Some(Err(CanError::Sdo(SdoError::Abort {
                index: 0x60A9,
                subindex: 0,
                code: SdoAbortCode::NO_OBJECT | SdoAbortCode::NO_SUBINDEX,
                ..
            }))) => {
                // No SI unit object: velocity actual is in the configured unit.
                let d = &mut self.drives[i];
                d.velocity_rpm_per_unit = self.cfg.drive.velocity_unit_rpm;
                d.si_unit_velocity = None;
                self.next_sdo(now, i);
            }
            Some(Err(e)) => self.fail_setup(now, e),
            Some(Ok(done)) => {
                if let Err(e) = self.on_sdo_done(now, i, &done) {
                    self.fail_setup(now, e);
                    return;
                }
                self.next_sdo(now, i);
            }
        }
    }

    fn on_sdo_done(&mut self, now: Duration, i: usize, done: &SdoDone) -> Result<(), CanError> {
        let d = &mut self.drives[i];
        match done.op.object() {
            (0x1000, 0) => {
                let v = done.as_u32();
                if v & 0xFFFF != PROFILE_402 {
                    return Err(CanError::DriveUnsuitable {
                        node: d.node,
                        reason: format!("device type {v:#010x} is not a CiA 402 drive"),
                    });
                }
            }
            (0x1008, 0) => d.name = done.as_text(),
            (0x6076, 0) => {
                let v = done.as_u32();
                if v == 0 {
                    return Err(CanError::DriveUnsuitable {
                        node: d.node,
                        reason: "motor rated torque 0x6076 is 0".into(),
                    });
                }
                d.rated_mnm = v;
            }
            (0x60A9, 0) => {
                let v = done.as_u32();
                d.velocity_rpm_per_unit =
                    velocity_unit_rpm(v).map_err(|reason| CanError::DriveUnsuitable {
                        node: d.node,
                        reason,
                    })?;
                d.si_unit_velocity = Some(v);
            }
            (0x1017, 0) => d.heartbeat_watch_from = Some(now),
            _ => {}
        }
        Ok(())
    }

    fn next_sdo(&mut self, now: Duration, i: usize) {
        if self.phase != Phase::Configure {
            return;
        }
        let d = &mut self.drives[i];
        if d.next_op >= d.script.len() {
            d.configured = true;
            if self.drives.iter().all(|d| d.configured) && self.nav_configured {
                self.start_drives(now);
            }
            return;
        }
        let op = d.script[d.next_op];
        d.next_op += 1;
        match d.sdo.start(now, op) {
            Ok(f) => self.out.push(f),
            Err(e) => self.fail_setup(now, e),
        }
    }

    fn start_drives(&mut self, now: Duration) {
        tracing::info!("drives configured; NMT start");
        for d in &self.drives {
            self.out.push(
                Message::Nmt {
                    command: NmtCommand::Start,
                    node: Some(d.node),
                }
                .encode(),
            );
        }
        if let Some(n) = self.nav {
            self.out.push(
                Message::Nmt {
                    command: NmtCommand::Start,
                    node: Some(n),
                }
                .encode(),
            );
        }
        self.phase = Phase::Enable;
        self.phase_since = now;
        // Heartbeat at once: the drives' consumers (0x1016) start at the first one.
        self.next_heartbeat = now;
        for d in &mut self.drives {
            d.state_since = (d.state(), now);
        }
        self.next_cycle = now;
    }

    /// Run every time-driven duty due at `now` (cycle, heartbeat, timeouts). Call at
    /// least every cycle period (see [`Gateway::next_wakeup`]).
    pub fn poll(&mut self, now: Duration) {
        if self.phase == Phase::Done {
            return;
        }
        if !self.started {
            self.started = true;
            self.phase_since = now;
            self.next_heartbeat = now;
            self.next_cycle = now + self.cfg.cycle();
            tracing::info!("NMT reset communication of the drives; waiting for boot-up");
            for d in &self.drives {
                self.out.push(
                    Message::Nmt {
                        command: NmtCommand::ResetCommunication,
                        node: Some(d.node),
                    }
                    .encode(),
                );
            }
            if let Some(n) = self.nav {
                self.out.push(
                    Message::Nmt {
                        command: NmtCommand::ResetCommunication,
                        node: Some(n),
                    }
                    .encode(),
                );
            }
        }
        if now >= self.next_heartbeat {
            let p = Duration::from_millis(u64::from(self.cfg.timing.gateway_heartbeat_ms));
            self.next_heartbeat = (self.next_heartbeat + p).max(now);
            if self.phase != Phase::Stopping || self.stop_step != StopStep::Disable {
                self.out.push(
                    Message::Heartbeat {
                        node: self.cfg.gateway(),
                        state: NmtState::Operational,
                    }
                    .encode(),
                );
            }
        }
        for i in 0..2 {
            let step = self.drives[i].sdo.poll(now);
            if step.done.is_some() || step.send.is_some() {
                self.on_sdo_step(now, i, step);
            }
        }
        if let Some(c) = self.nav_sdo.as_mut() {
            let step = c.poll(now);
            if step.done.is_some() || step.send.is_some() {
                self.on_nav_sdo_step(now, step);
            }
        }
        if self.phase == Phase::Done {
            return;
        }
        match self.phase {
            Phase::Boot => self.poll_boot(now),
            Phase::Configure => {}
            Phase::Enable | Phase::Run => {
                self.check_health(now);
                if self.stop_reason.is_none() && now >= self.next_cycle {
                    self.advance_cycle(now);
                    if self.phase == Phase::Enable {
                        self.enable_cycle(now);
                    } else {
                        self.run_cycle(now);
                    }
                }
            }
            Phase::Stopping => {
                if now >= self.next_cycle {
                    self.advance_cycle(now);
                    self.stop_cycle(now);
                }
            }
            Phase::Done => {}
        }
        if let (Some(since), Phase::Stopping | Phase::Done) = (self.bus_off_since, self.phase) {
            let restart = self.cfg.bus.bus_off_restart_ms;
            if restart > 0 && now >= since + Duration::from_millis(u64::from(restart)) {
                tracing::warn!("requesting CAN controller restart after bus-off");
                self.restart_requested = true;
                self.bus_off_since = None;
            }
        }
    }

    fn advance_cycle(&mut self, now: Duration) {
        let c = self.cfg.cycle();
        self.next_cycle += c;
        if self.next_cycle <= now {
            // Overran by more than a cycle: skip ahead instead of bursting.
            self.next_cycle = now + c;
        }
    }

    fn poll_boot(&mut self, now: Duration) {
        let timeout = Duration::from_millis(u64::from(self.cfg.timing.boot_timeout_ms));
        let nav_ok = self.nav.is_none() || self.nav_booted;
        if self.drives.iter().all(|d| d.booted) && nav_ok && now >= self.last_bootup + BOOT_SETTLE {
            tracing::info!("boot-up received; configuring over SDO");
            self.phase = Phase::Configure;
            self.phase_since = now;
            let nav_hb = self.cfg.timing.navigation_heartbeat_ms;
            if let Some(n) = self.nav
                && nav_hb > 0
            {
                // The navigation node's only configuration: its heartbeat producer.
                let mut c = SdoClient::new(n, self.cfg.sdo_timeout());
                match c.start(now, SdoOp::write_u16(0x1017, 0, nav_hb)) {
                    Ok(f) => self.out.push(f),
                    Err(e) => {
                        self.fail_setup(now, e);
                        return;
                    }
                }
                self.nav_sdo = Some(c);
            }
            for i in 0..2 {
                self.next_sdo(now, i);
            }
            return;
        }
        if now >= self.phase_since + timeout {
            let node = self
                .drives
                .iter()
                .find(|d| !d.booted)
                .map(|d| d.node)
                .or(self.nav)
                .unwrap_or(NodeId::MIN);
            self.fail_setup(now, CanError::NoBootUp { node, timeout });
        }
    }

    fn check_health(&mut self, now: Duration) {
        let hb_timeout =
            Duration::from_millis(u64::from(self.cfg.timing.drive_heartbeat_timeout_ms));
        let fb_timeout = Duration::from_millis(u64::from(self.cfg.timing.feedback_timeout_ms));
        for i in 0..2 {
            let d = &self.drives[i];
            let node = d.node;
            let reference = d.last_heartbeat.or(d.heartbeat_watch_from);
            if let Some(t) = reference
                && now > t + hb_timeout
            {
                let never = d.last_heartbeat.is_none();
                self.stop(
                    now,
                    StopReason::HeartbeatLost {
                        node,
                        never_received: never,
                    },
                );
                return;
            }
            let since = d
                .feedback_time()
                .unwrap_or(self.phase_since)
                .max(self.phase_since);
            if now > since + fb_timeout {
                self.stop(
                    now,
                    StopReason::StaleFeedback {
                        node,
                        age: now - since,
                    },
                );
                return;
            }
        }
        let nav_hb_timeout =
            Duration::from_millis(u64::from(self.cfg.timing.navigation_heartbeat_timeout_ms));
        if let Some(node) = self.nav
            && let Some(t) = self.nav_last_heartbeat.or(self.nav_watch_from)
            && now > t + nav_hb_timeout
        {
            // Without its navigation node the run stops rather than going on in dead
            // reckoning: the recording says where its pose comes from once, for the whole
            // file (docs/can.md, "Navigation node").
            let never = self.nav_last_heartbeat.is_none();
            self.stop(
                now,
                StopReason::NavigationHeartbeatLost {
                    node,
                    never_received: never,
                },
            );
            return;
        }
        if self.phase == Phase::Run && self.nav.is_some() {
            let since = self.nav_time.unwrap_or(self.run_start).max(self.run_start);
            if now > since + fb_timeout {
                let node = self.nav.unwrap_or(NodeId::MIN);
                self.stop(
                    now,
                    StopReason::StaleFeedback {
                        node,
                        age: now - since,
                    },
                );
            }
        }
    }

    fn send_commands(&mut self) {
        for d in &self.drives {
            self.out.push(d.command.encode(d.node, self.mode));
        }
        self.out.push(Message::Sync { counter: None }.encode());
    }

    fn enable_cycle(&mut self, now: Duration) {
        let step_timeout = Duration::from_millis(u64::from(self.cfg.timing.enable_step_timeout_ms));
        let mut all = true;
        for i in 0..2 {
            let d = &mut self.drives[i];
            let st = d.state();
            if d.sequencer.fault_resets() > MAX_FAULT_RESETS {
                let e = CanError::EnableTimeout {
                    node: d.node,
                    wanted: "fault cleared",
                    timeout: step_timeout,
                    statusword: d.status.map_or(0, |(s, _)| s.0),
                };
                self.fail_setup(now, e);
                return;
            }
            if !d.sequencer.reached(st) {
                all = false;
                if now > d.state_since.1 + step_timeout {
                    let e = CanError::EnableTimeout {
                        node: d.node,
                        wanted: "operation enabled",
                        timeout: step_timeout,
                        statusword: d.status.map_or(0, |(s, _)| s.0),
                    };
                    self.fail_setup(now, e);
                    return;
                }
            }
            let cw = d.sequencer.next(st);
            d.command = Command::new(cw);
        }
        if all {
            tracing::info!("both drives in operation enabled; running");
            self.phase = Phase::Run;
            self.phase_since = now;
            self.run_start = now;
            self.nav_time = None;
            for d in &mut self.drives {
                d.position_base = d.motion.map(|(m, _)| m.position);
                d.position_acc = 0;
            }
            self.run_cycle(now);
            return;
        }
        self.send_commands();
    }

    fn torque_permille(&self, i: usize, force: f64) -> i16 {
        let d = &self.cfg.drive;
        let drive = &self.drives[i];
        let motor_nm = force * d.sprocket_radius_m / (d.gear_ratio * d.efficiency);
        let rated_nm = f64::from(drive.rated_mnm.max(1)) / 1000.0;
        let pm = motor_nm / rated_nm * 1000.0;
        let pm = if drive.invert { -pm } else { pm };
        let limit = f64::from(d.torque_limit_permille);
        pm.clamp(-limit, limit).round() as i16
    }

    fn run_cycle(&mut self, now: Duration) {
        let t = Seconds((now - self.run_start).as_secs_f64());
        self.emit_pending_sample();
        if let Some(d) = self.duration
            && t.0 >= d.0 - 1e-9
        {
            self.stop(now, StopReason::Completed);
            return;
        }
        let (targets, clamped, applied) = match (self.mode, self.profile.setpoint(t)) {
            (CommandMode::Torque, TrackCommand::Forces(raw)) => self.torque_targets(raw),
            (CommandMode::Velocity, TrackCommand::BeltSpeeds(raw)) => self.velocity_targets(raw),
            (mode, sp) => {
                let e = CanError::ProfileMismatch {
                    profile: sp.mode(),
                    config: mode,
                };
                self.stop(now, StopReason::Error(e.to_string()));
                return;
            }
        };
        for (i, target) in targets.into_iter().enumerate() {
            self.drives[i].command = Command {
                controlword: crate::protocol::cia402::CW_ENABLE_OPERATION,
                target,
            };
            self.drives[i].tpdo_count = [0; 2];
        }
        self.nav_count = [0; 3];
        if clamped {
            self.clamped += 1;
        }
        self.cycles += 1;
        self.pending_sample = Some((t, applied));
        self.send_commands();
    }

    /// Target torques [‰] for the profile's forces, whether any was clamped, and the
    /// forces the sent values mean (what the recording stores).
    fn torque_targets(&self, raw: DriveForces) -> ([i32; 2], bool, Option<DriveForces>) {
        let max = self.cfg.drive.max_track_force_n;
        let forces = DriveForces {
            left: Newtons(clamp_finite(raw.left.0, max)),
            right: Newtons(clamp_finite(raw.right.0, max)),
        };
        let mut clamped = forces != raw;
        let pms = [
            self.torque_permille(0, forces.left.0),
            self.torque_permille(1, forces.right.0),
        ];
        let limit = self.cfg.drive.torque_limit_permille as i16;
        clamped |= pms.iter().any(|pm| pm.abs() >= limit);
        // Record what the drives were actually told, back in newtons.
        let applied = DriveForces {
            left: Newtons(self.force_of(0, pms[0])),
            right: Newtons(self.force_of(1, pms[1])),
        };
        (pms.map(i32::from), clamped, Some(applied))
    }

    /// Target velocities [drive units] for the profile's belt speeds, clamped to
    /// `max_belt_speed_mps` (a non-finite speed becomes 0), and whether any was clamped.
    /// The recorded forces come later, from the drives' torque actual.
    fn velocity_targets(&self, raw: BeltSpeeds) -> ([i32; 2], bool, Option<DriveForces>) {
        let max = self.cfg.drive.max_belt_speed_mps;
        let speeds = [
            clamp_finite(raw.left.0, max),
            clamp_finite(raw.right.0, max),
        ];
        let mut clamped = speeds[0] != raw.left.0 || speeds[1] != raw.right.0;
        let mut targets = [0i32; 2];
        for (i, v) in speeds.into_iter().enumerate() {
            let units = self.velocity_units(i, v);
            // `as` saturates: a unit so fine that the limit overflows INTEGER32.
            clamped |= units.abs() >= f64::from(i32::MAX);
            targets[i] = units.round() as i32;
        }
        (targets, clamped, None)
    }

    /// Belt speed [m/s] as target velocity of drive `i` in its velocity unit (the unit
    /// of 0x606C, from 0x60A9 or `drive.velocity_unit_rpm`), sign flipped when inverted:
    /// motor rpm = v / r_sprocket · gear_ratio · 60 / 2π.
    fn velocity_units(&self, i: usize, belt_mps: f64) -> f64 {
        let d = &self.cfg.drive;
        let drive = &self.drives[i];
        let motor_rpm = belt_mps / d.sprocket_radius_m * d.gear_ratio * 60.0 / TAU;
        let units = motor_rpm / drive.velocity_rpm_per_unit;
        if drive.invert { -units } else { units }
    }

    fn force_of(&self, i: usize, pm: i16) -> f64 {
        let d = &self.cfg.drive;
        let drive = &self.drives[i];
        let motor_nm = f64::from(pm) / 1000.0 * f64::from(drive.rated_mnm) / 1000.0;
        let f = motor_nm * d.gear_ratio * d.efficiency / d.sprocket_radius_m;
        if drive.invert { -f } else { f }
    }

    fn track(&mut self, i: usize) -> TrackTelemetry {
        let d = &self.cfg.drive;
        let gear = d.gear_ratio;
        let r = d.sprocket_radius_m;
        let inc = f64::from(d.encoder_increments_per_rev);
        let drive = &mut self.drives[i];
        let sign = if drive.invert { -1.0 } else { 1.0 };
        let (pos, rpm) = drive
            .motion
            .map_or((0, 0), |(m, _)| (m.position, m.velocity));
        if let Some(base) = drive.position_base {
            drive.position_acc = i64::from(pos.wrapping_sub(base));
        }
        let angle = sign * drive.position_acc as f64 / inc / gear * TAU;
        let omega = sign * f64::from(rpm) * drive.velocity_rpm_per_unit * TAU / 60.0 / gear;
        TrackTelemetry {
            belt_speed: MetresPerSecond(omega * r),
            slip: 0.0,
            sinkage: Metres(0.0),
            sprocket_angle: Radians(angle),
        }
    }

    fn emit_pending_sample(&mut self) {
        let Some((t, sent)) = self.pending_sample.take() else {
            return;
        };
        // Exactly one TPDO of each kind between this SYNC and the next: a missing one
        // leaves old values, a second one (a late TPDO of the SYNC before, then this
        // SYNC's) would mix two instants in one sample.
        let fresh = self.drives.iter().all(|d| d.tpdo_count == [1, 1])
            && (self.nav.is_none() || self.nav_count == [1; 3]);
        if !fresh {
            self.missed += 1;
            return;
        }
        // Velocity mode: the forces the drives' speed loops applied, from the torque
        // actual (0x6077) they sampled at this SYNC.
        let drive = sent.unwrap_or_else(|| DriveForces {
            left: Newtons(self.force_of(0, self.drives[0].torque_actual)),
            right: Newtons(self.force_of(1, self.drives[1].torque_actual)),
        });
        let mut left = self.track(0);
        let mut right = self.track(1);
        let gauge = self.cfg.vehicle.track_gauge_m;
        let state = if self.nav.is_some() {
            let n = self.nav_raw;
            let s = VehicleState {
                x: Metres(f64::from(n.x) * 1e-4),
                y: Metres(f64::from(n.y) * 1e-4),
                theta: Radians(f64::from(n.theta) * 1e-6),
                vx: MetresPerSecond(f64::from(n.vx) * 1e-4),
                vy: MetresPerSecond(f64::from(n.vy) * 1e-4),
                omega: RadiansPerSecond(f64::from(n.omega) * 1e-6),
            };
            let slip = |belt: f64, ground: f64| {
                if belt.abs() < 1e-6 {
                    0.0
                } else {
                    1.0 - ground / belt
                }
            };
            left.slip = slip(left.belt_speed.0, s.vx.0 - s.omega.0 * gauge / 2.0);
            right.slip = slip(right.belt_speed.0, s.vx.0 + s.omega.0 * gauge / 2.0);
            s
        } else {
            let v = (left.belt_speed.0 + right.belt_speed.0) / 2.0;
            let w = (right.belt_speed.0 - left.belt_speed.0) / gauge;
            let dt = self.last_estimate_t.map_or(0.0, |t0| t.0 - t0.0);
            let mut s = self.estimate;
            // Midpoint rule for the heading over the step.
            let theta_mid = s.theta.0 + 0.5 * w * dt;
            s.x = Metres(s.x.0 + v * theta_mid.cos() * dt);
            s.y = Metres(s.y.0 + v * theta_mid.sin() * dt);
            s.theta = Radians(s.theta.0 + w * dt);
            s.vx = MetresPerSecond(v);
            s.vy = MetresPerSecond(0.0);
            s.omega = RadiansPerSecond(w);
            s
        };
        self.estimate = state;
        self.last_estimate_t = Some(t);
        self.samples += 1;
        self.out_samples.push(Sample {
            t,
            state,
            drive,
            tracks: Some(TrackPair { left, right }),
        });
    }

    fn stop_cycle(&mut self, now: Duration) {
        let step_timeout = Duration::from_millis(u64::from(self.cfg.timing.stop_step_timeout_ms));
        match self.stop_step {
            StopStep::ZeroTarget => {
                let what = match self.mode {
                    CommandMode::Torque => "zero torque",
                    CommandMode::Velocity => "zero velocity",
                };
                for d in &mut self.drives {
                    d.command = Command::new(crate::protocol::cia402::CW_ENABLE_OPERATION);
                    d.stop_confirmed
                        .push(format!("drive {}: {what} sent", d.node));
                }
                self.send_commands();
                self.stop_step = StopStep::QuickStop;
                self.stop_step_since = now;
            }
            StopStep::QuickStop => {
                // Quick stop 0x0002 until each drive's ramp has ended: "disable voltage"
                // in quick stop active is transition 12 (power stage off, the motor
                // coasts), so it waits for switch on disabled (option codes 1–4) or
                // standstill (5–8), bounded by the step timeout.
                let since = self.stop_step_since;
                for d in &mut self.drives {
                    if d.quick_stop_over {
                        continue;
                    }
                    let s = d.state();
                    let sw = d.status.map_or(0, |(s, _)| s.0);
                    let standstill = d.motion.is_some_and(|(m, t)| {
                        t > since
                            && f64::from(m.velocity).abs() * d.velocity_rpm_per_unit
                                <= STANDSTILL_RPM
                    });
                    let line = match s {
                        Cia402State::Fault | Cia402State::FaultReactionActive => Some(format!(
                            "drive {}: no quick stop: the drive is in {s} (statusword {sw:#06x})",
                            d.node
                        )),
                        Cia402State::SwitchOnDisabled | Cia402State::NotReadyToSwitchOn => {
                            Some(if d.quick_stop_seen {
                                format!(
                                    "drive {}: quick-stop ramp ended ({s}, statusword {sw:#06x})",
                                    d.node
                                )
                            } else {
                                format!(
                                    "drive {}: quick stop confirmed ({s}, statusword {sw:#06x})",
                                    d.node
                                )
                            })
                        }
                        Cia402State::QuickStopActive => {
                            if !d.quick_stop_seen {
                                d.quick_stop_seen = true;
                                d.stop_confirmed.push(format!(
                                    "drive {}: quick stop confirmed ({s}, statusword {sw:#06x})",
                                    d.node
                                ));
                            }
                            standstill.then(|| {
                                format!(
                                    "drive {}: quick-stop ramp ended (standstill in {s})",
                                    d.node
                                )
                            })
                        }
                        _ => None,
                    };
                    if let Some(line) = line {
                        d.stop_confirmed.push(line);
                        d.quick_stop_over = true;
                    }
                }
                let all = self.drives.iter().all(|d| d.quick_stop_over);
                if all || now >= self.stop_step_since + step_timeout {
                    for d in &mut self.drives {
                        if d.quick_stop_over {
                            continue;
                        }
                        let s = d.state();
                        d.stop_confirmed.push(if d.quick_stop_seen {
                            format!(
                                "drive {}: quick-stop ramp NOT ended within {} ms (last {s}): disabling",
                                d.node,
                                step_timeout.as_millis()
                            )
                        } else {
                            format!(
                                "drive {}: quick stop NOT confirmed within {} ms (last {s})",
                                d.node,
                                step_timeout.as_millis()
                            )
                        });
                    }
                    self.stop_step = StopStep::Disable;
                    self.stop_step_since = now;
                    for d in &mut self.drives {
                        d.command = Command::new(crate::protocol::cia402::CW_DISABLE_VOLTAGE);
                    }
                } else {
                    for d in &mut self.drives {
                        d.command = Command::new(crate::protocol::cia402::CW_QUICK_STOP);
                    }
                }
                self.send_commands();
            }
            StopStep::Disable => {
                let done = |s: Cia402State| {
                    matches!(
                        s,
                        Cia402State::SwitchOnDisabled
                            | Cia402State::NotReadyToSwitchOn
                            | Cia402State::Fault
                    )
                };
                let all = self.drives.iter().all(|d| done(d.state()));
                if all || now >= self.stop_step_since + step_timeout {
                    for d in &mut self.drives {
                        let s = d.state();
                        let sw = d.status.map_or(0, |(s, _)| s.0);
                        d.stop_confirmed.push(if done(s) {
                            format!("drive {}: disabled ({s}, statusword {sw:#06x})", d.node)
                        } else {
                            format!(
                                "drive {}: disable NOT confirmed within {} ms (last {s})",
                                d.node,
                                step_timeout.as_millis()
                            )
                        });
                    }
                    self.start_farewell(now);
                    return;
                }
                for d in &mut self.drives {
                    d.command = Command::new(crate::protocol::cia402::CW_DISABLE_VOLTAGE);
                }
                self.send_commands();
            }
            StopStep::Farewell => {
                self.finish_after_farewell(now);
            }
        }
    }

    /// The stop's SDO step: per drive, read 0x603F when only its statusword showed its
    /// fault, and disarm its heartbeat consumer when it is off (so it does not trip after
    /// the gateway has gone). A drive still on keeps its watchdog armed.
    fn start_farewell(&mut self, now: Duration) {
        self.stop_step = StopStep::Farewell;
        self.stop_step_since = now;
        let fault_node = match self.stop_reason {
            Some(StopReason::DriveFaultStatus { node, .. }) => Some(node),
            _ => None,
        };
        for i in 0..2 {
            let d = &mut self.drives[i];
            d.farewell.clear();
            d.farewell_next = 0;
            if Some(d.node) == fault_node {
                d.farewell.push(SdoOp::read(0x603F, 0));
            }
            let off = matches!(
                d.state(),
                Cia402State::SwitchOnDisabled
                    | Cia402State::NotReadyToSwitchOn
                    | Cia402State::Fault
            );
            if off && d.last_heartbeat.is_some() {
                d.farewell.push(SdoOp::write_u32(0x1016, 1, 0));
            }
            self.next_farewell(now, i);
        }
        self.finish_after_farewell(now);
    }

    fn next_farewell(&mut self, now: Duration, i: usize) {
        let d = &mut self.drives[i];
        let Some(&op) = d.farewell.get(d.farewell_next) else {
            return;
        };
        if d.sdo.is_busy() {
            // An answer from before is still due; the next poll or reply continues.
            return;
        }
        match d.sdo.start(now, op) {
            Ok(f) => {
                d.farewell_pending = true;
                self.out.push(f);
            }
            Err(e) => {
                d.stop_confirmed.push(format!(
                    "drive {}: {:#06x} not sent: {e}",
                    d.node,
                    op.object().0
                ));
                d.farewell_next += 1;
                self.next_farewell(now, i);
            }
        }
    }

    /// The answer (or timeout) of a stop-step SDO request.
    fn on_farewell_sdo(&mut self, now: Duration, i: usize, done: Result<SdoDone, CanError>) {
        let d = &mut self.drives[i];
        let node = d.node;
        let line = match (&done, d.farewell.get(d.farewell_next).map(SdoOp::object)) {
            (Ok(r), Some((0x603F, 0))) => {
                let code = r.as_u32() as u16;
                if let Some(StopReason::DriveFaultStatus { error_code, .. }) = &mut self.stop_reason
                {
                    *error_code = Some(code);
                }
                format!("drive {node}: error code 0x603F = {code:#06x}")
            }
            (Ok(_), Some((0x1016, 1))) => {
                format!("drive {node}: heartbeat consumer 0x1016 disarmed")
            }
            (Ok(_), _) => return,
            (Err(e), _) => format!("drive {node}: stop SDO failed: {e}"),
        };
        let d = &mut self.drives[i];
        d.stop_confirmed.push(line);
        d.farewell_next += 1;
        self.next_farewell(now, i);
        self.finish_after_farewell(now);
    }

    /// Ends the stop once every drive's stop-step SDO requests are done.
    fn finish_after_farewell(&mut self, now: Duration) {
        if self
            .drives
            .iter()
            .all(|d| d.farewell_next >= d.farewell.len())
        {
            self.finish(now);
        }
    }

    fn finish(&mut self, _now: Duration) {
        let mut nodes: Vec<NodeId> = self.drives.iter().map(|d| d.node).collect();
        nodes.extend(self.nav);
        for n in &nodes {
            self.out.push(
                Message::Nmt {
                    command: NmtCommand::PreOperational,
                    node: Some(*n),
                }
                .encode(),
            );
        }
        let mut stop_log = Vec::new();
        for d in &mut self.drives {
            stop_log.append(&mut d.stop_confirmed);
        }
        stop_log.push(format!(
            "NMT pre-operational sent to node(s) {}",
            nodes
                .iter()
                .map(|n| n.to_string())
                .collect::<Vec<_>>()
                .join(", ")
        ));
        self.phase = Phase::Done;
        self.report = Some(DriveReport {
            reason: self
                .stop_reason
                .take()
                .unwrap_or(StopReason::Error("stopped without a reason".into())),
            cycles: self.cycles,
            samples: self.samples,
            clamped_cycles: self.clamped,
            missed_feedback: self.missed,
            pose: self.pose_source(),
            stop_log,
            device_names: self.drives.iter().map(|d| d.name.clone()).collect(),
            rated_torque_mnm: [self.drives[0].rated_mnm, self.drives[1].rated_mnm],
        });
    }
}

/// The SDO writes and reads that configure one drive in pre-operational (CiA 301 PDO
/// remapping: disable, clear count, write entries, set count, enable).
pub(crate) fn configuration_script(cfg: &GatewayConfig, node: NodeId) -> Vec<SdoOp> {
    let n = u32::from(node.get());
    let t = &cfg.timing;
    let sync_type: u8 = 1;
    let velocity = cfg.drive.command_mode() == CommandMode::Velocity;
    // Cyclic synchronous modes (torque 10, velocity 9) latch the RPDO at SYNC.
    let cyclic = velocity || cfg.drive.torque_mode == TorqueMode::CyclicSynchronous;
    let rpdo_type: u8 = if cyclic { 1 } else { 255 };
    let (mode, target): (u8, SdoOp) = if velocity {
        (MODE_CSV as u8, SdoOp::write_u32(0x60FF, 0, 0))
    } else {
        (
            cfg.drive.torque_mode.code() as u8,
            SdoOp::write_u16(0x6071, 0, 0),
        )
    };
    let cycle_ms = (cfg.timing.cycle_period_us / 1000).clamp(1, 255) as u8;
    let mut s = vec![
        SdoOp::read(0x1000, 0),
        SdoOp::read(0x1008, 0),
        SdoOp::read(0x6076, 0),
        // SI unit of velocity actual; a drive without it aborts (0x06020000) and the
        // configured drive.velocity_unit_rpm applies.
        SdoOp::read(0x60A9, 0),
        // Max torque: the target torque's limit, in velocity mode the speed loop's.
        SdoOp::write_u16(0x6072, 0, cfg.drive.torque_limit_permille),
        target,
        SdoOp::write_u8(0x6060, 0, mode),
    ];
    if cyclic {
        s.push(SdoOp::write_u8(0x60C2, 1, cycle_ms));
        s.push(SdoOp::write_u8(0x60C2, 2, (-3i8) as u8));
    }
    s.extend([
        // Synchronous window: a conforming drive sends no synchronous TPDO later than
        // this after SYNC, so none arrives after the next SYNC to mix two cycles.
        SdoOp::write_u32(0x1007, 0, sync_window_us(cfg.timing.cycle_period_us)),
        // Quick stop: ramp at 0x6085, then switch on disabled by itself (option code 2),
        // so the stop sequence can wait for the ramp instead of trusting defaults.
        SdoOp::write_u16(0x605A, 0, QUICK_STOP_OPTION_RAMP as u16),
        SdoOp::write_u32(0x6085, 0, cfg.drive.quick_stop_deceleration),
        SdoOp::write_u16(0x6007, 0, cfg.drive.connection_loss.code() as u16),
        SdoOp::write_u32(
            0x1016,
            1,
            (u32::from(cfg.gateway().get()) << 16) | u32::from(t.gateway_heartbeat_timeout_ms),
        ),
        // RPDO1: controlword + target torque (I16) or target velocity (I32).
        SdoOp::write_u32(0x1400, 1, 0x8000_0000 | (0x200 + n)),
        SdoOp::write_u8(0x1600, 0, 0),
        SdoOp::write_u32(0x1600, 1, 0x6040_0010),
        SdoOp::write_u32(0x1600, 2, if velocity { 0x60FF_0020 } else { 0x6071_0010 }),
        SdoOp::write_u8(0x1600, 0, 2),
        SdoOp::write_u8(0x1400, 2, rpdo_type),
        SdoOp::write_u16(0x1400, 5, t.rpdo_timeout_ms),
        SdoOp::write_u32(0x1400, 1, 0x200 + n),
        // TPDO1: statusword + torque actual, every SYNC.
        SdoOp::write_u32(0x1800, 1, 0x8000_0000 | (0x180 + n)),
        SdoOp::write_u8(0x1A00, 0, 0),
        SdoOp::write_u32(0x1A00, 1, 0x6041_0010),
        SdoOp::write_u32(0x1A00, 2, 0x6077_0010),
        SdoOp::write_u8(0x1A00, 0, 2),
        SdoOp::write_u8(0x1800, 2, sync_type),
        SdoOp::write_u32(0x1800, 1, 0x180 + n),
        // TPDO2: position + velocity actual, every SYNC.
        SdoOp::write_u32(0x1801, 1, 0x8000_0000 | (0x280 + n)),
        SdoOp::write_u8(0x1A01, 0, 0),
        SdoOp::write_u32(0x1A01, 1, 0x6064_0020),
        SdoOp::write_u32(0x1A01, 2, 0x606C_0020),
        SdoOp::write_u8(0x1A01, 0, 2),
        SdoOp::write_u8(0x1801, 2, sync_type),
        SdoOp::write_u32(0x1801, 1, 0x280 + n),
        // Unused PDOs off (bit 31): RPDO2..4 and TPDO3..4, such as a factory TPDO3 that
        // sends by its event timer.
        SdoOp::write_u32(0x1401, 1, 0x8000_0000 | (0x300 + n)),
        SdoOp::write_u32(0x1402, 1, 0x8000_0000 | (0x400 + n)),
        SdoOp::write_u32(0x1403, 1, 0x8000_0000 | (0x500 + n)),
        SdoOp::write_u32(0x1802, 1, 0x8000_0000 | (0x380 + n)),
        SdoOp::write_u32(0x1803, 1, 0x8000_0000 | (0x480 + n)),
        // Heartbeat last: monitoring starts when the drive has confirmed it.
        SdoOp::write_u16(0x1017, 0, t.drive_heartbeat_ms),
    ]);
    s
}
