//! A small, independent reading of CANopen / CiA 402 frames in a `candump -L` capture
//! (facts from CiA 301 / CiA 402: predefined connection set, little-endian values), so the
//! tests check what is on the wire without trusting dslv-can's own decoder.

use crate::support::{CAN_ERR_FLAG, LoggedFrame};

/// The gateway's node id and the two drives', as in configs/can/vehicle.toml.
pub const GATEWAY: u8 = 127;
/// Left drive node id.
pub const LEFT: u8 = 1;
/// Right drive node id.
pub const RIGHT: u8 = 2;

/// CiA 402 controlword commands (CiA 402 / canopen-cia402 reference).
pub const CW_SHUTDOWN: u16 = 0x0006;
/// Switch on.
pub const CW_SWITCH_ON: u16 = 0x0007;
/// Enable operation.
pub const CW_ENABLE: u16 = 0x000F;
/// Quick stop.
pub const CW_QUICK_STOP: u16 = 0x0002;
/// Disable voltage.
pub const CW_DISABLE_VOLTAGE: u16 = 0x0000;

/// NMT commands.
pub const NMT_START: u8 = 0x01;
/// Enter pre-operational.
pub const NMT_PRE_OPERATIONAL: u8 = 0x80;
/// Reset node.
pub const NMT_RESET_NODE: u8 = 0x81;
/// Reset communication.
pub const NMT_RESET_COMM: u8 = 0x82;

/// What one frame of the predefined connection set means.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Co {
    /// NMT command to `node` (0 = all).
    Nmt { cmd: u8, node: u8 },
    /// SYNC.
    Sync,
    /// EMCY from `node`.
    Emcy { node: u8, code: u16, register: u8 },
    /// TPDO1 (drive → gateway) as mapped by the gateway: statusword, torque actual.
    Tpdo1 { node: u8, status: u16, torque: i16 },
    /// TPDO2: position, velocity actual.
    Tpdo2 {
        node: u8,
        position: i32,
        velocity: i32,
    },
    /// Other TPDOs (3, 4; the navigation node's).
    OtherTpdo { node: u8, n: u8, data: Vec<u8> },
    /// RPDO1 (gateway → drive) as mapped in torque mode: controlword, target torque.
    Rpdo1 { node: u8, control: u16, torque: i16 },
    /// RPDO1 as mapped in velocity mode (6 bytes): controlword, target velocity.
    Rpdo1Velocity {
        node: u8,
        control: u16,
        velocity: i32,
    },
    /// Other RPDOs.
    OtherRpdo { node: u8, n: u8, data: Vec<u8> },
    /// SDO request to `node`.
    SdoRequest { node: u8, data: Vec<u8> },
    /// SDO reply from `node`.
    SdoReply { node: u8, data: Vec<u8> },
    /// Heartbeat or boot-up from `node`.
    Heartbeat { node: u8, state: u8 },
    /// SocketCAN error frame (class bits without the flag).
    Error { class: u32 },
    /// Anything else.
    Other,
}

fn u16le(d: &[u8], i: usize) -> Option<u16> {
    Some(u16::from_le_bytes([*d.get(i)?, *d.get(i + 1)?]))
}

fn i32le(d: &[u8], i: usize) -> Option<i32> {
    Some(i32::from_le_bytes([
        *d.get(i)?,
        *d.get(i + 1)?,
        *d.get(i + 2)?,
        *d.get(i + 3)?,
    ]))
}

/// Decodes one logged frame; a short PDO decodes as `Other`.
pub fn decode(f: &LoggedFrame) -> Co {
    if f.id & CAN_ERR_FLAG != 0 {
        return Co::Error {
            class: f.id & !CAN_ERR_FLAG,
        };
    }
    if f.extended || f.id > 0x7FF {
        return Co::Other;
    }
    let d = &f.data;
    let func = f.id & 0x780;
    let node = (f.id & 0x7F) as u8;
    let decoded = match (func, node) {
        (0x000, 0) if d.len() == 2 => Some(Co::Nmt {
            cmd: d[0],
            node: d[1],
        }),
        (0x080, 0) => Some(Co::Sync),
        (0x080, n) if d.len() == 8 => Some(Co::Emcy {
            node: n,
            code: u16le(d, 0).unwrap_or(0),
            register: d[2],
        }),
        (0x180, n) if n == LEFT || n == RIGHT => u16le(d, 0).and_then(|status| {
            Some(Co::Tpdo1 {
                node: n,
                status,
                torque: u16le(d, 2)? as i16,
            })
        }),
        (0x280, n) if n == LEFT || n == RIGHT => i32le(d, 0).and_then(|position| {
            Some(Co::Tpdo2 {
                node: n,
                position,
                velocity: i32le(d, 4)?,
            })
        }),
        (0x180 | 0x280 | 0x380 | 0x480, n) => Some(Co::OtherTpdo {
            node: n,
            n: ((func - 0x180) / 0x100 + 1) as u8,
            data: d.clone(),
        }),
        (0x200, n) if d.len() == 4 => Some(Co::Rpdo1 {
            node: n,
            control: u16le(d, 0).unwrap_or(0),
            torque: u16le(d, 2).unwrap_or(0) as i16,
        }),
        (0x200, n) if d.len() == 6 => Some(Co::Rpdo1Velocity {
            node: n,
            control: u16le(d, 0).unwrap_or(0),
            velocity: i32le(d, 2).unwrap_or(0),
        }),
        (0x200 | 0x300 | 0x400 | 0x500, n) => Some(Co::OtherRpdo {
            node: n,
            n: ((func - 0x200) / 0x100 + 1) as u8,
            data: d.clone(),
        }),
        (0x580, n) => Some(Co::SdoReply {
            node: n,
            data: d.clone(),
        }),
        (0x600, n) => Some(Co::SdoRequest {
            node: n,
            data: d.clone(),
        }),
        (0x700, n) if d.len() == 1 => Some(Co::Heartbeat {
            node: n,
            state: d[0],
        }),
        _ => None,
    };
    decoded.unwrap_or(Co::Other)
}

