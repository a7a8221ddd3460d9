//! The drive vocabulary that the simulator, the CAN gateway, the emulated vehicle and the
//! binary share: what a track pair is told to do for one instant ([`TrackCommand`]), which
//! drive quantity that is ([`CommandMode`]), how the numbers of a drive profile are read
//! ([`DriveReading`]), and a left/right pair of profile expressions read that way
//! ([`DriveProgram`]).

use std::fmt;

use serde::{Deserialize, Serialize};

use crate::expr::DriveExpr;
use crate::state::DriveForces;
use crate::units::{Metres, MetresPerSecond, Newtons, Seconds};

/// The belt speed of each track \[m/s\], positive driving the vehicle forward.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct BeltSpeeds {
    /// Left belt speed \[m/s\].
    pub left: MetresPerSecond,
    /// Right belt speed \[m/s\].
    pub right: MetresPerSecond,
}

impl BeltSpeeds {
    /// True when both speeds are finite.
    pub fn is_finite(&self) -> bool {
        self.left.0.is_finite() && self.right.0.is_finite()
    }
}

/// Which drive quantity a command sets: the track force (the motor's torque) or the belt
/// speed (the motor's speed, held by the drive's own speed loop).
///
/// In CiA 402 terms the first is a torque mode (cyclic synchronous or profile torque), the
/// second cyclic synchronous velocity. Spelled `torque` / `velocity` in config files.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum CommandMode {
    /// The command is a track force \[N\], sent as a motor torque.
    Torque,
    /// The command is a belt speed \[m/s\], sent as a motor speed.
    Velocity,
}

impl CommandMode {
    /// `torque` or `velocity`, as in config files.
    pub fn name(self) -> &'static str {
        match self {
            Self::Torque => "torque",
            Self::Velocity => "velocity",
        }
    }

    /// What a command of this mode gives: `track forces` or `belt speeds`.
    pub fn quantity(self) -> &'static str {
        match self {
            Self::Torque => "track forces",
            Self::Velocity => "belt speeds",
        }
    }
}

impl fmt::Display for CommandMode {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// What both tracks are told to do for one instant: drive forces or belt speeds.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum TrackCommand {
    /// Track drive forces \[N\] (torque mode).
    Forces(DriveForces),
    /// Belt speeds \[m/s\] held by the drives' speed loops (velocity mode).
    BeltSpeeds(BeltSpeeds),
}

impl TrackCommand {
    /// The safe command of a mode: zero force, or both belts held still.
    pub fn zero(mode: CommandMode) -> Self {
        match mode {
            CommandMode::Torque => Self::Forces(DriveForces::default()),
            CommandMode::Velocity => Self::BeltSpeeds(BeltSpeeds::default()),
        }
    }

    /// Builds a command of `mode` from left and right values in SI units (N or m/s).
    pub fn from_values(mode: CommandMode, left: f64, right: f64) -> Self {
        match mode {
            CommandMode::Torque => Self::Forces(DriveForces {
                left: Newtons(left),
                right: Newtons(right),
            }),
            CommandMode::Velocity => Self::BeltSpeeds(BeltSpeeds {
                left: MetresPerSecond(left),
                right: MetresPerSecond(right),
            }),
        }
    }

    /// The drive quantity this command sets.
    pub fn mode(&self) -> CommandMode {
        match self {
            Self::Forces(_) => CommandMode::Torque,
            Self::BeltSpeeds(_) => CommandMode::Velocity,
        }
    }

    /// Left and right values in SI units: N for forces, m/s for belt speeds.
    pub fn values(&self) -> [f64; 2] {
        match self {
            Self::Forces(f) => [f.left.0, f.right.0],
            Self::BeltSpeeds(v) => [v.left.0, v.right.0],
        }
    }

    /// True when both values are finite.
    pub fn is_finite(&self) -> bool {
        self.values().iter().all(|v| v.is_finite())
    }
}

/// How the numbers of a drive profile are read: which drive quantity they set and in
/// which unit. Spelled in config files as the variant names in snake case
/// (`sprocket_speed_degps`, ...).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum DriveReading {
    /// The value is the track's tractive drive force at the sprocket \[N\].
    SprocketForceN,
    /// The value is the sprocket torque \[N·m\]; force = value / sprocket radius.
    SprocketTorqueNm,
    /// The value is the sprocket torque in RecurDyn's N·mm; force = value / 1000 / radius.
    SprocketTorqueNmm,
    /// The value is the sprocket's angular speed \[deg/s\], held by a speed loop: belt
    /// speed = value in rad/s × sprocket radius (50 deg/s at a 0.15 m sprocket is
    /// 0.1309 m/s). The default.
    #[default]
    SprocketSpeedDegps,
}

