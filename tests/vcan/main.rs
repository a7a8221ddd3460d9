//! Integration tests over real SocketCAN virtual CAN interfaces (vcan).
//!
//! Every test here needs a vcan interface and is `#[ignore]`d by default, so a plain
//! `cargo test` lists them as ignored instead of pretending they passed. Run them with
//! `scripts/vcan-tests`, which creates the interfaces (in a QEMU VM when the host kernel has
//! no CAN) and runs this binary with `--include-ignored` and `DSLV_VCAN=vcan0,vcan1,...`.
//! A test run without `DSLV_VCAN` fails with a message saying so; it never passes silently.
//!
//! Each test takes one interface from the pool named by `DSLV_VCAN` for its whole duration,
//! so tests running in parallel never see each other's frames. See docs/vcan.md.

mod canopen;
mod canutils;
mod drive;
mod fieldloop;
mod peer;
mod support;
mod track;
