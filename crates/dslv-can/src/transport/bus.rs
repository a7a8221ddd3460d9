//! The bus abstraction and the in-process loopback bus.

use std::collections::VecDeque;
use std::future::Future;
use std::sync::{Arc, Mutex, MutexGuard};

use tokio::sync::Notify;

use crate::error::{CanError, TransportError};
use crate::protocol::frame::{CAN_ERR_BUSOFF, CAN_ERR_RESTARTED, Frame, FrameKind};

/// A receive filter: a frame passes when `frame.id & mask == id & mask` (SocketCAN's
/// `can_filter` rule). Error frames are not filtered: every bus delivers them.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Filter {
    /// The identifier to match.
    pub id: u32,
    /// Which identifier bits must match.
    pub mask: u32,
}

impl Filter {
    /// Accept every frame.
    pub const ALL: Self = Self { id: 0, mask: 0 };

    /// True when `frame` passes this filter.
    pub fn matches(&self, frame: &Frame) -> bool {
        frame.id() & self.mask == self.id & self.mask
    }
}

/// Counters a bus keeps.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct BusStats {
    /// Frames this endpoint sent.
    pub sent: u64,
    /// Frames this endpoint received.
    pub received: u64,
    /// Frames dropped because this endpoint's receive queue was full (a slow reader).
    pub dropped: u64,
    /// Writes retried because the transmit buffer was full (`ENOBUFS`).
    pub tx_retries: u64,
}

/// A CAN bus endpoint: send frames, receive the frames of the other nodes.
///
/// Semantics shared by every implementation: a frame sent is seen by every *other*
/// endpoint whose filters accept it (and by the sender itself only after
/// [`CanBus::receive_own`], like SocketCAN's `CAN_RAW_RECV_OWN_MSGS`); error frames (bus-off, restarted) reach every
/// endpoint; the receive queue is bounded and overruns are counted, not fatal; while the
/// controller is bus-off, `send` fails with [`TransportError::BusOff`].
pub trait CanBus: Send {
    /// The interface name used in traffic logs (`vcan0`, `loopback`).
    fn name(&self) -> &str;
    /// Queue one frame for transmission without waiting.
    fn send(&mut self, frame: &Frame) -> Result<(), CanError>;
    /// The next received frame, if one is waiting.
    fn try_recv(&mut self) -> Result<Option<Frame>, CanError>;
    /// Wait for the next received frame.
    fn recv(&mut self) -> impl Future<Output = Result<Frame, CanError>> + Send;
    /// Replace the receive filters (kernel filters on SocketCAN).
    fn set_filters(&mut self, filters: &[Filter]) -> Result<(), CanError>;
    /// Ask to receive this endpoint's own frames too (those the filters accept), each
    /// where it went onto the bus among the others' frames. Returns whether the bus does
    /// so; one that cannot returns `Ok(false)` (the default).
    fn receive_own(&mut self, on: bool) -> Result<bool, CanError> {
        let _ = on;
        Ok(false)
    }
    /// Restart the controller after bus-off.
    fn restart(&mut self) -> Result<(), CanError>;
    /// Counters so far.
    fn stats(&self) -> BusStats;
    /// Wait until every queued frame has been handed to the bus (or `timeout` passed).
    /// A bus that sends synchronously has nothing to wait for.
    fn flush(&mut self, timeout: std::time::Duration) -> impl Future<Output = ()> + Send {
        let _ = timeout;
        async {}
    }
}

/// Default receive queue length of a loopback endpoint, in frames.
pub(crate) const LOOPBACK_QUEUE: usize = 4096;

struct Endpoint {
    id: usize,
    own: bool,
    queue: VecDeque<Frame>,
    capacity: usize,
    filters: Vec<Filter>,
    stats: BusStats,
    notify: Arc<Notify>,
}

#[derive(Default)]
struct Hub {
    endpoints: Vec<Endpoint>,
    next_id: usize,
    bus_off: bool,
}

impl Hub {
    fn deliver(&mut self, from: Option<usize>, frame: &Frame) {
        for ep in &mut self.endpoints {
            if Some(ep.id) == from && !ep.own {
                continue;
            }
            let pass =
                frame.kind() == FrameKind::Error || ep.filters.iter().any(|f| f.matches(frame));
            if !pass {
                continue;
            }
            if ep.queue.len() >= ep.capacity {
                ep.stats.dropped += 1;
                continue;
            }
            ep.queue.push_back(*frame);
            ep.notify.notify_one();
        }
    }
}

/// An in-process CAN bus: every [`LoopbackBus`] made from one hub sees the others'
/// frames, with the semantics of [`CanBus`]. Cloning the hub shares it.
#[derive(Clone, Default)]
pub struct LoopbackHub {
    inner: Arc<Mutex<Hub>>,
}