impl DriveReading {
    /// Every reading, in the order of the enum.
    pub const ALL: [DriveReading; 4] = [
        Self::SprocketForceN,
        Self::SprocketTorqueNm,
        Self::SprocketTorqueNmm,
        Self::SprocketSpeedDegps,
    ];

    /// The drive quantity the values set: torque mode for the force and torque readings,
    /// velocity mode for the speed reading.
    pub fn mode(self) -> CommandMode {
        match self {
            Self::SprocketSpeedDegps => CommandMode::Velocity,
            _ => CommandMode::Torque,
        }
    }

    /// Whether the values are sprocket speeds (velocity mode), not forces or torques.
    pub fn is_speed(self) -> bool {
        self.mode() == CommandMode::Velocity
    }

    /// The spelling in config files (`sprocket_force_n`, ...).
    pub fn name(self) -> &'static str {
        match self {
            Self::SprocketForceN => "sprocket_force_n",
            Self::SprocketTorqueNm => "sprocket_torque_nm",
            Self::SprocketTorqueNmm => "sprocket_torque_nmm",
            Self::SprocketSpeedDegps => "sprocket_speed_degps",
        }
    }

    /// The unit of a raw value: `N`, `N·m`, `N·mm` or `deg/s`.
    pub fn unit(self) -> &'static str {
        match self {
            Self::SprocketForceN => "N",
            Self::SprocketTorqueNm => "N·m",
            Self::SprocketTorqueNmm => "N·mm",
            Self::SprocketSpeedDegps => "deg/s",
        }
    }

    /// What the values are, in words: `track forces in N`, `sprocket speeds in deg/s`, ...
    pub fn describe(self) -> &'static str {
        match self {
            Self::SprocketForceN => "track forces in N",
            Self::SprocketTorqueNm => "sprocket torques in N·m",
            Self::SprocketTorqueNmm => "sprocket torques in N·mm",
            Self::SprocketSpeedDegps => "sprocket speeds in deg/s",
        }
    }

    /// One raw value in SI units of its mode: the track force \[N\] or the belt speed
    /// \[m/s\], given the sprocket's pitch radius.
    pub fn to_si(self, raw: f64, sprocket_radius: Metres) -> f64 {
        let r = sprocket_radius.0;
        match self {
            Self::SprocketForceN => raw,
            Self::SprocketTorqueNm => raw / r,
            Self::SprocketTorqueNmm => raw * 1e-3 / r,
            Self::SprocketSpeedDegps => raw.to_radians() * r,
        }
    }

    /// The inverse of [`DriveReading::to_si`]: an SI force or belt speed as a raw value.
    pub fn from_si(self, si: f64, sprocket_radius: Metres) -> f64 {
        let r = sprocket_radius.0;
        match self {
            Self::SprocketForceN => si,
            Self::SprocketTorqueNm => si * r,
            Self::SprocketTorqueNmm => si * r * 1e3,
            Self::SprocketSpeedDegps => (si / r).to_degrees(),
        }
    }

    /// The command that raw left and right values give.
    pub fn command(self, left: f64, right: f64, sprocket_radius: Metres) -> TrackCommand {
        TrackCommand::from_values(
            self.mode(),
            self.to_si(left, sprocket_radius),
            self.to_si(right, sprocket_radius),
        )
    }
}

impl fmt::Display for DriveReading {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// A left and a right drive expression (RecurDyn syntax) and how their values are read:
/// a whole drive program as a function of time.
#[derive(Clone, Debug, PartialEq)]
pub struct DriveProgram {
    /// Left track.
    pub left: DriveExpr,
    /// Right track.
    pub right: DriveExpr,
    /// What the values mean.
    pub reading: DriveReading,
    /// The sprocket pitch radius that turns torques into forces and sprocket speeds into
    /// belt speeds \[m\].
    pub sprocket_radius: Metres,
}

impl DriveProgram {
    /// The drive quantity the program commands.
    pub fn mode(&self) -> CommandMode {
        self.reading.mode()
    }

    /// The command at `t` \[s\].
    pub fn command(&self, t: Seconds) -> TrackCommand {
        self.reading.command(
            self.left.eval(t.0),
            self.right.eval(t.0),
            self.sprocket_radius,
        )
    }

