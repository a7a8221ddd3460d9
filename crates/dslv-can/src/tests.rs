//! Gateway against the emulated vehicle on the loopback bus, with explicit time: the
//! enable sequence, the torque and velocity cycles and every safety path.

use std::f64::consts::TAU;
use std::time::Duration;

use dslv_types::{
    BeltSpeeds, CommandMode, DriveForces, Metres, MetresPerSecond, Newtons, PoseSource, Radians,
    RadiansPerSecond, Seconds, TrackCommand, VehicleState,
};

use crate::config::{GatewayConfig, TorqueMode};
use crate::device::emulator::{
    FaultSpec, Plant, PlantReading, Side, TrackDrive, TrackMotion, VehicleEmulator,
};
use crate::error::{CanError, SdoError};
use crate::master::gateway::{
    BeltSpeedProfile, CycleBoundaries, DriveProfile, DriveReport, Gateway, Phase, StopReason,
};
use crate::protocol::canopen::Message;
use crate::protocol::cia402::Cia402State;
use crate::protocol::frame::Frame;
use crate::transport::bus::{CanBus, LoopbackBus, LoopbackHub};

/// Simulated time step of the rig.
const STEP: Duration = Duration::from_micros(500);
const SPEED_TOL: f64 = 1e-3;

/// Two independent first-order tracks (J ω̇ = F r − b ω per sprocket) and
/// differential-drive kinematics.
struct FirstOrderPlant {
    gauge: f64,
    radius: f64,
    omega: [f64; 2],
    angle: [f64; 2],
    state: VehicleState,
}

impl FirstOrderPlant {
    fn new(cfg: &GatewayConfig) -> Self {
        Self {
            gauge: cfg.vehicle.track_gauge_m,
            radius: cfg.drive.sprocket_radius_m,
            omega: [0.0; 2],
            angle: [0.0; 2],
            state: VehicleState::default(),
        }
    }
}

/// Sprocket inertia and damping of [`FirstOrderPlant`].
const J: f64 = 20.0;
const B: f64 = 400.0;
/// The rig's speed servo force limit \[N\].
const SERVO_MAX_N: f64 = 1500.0;

impl Plant for FirstOrderPlant {
    fn step(&mut self, command: TrackCommand, dt: Seconds) -> Result<PlantReading, CanError> {
        let (left, right) = match command {
            TrackCommand::Forces(f) => (TrackDrive::Force(f.left), TrackDrive::Force(f.right)),
            TrackCommand::BeltSpeeds(v) => (TrackDrive::Speed(v.left), TrackDrive::Speed(v.right)),
        };
        self.step_tracks(left, right, dt)
    }

    /// Each track on its own: a force as given, a speed through a speed servo (the
    /// force that reaches the target speed in this step, limited).
    fn step_tracks(
        &mut self,
        left: TrackDrive,
        right: TrackDrive,
        dt: Seconds,
    ) -> Result<PlantReading, CanError> {
        let f = [(0, left), (1, right)].map(|(i, d)| match d {
            TrackDrive::Force(f) => f.0,
            TrackDrive::Speed(v) => {
                let target = v.0 / self.radius;
                let need = (J * (target - self.omega[i]) / dt.0 + B * self.omega[i]) / self.radius;
                need.clamp(-SERVO_MAX_N, SERVO_MAX_N)
            }
        });
        for (i, f) in f.into_iter().enumerate() {
            self.omega[i] += (f * self.radius - B * self.omega[i]) / J * dt.0;
            self.angle[i] += self.omega[i] * dt.0;
        }
        let vl = self.omega[0] * self.radius;
        let vr = self.omega[1] * self.radius;
        let v = (vl + vr) / 2.0;
        let w = (vr - vl) / self.gauge;
        let s = &mut self.state;
        s.x = Metres(s.x.0 + v * s.theta.0.cos() * dt.0);
        s.y = Metres(s.y.0 + v * s.theta.0.sin() * dt.0);
        s.theta = Radians(s.theta.0 + w * dt.0);
        s.vx = MetresPerSecond(v);
        s.vy = MetresPerSecond(0.0);
        s.omega = RadiansPerSecond(w);
        let m = |i: usize| TrackMotion {
            angle: Radians(self.angle[i]),
            speed: RadiansPerSecond(self.omega[i]),
        };
        Ok(PlantReading {
            state: *s,
            left: m(0),
            right: m(1),
            forces: DriveForces {
                left: Newtons(f[0]),
                right: Newtons(f[1]),
            },
        })
    }
}

/// The gateway and the emulated vehicle on one loopback hub, stepped in simulated time.
struct Rig {
    hub: LoopbackHub,
    gw_bus: LoopbackBus,
    emu_bus: LoopbackBus,
    gw: Gateway,
    emu: VehicleEmulator<FirstOrderPlant>,
    now: Duration,
    samples: Vec<dslv_types::Sample>,
    sent_by_gateway: Vec<Frame>,
    gateway_alive: bool,
    /// Frames of the emulated vehicle that never reach the bus (a cut wire, a dead node).
    drop: Option<DropRule>,
    /// Frames of the emulated vehicle replaced on the way (a drive that answers otherwise).
    rewrite: Option<RewriteRule>,
    /// Frames of the emulated vehicle that reach the bus twice (a non-conforming drive).
    twice: Option<DropRule>,
    /// How long a frame on the bus takes to reach the gateway (a lagging reader task).
    reader_lag: Duration,
    /// Frames on the bus the gateway never receives (an overrun receive queue).
    lose: Option<DropRule>,
    /// Frames on the bus not yet seen by the gateway, with the time they went on it.
    inbox: std::collections::VecDeque<(Duration, Frame)>,
    /// SYNCs the gateway has put on the bus so far, shared with rewrite rules.
    syncs: std::rc::Rc<std::cell::Cell<i32>>,
    /// The number of the first SYNC of the run phase (1-based).
    first_run_sync: Option<i32>,
}

/// Which of the emulated vehicle's frames are lost, by time and frame.
type DropRule = Box<dyn Fn(Duration, &Frame) -> bool>;
/// What the bus carries instead of one of the emulated vehicle's frames.
type RewriteRule = Box<dyn Fn(&Frame) -> Frame>;

impl Rig {
    /// The rig with the torque profile: 300 N left, 500 N right after 0.1 s.
    fn new(cfg: &GatewayConfig, faults: &[&str], duration: Option<f64>) -> Self {
        let profile = Box::new(|t: Seconds| DriveForces {
            left: Newtons(if t.0 > 0.1 { 300.0 } else { 0.0 }),
            right: Newtons(if t.0 > 0.1 { 500.0 } else { 0.0 }),
        });
        Self::with_profile(cfg, faults, duration, profile)
    }

    /// The rig in velocity mode with [`speed_profile`].
    fn velocity(cfg: &GatewayConfig, faults: &[&str], duration: Option<f64>) -> Self {
        Self::with_profile(cfg, faults, duration, speed_profile())
    }

    fn with_profile(
        cfg: &GatewayConfig,
        faults: &[&str],
        duration: Option<f64>,
        profile: Box<dyn DriveProfile>,
    ) -> Self {
        let faults: Vec<FaultSpec> = faults
            .iter()
            .map(|f| FaultSpec::parse(f).unwrap())
            .collect();
        let hub = LoopbackHub::new();
        let mut gw_bus = hub.endpoint();
        let emu_bus = hub.endpoint();
        let gw = Gateway::new(cfg, profile, duration.map(Seconds)).unwrap();
        gw_bus.set_filters(&gw.filters()).unwrap();
        let mut emu = VehicleEmulator::new(cfg, FirstOrderPlant::new(cfg), &faults).unwrap();
        let mut out = Vec::new();
        emu.boot(Duration::ZERO, &mut out);
        let mut rig = Self {
            hub,
            gw_bus,
            emu_bus,
            gw,
            emu,
            now: Duration::ZERO,
            samples: Vec::new(),
            sent_by_gateway: Vec::new(),
            gateway_alive: true,
            drop: None,
            rewrite: None,
            twice: None,
            reader_lag: Duration::ZERO,
            lose: None,
            inbox: Default::default(),
            syncs: Default::default(),
            first_run_sync: None,
        };
        rig.emu_send(out);
        rig
    }

    /// The gateway receives its own frames back and takes cycle boundaries from the echo
    /// of its SYNC (as `run_drive` does on SocketCAN).
    fn with_sync_echo(mut self) -> Self {
        assert!(self.gw_bus.receive_own(true).unwrap());
        self.gw.use_sync_echo();
        self.gw_bus.set_filters(&self.gw.filters()).unwrap();
        self
    }

    fn emu_send(&mut self, frames: Vec<Frame>) {
        for f in frames {
            if self.drop.as_ref().is_some_and(|d| d(self.now, &f)) {
                continue;
            }
            let f = self.rewrite.as_ref().map_or(f, |r| r(&f));
            if self.twice.as_ref().is_some_and(|d| d(self.now, &f)) {
                let _ = self.emu_bus.send(&f);
            }
            let _ = self.emu_bus.send(&f);
        }
    }

    fn gw_flush(&mut self) {
        let io = self.gw.drain();
        for f in io.frames {
            match self.gw_bus.send(&f) {
                Ok(()) => {
                    if f.id() == 0x080 {
                        self.syncs.set(self.syncs.get() + 1);
                    }
                    self.sent_by_gateway.push(f);
                }
                Err(e) => self.gw.on_send_error(self.now, &e),
            }
        }
        if self.first_run_sync.is_none() && self.gw.phase() == Phase::Run {
            self.first_run_sync = Some(self.syncs.get());
        }
        self.samples.extend(io.samples);
        if io.restart_bus {
            self.gw_bus.restart().unwrap();
        }
    }

