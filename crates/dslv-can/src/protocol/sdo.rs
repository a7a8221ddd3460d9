//! SDO client: expedited transfers both ways and segmented upload, one request per node
//! at a time, with a timeout that sends an abort. Time is passed in (no clock inside).

use std::time::Duration;

use crate::error::{CanError, SdoAbortCode, SdoError};
use crate::protocol::canopen::{SdoReply, SdoRequest};
use crate::protocol::frame::{Frame, NodeId};

/// Largest segmented upload accepted, in bytes (device names and similar strings).
pub(crate) const MAX_UPLOAD: usize = 1024;

/// One SDO operation.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum SdoOp {
    /// Read an object (expedited or segmented, as the server chooses).
    Read {
        /// Object index.
        index: u16,
        /// Sub-index.
        subindex: u8,
    },
    /// Write 1..=4 bytes (expedited).
    Write {
        /// Object index.
        index: u16,
        /// Sub-index.
        subindex: u8,
        /// Little-endian value bytes, `size` of them valid.
        data: [u8; 4],
        /// 1..=4.
        size: u8,
    },
}

impl SdoOp {
    /// The request in words: `a read of 0x6041:00`, `a write of 0x6060:00`.
    pub(crate) fn describe(&self) -> String {
        match self {
            Self::Read { index, subindex } => format!("a read of 0x{index:04X}:{subindex:02X}"),
            Self::Write {
                index, subindex, ..
            } => format!("a write of 0x{index:04X}:{subindex:02X}"),
        }
    }

    /// Write a U8/I8.
    pub(crate) fn write_u8(index: u16, subindex: u8, v: u8) -> Self {
        Self::Write {
            index,
            subindex,
            data: [v, 0, 0, 0],
            size: 1,
        }
    }

    /// Write a U16/I16.
    pub(crate) fn write_u16(index: u16, subindex: u8, v: u16) -> Self {
        let b = v.to_le_bytes();
        Self::Write {
            index,
            subindex,
            data: [b[0], b[1], 0, 0],
            size: 2,
        }
    }

    /// Write a U32/I32.
    pub(crate) fn write_u32(index: u16, subindex: u8, v: u32) -> Self {
        Self::Write {
            index,
            subindex,
            data: v.to_le_bytes(),
            size: 4,
        }
    }

    /// Read an object.
    pub(crate) fn read(index: u16, subindex: u8) -> Self {
        Self::Read { index, subindex }
    }

    /// The object addressed.
    pub(crate) fn object(&self) -> (u16, u8) {
        match *self {
            Self::Read { index, subindex }
            | Self::Write {
                index, subindex, ..
            } => (index, subindex),
        }
    }
}

/// A finished SDO operation.
#[derive(Clone, Debug, PartialEq, Eq)]
pub(crate) struct SdoDone {
    /// The operation.
    pub(crate) op: SdoOp,
    /// The bytes read (empty for a write).
    pub(crate) data: Vec<u8>,
}

impl SdoDone {
    /// The bytes read as a little-endian unsigned number (up to 4 bytes).
    pub(crate) fn as_u32(&self) -> u32 {
        let mut b = [0u8; 4];
        let n = self.data.len().min(4);
        b[..n].copy_from_slice(&self.data[..n]);
        u32::from_le_bytes(b)
    }

    /// The bytes read as text (lossy UTF-8, trailing NULs removed).
    pub(crate) fn as_text(&self) -> String {
        String::from_utf8_lossy(&self.data)
            .trim_end_matches('\0')
            .to_string()
    }
}

/// What handling a reply or the passage of time produced.
#[derive(Debug, Default)]
pub(crate) struct SdoStep {
    /// A frame to send (next segment request, or an abort).
    pub(crate) send: Option<Frame>,
    /// The operation finished, successfully or not.
    pub(crate) done: Option<Result<SdoDone, CanError>>,
}

#[derive(Debug)]
struct Pending {
    op: SdoOp,
    deadline: Duration,
    segmented: Option<Segmented>,
}

#[derive(Debug)]
struct Segmented {
    size: usize,
    toggle: bool,
    data: Vec<u8>,
}

