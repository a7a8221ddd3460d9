//! CANopen CiA 402 gateway to the two track drives of a deep-sea tracked vehicle, over
//! SocketCAN or an in-process loopback bus, with an emulated vehicle for tests and
//! hardware-in-the-loop runs.
//!
//! The gateway commands the drives' torque (cyclic synchronous or profile torque, from
//! track forces) or their velocity (cyclic synchronous velocity, from belt speeds), as the
//! [`DriveProfile`] and `drive.command` ([`CommandMode`](dslv_types::CommandMode)) say;
//! the emulated drives follow either through a [`Plant`] stepped by a
//! [`TrackCommand`](dslv_types::TrackCommand).
//!
//! The protocol parts ([`Gateway`], [`VehicleEmulator`]) are sans-I/O:
//! frames and the current time go in, frames come out, so tests drive time explicitly.
//! [`run_drive`] and [`run_emulator`] put them on a real bus in real time.
//!
//! ```
//! use std::time::Duration;
//! use dslv_can::{CanBus, LoopbackHub, Message, NmtState, NodeId};
//! let hub = LoopbackHub::new();
//! let mut master = hub.endpoint();
//! let mut drive = hub.endpoint();
//! let boot = Message::Heartbeat { node: NodeId::new(1)?, state: NmtState::BootUp };
//! drive.send(&boot.encode())?;
//! let got = master.try_recv()?.expect("a frame");
//! assert_eq!(got.to_candump(), "701#00");
//! assert_eq!(Message::decode(&got)?, boot);
//! # let _ = Duration::ZERO;
//! # Ok::<(), dslv_can::CanError>(())
//! ```

mod config;
mod device;
mod error;
mod master;
mod protocol;
#[cfg(test)]
mod tests;
mod transport;

pub use config::{
    BusConfig, ConnectionLossAction, DriveConfig, EmulatorConfig, GatewayConfig, NodesConfig,
    TimingConfig, TorqueMode, VehicleConfig,
};
pub use device::emulator::{
    DriveEmulator, FaultKind, FaultSpec, Plant, PlantReading, Side, TrackDrive, TrackMotion,
    VehicleEmulator,
};
pub use device::run::{EmulatorReport, run_emulator};
pub use error::{CanError, ConfigError, SdoAbortCode, SdoError, TransportError};
pub use master::gateway::{
    BeltSpeedProfile, CycleBoundaries, DriveProfile, DriveReport, Gateway, GatewayIo, Phase,
    StopReason,
};
pub use master::run::{DriveOptions, DriveProgress, run_drive};
pub use protocol::canopen::{
    DriveCommand, DriveMotion, DriveStatus, Emcy, Message, NavRaw, NmtCommand, NmtState, SdoReply,
    SdoRequest, VelocityCommand,
};
pub use protocol::cia402::Cia402State;
pub use protocol::frame::{Frame, FrameKind, LogRecord, NodeId};
pub use transport::bus::{BusSpec, BusStats, CanBus, Filter, LoopbackBus, LoopbackHub};
#[cfg(feature = "socketcan")]
pub use transport::socketcan::SocketCanBus;