    fn step(&mut self) {
        self.now += STEP;
        let now = self.now;
        if self.gateway_alive {
            self.gw.poll(now);
            self.gw_flush();
        }
        let mut out = Vec::new();
        self.emu.poll(now, &mut out);
        // What the real-time loop sleeps until: always after a poll, or it would spin.
        assert!(
            self.emu.next_deadline() > now,
            "deadline {:?} not after {now:?}",
            self.emu.next_deadline()
        );
        self.emu_send(out);
        loop {
            let mut any = false;
            while let Some(f) = self.emu_bus.try_recv().unwrap() {
                any = true;
                let mut out = Vec::new();
                self.emu.handle(now, &f, &mut out);
                self.emu_send(out);
            }
            while let Some(f) = self.gw_bus.try_recv().unwrap() {
                if self.lose.as_ref().is_some_and(|l| l(now, &f)) {
                    // What run_drive does when the bus counts dropped frames.
                    self.gw.frames_lost(now);
                } else {
                    self.inbox.push_back((now, f));
                }
            }
            while let Some(&(at, f)) = self.inbox.front()
                && at + self.reader_lag <= now
            {
                self.inbox.pop_front();
                any = true;
                if self.gateway_alive {
                    self.gw.handle(now, &f);
                    self.gw_flush();
                }
            }
            if !any {
                break;
            }
        }
    }

    fn run_for(&mut self, d: Duration) {
        let end = self.now + d;
        while self.now < end && !self.gw.is_done() {
            self.step();
        }
    }

    fn run_until_done(&mut self, limit: Duration) -> DriveReport {
        let end = self.now + limit;
        while !self.gw.is_done() {
            assert!(
                self.now < end,
                "gateway still in {:?} at {:?}",
                self.gw.phase(),
                self.now
            );
            self.step();
        }
        // Let the last frames (NMT pre-operational) reach the vehicle.
        for _ in 0..4 {
            self.step();
        }
        self.gw.take_report().unwrap()
    }

    fn run_until_phase(&mut self, phase: Phase, limit: Duration) {
        let end = self.now + limit;
        while self.gw.phase() != phase {
            assert!(
                self.now < end,
                "never reached {phase:?}, in {:?}",
                self.gw.phase()
            );
            self.step();
        }
    }

    fn assert_safe_state(&self, report: &DriveReport) {
        for side in [Side::Left, Side::Right] {
            let d = self.emu.drive(side);
            assert!(
                matches!(
                    d.state(),
                    Cia402State::SwitchOnDisabled
                        | Cia402State::Fault
                        | Cia402State::QuickStopActive
                ),
                "{} drive left in {} ({report:?})",
                side.name(),
                d.state()
            );
            assert_eq!(d.applied_torque(), 0, "{} drive torque", side.name());
            assert!(
                matches!(d.applied_velocity(), None | Some(0)),
                "{} drive speed loop still holds {:?}",
                side.name(),
                d.applied_velocity()
            );
        }
        assert!(
            report
                .stop_log
                .iter()
                .any(|l| l.contains("NMT pre-operational")),
            "{:?}",
            report.stop_log
        );
        let last_nmt = self
            .sent_by_gateway
            .iter()
            .rev()
            .find(|f| f.id() == 0)
            .expect("an NMT frame");
        assert_eq!(
            last_nmt.data()[0],
            0x80,
            "last NMT command is pre-operational"
        );
    }

    fn last_torques(&self) -> Vec<i16> {
        self.sent_by_gateway
            .iter()
            .filter_map(|f| match Message::decode(f) {
                Ok(Message::Rpdo { n: 1, frame, .. }) => {
                    crate::protocol::canopen::DriveCommand::decode(&frame)
                        .ok()
                        .map(|c| c.target_torque)
                }
                _ => None,
            })
            .collect()
    }

    /// The target velocities of every velocity-mode RPDO1 the gateway sent, per node.
    fn velocities(&self, node: u32) -> Vec<i32> {
        self.sent_by_gateway
            .iter()
            .filter(|f| f.id() == 0x200 + node)
            .filter_map(|f| crate::protocol::canopen::VelocityCommand::decode(f).ok())
            .map(|c| c.target_velocity)
            .collect()
    }
}

fn cfg() -> GatewayConfig {
    GatewayConfig::default()
}

/// Left and right belt speeds of [`speed_profile`] after 0.1 s \[m/s\]: the rig's plant
/// needs 356 N and 711 N to hold them (B ω / r), under its servo limit.
const SPEED_L: f64 = 0.02;
const SPEED_R: f64 = 0.04;

fn speed_profile() -> Box<dyn DriveProfile> {
    Box::new(BeltSpeedProfile(|t: Seconds| {
        let on = if t.0 > 0.1 { 1.0 } else { 0.0 };
        BeltSpeeds {
            left: MetresPerSecond(SPEED_L * on),
            right: MetresPerSecond(SPEED_R * on),
        }
    }))
}

fn velocity_cfg() -> GatewayConfig {
    let mut c = cfg();
    c.drive.command = Some(CommandMode::Velocity);
    c
}

/// One unit of velocity (1 rpm at the motor) as belt speed on the default drive train.
fn speed_quantum(c: &GatewayConfig, rpm_per_unit: f64) -> f64 {
    rpm_per_unit * TAU / 60.0 / c.drive.gear_ratio * c.drive.sprocket_radius_m
}

#[test]
fn enable_sequence_reaches_operation_enabled_and_runs_the_profile() {
    let mut rig = Rig::new(&cfg(), &[], Some(1.0));
    rig.run_until_phase(Phase::Run, Duration::from_secs(2));
    assert_eq!(
        rig.emu.drive(Side::Left).state(),
        Cia402State::OperationEnabled
    );
    assert_eq!(
        rig.emu.drive(Side::Right).state(),
        Cia402State::OperationEnabled
    );
    let report = rig.run_until_done(Duration::from_secs(3));
    assert!(matches!(report.reason, StopReason::Completed), "{report:?}");
    assert_eq!(report.pose, PoseSource::Navigation);
    assert_eq!(report.rated_torque_mnm, [1430, 1430]);
    assert_eq!(report.device_names[0], "dslv emulated CiA 402 track drive");
    // 1 s at 5 ms: about 200 cycles, nearly every one with a sample.
    assert!(report.cycles >= 199, "{report:?}");
    assert!(rig.samples.len() as u64 + report.missed_feedback >= report.cycles - 1);
    assert!(report.missed_feedback <= 2, "{report:?}");
    let last = rig.samples.last().unwrap();
    assert!(last.state.vx.0 > 0.0, "vehicle moves forward: {last:?}");
    assert!(last.state.omega.0 > 0.0, "right pushes harder: turns left");
    let tracks = last.tracks.unwrap();
    assert!(tracks.right.belt_speed.0 > tracks.left.belt_speed.0);
    // The navigation pose and the emulator's truth agree to the PDO resolution.
    let truth = rig.emu.reading().state;
    assert!((truth.vx.0 - last.state.vx.0).abs() < 0.05);
    rig.assert_safe_state(&report);
}

#[test]
fn recorded_forces_follow_the_profile_through_the_torque_conversion() {
    let mut rig = Rig::new(&cfg(), &[], Some(0.5));
    let _ = rig.run_until_done(Duration::from_secs(3));
    let late: Vec<_> = rig.samples.iter().filter(|s| s.t.0 > 0.2).collect();
    assert!(!late.is_empty());
    for s in late {
        // 300 N → 300·0.15/(160·0.6) = 0.46875 N·m → 327.8 ‰ of 1.43 N·m → 328 ‰ → 300.3 N.
        assert!((s.drive.left.0 - 300.0).abs() < 1.0, "{s:?}");
        assert!((s.drive.right.0 - 500.0).abs() < 1.0, "{s:?}");
        // The command recorded is what was sent: the forces of the rounded torques.
        assert_eq!(s.command, Some(TrackCommand::Forces(s.drive)), "{s:?}");
    }
    let t: Vec<f64> = rig.samples.iter().map(|s| s.t.0).collect();
    assert!(
        t.windows(2).all(|w| w[1] > w[0]),
        "strictly increasing time"
    );
}

#[test]
fn dead_reckoning_is_used_and_marked_without_a_navigation_node() {
    let mut c = cfg();
    c.nodes.navigation = None;
    let mut rig = Rig::new(&c, &[], Some(1.0));
    let report = rig.run_until_done(Duration::from_secs(3));
    assert!(matches!(report.reason, StopReason::Completed), "{report:?}");
    assert_eq!(report.pose, PoseSource::DeadReckoning);
    let last = rig.samples.last().unwrap();
    let truth = rig.emu.reading().state;
    assert!(
        (last.state.x.0 - truth.x.0).abs() < 0.02,
        "{:?} vs {truth:?}",
        last.state
    );
    assert!((last.state.theta.0 - truth.theta.0).abs() < 0.02);
}

#[test]
fn profile_torque_mode_also_runs() {
    let mut c = cfg();
    c.drive.torque_mode = TorqueMode::Profile;
    let mut rig = Rig::new(&c, &[], Some(0.5));
    let report = rig.run_until_done(Duration::from_secs(3));
    assert!(matches!(report.reason, StopReason::Completed), "{report:?}");
    assert_eq!(rig.emu.drive(Side::Left).dictionary().get(0x6060, 0), 4);
}

#[test]
fn commands_are_clamped_to_the_configured_limits() {
    let mut c = cfg();
    c.drive.max_track_force_n = 200.0;
    let mut rig = Rig::new(&c, &[], Some(0.5));
    let report = rig.run_until_done(Duration::from_secs(3));
    assert!(report.clamped_cycles > 0);
    for s in &rig.samples {
        assert!(s.drive.left.0.abs() <= 200.0 + 1.0 && s.drive.right.0.abs() <= 200.0 + 1.0);
    }
    let mut c = cfg();
    c.drive.torque_limit_permille = 100;
    let mut rig = Rig::new(&c, &[], Some(0.5));
    let _ = rig.run_until_done(Duration::from_secs(3));
    assert!(rig.last_torques().iter().all(|t| t.abs() <= 100));
    assert_eq!(rig.emu.drive(Side::Left).dictionary().get(0x6072, 0), 100);
}

#[test]
fn ctrl_c_stops_with_zero_torque_quick_stop_disable_and_pre_operational() {
    let mut rig = Rig::new(&cfg(), &[], None);
    rig.run_until_phase(Phase::Run, Duration::from_secs(2));
    rig.run_for(Duration::from_millis(300));
    let now = rig.now;
    rig.gw.stop(now, StopReason::Shutdown);
    let report = rig.run_until_done(Duration::from_secs(1));
    assert!(matches!(report.reason, StopReason::Shutdown));
    assert_eq!(rig.last_torques().last(), Some(&0));
    assert!(
        report
            .stop_log
            .iter()
            .any(|l| l.contains("quick stop confirmed")),
        "{:?}",
        report.stop_log
    );
    assert!(
        report
            .stop_log
            .iter()
            .any(|l| l.contains("disabled (switch on disabled")),
        "{:?}",
        report.stop_log
    );
    rig.assert_safe_state(&report);
    assert_eq!(
        rig.emu.drive(Side::Left).nmt(),
        crate::protocol::canopen::NmtState::PreOperational
    );
}