/// The SDO client for one node.
#[derive(Debug)]
pub(crate) struct SdoClient {
    node: NodeId,
    timeout: Duration,
    pending: Option<Pending>,
}

impl SdoClient {
    /// A client for `node` with reply timeout `timeout`.
    pub(crate) fn new(node: NodeId, timeout: Duration) -> Self {
        Self {
            node,
            timeout,
            pending: None,
        }
    }

    /// True while a request is outstanding.
    pub(crate) fn is_busy(&self) -> bool {
        self.pending.is_some()
    }

    /// Start `op` at time `now`; returns the request frame. Errors with
    /// [`SdoError::Busy`] while another request to this node is outstanding.
    pub(crate) fn start(&mut self, now: Duration, op: SdoOp) -> Result<Frame, CanError> {
        if self.pending.is_some() {
            return Err(CanError::Sdo(SdoError::Busy(self.node)));
        }
        let req = match op {
            SdoOp::Read { index, subindex } => SdoRequest::Upload { index, subindex },
            SdoOp::Write {
                index,
                subindex,
                data,
                size,
            } => {
                if !(1..=4).contains(&size) {
                    return Err(CanError::Sdo(SdoError::Protocol {
                        node: self.node,
                        index,
                        subindex,
                        reason: format!("expedited write of {size} bytes"),
                    }));
                }
                SdoRequest::Download {
                    index,
                    subindex,
                    data,
                    size,
                }
            }
        };
        self.pending = Some(Pending {
            op,
            deadline: now + self.timeout,
            segmented: None,
        });
        Ok(req.encode(self.node))
    }

    fn abort_frame(&self, op: &SdoOp, code: SdoAbortCode) -> Frame {
        let (index, subindex) = op.object();
        SdoRequest::Abort {
            index,
            subindex,
            code,
        }
        .encode(self.node)
    }

    fn protocol_error(&mut self, op: SdoOp, reason: String) -> SdoStep {
        let (index, subindex) = op.object();
        self.pending = None;
        SdoStep {
            send: Some(self.abort_frame(&op, SdoAbortCode::UNKNOWN_COMMAND)),
            done: Some(Err(CanError::Sdo(SdoError::Protocol {
                node: self.node,
                index,
                subindex,
                reason,
            }))),
        }
    }