impl LoopbackHub {
    /// A new, empty bus.
    pub fn new() -> Self {
        Self::default()
    }

    fn lock(&self) -> MutexGuard<'_, Hub> {
        // A poisoned lock only means another endpoint panicked mid-delivery; the queue
        // data stays consistent, so keep going.
        self.inner.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// A new endpoint with the default queue length, accepting every frame.
    pub fn endpoint(&self) -> LoopbackBus {
        self.endpoint_with_queue(LOOPBACK_QUEUE)
    }

    /// A new endpoint whose receive queue holds `capacity` frames.
    pub fn endpoint_with_queue(&self, capacity: usize) -> LoopbackBus {
        let mut hub = self.lock();
        let id = hub.next_id;
        hub.next_id += 1;
        let notify = Arc::new(Notify::new());
        hub.endpoints.push(Endpoint {
            id,
            own: false,
            queue: VecDeque::new(),
            capacity: capacity.max(1),
            filters: vec![Filter::ALL],
            stats: BusStats::default(),
            notify: notify.clone(),
        });
        LoopbackBus {
            hub: self.clone(),
            id,
            notify,
        }
    }

    /// Put the bus into bus-off: every endpoint receives a bus-off error frame and sends
    /// fail until [`LoopbackHub::restart`] (or an endpoint's `restart`).
    pub fn inject_bus_off(&self) {
        let mut hub = self.lock();
        hub.bus_off = true;
        if let Ok(f) = Frame::new_error(CAN_ERR_BUSOFF, [0; 8]) {
            hub.deliver(None, &f);
        }
    }

    /// End bus-off: every endpoint receives a "restarted" error frame.
    pub fn restart(&self) {
        let mut hub = self.lock();
        if hub.bus_off {
            hub.bus_off = false;
            if let Ok(f) = Frame::new_error(CAN_ERR_RESTARTED, [0; 8]) {
                hub.deliver(None, &f);
            }
        }
    }

    /// True while the bus is bus-off.
    pub fn is_bus_off(&self) -> bool {
        self.lock().bus_off
    }

    /// Put a frame on the bus from outside any endpoint (like `cansend`).
    pub fn inject(&self, frame: &Frame) {
        let mut hub = self.lock();
        if frame.is_bus_off() {
            hub.bus_off = true;
        }
        hub.deliver(None, frame);
    }
}

/// One endpoint of a [`LoopbackHub`].
pub struct LoopbackBus {
    hub: LoopbackHub,
    id: usize,
    notify: Arc<Notify>,
}

impl LoopbackBus {
    fn with_endpoint<T>(&self, f: impl FnOnce(&mut Endpoint) -> T) -> Option<T> {
        let mut hub = self.hub.lock();
        hub.endpoints.iter_mut().find(|e| e.id == self.id).map(f)
    }

    /// The hub this endpoint belongs to.
    pub fn hub(&self) -> &LoopbackHub {
        &self.hub
    }
}

impl Drop for LoopbackBus {
    fn drop(&mut self) {
        let mut hub = self.hub.lock();
        hub.endpoints.retain(|e| e.id != self.id);
    }
}

impl CanBus for LoopbackBus {
    fn name(&self) -> &str {
        "loopback"
    }

    fn send(&mut self, frame: &Frame) -> Result<(), CanError> {
        let mut hub = self.hub.lock();
        if hub.bus_off {
            return Err(CanError::Transport(TransportError::BusOff));
        }
        if let Some(ep) = hub.endpoints.iter_mut().find(|e| e.id == self.id) {
            ep.stats.sent += 1;
        }
        if frame.is_bus_off() {
            hub.bus_off = true;
        }
        hub.deliver(Some(self.id), frame);
        Ok(())
    }

    fn try_recv(&mut self) -> Result<Option<Frame>, CanError> {
        self.with_endpoint(|ep| {
            let f = ep.queue.pop_front();
            if f.is_some() {
                ep.stats.received += 1;
            }
            f
        })
        .ok_or(CanError::Transport(TransportError::Closed))
    }

    async fn recv(&mut self) -> Result<Frame, CanError> {
        loop {
            let notified = self.notify.clone();
            if let Some(f) = self.try_recv()? {
                return Ok(f);
            }
            notified.notified().await;
        }
    }

    fn set_filters(&mut self, filters: &[Filter]) -> Result<(), CanError> {
        self.with_endpoint(|ep| ep.filters = filters.to_vec())
            .ok_or(CanError::Transport(TransportError::Closed))
    }

    fn receive_own(&mut self, on: bool) -> Result<bool, CanError> {
        self.with_endpoint(|ep| ep.own = on)
            .map(|()| true)
            .ok_or(CanError::Transport(TransportError::Closed))
    }