#[test]
fn an_outside_error_stops_safely() {
    let mut rig = Rig::new(&cfg(), &[], None);
    rig.run_until_phase(Phase::Run, Duration::from_secs(2));
    let now = rig.now;
    rig.gw.stop(now, StopReason::Error("disk full".into()));
    let report = rig.run_until_done(Duration::from_secs(1));
    assert_eq!(report.reason.kind(), "error");
    rig.assert_safe_state(&report);
}

#[test]
fn lost_drive_heartbeat_stops_both_tracks() {
    let mut rig = Rig::new(&cfg(), &["heartbeat-stop:right@0.3"], None);
    let report = rig.run_until_done(Duration::from_secs(3));
    match report.reason {
        StopReason::HeartbeatLost {
            node,
            never_received,
        } => {
            assert_eq!(node.get(), 2);
            assert!(!never_received);
        }
        ref r => panic!("{r:?}"),
    }
    rig.assert_safe_state(&report);
}

#[test]
fn a_drive_that_never_sends_a_heartbeat_is_flagged() {
    let mut rig = Rig::new(&cfg(), &["no-heartbeat:left"], None);
    let report = rig.run_until_done(Duration::from_secs(3));
    match report.reason {
        StopReason::HeartbeatLost {
            node,
            never_received,
        } => {
            assert_eq!(node.get(), 1);
            assert!(never_received);
        }
        ref r => panic!("{r:?}"),
    }
    assert_eq!(report.reason.to_string(), "drive 1 never sent a heartbeat");
    rig.assert_safe_state(&report);
}

#[test]
fn drive_fault_emcy_stops_both_tracks() {
    let mut rig = Rig::new(&cfg(), &["drive-fault:left@0.2"], None);
    let report = rig.run_until_done(Duration::from_secs(3));
    match report.reason {
        StopReason::DriveFault { node, code, .. } => {
            assert_eq!(node.get(), 1);
            assert_eq!(code, 0x2310);
        }
        ref r => panic!("{r:?}"),
    }
    assert!(report.reason.to_string().contains("EMCY 0x2310"));
    assert_eq!(rig.emu.drive(Side::Left).state(), Cia402State::Fault);
    rig.assert_safe_state(&report);
}

#[test]
fn stale_feedback_stops_both_tracks() {
    let mut rig = Rig::new(&cfg(), &["stale-feedback:right@0.2"], None);
    let report = rig.run_until_done(Duration::from_secs(3));
    match report.reason {
        StopReason::StaleFeedback { node, age } => {
            assert_eq!(node.get(), 2);
            assert!(age > Duration::from_millis(50));
        }
        ref r => panic!("{r:?}"),
    }
    rig.assert_safe_state(&report);
}

#[test]
fn a_silent_drive_is_caught_and_stops_itself() {
    let mut rig = Rig::new(&cfg(), &["silence:left@0.2"], None);
    let report = rig.run_until_done(Duration::from_secs(3));
    assert!(
        matches!(
            report.reason,
            StopReason::StaleFeedback { .. } | StopReason::HeartbeatLost { .. }
        ),
        "{report:?}"
    );
    assert!(
        report.stop_log.iter().any(|l| l.contains("NOT confirmed")),
        "{:?}",
        report.stop_log
    );
    // The cut-off drive quick-stops on its own when the gateway heartbeat vanishes.
    rig.run_for(Duration::from_millis(400));
    let left = rig.emu.drive(Side::Left);
    assert_eq!(left.applied_torque(), 0);
    assert_eq!(rig.emu.drive(Side::Right).applied_torque(), 0);
}

#[test]
fn bus_off_stops_and_the_bus_is_restarted_as_configured() {
    let mut rig = Rig::new(&cfg(), &[], None);
    rig.run_until_phase(Phase::Run, Duration::from_secs(2));
    rig.run_for(Duration::from_millis(200));
    rig.hub.inject_bus_off();
    let report = rig.run_until_done(Duration::from_secs(2));
    assert!(matches!(report.reason, StopReason::BusOff), "{report:?}");
    assert!(!rig.hub.is_bus_off(), "restarted after bus_off_restart_ms");
    rig.run_for(Duration::from_millis(300));
    rig.assert_safe_state(&report);
}

#[test]
fn bus_off_without_restart_leaves_the_drives_to_their_watchdog() {
    let mut c = cfg();
    c.bus.bus_off_restart_ms = 0;
    let mut rig = Rig::new(&c, &[], None);
    rig.run_until_phase(Phase::Run, Duration::from_secs(2));
    rig.hub.inject_bus_off();
    let report = rig.run_until_done(Duration::from_secs(2));
    assert!(matches!(report.reason, StopReason::BusOff));
    assert!(rig.hub.is_bus_off());
    assert!(report.stop_log.iter().any(|l| l.contains("NOT confirmed")));
}

#[test]
fn drives_quick_stop_when_the_gateway_disappears() {
    let mut rig = Rig::new(&cfg(), &[], None);
    rig.run_until_phase(Phase::Run, Duration::from_secs(2));
    rig.run_for(Duration::from_millis(300));
    assert!(rig.emu.drive(Side::Left).applied_torque() > 0);
    rig.gateway_alive = false;
    // 0x1016 = 200 ms; the RPDO event timer (100 ms) fires first.
    for _ in 0..(400 * 2) {
        rig.step();
    }
    for side in [Side::Left, Side::Right] {
        let d = rig.emu.drive(side);
        assert_eq!(d.applied_torque(), 0);
        assert_ne!(d.state(), Cia402State::OperationEnabled);
    }
}

#[test]
fn heartbeat_watchdog_alone_quick_stops_the_drives() {
    let mut c = cfg();
    c.timing.rpdo_timeout_ms = 0;
    let mut rig = Rig::new(&c, &[], None);
    rig.run_until_phase(Phase::Run, Duration::from_secs(2));
    rig.run_for(Duration::from_millis(100));
    rig.gateway_alive = false;
    for _ in 0..(150 * 2) {
        rig.step();
    }
    // 150 ms: still within the 200 ms consumer time, but no commands: torque holds.
    assert_eq!(
        rig.emu.drive(Side::Left).state(),
        Cia402State::OperationEnabled
    );
    for _ in 0..(80 * 2) {
        rig.step();
    }
    let s = rig.emu.drive(Side::Left).state();
    assert!(
        matches!(
            s,
            Cia402State::QuickStopActive | Cia402State::SwitchOnDisabled
        ),
        "{s}"
    );
}

#[test]
fn wrong_sdo_replies_fail_setup_with_a_protocol_error() {
    let mut rig = Rig::new(&cfg(), &["wrong-sdo:right"], None);
    let report = rig.run_until_done(Duration::from_secs(3));
    match &report.reason {
        StopReason::SetupFailed(CanError::Sdo(SdoError::Protocol { node, .. })) => {
            assert_eq!(node.get(), 2)
        }
        r => panic!("{r:?}"),
    }
}

#[test]
fn silent_sdo_server_times_out_with_an_abort() {
    let mut rig = Rig::new(&cfg(), &["sdo-silent:left"], None);
    let report = rig.run_until_done(Duration::from_secs(3));
    match &report.reason {
        StopReason::SetupFailed(CanError::Sdo(SdoError::Timeout { node, index, .. })) => {
            assert_eq!(node.get(), 1);
            assert_eq!(*index, 0x1000);
        }
        r => panic!("{r:?}"),
    }
    assert!(
        rig.sent_by_gateway.iter().any(|f| f.id() == 0x601
            && f.data()[0] == 0x80
            && f.data()[4..8] == 0x0504_0000u32.to_le_bytes()),
        "abort 0x05040000 sent"
    );
}

#[test]
fn missing_drive_fails_with_no_boot_up() {
    let mut c = cfg();
    c.nodes.right = 9;
    let mut rig = Rig::new(&cfg(), &[], None);
    rig.gw = Gateway::new(&c, Box::new(|_| DriveForces::default()), None).unwrap();
    let report = rig.run_until_done(Duration::from_secs(3));
    match &report.reason {
        StopReason::SetupFailed(CanError::NoBootUp { node, .. }) => assert_eq!(node.get(), 9),
        r => panic!("{r:?}"),
    }
}

#[test]
fn a_second_run_reconfigures_after_the_first() {
    let mut rig = Rig::new(&cfg(), &[], Some(0.3));
    let r1 = rig.run_until_done(Duration::from_secs(3));
    assert!(matches!(r1.reason, StopReason::Completed));
    rig.gw = Gateway::new(
        &cfg(),
        Box::new(|_| DriveForces::default()),
        Some(Seconds(0.3)),
    )
    .unwrap();
    let r2 = rig.run_until_done(Duration::from_secs(3));
    assert!(matches!(r2.reason, StopReason::Completed), "{r2:?}");
}

#[test]
fn speed_feedback_matches_the_plant_in_every_velocity_unit() {
    // (0x60A9 of the emulated drives, 0 = absent; the gateway's drive.velocity_unit_rpm).
    // A drive's 0x60A9 wins over the configured unit, which only applies without it.
    for (si_unit, configured) in [
        (crate::config::SI_UNIT_RPM, 1.0),
        (0xFDB4_4700, 1.0), // 0.001 rpm, configured unit wrong: 0x60A9 must be read
        (0x00B4_0300, 1.0), // rev/s
        (0, 1.0),
        (0, 0.1),
    ] {
        let mut c = cfg();
        c.emulator.si_unit_velocity = si_unit;
        c.drive.velocity_unit_rpm = configured;
        let mut rig = Rig::new(&c, &[], None);
        rig.run_until_phase(Phase::Run, Duration::from_secs(2));
        // Steady state (the rig's plant settles in about 0.05 s).
        rig.run_for(Duration::from_millis(800));
        assert_eq!(rig.gw.phase(), Phase::Run);
        let s = rig.samples.last().unwrap();
        let tracks = s.tracks.unwrap();
        let truth_r = rig.emu.reading().right.speed.0 * c.drive.sprocket_radius_m;
        assert!(truth_r > 0.02, "the track moves: {truth_r}");
        // One unit of velocity actual as belt speed, the resolution of the feedback.
        let rpm_per_unit = if si_unit == 0 {
            configured
        } else {
            crate::config::velocity_unit_rpm(si_unit).unwrap()
        };
        let quantum = rpm_per_unit * TAU / 60.0 / c.drive.gear_ratio * c.drive.sprocket_radius_m;
        assert!(
            (tracks.right.belt_speed.0 - truth_r).abs() <= quantum + SPEED_TOL,
            "0x60A9 {si_unit:#010x}, configured {configured}: {} vs {truth_r}",
            tracks.right.belt_speed.0
        );
    }
}

