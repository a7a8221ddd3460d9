//! Raw CAN frames, node ids and the `candump -L` log format.

use std::fmt;

use crate::error::CanError;

/// Largest 11-bit (standard) identifier.
pub(crate) const MAX_STANDARD_ID: u32 = 0x7FF;
/// Largest 29-bit (extended) identifier.
pub(crate) const MAX_EXTENDED_ID: u32 = 0x1FFF_FFFF;
/// SocketCAN's error-frame flag in a `candump` identifier (`CAN_ERR_FLAG`).
const CAN_ERR_FLAG: u32 = 0x2000_0000;
/// Error class bit for "bus-off" (`CAN_ERR_BUSOFF`, linux/can/error.h).
pub(crate) const CAN_ERR_BUSOFF: u32 = 0x0000_0040;
/// Error class bit for "controller restarted" (`CAN_ERR_RESTARTED`).
pub(crate) const CAN_ERR_RESTARTED: u32 = 0x0000_0100;

/// A CANopen node id, checked to be in 1..=127.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct NodeId(u8);

impl NodeId {
    /// Node 1, the smallest id.
    pub const MIN: Self = Self(1);
    /// Node 127, the largest id.
    pub const MAX: Self = Self(127);

    /// A node id; errors unless `id` is in 1..=127.
    pub fn new(id: u32) -> Result<Self, CanError> {
        if (1..=127).contains(&id) {
            Ok(Self(id as u8))
        } else {
            Err(CanError::InvalidNodeId(id))
        }
    }

    /// The id as a number in 1..=127.
    pub fn get(self) -> u8 {
        self.0
    }
}

impl fmt::Display for NodeId {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}", self.0)
    }
}

/// What kind of frame a [`Frame`] is.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum FrameKind {
    /// An ordinary data frame.
    Data,
    /// A remote transmission request (no data, `len` = requested length).
    Remote,
    /// A SocketCAN error frame: `id` holds the error class bits, `data` the details.
    Error,
}

/// One classic CAN frame (up to 8 data bytes), independent of any socket library.
#[derive(Clone, Copy, PartialEq, Eq)]
pub struct Frame {
    id: u32,
    extended: bool,
    kind: FrameKind,
    len: u8,
    data: [u8; 8],
}

impl Frame {
    /// A standard (11-bit) data frame; errors on an id above 0x7FF or more than 8 bytes.
    pub fn new(id: u32, data: &[u8]) -> Result<Self, CanError> {
        if id > MAX_STANDARD_ID {
            return Err(CanError::InvalidFrame(format!(
                "standard id {id:#x} is above 0x7FF"
            )));
        }
        Self::build(id, false, FrameKind::Data, data)
    }

    /// An extended (29-bit) data frame.
    pub fn new_extended(id: u32, data: &[u8]) -> Result<Self, CanError> {
        if id > MAX_EXTENDED_ID {
            return Err(CanError::InvalidFrame(format!(
                "extended id {id:#x} is above 0x1FFFFFFF"
            )));
        }
        Self::build(id, true, FrameKind::Data, data)
    }

    /// A remote frame asking for `len` bytes.
    pub fn new_remote(id: u32, extended: bool, len: u8) -> Result<Self, CanError> {
        let max = if extended {
            MAX_EXTENDED_ID
        } else {
            MAX_STANDARD_ID
        };
        if id > max || len > 8 {
            return Err(CanError::InvalidFrame(format!(
                "remote frame id {id:#x} / length {len} out of range"
            )));
        }
        Ok(Self {
            id,
            extended,
            kind: FrameKind::Remote,
            len,
            data: [0; 8],
        })
    }

    /// A SocketCAN error frame with error class bits `class` and 8 detail bytes.
    pub fn new_error(class: u32, data: [u8; 8]) -> Result<Self, CanError> {
        if class > MAX_EXTENDED_ID {
            return Err(CanError::InvalidFrame(format!(
                "error class {class:#x} is above 29 bits"
            )));
        }
        Ok(Self {
            id: class,
            extended: true,
            kind: FrameKind::Error,
            len: 8,
            data,
        })
    }