    fn restart(&mut self) -> Result<(), CanError> {
        self.hub.restart();
        Ok(())
    }

    fn stats(&self) -> BusStats {
        self.with_endpoint(|ep| ep.stats).unwrap_or_default()
    }
}

/// Which bus to use, as given by `--bus`.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum BusSpec {
    /// The in-process loopback bus.
    Loopback,
    /// A SocketCAN interface such as `can0` or `vcan0`.
    SocketCan(String),
}

impl BusSpec {
    /// Parse `loopback` or `socketcan:IFACE`.
    pub fn parse(text: &str) -> Result<Self, CanError> {
        if text == "loopback" {
            return Ok(Self::Loopback);
        }
        match text.strip_prefix("socketcan:") {
            Some(iface) if iface.len() >= 16 => Err(CanError::Transport(
                TransportError::InvalidBusSpec(format!(
                    "{text}: the interface name {iface:?} has {} characters; Linux allows at most 15",
                    iface.len()
                )),
            )),
            Some(iface)
                if !iface.is_empty()
                    && iface.len() < 16
                    && iface.bytes().all(|b| {
                        b.is_ascii_alphanumeric() || b == b'_' || b == b'-' || b == b'.'
                    }) =>
            {
                Ok(Self::SocketCan(iface.to_string()))
            }
            _ => Err(CanError::Transport(TransportError::InvalidBusSpec(
                text.to_string(),
            ))),
        }
    }
}

impl std::fmt::Display for BusSpec {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::Loopback => f.write_str("loopback"),
            Self::SocketCan(i) => write!(f, "socketcan:{i}"),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn f(id: u32) -> Frame {
        Frame::new(id, &[1, 2]).unwrap()
    }

    #[test]
    fn sender_does_not_receive_its_own_frame() {
        let hub = LoopbackHub::new();
        let mut a = hub.endpoint();
        let mut b = hub.endpoint();
        a.send(&f(0x181)).unwrap();
        assert_eq!(a.try_recv().unwrap(), None);
        assert_eq!(b.try_recv().unwrap(), Some(f(0x181)));
    }

    #[test]
    fn filters_select_frames_but_never_error_frames() {
        let hub = LoopbackHub::new();
        let mut a = hub.endpoint();
        let mut b = hub.endpoint();
        b.set_filters(&[Filter {
            id: 0x580,
            mask: 0x780,
        }])
        .unwrap();
        a.send(&f(0x181)).unwrap();
        a.send(&f(0x581)).unwrap();
        hub.inject_bus_off();
        assert_eq!(b.try_recv().unwrap(), Some(f(0x581)));
        assert!(b.try_recv().unwrap().unwrap().is_bus_off());
        assert_eq!(b.try_recv().unwrap(), None);
    }

    #[test]
    fn bus_off_blocks_sending_until_restart() {
        let hub = LoopbackHub::new();
        let mut a = hub.endpoint();
        let mut b = hub.endpoint();
        hub.inject_bus_off();
        assert!(matches!(
            a.send(&f(0x100)),
            Err(CanError::Transport(TransportError::BusOff))
        ));
        a.restart().unwrap();
        assert!(b.try_recv().unwrap().unwrap().is_bus_off());
        assert!(b.try_recv().unwrap().unwrap().is_restarted());
        a.send(&f(0x100)).unwrap();
        assert_eq!(b.try_recv().unwrap(), Some(f(0x100)));
    }

    #[test]
    fn a_full_queue_drops_and_counts() {
        let hub = LoopbackHub::new();
        let mut a = hub.endpoint();
        let b = hub.endpoint_with_queue(2);
        for _ in 0..5 {
            a.send(&f(0x200)).unwrap();
        }
        assert_eq!(b.stats().dropped, 3);
    }

    #[test]
    fn bus_spec_parses_the_two_forms() {
        assert_eq!(BusSpec::parse("loopback").unwrap(), BusSpec::Loopback);
        assert_eq!(
            BusSpec::parse("socketcan:vcan0").unwrap(),
            BusSpec::SocketCan("vcan0".into())
        );
        for bad in [
            "",
            "socketcan:",
            "can0",
            "socketcan:a b",
            "socketcan:waytoolonginterface",
        ] {
            assert!(BusSpec::parse(bad).is_err(), "{bad}");
        }
    }

    #[tokio::test]
    async fn recv_wakes_when_a_frame_arrives() {
        let hub = LoopbackHub::new();
        let mut a = hub.endpoint();
        let mut b = hub.endpoint();
        let waiter = tokio::spawn(async move { b.recv().await.unwrap() });
        tokio::task::yield_now().await;
        a.send(&f(0x123)).unwrap();
        assert_eq!(waiter.await.unwrap(), f(0x123));
    }
}