#[test]
fn a_boot_up_during_configuration_restarts_that_drives_configuration() {
    let (mut gw, sent) = configuring_gateway();
    let t = Duration::from_millis(1);
    // The drive answers the request from before its boot-up late, after the boot-up (as
    // seen over vcan on a loaded host): that answer must not be taken for the new request.
    let stale = Frame::new(0x581, &[0x43, 0x00, 0x10, 0x00, 0x92, 0x01, 0x02, 0x00]).unwrap();
    for k in 1..=crate::master::gateway::MAX_CONFIG_RESTARTS {
        let now = sent + t * k;
        gw.handle(now, &boot_up(1));
        assert_eq!(gw.phase(), Phase::Configure);
        let waiting = to_node1(gw.drain().frames);
        assert!(
            waiting.is_empty(),
            "no new request while one is out: {waiting:?}"
        );
        gw.handle(now, &stale);
        let again = to_node1(gw.drain().frames);
        // Only now does the configuration start over at 0x1000, one request at a time.
        assert_eq!(again.len(), 1, "{again:?}");
        assert_eq!(again[0], "601#4000100000000000");
    }
    gw.handle(sent + t * 10, &boot_up(1));
    assert!(gw.is_done());
    let report = gw.take_report().unwrap();
    assert_eq!(report.reason.kind(), "drive-nmt");
}

#[test]
fn a_boot_up_with_a_request_never_answered_restarts_after_its_timeout() {
    let (mut gw, sent) = configuring_gateway();
    let t = Duration::from_millis(1);
    gw.handle(sent + t, &boot_up(1));
    // Drive 2 answers and goes on with its configuration.
    let reply = Frame::new(0x582, &[0x43, 0x00, 0x10, 0x00, 0x92, 0x01, 0x02, 0x00]).unwrap();
    gw.handle(sent + t, &reply);
    gw.poll(sent + cfg().sdo_timeout() - t);
    let waiting = to_node1(gw.drain().frames);
    assert!(waiting.is_empty(), "waits for the old request: {waiting:?}");
    gw.poll(sent + cfg().sdo_timeout());
    let frames = to_node1(gw.drain().frames);
    // The old request is aborted (0x05040000 SDO timeout), then the configuration
    // starts over; the setup does not fail.
    assert_eq!(
        frames,
        ["601#8000100000000405", "601#4000100000000000"],
        "{frames:?}"
    );
    assert_eq!(gw.phase(), Phase::Configure);
}

/// The SDO requests to node 1 among `frames`, in candump spelling.
fn to_node1(frames: Vec<Frame>) -> Vec<String> {
    frames
        .iter()
        .filter(|f| f.id() == 0x601)
        .map(Frame::to_candump)
        .collect()
}

fn boot_up(n: u8) -> Frame {
    Message::Heartbeat {
        node: crate::protocol::frame::NodeId::new(u32::from(n)).unwrap(),
        state: crate::protocol::canopen::NmtState::BootUp,
    }
    .encode()
}

/// A gateway whose drives booted, with the first SDO request (device type 0x1000) to
/// each drive outstanding; returns it and the time the requests were sent.
fn configuring_gateway() -> (Gateway, Duration) {
    let c = cfg();
    let mut gw = Gateway::new(&c, Box::new(|_| DriveForces::default()), None).unwrap();
    let t = Duration::from_millis(1);
    gw.poll(Duration::ZERO);
    gw.drain();
    for n in [1, 2, 3] {
        gw.handle(t, &boot_up(n));
    }
    gw.poll(t + crate::master::gateway::BOOT_SETTLE);
    assert_eq!(gw.phase(), Phase::Configure);
    let first = gw.drain().frames;
    assert!(
        first
            .iter()
            .any(|f| f.to_candump() == "601#4000100000000000"),
        "{first:?}"
    );
    (gw, t + crate::master::gateway::BOOT_SETTLE)
}

/// Wake-ups the real-time emulator loop may take per second of idle bus: one plant
/// catch-up per [`crate::device::emulator::PLANT_MAX_LAG`] (10/s), plus a little slack.
const IDLE_WAKEUPS_PER_S: u64 = 12;

#[tokio::test(start_paused = true)]
async fn an_idle_emulator_sleeps_until_its_deadlines_instead_of_ticking() {
    let c = cfg();
    let hub = LoopbackHub::new();
    let emu_bus = hub.endpoint();
    let mut watcher = hub.endpoint();
    let emu = VehicleEmulator::new(&c, FirstOrderPlant::new(&c), &[]).unwrap();
    let report = crate::device::run::run_emulator(
        emu_bus,
        emu,
        Some(Duration::from_secs(10)),
        std::future::pending(),
    )
    .await
    .unwrap();
    // Ten seconds of an idle bus: the plant's catch-ups, not a 1 ms tick (10 000).
    assert!(
        (90..=10 * IDLE_WAKEUPS_PER_S).contains(&report.wakeups),
        "{report:?}"
    );
    // The boot-up frames of both drives and the navigation node, nothing else.
    assert_eq!(report.sent, 3, "{report:?}");
    let mut boot = Vec::new();
    while let Some(f) = watcher.try_recv().unwrap() {
        boot.push(f.to_candump());
    }
    assert_eq!(boot, ["701#00", "702#00", "703#00"]);
}

#[tokio::test(start_paused = true)]
async fn an_event_driven_emulator_keeps_the_heartbeat_period() {
    const PERIOD_MS: u64 = 50;
    const TOL: Duration = Duration::from_millis(1);
    let c = cfg();
    let hub = LoopbackHub::new();
    let emu_bus = hub.endpoint();
    let mut master = hub.endpoint();
    let emu = VehicleEmulator::new(&c, FirstOrderPlant::new(&c), &[]).unwrap();
    let run = tokio::spawn(crate::device::run::run_emulator(
        emu_bus,
        emu,
        Some(Duration::from_secs(2)),
        std::future::pending(),
    ));
    let node = crate::protocol::frame::NodeId::new(1).unwrap();
    let write = Message::SdoRequest(
        node,
        crate::protocol::canopen::SdoRequest::Download {
            index: 0x1017,
            subindex: 0,
            data: (PERIOD_MS as u32).to_le_bytes(),
            size: 2,
        },
    );
    tokio::time::sleep(Duration::from_millis(10)).await;
    master.send(&write.encode()).unwrap();
    let start = tokio::time::Instant::now();
    let mut beats = Vec::new();
    while start.elapsed() < Duration::from_secs(1) {
        let f = tokio::time::timeout(Duration::from_millis(200), master.recv())
            .await
            .expect("a frame within 200 ms")
            .unwrap();
        if f.to_candump() == "701#7F" {
            beats.push(start.elapsed());
        }
    }
    assert!((19..=21).contains(&beats.len()), "{beats:?}");
    for w in beats.windows(2) {
        let gap = w[1] - w[0];
        assert!(
            gap.abs_diff(Duration::from_millis(PERIOD_MS)) <= TOL,
            "{beats:?}"
        );
    }
    let report = run.await.unwrap().unwrap();
    // About 40 heartbeats and 20 plant catch-ups in 2 s, far from 2000 ticks.
    assert!(
        report.wakeups < 2 * (IDLE_WAKEUPS_PER_S + 1000 / PERIOD_MS),
        "{report:?}"
    );
}

fn nav_heartbeat_cfg() -> GatewayConfig {
    let mut c = cfg();
    c.timing.navigation_heartbeat_ms = 50;
    c.timing.navigation_heartbeat_timeout_ms = 200;
    c
}

/// The navigation node's heartbeats (0x703 with a state other than boot-up).
fn is_nav_heartbeat(f: &Frame) -> bool {
    f.id() == 0x703 && f.data() != [0x00]
}

#[test]
fn a_lost_navigation_heartbeat_stops_the_run_when_watched() {
    let c = nav_heartbeat_cfg();
    let mut rig = Rig::new(&c, &[], None);
    rig.run_until_phase(Phase::Run, Duration::from_secs(2));
    // Configured by SDO: 0x1017 = 50 ms on node 3.
    assert!(
        rig.sent_by_gateway
            .iter()
            .any(|f| f.to_candump() == "603#2B17100032000000"),
        "navigation 0x1017 written"
    );
    rig.run_for(Duration::from_millis(500));
    assert_eq!(rig.gw.phase(), Phase::Run, "heartbeats arrive: no stop");
    let cut = rig.now;
    rig.drop = Some(Box::new(move |t, f| t >= cut && is_nav_heartbeat(f)));
    let report = rig.run_until_done(Duration::from_secs(1));
    assert!(
        matches!(
            report.reason,
            StopReason::NavigationHeartbeatLost {
                never_received: false,
                ..
            }
        ),
        "{report:?}"
    );
    assert_eq!(report.reason.kind(), "heartbeat-lost");
    assert_eq!(
        report.reason.to_string(),
        "navigation node 3 heartbeat lost"
    );
    rig.assert_safe_state(&report);
    // Every sample up to the stop still has the navigation pose the recording declares.
    assert_eq!(rig.gw.pose_source(), PoseSource::Navigation);
}

#[test]
fn a_navigation_node_that_never_sends_a_heartbeat_is_flagged() {
    let c = nav_heartbeat_cfg();
    let mut rig = Rig::new(&c, &[], None);
    rig.drop = Some(Box::new(|_, f| is_nav_heartbeat(f)));
    let report = rig.run_until_done(Duration::from_secs(3));
    assert_eq!(
        report.reason.to_string(),
        "navigation node 3 never sent a heartbeat",
        "{report:?}"
    );
    rig.assert_safe_state(&report);
}