    /// A standard data frame from parts known to be valid: the id is masked to 11 bits
    /// and the data cut to 8 bytes.
    pub(crate) fn standard(id: u32, data: &[u8]) -> Self {
        let n = data.len().min(8);
        let mut d = [0u8; 8];
        d[..n].copy_from_slice(&data[..n]);
        Self {
            id: id & MAX_STANDARD_ID,
            extended: false,
            kind: FrameKind::Data,
            len: n as u8,
            data: d,
        }
    }

    fn build(id: u32, extended: bool, kind: FrameKind, data: &[u8]) -> Result<Self, CanError> {
        if data.len() > 8 {
            return Err(CanError::InvalidFrame(format!(
                "{} data bytes (at most 8)",
                data.len()
            )));
        }
        let mut d = [0u8; 8];
        d[..data.len()].copy_from_slice(data);
        Ok(Self {
            id,
            extended,
            kind,
            len: data.len() as u8,
            data: d,
        })
    }

    /// The identifier (for an error frame: the error class bits).
    pub fn id(&self) -> u32 {
        self.id
    }

    /// True for a 29-bit identifier.
    pub fn is_extended(&self) -> bool {
        self.extended
    }

    /// Data, remote or error frame.
    pub fn kind(&self) -> FrameKind {
        self.kind
    }

    /// The data bytes (empty for a remote frame).
    pub fn data(&self) -> &[u8] {
        match self.kind {
            FrameKind::Remote => &[],
            _ => &self.data[..self.len as usize],
        }
    }

    /// The data length code.
    pub fn len(&self) -> usize {
        self.len as usize
    }

    /// True when the frame carries no data.
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// For an error frame: does it report bus-off?
    pub fn is_bus_off(&self) -> bool {
        self.kind == FrameKind::Error && self.id & CAN_ERR_BUSOFF != 0
    }

    /// For an error frame: does it report that the controller restarted after bus-off?
    pub fn is_restarted(&self) -> bool {
        self.kind == FrameKind::Error && self.id & CAN_ERR_RESTARTED != 0
    }

    /// The frame in `candump` notation, `ID#DATA` (`123#R` for remote, `20000040#...`
    /// for error frames), as `cansend` accepts it.
    pub fn to_candump(&self) -> String {
        let mut s = String::with_capacity(28);
        self.write_candump(&mut s);
        s
    }

    fn write_candump(&self, s: &mut String) {
        use std::fmt::Write;
        match self.kind {
            FrameKind::Error => {
                let _ = write!(s, "{:08X}#", self.id | CAN_ERR_FLAG);
            }
            _ if self.extended => {
                let _ = write!(s, "{:08X}#", self.id);
            }
            _ => {
                let _ = write!(s, "{:03X}#", self.id);
            }
        }
        if self.kind == FrameKind::Remote {
            s.push('R');
            if self.len > 0 {
                let _ = write!(s, "{}", self.len);
            }
            return;
        }
        for b in self.data() {
            let _ = write!(s, "{b:02X}");
        }
    }