/// CiA 402 state from a statusword (mask/value pairs of CiA 402).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum State {
    /// 0x4F → 0x00.
    NotReady,
    /// 0x4F → 0x40.
    SwitchOnDisabled,
    /// 0x6F → 0x21.
    ReadyToSwitchOn,
    /// 0x6F → 0x23.
    SwitchedOn,
    /// 0x6F → 0x27.
    OperationEnabled,
    /// 0x6F → 0x07.
    QuickStopActive,
    /// 0x4F → 0x0F.
    FaultReactionActive,
    /// 0x4F → 0x08.
    Fault,
    /// No defined state.
    Unknown,
}

/// Decodes a statusword.
pub fn state(sw: u16) -> State {
    match (sw & 0x4F, sw & 0x6F) {
        (0x00, _) => State::NotReady,
        (0x40, _) => State::SwitchOnDisabled,
        (0x0F, _) => State::FaultReactionActive,
        (0x08, _) => State::Fault,
        (_, 0x21) => State::ReadyToSwitchOn,
        (_, 0x23) => State::SwitchedOn,
        (_, 0x27) => State::OperationEnabled,
        (_, 0x07) => State::QuickStopActive,
        _ => State::Unknown,
    }
}

/// An SDO expedited download (write) request: index, subindex, value.
pub fn sdo_write(co: &Co) -> Option<(u8, u16, u8, u32)> {
    let Co::SdoRequest { node, data } = co else {
        return None;
    };
    if data.len() != 8 || !matches!(data[0], 0x2F | 0x2B | 0x27 | 0x23) {
        return None;
    }
    let index = u16le(data, 1)?;
    let value = u32::from_le_bytes([data[4], data[5], data[6], data[7]]);
    let value = match data[0] {
        0x2F => value & 0xFF,
        0x2B => value & 0xFFFF,
        0x27 => value & 0xFF_FFFF,
        _ => value,
    };
    Some((*node, index, data[3], value))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::support::parse_candump_line;

    fn co(line: &str) -> Co {
        decode(&parse_candump_line(line).unwrap())
    }

    #[test]
    fn predefined_connection_set_frames_decode() {
        assert_eq!(co("(1.000000) v 000#8100"), Co::Nmt { cmd: 0x81, node: 0 });
        assert_eq!(co("(1.000000) v 080#"), Co::Sync);
        assert_eq!(
            co("(1.000000) v 082#1023010000000000"),
            Co::Emcy {
                node: 2,
                code: 0x2310,
                register: 1
            }
        );
        assert_eq!(
            co("(1.000000) v 181#37021800"),
            Co::Tpdo1 {
                node: 1,
                status: 0x0237,
                torque: 24
            }
        );
        assert_eq!(
            co("(1.000000) v 201#0F00E8FF"),
            Co::Rpdo1 {
                node: 1,
                control: 0x000F,
                torque: -24
            }
        );
        assert_eq!(
            co("(1.000000) v 201#0F0035050000"),
            Co::Rpdo1Velocity {
                node: 1,
                control: 0x000F,
                velocity: 1333
            }
        );
        assert_eq!(
            co("(1.000000) v 77F#05"),
            Co::Heartbeat {
                node: 127,
                state: 5
            }
        );
        assert_eq!(
            co("(1.000000) v 20000040#0000000000000000"),
            Co::Error { class: 0x40 }
        );
        let w = co("(1.000000) v 601#2F6060000A000000");
        assert_eq!(sdo_write(&w), Some((1, 0x6060, 0, 10)));
    }

    #[test]
    fn statuswords_decode_to_cia402_states() {
        assert_eq!(state(0x0237), State::OperationEnabled);
        assert_eq!(state(0x0250), State::SwitchOnDisabled);
        assert_eq!(state(0x0231), State::ReadyToSwitchOn);
        assert_eq!(state(0x0233), State::SwitchedOn);
        assert_eq!(state(0x0217), State::QuickStopActive);
        assert_eq!(state(0x0218), State::Fault);
        assert_eq!(state(0x021F), State::FaultReactionActive);
    }
}