#[test]
fn the_navigation_heartbeat_is_not_watched_unless_configured() {
    let mut rig = Rig::new(&cfg(), &[], Some(1.0));
    rig.drop = Some(Box::new(|_, f| is_nav_heartbeat(f)));
    let report = rig.run_until_done(Duration::from_secs(3));
    assert!(matches!(report.reason, StopReason::Completed), "{report:?}");
    assert!(
        !rig.sent_by_gateway.iter().any(|f| f.id() == 0x603),
        "no SDO to the navigation node"
    );
}

#[test]
fn navigation_heartbeat_settings_are_validated() {
    let mut c = nav_heartbeat_cfg();
    c.timing.navigation_heartbeat_timeout_ms = 50;
    assert!(c.validate().is_err(), "timeout must exceed the period");
    let mut c = nav_heartbeat_cfg();
    c.nodes.navigation = None;
    assert!(c.validate().is_err(), "needs a navigation node");
}

// ---- Velocity mode (cyclic synchronous velocity, mode 9) ----

/// Recorded force tolerance \[N\]: torque actual has a resolution of 1 ‰ of the rated
/// 1.43 N·m, 0.92 N of track force through the default drive train.
const FORCE_TOL: f64 = 1.0;

#[test]
fn velocity_mode_writes_mode_9_and_maps_target_velocity_and_torque_actual() {
    let mut rig = Rig::velocity(&velocity_cfg(), &[], Some(0.5));
    rig.run_until_phase(Phase::Run, Duration::from_secs(2));
    let sdo: Vec<String> = rig
        .sent_by_gateway
        .iter()
        .filter(|f| f.id() == 0x601)
        .map(Frame::to_candump)
        .collect();
    for (want, what) in [
        ("601#23FF600000000000", "0x60FF target velocity = 0"),
        (
            "601#2F60600009000000",
            "0x6060 = 9 (cyclic synchronous velocity)",
        ),
        ("601#2FC2600105000000", "0x60C2 interpolation period 5 ms"),
        ("601#2300160110004060", "RPDO1 entry 1: controlword 0x6040"),
        (
            "601#230016022000FF60",
            "RPDO1 entry 2: target velocity 0x60FF, 32 bits",
        ),
        ("601#2F00140201000000", "RPDO1 latched at SYNC (type 1)"),
        (
            "601#23001A0210007760",
            "TPDO1 entry 2: torque actual 0x6077",
        ),
        (
            "601#23011A0220006C60",
            "TPDO2 entry 2: velocity actual 0x606C",
        ),
    ] {
        assert!(
            sdo.iter().any(|s| s == want),
            "{what}: {want} not in {sdo:?}"
        );
    }
    assert!(
        !sdo.iter().any(|s| s.starts_with("601#2B717000")),
        "no target torque in velocity mode: {sdo:?}"
    );
    for side in [Side::Left, Side::Right] {
        let d = rig.emu.drive(side);
        assert_eq!(d.state(), Cia402State::OperationEnabled);
        assert_eq!(d.mode(), 9, "0x6061 reports the mode");
        assert_eq!(d.dictionary().get(0x1600, 2), 0x60FF_0020);
    }
    // The enable sequence ran with target velocity 0, in 6-byte RPDOs.
    let rpdos: Vec<&Frame> = rig
        .sent_by_gateway
        .iter()
        .filter(|f| f.id() == 0x201)
        .collect();
    assert!(rpdos.len() >= 3 && rpdos.iter().all(|f| f.len() == 6));
    assert!(rig.velocities(1).iter().all(|&v| v == 0));
    let cws: Vec<u16> = rpdos
        .iter()
        .map(|f| u16::from_le_bytes([f.data()[0], f.data()[1]]))
        .collect();
    for cw in [0x0006, 0x0007, 0x000F] {
        assert!(cws.contains(&cw), "controlword {cw:#06x} in {cws:04x?}");
    }
}

#[test]
fn velocity_mode_holds_the_commanded_belt_speeds_and_records_the_forces_applied() {
    let c = velocity_cfg();
    let mut rig = Rig::velocity(&c, &[], Some(1.0));
    let report = rig.run_until_done(Duration::from_secs(3));
    assert!(matches!(report.reason, StopReason::Completed), "{report:?}");
    assert!(report.cycles >= 199, "{report:?}");
    assert!(report.missed_feedback <= 2, "{report:?}");
    assert_eq!(report.clamped_cycles, 0);
    // One unit of 0x60FF / 0x606C (1 rpm at the motor): the command's resolution.
    let q = speed_quantum(&c, 1.0);
    let r = c.drive.sprocket_radius_m;
    let late: Vec<_> = rig.samples.iter().filter(|s| s.t.0 > 0.3).collect();
    assert!(late.len() > 100);
    for s in late {
        let tr = s.tracks.unwrap();
        assert!((tr.left.belt_speed.0 - SPEED_L).abs() <= q, "{s:?}");
        assert!((tr.right.belt_speed.0 - SPEED_R).abs() <= q, "{s:?}");
        // The force the rig's plant needs to hold a belt speed (B ω / r), as the
        // drives reported it in torque actual.
        let hold = |v: f64| B * (v / r) / r;
        assert!(
            (s.drive.left.0 - hold(tr.left.belt_speed.0)).abs() < FORCE_TOL,
            "{s:?}"
        );
        assert!(
            (s.drive.right.0 - hold(tr.right.belt_speed.0)).abs() < FORCE_TOL,
            "{s:?}"
        );
    }
    let last = rig.samples.last().unwrap();
    assert!(last.state.omega.0 > 0.0, "faster right belt: turns left");
    assert!(
        report
            .stop_log
            .iter()
            .any(|l| l == "drive 1: zero velocity sent"),
        "{:?}",
        report.stop_log
    );
    rig.assert_safe_state(&report);
}

#[test]
fn belt_speeds_become_target_velocities_with_inversion_unit_and_clamping() {
    // Motor rpm = v / 0.15 m · 160 · 60 / 2π: 0.02 m/s → 203.72, 0.04 → 407.44,
    // 0.03 → 305.58 rpm.
    struct Case {
        invert_left: bool,
        si_unit: u32,
        max_belt_speed_mps: f64,
        want: [i32; 2],
        clamped: bool,
    }
    for case in [
        Case {
            invert_left: false,
            si_unit: crate::config::SI_UNIT_RPM,
            max_belt_speed_mps: 0.45,
            want: [204, 407],
            clamped: false,
        },
        Case {
            invert_left: true,
            si_unit: crate::config::SI_UNIT_RPM,
            max_belt_speed_mps: 0.45,
            want: [-204, 407],
            clamped: false,
        },
        Case {
            invert_left: false,
            si_unit: 0xFDB4_4700, // 0.001 rpm, read from 0x60A9
            max_belt_speed_mps: 0.45,
            want: [203_718, 407_437],
            clamped: false,
        },
        Case {
            invert_left: false,
            si_unit: crate::config::SI_UNIT_RPM,
            max_belt_speed_mps: 0.03,
            want: [204, 306],
            clamped: true,
        },
    ] {
        let mut c = velocity_cfg();
        c.drive.invert_left = case.invert_left;
        c.emulator.si_unit_velocity = case.si_unit;
        c.drive.max_belt_speed_mps = case.max_belt_speed_mps;
        let mut rig = Rig::velocity(&c, &[], None);
        rig.run_until_phase(Phase::Run, Duration::from_secs(2));
        rig.run_for(Duration::from_millis(400));
        let got = [1, 2].map(|n| *rig.velocities(n).last().unwrap());
        assert_eq!(got, case.want, "invert {}", case.invert_left);
        // Feedback and recorded force are back in the vehicle's sign convention.
        let s = rig.samples.last().unwrap();
        let tr = s.tracks.unwrap();
        assert!((tr.left.belt_speed.0 - SPEED_L).abs() < 1e-3, "{s:?}");
        assert!(s.drive.left.0 > 0.0, "forward force on the left: {s:?}");
        assert!(
            rig.emu.reading().left.speed.0 > 0.0,
            "the left belt runs forward"
        );
        let right = SPEED_R.min(case.max_belt_speed_mps);
        assert!((tr.right.belt_speed.0 - right).abs() < 1e-3, "{s:?}");
        // The command recorded is the belt speeds sent, after the clamping.
        assert_eq!(
            s.command,
            Some(TrackCommand::from_values(
                CommandMode::Velocity,
                SPEED_L,
                right
            )),
            "{s:?}"
        );
        let now = rig.now;
        rig.gw.stop(now, StopReason::Shutdown);
        let report = rig.run_until_done(Duration::from_secs(1));
        assert_eq!(report.clamped_cycles > 0, case.clamped, "{report:?}");
    }
}

#[test]
fn a_profile_of_the_other_kind_than_drive_command_is_a_setup_error() {
    let forces = || Box::new(|_: Seconds| DriveForces::default());
    let mut c = cfg();
    c.drive.command = Some(CommandMode::Velocity);
    match Gateway::new(&c, forces(), None) {
        Err(e @ CanError::ProfileMismatch { .. }) => assert_eq!(
            e.to_string(),
            "the drive profile gives track forces (torque mode) but drive.command = \"velocity\" commands belt speeds"
        ),
        other => panic!("{:?}", other.err()),
    }
    c.drive.command = Some(CommandMode::Torque);
    assert!(matches!(
        Gateway::new(&c, speed_profile(), None).err(),
        Some(CanError::ProfileMismatch {
            profile: CommandMode::Velocity,
            config: CommandMode::Torque
        })
    ));
    // Unset, the profile decides, and the configuration in use says so.
    let gw = Gateway::new(&cfg(), speed_profile(), None).unwrap();
    assert_eq!(gw.command_mode(), CommandMode::Velocity);
    assert_eq!(gw.config().drive.command, Some(CommandMode::Velocity));
    let gw = Gateway::new(&cfg(), forces(), None).unwrap();
    assert_eq!(gw.command_mode(), CommandMode::Torque);
}

/// Claims belt speeds, gives forces after 0.2 s.
struct Turncoat;

impl DriveProfile for Turncoat {
    fn mode(&self) -> CommandMode {
        CommandMode::Velocity
    }

    fn setpoint(&mut self, t: Seconds) -> TrackCommand {
        if t.0 < 0.2 {
            TrackCommand::BeltSpeeds(BeltSpeeds::default())
        } else {
            TrackCommand::Forces(DriveForces::default())
        }
    }
}

