//! `--log-level`: a checked tracing filter, and colours only on a terminal.

use std::io::IsTerminal;

use anyhow::{Result, bail};

/// The levels `--log-level` accepts, alone or after `target=`.
const LEVELS: [&str; 6] = ["off", "error", "warn", "info", "debug", "trace"];

/// The log targets of this program's crates (`dslv_sim=debug`).
const TARGETS: [&str; 5] = ["dslv", "dslv_types", "dslv_sim", "dslv_svr", "dslv_can"];

/// Checks a `--log-level` value: comma-separated directives, each a level or
/// `target=level` with one of this program's crates (or a module path inside one) as
/// target. Tracing would take an unknown word as a target and silently log nothing.
pub fn check_filter(filter: &str) -> Result<()> {
    if filter.trim().is_empty() {
        bail!(
            "--log-level is empty: expected one of {}",
            LEVELS.join(", ")
        );
    }
    for directive in filter.split(',').map(str::trim) {
        let (target, level) = match directive.split_once('=') {
            Some((t, l)) => (Some(t.trim()), l.trim()),
            None => (None, directive),
        };
        if !LEVELS.contains(&level.to_ascii_lowercase().as_str()) {
            bail!(
                "--log-level {filter:?}: {level:?} is not a level: expected one of {} \
                 (optionally after a target, as in dslv_sim=debug)",
                LEVELS.join(", ")
            );
        }
        if let Some(t) = target {
            let krate = t.split("::").next().unwrap_or(t);
            if !TARGETS.contains(&krate) {
                bail!(
                    "--log-level {filter:?}: {t:?} is not a log target of dslv: expected one of {}",
                    TARGETS.join(", ")
                );
            }
        }
    }
    Ok(())
}

/// Starts logging to stderr with `filter` (checked first). Colours only when stderr is a
/// terminal and `NO_COLOR` is not set, so logs written to files and pipes stay plain text.
pub fn init(filter: &str) -> Result<()> {
    check_filter(filter)?;
    let env = tracing_subscriber::EnvFilter::try_new(filter)
        .map_err(|e| anyhow::anyhow!("--log-level {filter:?} is not a valid filter: {e}"))?;
    let colour = std::io::stderr().is_terminal() && std::env::var_os("NO_COLOR").is_none();
    tracing_subscriber::fmt()
        .with_env_filter(env)
        .with_writer(std::io::stderr)
        .with_ansi(colour)
        .with_target(false)
        .init();
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn levels_and_crate_targets_pass() {
        for ok in [
            "info",
            "WARN",
            "dslv_sim=debug",
            "warn,dslv_can::master=trace",
            "off",
        ] {
            check_filter(ok).unwrap_or_else(|e| panic!("{ok}: {e}"));
        }
    }

    #[test]
    fn unknown_levels_and_targets_are_refused() {
        for bad in [
            "infoo",
            "",
            "dslv_simm=debug",
            "dslv_sim=loud",
            "tokio=debug",
        ] {
            assert!(check_filter(bad).is_err(), "{bad}");
        }
    }
}
