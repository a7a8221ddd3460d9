//! End-to-end tests of the `dslv` binary: ONE test binary, one module per area.
//!
//! To add an area, create `tests/e2e/<area>.rs` and add `mod <area>;` below; use the
//! helpers in `common.rs` to run the built binary in a temporary folder.

#[allow(dead_code)]
mod common;

mod can;
mod configs;
mod dataset;
mod generalise;
mod profile;
mod reproduce;
mod safety;
mod simulate;
mod svr;
mod track;
mod train;