#[test]
fn a_profile_that_changes_kind_during_the_run_stops_it_safely() {
    let mut rig = Rig::with_profile(&cfg(), &[], None, Box::new(Turncoat));
    let report = rig.run_until_done(Duration::from_secs(3));
    assert_eq!(report.reason.kind(), "error", "{report:?}");
    assert!(
        report.reason.to_string().contains("gives track forces"),
        "{}",
        report.reason
    );
    rig.assert_safe_state(&report);
}

#[derive(Clone, Copy, Debug)]
enum Trigger {
    Fault(&'static str),
    CtrlC,
    OutsideError,
    BusOff,
}

#[test]
fn every_safety_stop_path_also_stops_velocity_mode_safely() {
    for (trigger, kind) in [
        (Trigger::Fault("drive-fault:left@0.2"), "drive-fault"),
        (Trigger::Fault("heartbeat-stop:right@0.3"), "heartbeat-lost"),
        (Trigger::Fault("no-heartbeat:left"), "heartbeat-lost"),
        (Trigger::Fault("stale-feedback:right@0.2"), "stale-feedback"),
        (Trigger::Fault("sdo-silent:left"), "setup-failed"),
        (Trigger::Fault("wrong-sdo:right"), "setup-failed"),
        (Trigger::CtrlC, "shutdown"),
        (Trigger::OutsideError, "error"),
        (Trigger::BusOff, "bus-off"),
    ] {
        let faults: Vec<&str> = match trigger {
            Trigger::Fault(f) => vec![f],
            _ => vec![],
        };
        let mut rig = Rig::velocity(&velocity_cfg(), &faults, None);
        if !matches!(trigger, Trigger::Fault(_)) {
            rig.run_until_phase(Phase::Run, Duration::from_secs(2));
            rig.run_for(Duration::from_millis(300));
            let now = rig.now;
            match trigger {
                Trigger::CtrlC => rig.gw.stop(now, StopReason::Shutdown),
                Trigger::OutsideError => rig.gw.stop(now, StopReason::Error("disk full".into())),
                _ => rig.hub.inject_bus_off(),
            }
        }
        let report = rig.run_until_done(Duration::from_secs(3));
        assert_eq!(report.reason.kind(), kind, "{trigger:?}: {report:?}");
        if kind != "setup-failed" {
            assert!(rig.velocities(1).iter().any(|&v| v != 0), "{trigger:?} ran");
            assert!(
                report
                    .stop_log
                    .iter()
                    .any(|l| l.ends_with("zero velocity sent")),
                "{trigger:?}: {:?}",
                report.stop_log
            );
        }
        if !matches!(trigger, Trigger::BusOff) {
            // On the bus: zero velocity with operation enabled, then quick stop, and no
            // speed other than 0 after the zero.
            for node in [1u32, 2] {
                let cmds: Vec<(u16, i32)> = rig
                    .sent_by_gateway
                    .iter()
                    .filter(|f| f.id() == 0x200 + node)
                    .filter_map(|f| crate::protocol::canopen::VelocityCommand::decode(f).ok())
                    .map(|c| (c.controlword, c.target_velocity))
                    .collect();
                let Some(q) = cmds.iter().position(|&(cw, _)| cw == 0x0002) else {
                    assert_eq!(kind, "setup-failed", "{trigger:?}: no quick stop: {cmds:?}");
                    continue;
                };
                assert_eq!(
                    cmds[q - 1],
                    (0x000F, 0),
                    "{trigger:?}: zero before quick stop"
                );
                assert!(
                    cmds[q..].iter().all(|&(_, v)| v == 0),
                    "{trigger:?}: {cmds:?}"
                );
            }
        }
        // Whatever the gateway reached, the drives' own watchdogs finish the job.
        rig.run_for(Duration::from_millis(300));
        rig.assert_safe_state(&report);
    }
}

#[test]
fn a_drive_without_cyclic_synchronous_velocity_fails_setup_with_its_sdo_abort() {
    let mut rig = Rig::velocity(&velocity_cfg(), &[], None);
    // The right drive refuses 0x6060 = 9 as a real drive without CSV does: the write's
    // acknowledgement becomes abort 0x06090030 "value range of parameter exceeded".
    rig.rewrite = Some(Box::new(|f: &Frame| {
        if f.id() == 0x582 && f.data()[..4] == [0x60, 0x60, 0x60, 0x00] {
            Frame::new(0x582, &[0x80, 0x60, 0x60, 0x00, 0x30, 0x00, 0x09, 0x06]).unwrap()
        } else {
            *f
        }
    }));
    let report = rig.run_until_done(Duration::from_secs(3));
    match &report.reason {
        StopReason::SetupFailed(CanError::Sdo(SdoError::Abort {
            node,
            index: 0x6060,
            code,
            ..
        })) => {
            assert_eq!(node.get(), 2);
            assert_eq!(code.0, 0x0609_0030);
        }
        r => panic!("{r:?}"),
    }
    assert!(
        report
            .reason
            .to_string()
            .contains("value range of parameter exceeded"),
        "{}",
        report.reason
    );
    assert!(rig.velocities(2).is_empty(), "never enabled");
    rig.assert_safe_state(&report);
}

#[test]
fn velocity_drives_stop_their_belts_when_the_gateway_disappears() {
    let mut rig = Rig::velocity(&velocity_cfg(), &[], None);
    rig.run_until_phase(Phase::Run, Duration::from_secs(2));
    rig.run_for(Duration::from_millis(300));
    assert!(rig.emu.drive(Side::Left).applied_velocity().unwrap() > 0);
    rig.gateway_alive = false;
    // RPDO event timer 100 ms, then 300 ms for the free belts to stop (J / B = 0.05 s).
    for _ in 0..(400 * 2) {
        rig.step();
    }
    for side in [Side::Left, Side::Right] {
        let d = rig.emu.drive(side);
        assert_ne!(d.state(), Cia402State::OperationEnabled);
        assert_eq!(d.applied_velocity(), None);
        assert_eq!(
            d.dictionary().get(0x6077, 0),
            0,
            "no torque from a stopped loop"
        );
    }
    assert!(rig.emu.reading().left.speed.0.abs() < 1e-3);
    assert!(rig.emu.reading().right.speed.0.abs() < 1e-3);
}

/// Whether a line of the stop log starts with `prefix`.
fn logged(report: &DriveReport, prefix: &str) -> bool {
    report.stop_log.iter().any(|l| l.starts_with(prefix))
}

/// Asserts that a line of the stop log starts with `prefix`.
fn assert_logged(report: &DriveReport, prefix: &str) {
    assert!(logged(report, prefix), "{prefix}: {:?}", report.stop_log);
}

/// The controlword of every RPDO1 the gateway sent to `node`, in order.
fn controlwords(rig: &Rig, node: u32) -> Vec<u16> {
    rig.sent_by_gateway
        .iter()
        .filter(|f| f.id() == 0x200 + node)
        .filter_map(|f| f.data().get(..2).map(|b| u16::from_le_bytes([b[0], b[1]])))
        .collect()
}

#[test]
fn the_stop_waits_for_the_quick_stop_ramp_before_disabling() {
    let mut c = velocity_cfg();
    // A slow ramp (about 200 ms from the right belt's 407 rpm) and room to wait for it.
    c.drive.quick_stop_deceleration = 2_000;
    c.timing.stop_step_timeout_ms = 1_000;
    let mut rig = Rig::velocity(&c, &[], None);
    rig.run_until_phase(Phase::Run, Duration::from_secs(2));
    rig.run_for(Duration::from_millis(500));
    for side in [Side::Left, Side::Right] {
        let od = rig.emu.drive(side).dictionary();
        assert_eq!(od.get(0x605A, 0), 2, "quick stop option code written");
        assert_eq!(od.get(0x6085, 0), 2_000, "quick stop deceleration written");
    }
    let start = rig.emu.drive(Side::Right).dictionary().get(0x606C, 0);
    assert!(start > 100, "the right belt runs: {start}");
    let now = rig.now;
    rig.gw.stop(now, StopReason::Shutdown);
    let mut ramp = Vec::new();
    while !rig.gw.is_done() {
        assert!(rig.now < now + Duration::from_secs(3), "stop never ended");
        rig.step();
        let d = rig.emu.drive(Side::Right);
        if d.state() == Cia402State::QuickStopActive {
            ramp.extend(d.applied_velocity());
        }
    }
    let report = rig.gw.take_report().unwrap();
    assert!(
        ramp.iter().any(|&v| v > 0 && i64::from(v) < start),
        "the emulated drive ramps down: {ramp:?}"
    );
    for (side, node) in [(Side::Left, 1), (Side::Right, 2)] {
        assert!(
            !rig.emu.drive(side).quick_stop_cut_short(),
            "drive {node}: disable voltage cut the ramp ({:?})",
            report.stop_log
        );
        assert_logged(&report, &format!("drive {node}: quick-stop ramp ended"));
        let cws = controlwords(&rig, node);
        let qs = cws
            .iter()
            .position(|&c| c == 0x0002)
            .expect("quick stop sent");
        assert!(
            cws[qs..].contains(&0x0000),
            "disable voltage after the quick stop"
        );
    }
    rig.assert_safe_state(&report);
}

/// Relative tolerance on a measured quick-stop deceleration.
const DECELERATION_TOL: f64 = 0.15;

/// The deceleration of `right` drive's velocity actual \[0x606C units/s\] over the middle
/// half of its quick stop (from 75 % to 25 % of the speed it started from), sampled at
/// every SYNC while it is in "quick stop active", in a torque-mode run whose stop is
/// requested after 0.5 s.
fn torque_mode_quick_stop(deceleration: u32) -> (f64, i64, DriveReport, Rig) {
    let mut c = cfg();
    c.drive.quick_stop_deceleration = deceleration;
    c.timing.stop_step_timeout_ms = 1_000;
    let mut rig = Rig::new(&c, &[], None);
    rig.run_until_phase(Phase::Run, Duration::from_secs(2));
    rig.run_for(Duration::from_millis(500));
    let now = rig.now;
    rig.gw.stop(now, StopReason::Shutdown);
    let mut seen: Vec<(f64, i64)> = Vec::new();
    while !rig.gw.is_done() {
        assert!(rig.now < now + Duration::from_secs(3), "stop never ended");
        rig.step();
        let d = rig.emu.drive(Side::Right);
        let v = d.dictionary().get(0x606C, 0);
        if d.state() == Cia402State::QuickStopActive && seen.last().is_none_or(|l| l.1 != v) {
            seen.push((rig.now.as_secs_f64(), v));
        }
    }
    let report = rig.gw.take_report().unwrap();
    let start = seen.first().map_or(0, |s| s.1);
    let at = |frac: f64| {
        seen.iter()
            .find(|s| (s.1 as f64) <= frac * start as f64)
            .copied()
            .unwrap_or_else(|| panic!("never below {frac} of {start}: {seen:?}"))
    };
    let (t1, v1) = at(0.75);
    let (t2, v2) = at(0.25);
    ((v1 - v2) as f64 / (t2 - t1), start, report, rig)
}

#[test]
fn a_torque_mode_quick_stop_brakes_along_the_ramp_instead_of_coasting() {
    // The right belt runs at about 290 motor rpm under 500 N; coasting, the rig's belt
    // loses speed at B/J = 20 /s (half of it in 35 ms). Two ramps slower than that, one
    // 10x the other: the belt must follow each (the drive's speed loop brakes it along
    // 0x6085), not coast down at its own rate.
    for deceleration in [300u32, 1_200] {
        let (measured, start, report, rig) = torque_mode_quick_stop(deceleration);
        assert!(start > 200, "the right belt runs: {start}");
        let want = f64::from(deceleration);
        assert!(
            (measured - want).abs() <= DECELERATION_TOL * want,
            "0x6085 = {deceleration}: the belt decelerated at {measured:.0} units/s"
        );
        assert_logged(&report, "drive 2: quick-stop ramp ended");
        rig.assert_safe_state(&report);
    }
}

#[test]
fn a_stop_whose_ramp_outlasts_the_step_timeout_says_so_and_disables() {
    let mut c = velocity_cfg();
    c.drive.quick_stop_deceleration = 200;
    c.timing.stop_step_timeout_ms = 100;
    let mut rig = Rig::velocity(&c, &[], None);
    rig.run_until_phase(Phase::Run, Duration::from_secs(2));
    rig.run_for(Duration::from_millis(500));
    let now = rig.now;
    rig.gw.stop(now, StopReason::Shutdown);
    let report = rig.run_until_done(Duration::from_secs(2));
    assert_logged(&report, "drive 2: quick-stop ramp NOT ended within 100 ms");
    rig.assert_safe_state(&report);
}

#[test]
fn a_faulted_drive_is_not_reported_as_quick_stopped() {
    let mut rig = Rig::new(&cfg(), &["drive-fault:left@0.2"], None);
    let report = rig.run_until_done(Duration::from_secs(3));
    assert_logged(&report, "drive 1: no quick stop: the drive is in fault");
    assert!(
        !logged(&report, "drive 1: quick stop confirmed"),
        "{:?}",
        report.stop_log
    );
    assert_logged(&report, "drive 2: quick stop confirmed");
    rig.assert_safe_state(&report);
}

#[test]
fn a_fault_seen_only_in_the_statusword_is_reported_as_such() {
    let mut rig = Rig::new(&cfg(), &["drive-fault:left@0.2"], None);
    // The EMCY never reaches the gateway: only the statusword tells of the fault.
    rig.drop = Some(Box::new(|_, f: &Frame| f.id() == 0x081));
    let report = rig.run_until_done(Duration::from_secs(3));
    match report.reason {
        StopReason::DriveFaultStatus {
            node,
            statusword,
            error_code,
        } => {
            assert_eq!(node.get(), 1);
            assert_eq!(statusword & 0x4F, 0x08, "{statusword:#06x}");
            assert_eq!(error_code, Some(0x2310), "0x603F read by SDO");
        }
        ref r => panic!("{r:?}"),
    }
    assert_eq!(report.reason.kind(), "drive-fault");
    let text = report.reason.to_string();
    assert!(
        text.contains("statusword 0x0208") && text.contains("no EMCY received"),
        "{text}"
    );
    assert!(!text.contains("EMCY 0x0000"), "{text}");
    assert!(text.contains("error code 0x603F = 0x2310"), "{text}");
    rig.assert_safe_state(&report);
}

#[test]
fn the_gateway_writes_the_synchronous_window() {
    let mut rig = Rig::new(&cfg(), &[], None);
    rig.run_until_phase(Phase::Run, Duration::from_secs(2));
    // Three quarters of the 5 ms cycle.
    assert_eq!(rig.emu.drive(Side::Left).dictionary().get(0x1007, 0), 3_750);
    assert_eq!(
        rig.emu.drive(Side::Right).dictionary().get(0x1007, 0),
        3_750
    );
}

#[test]
fn a_cycle_with_a_tpdo_twice_is_missed_not_sampled() {
    for echo in [false, true] {
        let mut rig = Rig::new(&cfg(), &[], Some(1.0));
        if echo {
            rig = rig.with_sync_echo();
        }
        // Drive 2's TPDO1 arrives twice in every cycle of alternate 100 ms.
        rig.twice = Some(Box::new(|now: Duration, f: &Frame| {
            f.id() == 0x182 && (now.as_millis() / 100) % 2 == 1
        }));
        let report = rig.run_until_done(Duration::from_secs(4));
        assert!(
            matches!(report.reason, StopReason::Completed),
            "echo {echo}: {:?}",
            report.reason
        );
        assert_eq!(report.samples + report.missed_feedback, report.cycles);
        // About half the 200 cycles are missed, the others sampled.
        assert!(report.missed_feedback >= 80, "echo {echo}: {report:?}");
        assert!(report.samples >= 80, "echo {echo}: {report:?}");
    }
}

#[test]
fn samples_come_from_one_sync_at_any_tpdo_delay() {
    // Within the 3.75 ms window every cycle gives a sample; past it the drives send
    // nothing (never a TPDO after the next SYNC), and the run never starts.
    for (delay_us, echo) in [0u32, 1_000, 3_000, 3_750]
        .into_iter()
        .flat_map(|d| [(d, false), (d, true)])
    {
        let mut c = cfg();
        c.emulator.tpdo_delay_us = delay_us;
        let mut rig = Rig::new(&c, &[], Some(1.0));
        if echo {
            rig = rig.with_sync_echo();
        }
        let report = rig.run_until_done(Duration::from_secs(4));
        assert!(
            matches!(report.reason, StopReason::Completed),
            "{delay_us} us: {:?}",
            report.reason
        );
        assert!(
            report.missed_feedback <= 1,
            "{delay_us} us, echo {echo}: {} of {} cycles missed",
            report.missed_feedback,
            report.cycles
        );
    }
    for delay_us in [4_000u32, 6_000, 12_000] {
        let mut c = cfg();
        c.emulator.tpdo_delay_us = delay_us;
        let mut rig = Rig::new(&c, &[], Some(1.0));
        let report = rig.run_until_done(Duration::from_secs(4));
        // No statusword arrives: the enable sequence (or, were it enabled, the feedback
        // watch) stops it.
        assert!(
            matches!(report.reason.kind(), "setup-failed" | "stale-feedback"),
            "{delay_us} us: {:?}",
            report.reason
        );
        assert_eq!(
            report.samples, 0,
            "{delay_us} us: no sample from outside the window"
        );
        rig.assert_safe_state(&report);
    }
}

#[test]
fn the_pdos_the_gateway_does_not_use_are_disabled() {
    let mut rig = Rig::new(&cfg(), &[], None);
    rig.run_until_phase(Phase::Run, Duration::from_secs(2));
    for (side, n) in [(Side::Left, 1i64), (Side::Right, 2)] {
        let od = rig.emu.drive(side).dictionary();
        for (comm, base) in [
            (0x1401, 0x300),
            (0x1402, 0x400),
            (0x1403, 0x500),
            (0x1802, 0x380),
            (0x1803, 0x480),
        ] {
            assert_eq!(od.get(comm, 1), 0x8000_0000 | (base + n), "{comm:#06x}");
        }
    }
    // The factory TPDO3 (statusword, every 100 ms) is silent from then on.
    let mut tap = rig.hub.endpoint();
    let mut third = 0;
    let end = rig.now + Duration::from_millis(500);
    while rig.now < end {
        rig.step();
        while let Some(f) = tap.try_recv().unwrap() {
            if matches!(f.id(), 0x381 | 0x382) {
                third += 1;
            }
        }
    }
    assert_eq!(third, 0, "TPDO3 frames after the set-up");
}

#[test]
fn a_clean_stop_disarms_the_drives_heartbeat_consumers() {
    let mut rig = Rig::new(&cfg(), &[], None);
    rig.run_until_phase(Phase::Run, Duration::from_secs(2));
    for side in [Side::Left, Side::Right] {
        let armed = rig.emu.drive(side).dictionary().get(0x1016, 1);
        assert_eq!(armed, (127 << 16) | 200, "armed during the run");
    }
    rig.run_for(Duration::from_millis(200));
    let now = rig.now;
    rig.gw.stop(now, StopReason::Shutdown);
    let report = rig.run_until_done(Duration::from_secs(1));
    for (side, node) in [(Side::Left, 1), (Side::Right, 2)] {
        assert_eq!(rig.emu.drive(side).dictionary().get(0x1016, 1), 0);
        assert!(
            report
                .stop_log
                .iter()
                .any(|l| l == &format!("drive {node}: heartbeat consumer 0x1016 disarmed")),
            "{:?}",
            report.stop_log
        );
    }
    // The gateway is gone, and the drives stay quiet: no watchdog EMCY.
    rig.gateway_alive = false;
    let mut tap = rig.hub.endpoint();
    let end = rig.now + Duration::from_secs(1);
    while rig.now < end {
        rig.step();
    }
    while let Some(f) = tap.try_recv().unwrap() {
        assert!(
            !matches!(f.id(), 0x081 | 0x082),
            "EMCY after the stop: {f:?}"
        );
    }
    rig.assert_safe_state(&report);
}

#[test]
fn a_drive_that_leaves_nmt_operational_is_started_again_and_stopped() {
    // With and without the drive's EMCY about it: either way the stop must reach it.
    for emcy in [false, true] {
        let mut c = cfg();
        // A drive that keeps going when it leaves operational: RPDOs no longer reach it.
        c.drive.connection_loss = crate::config::ConnectionLossAction::None;
        let mut rig = Rig::new(&c, &[], None);
        if !emcy {
            rig.drop = Some(Box::new(|_, f: &Frame| f.id() == 0x082));
        }
        rig.run_until_phase(Phase::Run, Duration::from_secs(2));
        rig.run_for(Duration::from_millis(300));
        let mut other = rig.hub.endpoint();
        other
            .send(
                &Message::Nmt {
                    command: crate::protocol::canopen::NmtCommand::PreOperational,
                    node: Some(crate::protocol::frame::NodeId::new(2).unwrap()),
                }
                .encode(),
            )
            .unwrap();
        let report = rig.run_until_done(Duration::from_secs(2));
        let kind = if emcy { "drive-fault" } else { "drive-nmt" };
        assert_eq!(report.reason.kind(), kind, "{:?}", report.reason);
        assert!(
            report.stop_log.iter().any(|l| l
                == "drive 2: NMT pre-operational ignores RPDOs: NMT start sent to run the stop sequence"),
            "emcy {emcy}: {:?}",
            report.stop_log
        );
        assert_logged(&report, "drive 2: disabled (switch on disabled");
        rig.assert_safe_state(&report);
    }
}

/// Every call of a closed-loop profile: its time and the time of the sample it was given.
type Calls = std::sync::Arc<std::sync::Mutex<Vec<(f64, Option<f64>)>>>;

/// A closed-loop profile: both belts forward at [`SPEED_R`] until the newest sample's x
/// passes `stop_at`, then zero; an error once `t` exceeds `fail_after`. Records the time
/// of every call and the time of the sample it was given.
struct StopAtX {
    stop_at: f64,
    fail_after: f64,
    calls: Calls,
    /// When it first commanded zero; it is finished 0.5 s later.
    stopped_at: Option<f64>,
}

impl DriveProfile for StopAtX {
    fn mode(&self) -> CommandMode {
        CommandMode::Velocity
    }