    /// Handle a reply from the server at time `now`. Replies when nothing is
    /// outstanding are ignored (a late reply after a timeout).
    pub(crate) fn on_reply(&mut self, now: Duration, reply: &SdoReply) -> SdoStep {
        let Some(p) = self.pending.as_mut() else {
            return SdoStep::default();
        };
        let op = p.op;
        let (index, subindex) = op.object();
        let same = |i: u16, s: u8| i == index && s == subindex;
        match (*reply, op, p.segmented.as_mut()) {
            (SdoReply::Abort { code, .. }, _, _) => {
                self.pending = None;
                SdoStep {
                    send: None,
                    done: Some(Err(CanError::Sdo(SdoError::Abort {
                        node: self.node,
                        index,
                        subindex,
                        code,
                    }))),
                }
            }
            (
                SdoReply::DownloadAck {
                    index: i,
                    subindex: s,
                },
                SdoOp::Write { .. },
                None,
            ) if same(i, s) => {
                self.pending = None;
                SdoStep {
                    send: None,
                    done: Some(Ok(SdoDone { op, data: vec![] })),
                }
            }
            (
                SdoReply::Upload {
                    index: i,
                    subindex: s,
                    data,
                    size,
                },
                SdoOp::Read { .. },
                None,
            ) if same(i, s) => {
                self.pending = None;
                SdoStep {
                    send: None,
                    done: Some(Ok(SdoDone {
                        op,
                        data: data[..usize::from(size.clamp(1, 4))].to_vec(),
                    })),
                }
            }
            (
                SdoReply::UploadSegmented {
                    index: i,
                    subindex: s,
                    size,
                },
                SdoOp::Read { .. },
                None,
            ) if same(i, s) => {
                let size = size as usize;
                if size > MAX_UPLOAD {
                    return self.protocol_error(op, format!("upload of {size} bytes is too large"));
                }
                p.segmented = Some(Segmented {
                    size,
                    toggle: false,
                    data: Vec::with_capacity(size),
                });
                p.deadline = now + self.timeout;
                SdoStep {
                    send: Some(SdoRequest::UploadSegment { toggle: false }.encode(self.node)),
                    done: None,
                }
            }
            (
                SdoReply::UploadSegment {
                    toggle,
                    data,
                    len,
                    last,
                },
                SdoOp::Read { .. },
                Some(seg),
            ) => {
                if toggle != seg.toggle {
                    self.pending = None;
                    return SdoStep {
                        send: Some(self.abort_frame(&op, SdoAbortCode::TOGGLE)),
                        done: Some(Err(CanError::Sdo(SdoError::Protocol {
                            node: self.node,
                            index,
                            subindex,
                            reason: "toggle bit not alternated".into(),
                        }))),
                    };
                }
                seg.data.extend_from_slice(&data[..usize::from(len.min(7))]);
                if seg.data.len() > MAX_UPLOAD || (seg.size != 0 && seg.data.len() > seg.size) {
                    let n = seg.data.len();
                    let want = seg.size;
                    return self
                        .protocol_error(op, format!("{n} bytes received, {want} announced"));
                }
                if last {
                    let data = std::mem::take(&mut seg.data);
                    let want = seg.size;
                    if want != 0 && data.len() != want {
                        let n = data.len();
                        return self
                            .protocol_error(op, format!("{n} bytes received, {want} announced"));
                    }
                    self.pending = None;
                    return SdoStep {
                        send: None,
                        done: Some(Ok(SdoDone { op, data })),
                    };
                }
                seg.toggle = !seg.toggle;
                p.deadline = now + self.timeout;
                SdoStep {
                    send: Some(SdoRequest::UploadSegment { toggle: seg.toggle }.encode(self.node)),
                    done: None,
                }
            }
            (other, _, _) => self.protocol_error(
                op,
                format!("{} does not answer {}", other.describe(), op.describe()),
            ),
        }
    }

    /// Check the timeout at time `now`: when the reply is overdue, returns the abort
    /// frame (0x05040000) to send and [`SdoError::Timeout`].
    pub(crate) fn poll(&mut self, now: Duration) -> SdoStep {
        match &self.pending {
            Some(p) if now >= p.deadline => {
                let op = p.op;
                let (index, subindex) = op.object();
                self.pending = None;
                SdoStep {
                    send: Some(self.abort_frame(&op, SdoAbortCode::TIMEOUT)),
                    done: Some(Err(CanError::Sdo(SdoError::Timeout {
                        node: self.node,
                        index,
                        subindex,
                        timeout: self.timeout,
                    }))),
                }
            }
            _ => SdoStep::default(),
        }
    }