    /// The first time on the grid `0, dt, 2dt, …` up to and including `duration` at which
    /// either track's value is not finite (a division by zero, an overflow), or `None`
    /// when the whole run is finite. A `dt` that is not positive and finite checks `0` and
    /// `duration` only.
    pub fn first_non_finite(&self, duration: Seconds, dt: Seconds) -> Option<NonFiniteDrive> {
        let at = |t: f64| {
            let (l, r) = (self.left.eval(t), self.right.eval(t));
            (!(l.is_finite() && r.is_finite())).then_some(NonFiniteDrive {
                t: Seconds(t),
                left: l,
                right: r,
            })
        };
        if !(dt.0 > 0.0 && dt.0.is_finite() && duration.0.is_finite()) {
            return at(0.0).or_else(|| at(duration.0));
        }
        let steps = (duration.0 / dt.0).floor() as u64;
        (0..=steps)
            .map(|k| k as f64 * dt.0)
            .chain(std::iter::once(duration.0))
            .find_map(at)
    }
}

/// Where a drive program is not finite: the time and both raw values there.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct NonFiniteDrive {
    /// The time \[s\].
    pub t: Seconds,
    /// The left value (raw, in the program's unit).
    pub left: f64,
    /// The right value (raw, in the program's unit).
    pub right: f64,
}

#[cfg(test)]
mod tests {
    use super::*;

    const RADIUS: Metres = Metres(0.15);
    const TOL: f64 = 1e-12;

    #[test]
    fn fifty_degrees_per_second_is_the_documented_belt_speed() {
        let v = DriveReading::SprocketSpeedDegps.to_si(50.0, RADIUS);
        assert!((v - 0.130_899_693_899_574_7).abs() < TOL);
    }

    #[test]
    fn every_reading_round_trips_through_si() {
        for reading in DriveReading::ALL {
            let raw = 37.5;
            let back = reading.from_si(reading.to_si(raw, RADIUS), RADIUS);
            assert!((back - raw).abs() < TOL, "{reading}: {back}");
        }
    }

    #[test]
    fn readings_command_their_mode() {
        for reading in DriveReading::ALL {
            assert_eq!(reading.command(1.0, 2.0, RADIUS).mode(), reading.mode());
        }
        assert_eq!(DriveReading::default().mode(), CommandMode::Velocity);
        assert_eq!(
            DriveReading::SprocketTorqueNm.command(15.0, 30.0, RADIUS),
            TrackCommand::Forces(DriveForces {
                left: Newtons(100.0),
                right: Newtons(200.0)
            })
        );
    }

    #[test]
    fn config_spelling_matches_serde() {
        #[derive(Deserialize)]
        struct Wrap {
            unit: DriveReading,
        }
        for reading in DriveReading::ALL {
            let w: Wrap = toml_like(reading.name());
            assert_eq!(w.unit, reading);
        }

        fn toml_like(name: &str) -> Wrap {
            let v = serde::de::value::MapDeserializer::<_, serde::de::value::Error>::new(
                std::iter::once(("unit", name)),
            );
            Wrap::deserialize(v).expect("known reading")
        }
    }

    #[test]
    fn zero_command_is_finite_and_zero() {
        for mode in [CommandMode::Torque, CommandMode::Velocity] {
            let z = TrackCommand::zero(mode);
            assert_eq!(z.mode(), mode);
            assert_eq!(z.values(), [0.0, 0.0]);
            assert!(z.is_finite());
        }
        assert!(!TrackCommand::from_values(CommandMode::Torque, f64::NAN, 0.0).is_finite());
    }

    #[test]
    fn first_non_finite_names_the_time() {
        let program = |left: &str| DriveProgram {
            left: DriveExpr::parse(left).expect("valid"),
            right: DriveExpr::constant(1.0),
            reading: DriveReading::SprocketForceN,
            sprocket_radius: RADIUS,
        };
        let finite = program("STEP(Time,0,0,1,50)");
        assert_eq!(finite.first_non_finite(Seconds(10.0), Seconds(0.1)), None);
        // 1 / (Time - 2) is infinite at t = 2.
        let bad = program("1/(Time-2)");
        let hit = bad
            .first_non_finite(Seconds(10.0), Seconds(0.5))
            .expect("infinite at 2 s");
        assert!((hit.t.0 - 2.0).abs() < TOL);
        assert!(hit.left.is_infinite());
        let nan = program("0/0");
        assert_eq!(
            nan.first_non_finite(Seconds(1.0), Seconds(0.1))
                .map(|h| h.t),
            Some(Seconds(0.0))
        );
    }
}