    /// Parse `ID#DATA` as written by [`Frame::to_candump`] and `candump -L`.
    pub fn parse_candump(text: &str) -> Result<Self, String> {
        let (id_text, data_text) = text
            .split_once('#')
            .ok_or_else(|| format!("{text:?} has no '#'"))?;
        if id_text.is_empty() || !id_text.bytes().all(|b| b.is_ascii_hexdigit()) {
            return Err(format!("identifier {id_text:?} is not hexadecimal"));
        }
        let id = u32::from_str_radix(id_text, 16)
            .map_err(|_| format!("identifier {id_text:?} is too large"))?;
        let extended = match id_text.len() {
            3 => false,
            8 => true,
            n => return Err(format!("identifier has {n} digits (3 or 8 expected)")),
        };
        if let Some(rest) = data_text.strip_prefix('R') {
            let len = if rest.is_empty() {
                0
            } else {
                rest.parse::<u8>()
                    .map_err(|_| format!("remote length {rest:?} is not a number"))?
            };
            return Frame::new_remote(id, extended, len).map_err(|e| e.to_string());
        }
        if data_text.len() % 2 != 0 || data_text.len() > 16 {
            return Err(format!(
                "data {data_text:?} is not 0..8 hexadecimal byte pairs"
            ));
        }
        let mut data = [0u8; 8];
        for (i, pair) in data_text.as_bytes().chunks(2).enumerate() {
            let hex = std::str::from_utf8(pair).map_err(|_| "data is not ASCII".to_string())?;
            data[i] = u8::from_str_radix(hex, 16)
                .map_err(|_| format!("data byte {hex:?} is not hexadecimal"))?;
        }
        let n = data_text.len() / 2;
        if extended && id & CAN_ERR_FLAG != 0 {
            if n != 8 {
                return Err("error frame needs 8 data bytes".into());
            }
            return Frame::new_error(id & !CAN_ERR_FLAG, data).map_err(|e| e.to_string());
        }
        if extended {
            Frame::new_extended(id, &data[..n]).map_err(|e| e.to_string())
        } else {
            Frame::new(id, &data[..n]).map_err(|e| e.to_string())
        }
    }
}

impl fmt::Debug for Frame {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.to_candump())
    }
}

impl fmt::Display for Frame {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.to_candump())
    }
}

/// One line of a `candump -L` log: `(SECONDS.MICROS) IFACE ID#DATA`.
#[derive(Clone, Debug, PartialEq)]
pub struct LogRecord {
    /// Wall-clock time, microseconds since the Unix epoch.
    pub unix_micros: u64,
    /// Interface name, for example `vcan0`.
    pub iface: String,
    /// The frame.
    pub frame: Frame,
}

impl LogRecord {
    /// The `candump -L` line (no newline).
    pub fn to_line(&self) -> String {
        let mut s = format!(
            "({}.{:06}) {} ",
            self.unix_micros / 1_000_000,
            self.unix_micros % 1_000_000,
            self.iface
        );
        self.frame.write_candump(&mut s);
        s
    }