    /// The time by which the outstanding request must be answered.
    pub(crate) fn deadline(&self) -> Option<Duration> {
        self.pending.as_ref().map(|p| p.deadline)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: Duration = Duration::from_millis(1);

    fn client() -> SdoClient {
        SdoClient::new(NodeId::new(5).unwrap(), 100 * MS)
    }

    #[test]
    fn expedited_read_returns_the_bytes() {
        let mut c = client();
        let f = c.start(Duration::ZERO, SdoOp::read(0x6076, 0)).unwrap();
        assert_eq!(f.to_candump(), "605#4076600000000000");
        let step = c.on_reply(
            MS,
            &SdoReply::Upload {
                index: 0x6076,
                subindex: 0,
                data: 1430u32.to_le_bytes(),
                size: 4,
            },
        );
        assert_eq!(step.done.unwrap().unwrap().as_u32(), 1430);
        assert!(!c.is_busy());
    }

    #[test]
    fn second_request_while_busy_is_refused() {
        let mut c = client();
        c.start(Duration::ZERO, SdoOp::read(0x1000, 0)).unwrap();
        assert!(matches!(
            c.start(Duration::ZERO, SdoOp::read(0x1001, 0)),
            Err(CanError::Sdo(SdoError::Busy(_)))
        ));
    }

    #[test]
    fn timeout_sends_abort_and_reports_typed_error() {
        let mut c = client();
        c.start(Duration::ZERO, SdoOp::write_u16(0x6040, 0, 6))
            .unwrap();
        assert!(c.poll(99 * MS).done.is_none());
        let step = c.poll(100 * MS);
        assert_eq!(step.send.unwrap().to_candump(), "605#8040600000000405");
        assert!(matches!(
            step.done,
            Some(Err(CanError::Sdo(SdoError::Timeout { index: 0x6040, .. })))
        ));
        assert!(!c.is_busy());
        // A late reply after the timeout is ignored.
        let late = c.on_reply(
            200 * MS,
            &SdoReply::DownloadAck {
                index: 0x6040,
                subindex: 0,
            },
        );
        assert!(late.done.is_none() && late.send.is_none());
    }

    #[test]
    fn abort_code_becomes_typed_error() {
        let mut c = client();
        c.start(Duration::ZERO, SdoOp::write_u16(0x6041, 0, 1))
            .unwrap();
        let step = c.on_reply(
            MS,
            &SdoReply::Abort {
                index: 0x6041,
                subindex: 0,
                code: SdoAbortCode::READ_ONLY,
            },
        );
        match step.done {
            Some(Err(CanError::Sdo(SdoError::Abort { code, .. }))) => {
                assert_eq!(code, SdoAbortCode::READ_ONLY);
                assert_eq!(code.meaning(), "attempt to write a read-only object");
            }
            other => panic!("{other:?}"),
        }
    }

    #[test]
    fn reply_for_another_object_is_a_protocol_error_with_abort() {
        let mut c = client();
        c.start(Duration::ZERO, SdoOp::write_u16(0x6040, 0, 6))
            .unwrap();
        let step = c.on_reply(
            MS,
            &SdoReply::DownloadAck {
                index: 0x6041,
                subindex: 0,
            },
        );
        assert!(matches!(
            step.done,
            Some(Err(CanError::Sdo(SdoError::Protocol { .. })))
        ));
        assert_eq!(step.send.unwrap().data()[0], 0x80);
    }

    #[test]
    fn segmented_upload_collects_all_segments_with_toggling() {
        let mut c = client();
        c.start(Duration::ZERO, SdoOp::read(0x1008, 0)).unwrap();
        let text = b"dslv drive 402";
        let s = c.on_reply(
            MS,
            &SdoReply::UploadSegmented {
                index: 0x1008,
                subindex: 0,
                size: text.len() as u32,
            },
        );
        assert_eq!(s.send.unwrap().data()[0], 0x60);
        let mut seg = |t: bool, chunk: &[u8], last: bool| {
            let mut data = [0u8; 7];
            data[..chunk.len()].copy_from_slice(chunk);
            c.on_reply(
                2 * MS,
                &SdoReply::UploadSegment {
                    toggle: t,
                    data,
                    len: chunk.len() as u8,
                    last,
                },
            )
        };
        let s = seg(false, &text[..7], false);
        assert_eq!(s.send.unwrap().data()[0], 0x70);
        let s = seg(true, &text[7..], true);
        assert_eq!(s.done.unwrap().unwrap().as_text(), "dslv drive 402");
    }

    #[test]
    fn wrong_toggle_aborts() {
        let mut c = client();
        c.start(Duration::ZERO, SdoOp::read(0x1008, 0)).unwrap();
        c.on_reply(
            MS,
            &SdoReply::UploadSegmented {
                index: 0x1008,
                subindex: 0,
                size: 20,
            },
        );
        let s = c.on_reply(
            MS,
            &SdoReply::UploadSegment {
                toggle: true,
                data: [0; 7],
                len: 7,
                last: false,
            },
        );
        assert!(matches!(
            s.done,
            Some(Err(CanError::Sdo(SdoError::Protocol { .. })))
        ));
        assert_eq!(&s.send.unwrap().data()[4..8], &0x0503_0000u32.to_le_bytes());
    }
}
