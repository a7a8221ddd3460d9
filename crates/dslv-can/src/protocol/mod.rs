//! The protocol room: CAN frames, CANopen (CiA 301) messages and services, the SDO client
//! and the CiA 402 state machine with its named objects. Imports only `error`: both the
//! master and the emulated devices build on it.

pub(crate) mod canopen;
pub(crate) mod cia402;
pub(crate) mod frame;
pub(crate) mod sdo;
