//! The seed paper's named drive scenarios (sections 4.2 and 4.3).

use serde::{Deserialize, Serialize};

use dslv_types::{DriveExpr, Seconds};

use crate::config::SimConfig;
use crate::error::SimError;

/// A named run: the two drive expressions, a duration and the configuration.
///
/// In the seed's scenarios the inner track of the turn is the left one.
#[derive(Clone, Debug, PartialEq)]
pub struct Scenario {
    /// Scenario name (`constant`, `variable`, `prototype`, or a file's own name).
    pub name: String,
    /// Left (inner) track drive expression; its values are read by `config.drive.unit`.
    pub left: DriveExpr,
    /// Right (outer) track drive expression.
    pub right: DriveExpr,
    /// Length of the run \[s\].
    pub duration: Seconds,
    /// The vehicle, soil and integration settings.
    pub config: SimConfig,
}

/// The TOML form of a scenario (`configs/scenarios/*.toml`).
#[derive(Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct ScenarioFile {
    name: String,
    /// `full_scale` or `prototype`: the base configuration the `[config]` table overrides.
    base: String,
    left: DriveExpr,
    right: DriveExpr,
    duration_s: f64,
    #[serde(default)]
    config: Option<toml::Table>,
}

const KNOWN: &str = "constant, variable, prototype";

impl Scenario {
    /// The names [`Scenario::named`] knows.
    pub const NAMES: [&'static str; 3] = ["constant", "variable", "prototype"];

    /// One of the seed paper's scenarios:
    /// - `constant`: inner STEP(Time,0,0,0.01,50), outer STEP(Time,0,0,0.01,80), 180 s
    ///   (Figure 10a);
    /// - `variable`: inner STEP(Time,0,0,0.01,50)+STEP(Time,0.1,0,20,30), outer
    ///   STEP(Time,0,0,0.01,100)+STEP(Time,0.1,0,20,30), 120 s (Figure 10b);
    /// - `prototype`: the 2:1 scaled vehicle, inner STEP(Time,0,0,0.01,50)+STEP(Time,25,0,26,30),
    ///   outer STEP(Time,0,0,0.01,80)+STEP(Time,25,0,26,-30), 100 s (section 4.3).
    ///
    /// Errors: [`SimError::UnknownScenario`].
    pub fn named(name: &str) -> Result<Scenario, SimError> {
        let (left, right, duration, config) = match name {
            "constant" => (
                "STEP(Time,0,0,0.01,50)",
                "STEP(Time,0,0,0.01,80)",
                180.0,
                SimConfig::default(),
            ),
            "variable" => (
                "STEP(Time,0,0,0.01,50)+STEP(Time,0.1,0,20,30)",
                "STEP(Time,0,0,0.01,100)+STEP(Time,0.1,0,20,30)",
                120.0,
                SimConfig::default(),
            ),
            "prototype" => (
                "STEP(Time,0,0,0.01,50)+STEP(Time,25,0,26,30)",
                "STEP(Time,0,0,0.01,80)+STEP(Time,25,0,26,-30)",
                100.0,
                SimConfig::prototype(),
            ),
            _ => {
                return Err(SimError::UnknownScenario {
                    name: name.to_string(),
                    known: KNOWN.to_string(),
                });
            }
        };
        let parse = |s: &str| {
            DriveExpr::parse(s).map_err(|e| SimError::Toml {
                what: format!("built-in scenario {name}"),
                message: e.to_string(),
            })
        };
        Ok(Scenario {
            name: name.to_string(),
            left: parse(left)?,
            right: parse(right)?,
            duration: Seconds(duration),
            config,
        })
    }

    /// Parses a scenario file: `name`, `base` (`full_scale` | `prototype`), `left`, `right`,
    /// `duration_s` and an optional `[config]` table over the base configuration.
    pub fn from_toml_str(text: &str, what: &str) -> Result<Scenario, SimError> {
        let toml_err = |message: String| SimError::Toml {
            what: what.to_string(),
            message,
        };
        let file: ScenarioFile = toml::from_str(text).map_err(|e| toml_err(e.to_string()))?;
        let base = match file.base.as_str() {
            "full_scale" => SimConfig::default(),
            "prototype" => SimConfig::prototype(),
            other => {
                return Err(toml_err(format!(
                    "base = {other:?}: expected \"full_scale\" or \"prototype\""
                )));
            }
        };
        if !(file.duration_s.is_finite() && file.duration_s >= 0.0) {
            return Err(SimError::InvalidDuration(file.duration_s));
        }
        let config = match file.config {
            Some(table) => {
                let text = toml::to_string(&table).map_err(|e| toml_err(e.to_string()))?;
                base.merged(&text, what)?
            }
            None => base,
        };
        Ok(Scenario {
            name: file.name,
            left: file.left,
            right: file.right,
            duration: Seconds(file.duration_s),
            config,
        })
    }

    /// Reads a scenario file (see [`Scenario::from_toml_str`]).
    pub fn load(path: &std::path::Path) -> Result<Scenario, SimError> {
        let text = std::fs::read_to_string(path).map_err(|source| SimError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        Self::from_toml_str(&text, &path.display().to_string())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn named_scenarios_exist_and_unknown_names_list_the_known_ones() {
        for n in Scenario::NAMES {
            let s = Scenario::named(n).expect(n);
            assert_eq!(s.name, n);
        }
        let e = Scenario::named("spiral").expect_err("unknown");
        assert!(
            e.to_string().contains("constant, variable, prototype"),
            "{e}"
        );
    }

    #[test]
    fn scenario_files_match_the_built_in_scenarios() {
        let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../configs/scenarios");
        for n in Scenario::NAMES {
            let from_file = Scenario::load(&dir.join(format!("{n}.toml"))).expect(n);
            let built_in = Scenario::named(n).expect(n);
            assert_eq!(from_file.left.source(), built_in.left.source(), "{n}");
            assert_eq!(from_file.right.source(), built_in.right.source(), "{n}");
            assert_eq!(from_file.duration, built_in.duration, "{n}");
            assert_eq!(from_file.config, built_in.config, "{n}");
        }
    }

    #[test]
    fn force_reading_files_select_the_force_drive_over_the_built_in_scenarios() {
        let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../configs");
        let file = Scenario::load(&root.join("scenarios/variable_force.toml")).expect("file");
        let mut want = Scenario::named("variable").expect("variable");
        assert!(
            want.config.drive.unit.is_speed(),
            "built-in scenarios read speeds"
        );
        want.config.drive.unit = dslv_types::DriveReading::SprocketForceN;
        assert_eq!(file.left.source(), want.left.source());
        assert_eq!(file.right.source(), want.right.source());
        assert_eq!(file.duration, want.duration);
        assert_eq!(file.config, want.config);
        let overlay = Scenario::named("variable")
            .expect("variable")
            .config
            .merged_with_file(&root.join("vehicle/force_drive.toml"))
            .expect("overlay");
        assert_eq!(overlay, want.config);
        assert_eq!(crate::DriveParameters::default().servo_max_torque_nm, 170.0);
    }

    #[test]
    fn seed_drive_values_at_check_times() {
        let v = Scenario::named("variable").expect("variable");
        assert_eq!(v.left.eval(0.005), 25.0);
        assert_eq!(v.right.eval(60.0), 130.0);
        let p = Scenario::named("prototype").expect("prototype");
        assert_eq!(p.right.eval(30.0), 50.0);
        assert_eq!(p.left.eval(30.0), 80.0);
    }
}
