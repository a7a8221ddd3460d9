//! One module per subcommand.

pub mod dataset;
pub mod drive;
pub mod emulate;
pub mod evaluate;
pub mod predict;
pub mod profile;
pub mod reproduce;
pub mod simulate;
pub mod svr;
pub mod track;
pub mod train;