    /// Parse one `candump -L` line; `line_no` (1-based) names it in the error.
    pub fn parse(line: &str, line_no: usize) -> Result<Self, CanError> {
        let err = |reason: String| CanError::LogParse {
            line: line_no,
            reason,
        };
        let mut parts = line.split_ascii_whitespace();
        let (Some(ts), Some(iface), Some(frame), None) =
            (parts.next(), parts.next(), parts.next(), parts.next())
        else {
            return Err(err("expected `(SECONDS.MICROS) IFACE ID#DATA`".into()));
        };
        let ts = ts
            .strip_prefix('(')
            .and_then(|t| t.strip_suffix(')'))
            .ok_or_else(|| err(format!("timestamp {ts:?} is not in parentheses")))?;
        let (secs, micros) = ts
            .split_once('.')
            .ok_or_else(|| err(format!("timestamp {ts:?} has no '.'")))?;
        if micros.len() != 6 {
            return Err(err(format!("timestamp {ts:?} needs 6 fraction digits")));
        }
        let secs: u64 = secs
            .parse()
            .map_err(|_| err(format!("seconds {secs:?} are not a number")))?;
        let micros: u64 = micros
            .parse()
            .map_err(|_| err(format!("microseconds {micros:?} are not a number")))?;
        let unix_micros = secs
            .checked_mul(1_000_000)
            .and_then(|s| s.checked_add(micros))
            .ok_or_else(|| err("timestamp overflows".into()))?;
        let frame = Frame::parse_candump(frame).map_err(err)?;
        Ok(Self {
            unix_micros,
            iface: iface.to_string(),
            frame,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn node_id_accepts_1_to_127_only() {
        assert!(NodeId::new(0).is_err());
        assert_eq!(NodeId::new(1).unwrap().get(), 1);
        assert_eq!(NodeId::new(127).unwrap().get(), 127);
        assert!(NodeId::new(128).is_err());
    }

    #[test]
    fn candump_notation_matches_can_utils() {
        let f = Frame::new(0x605, &[0x40, 0x41, 0x60, 0, 0, 0, 0, 0]).unwrap();
        assert_eq!(f.to_candump(), "605#4041600000000000");
        let e = Frame::new_error(CAN_ERR_BUSOFF, [0; 8]).unwrap();
        assert_eq!(e.to_candump(), "20000040#0000000000000000");
        assert!(
            Frame::parse_candump("20000040#0000000000000000")
                .unwrap()
                .is_bus_off()
        );
        assert_eq!(Frame::new(0x80, &[]).unwrap().to_candump(), "080#");
    }

    #[test]
    fn log_line_round_trips() {
        let r = LogRecord {
            unix_micros: 1_700_000_000_000_042,
            iface: "vcan0".into(),
            frame: Frame::new(0x181, &[0x37, 0x02, 0xE8, 0x03]).unwrap(),
        };
        let line = r.to_line();
        assert_eq!(line, "(1700000000.000042) vcan0 181#3702E803");
        assert_eq!(LogRecord::parse(&line, 1).unwrap(), r);
    }

    #[test]
    fn malformed_log_lines_are_errors() {
        for bad in [
            "",
            "(1.000000) vcan0",
            "1.000000 vcan0 123#00",
            "(1.0) vcan0 123#00",
            "(1.000000) vcan0 1234#00",
            "(1.000000) vcan0 123#0",
            "(1.000000) vcan0 123#001122334455667788",
            "(1.000000) vcan0 800#00",
            "(1.000000) vcan0 12G#00",
        ] {
            assert!(LogRecord::parse(bad, 7).is_err(), "{bad:?} should fail");
        }
    }

    fn any_frame() -> impl Strategy<Value = Frame> {
        prop_oneof![
            (0u32..=0x7FF, prop::collection::vec(any::<u8>(), 0..=8))
                .prop_map(|(id, d)| Frame::new(id, &d).unwrap()),
            (
                0u32..=MAX_EXTENDED_ID,
                prop::collection::vec(any::<u8>(), 0..=8)
            )
                .prop_map(|(id, d)| Frame::new_extended(id, &d).unwrap()),
            (0u32..=0x7FF, 0u8..=8).prop_map(|(id, l)| Frame::new_remote(id, false, l).unwrap()),
            (0u32..=0x1FF, any::<[u8; 8]>()).prop_map(|(c, d)| Frame::new_error(c, d).unwrap()),
        ]
    }

    proptest! {
        #[test]
        fn every_frame_round_trips_through_candump(f in any_frame(), t in any::<u32>()) {
            let r = LogRecord { unix_micros: u64::from(t) * 1000, iface: "can0".into(), frame: f };
            prop_assert_eq!(LogRecord::parse(&r.to_line(), 1).unwrap(), r);
        }

        #[test]
        fn node_id_accepts_exactly_1_to_127(id in any::<u32>()) {
            prop_assert_eq!(NodeId::new(id).is_ok(), (1..=127).contains(&id));
        }

        #[test]
        fn arbitrary_log_text_never_panics(s in "\\PC{0,60}") {
            let _ = LogRecord::parse(&s, 1);
        }

        #[test]
        fn hexish_log_text_never_panics(s in "\\([0-9]{1,12}\\.[0-9]{6}\\) [a-z0-9]{1,6} [0-9A-F#R]{0,24}") {
            let _ = LogRecord::parse(&s, 1);
        }
    }
}