    fn setpoint(&mut self, _t: Seconds) -> TrackCommand {
        TrackCommand::zero(CommandMode::Velocity)
    }

    fn command(
        &mut self,
        t: Seconds,
        last: Option<&dslv_types::Sample>,
    ) -> Result<TrackCommand, String> {
        self.calls.lock().unwrap().push((t.0, last.map(|s| s.t.0)));
        if t.0 > self.fail_after {
            return Err("solver diverged".into());
        }
        let go = last.is_none_or(|s| s.state.x.0 < self.stop_at);
        if !go && self.stopped_at.is_none() {
            self.stopped_at = Some(t.0);
        }
        let v = if go { SPEED_R } else { 0.0 };
        Ok(TrackCommand::from_values(CommandMode::Velocity, v, v))
    }

    fn is_finished(&self) -> bool {
        self.stopped_at.is_some_and(|t0| {
            self.calls
                .lock()
                .unwrap()
                .last()
                .is_some_and(|(t, _)| *t > t0 + 0.5)
        })
    }
}

#[test]
fn a_closed_loop_profile_sees_each_new_sample_and_steers_by_it() {
    let calls = std::sync::Arc::default();
    let profile = StopAtX {
        stop_at: 0.01,
        fail_after: f64::INFINITY,
        calls: std::sync::Arc::clone(&calls),
        stopped_at: None,
    };
    let mut rig = Rig::with_profile(&velocity_cfg(), &[], Some(30.0), Box::new(profile));
    let report = rig.run_until_done(Duration::from_secs(4));
    assert!(matches!(report.reason, StopReason::Completed), "{report:?}");
    let calls = calls.lock().unwrap();
    let (t_end, _) = calls.last().copied().unwrap();
    assert!(
        t_end < 2.0,
        "finished by the profile long before the 30 s: {t_end}"
    );
    assert!(calls.len() as u64 >= report.cycles, "{} calls", calls.len());
    assert_eq!(calls[0].1, None, "no sample before the first cycle");
    for (t, seen) in calls.iter().skip(2) {
        let seen = seen.expect("a sample after the first cycles");
        assert!(
            seen < *t && *t - seen < 0.02,
            "call at {t} saw the sample of {seen}"
        );
    }
    let x = rig.samples.last().unwrap().state.x.0;
    assert!(
        (0.01..0.015).contains(&x),
        "stopped by its own feedback near 0.01 m: x = {x}"
    );
}

#[test]
fn a_failing_closed_loop_profile_stops_the_drives_safely() {
    let profile = StopAtX {
        stop_at: f64::INFINITY,
        fail_after: 0.3,
        calls: std::sync::Arc::default(),
        stopped_at: None,
    };
    let mut rig = Rig::with_profile(&velocity_cfg(), &[], None, Box::new(profile));
    let report = rig.run_until_done(Duration::from_secs(4));
    assert_eq!(report.reason.kind(), "controller", "{report:?}");
    assert_eq!(report.reason.to_string(), "controller: solver diverged");
    rig.assert_safe_state(&report);
}

/// Each drive's TPDO2 velocity replaced by the number of the SYNC it answers; the belt
/// speed a sample then holds names that SYNC (drive units are rpm, no inversion).
fn tag_velocity_with_sync(rig: &mut Rig) {
    let syncs = rig.syncs.clone();
    rig.rewrite = Some(Box::new(move |f: &Frame| {
        if matches!(f.id(), 0x281 | 0x282) {
            let m = crate::protocol::canopen::DriveMotion::decode(f).unwrap();
            crate::protocol::canopen::DriveMotion {
                velocity: syncs.get(),
                ..m
            }
            .encode(crate::NodeId::new(f.id() & 0x7F).unwrap())
        } else {
            *f
        }
    }));
}

/// The SYNC number a belt speed tagged by [`tag_velocity_with_sync`] stands for.
fn sync_of(c: &GatewayConfig, belt_mps: f64) -> i32 {
    let rpm = belt_mps / c.drive.sprocket_radius_m * c.drive.gear_ratio * 60.0 / TAU;
    rpm.round() as i32
}

/// The samples (t, SYNC wanted, left's SYNC) whose belt speeds, tagged by
/// [`tag_velocity_with_sync`], do not both name the SYNC of the sample's cycle.
fn samples_not_from_their_own_sync(rig: &Rig, c: &GatewayConfig) -> Vec<(f64, i32, i32)> {
    let first = rig.first_run_sync.expect("a run phase");
    let period = c.cycle().as_secs_f64();
    rig.samples
        .iter()
        .filter_map(|s| {
            let tracks = s.tracks.expect("tracks");
            let want = first + (s.t.0 / period).round() as i32;
            let got = [tracks.left, tracks.right].map(|t| sync_of(c, t.belt_speed.0));
            (got != [want; 2]).then_some((s.t.0, want, got[0]))
        })
        .collect()
}

#[test]
fn with_sync_echo_a_lagging_reader_still_samples_each_cycle_from_its_own_sync() {
    // Every frame reaches the gateway 1.5 cycles after it went on the bus: the answers
    // to SYNC k arrive after SYNC k+1 was queued. Without echoes the gateway counts them
    // for cycle k+1 (each sample one cycle late); with echoes, where they were on the bus.
    let mut c = cfg();
    c.nodes.navigation = None;
    let lag = c.cycle() * 3 / 2;
    for echo in [false, true] {
        let mut rig = Rig::new(&c, &[], Some(0.5));
        if echo {
            rig = rig.with_sync_echo();
        }
        rig.reader_lag = lag;
        tag_velocity_with_sync(&mut rig);
        let report = rig.run_until_done(Duration::from_secs(6));
        assert!(
            matches!(report.reason, StopReason::Completed),
            "echo {echo}: {:?}",
            report.reason
        );
        assert_eq!(report.samples + report.missed_feedback, report.cycles);
        let late = samples_not_from_their_own_sync(&rig, &c);
        if echo {
            assert!(late.is_empty(), "samples not from their own SYNC: {late:?}");
            assert!(report.missed_feedback <= 2, "{report:?}");
            assert_eq!(report.boundaries, CycleBoundaries::SyncEcho);
        } else {
            assert!(
                late.len() * 10 >= rig.samples.len() * 9,
                "without echoes the lag should show: {} of {}",
                late.len(),
                rig.samples.len()
            );
        }
    }
}

#[test]
fn after_lost_frames_cycle_boundaries_are_at_the_queued_sync() {
    let mut c = cfg();
    c.nodes.navigation = None;
    let mut rig = Rig::new(&c, &[], Some(0.5)).with_sync_echo();
    tag_velocity_with_sync(&mut rig);
    rig.run_until_phase(Phase::Run, Duration::from_secs(5));
    // The gateway's receive queue overran: 0.3 s into the run a SYNC echo is lost.
    let lost_from = rig.now + Duration::from_millis(300);
    let cycle = c.cycle();
    rig.lose = Some(Box::new(move |now, f| {
        f.id() == 0x080 && now >= lost_from && now < lost_from + cycle
    }));
    let report = rig.run_until_done(Duration::from_secs(6));
    assert!(matches!(report.reason, StopReason::Completed), "{report:?}");
    assert_eq!(report.samples + report.missed_feedback, report.cycles);
    assert!(report.missed_feedback <= 2, "{report:?}");
    match report.boundaries {
        CycleBoundaries::EchoLost { at } => assert!((at.0 - 0.3).abs() < 0.01, "{at:?}"),
        b => panic!("boundaries {b:?}"),
    }
    let late = samples_not_from_their_own_sync(&rig, &c);
    assert!(late.is_empty(), "samples not from their own SYNC: {late:?}");
}

#[test]
fn a_bus_that_never_echoes_the_sync_falls_back_to_the_queued_sync() {
    let mut c = cfg();
    c.nodes.navigation = None;
    let mut rig = Rig::new(&c, &[], Some(0.5));
    // The gateway is told to expect echoes, but the bus does not give them.
    rig.gw.use_sync_echo();
    rig.gw_bus.set_filters(&rig.gw.filters()).unwrap();
    tag_velocity_with_sync(&mut rig);
    let report = rig.run_until_done(Duration::from_secs(6));
    assert!(matches!(report.reason, StopReason::Completed), "{report:?}");
    assert_eq!(report.samples + report.missed_feedback, report.cycles);
    assert!(report.missed_feedback <= 5, "{report:?}");
    assert!(!rig.gw.echoes_sync());
    assert!(
        matches!(report.boundaries, CycleBoundaries::EchoLost { .. }),
        "{:?}",
        report.boundaries
    );
    let late = samples_not_from_their_own_sync(&rig, &c);
    assert!(late.is_empty(), "samples not from their own SYNC: {late:?}");
}
