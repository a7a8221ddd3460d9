//! What every one-step motion model offers — the PSO-SVR model and the physics baselines
//! alike — and the model file that holds any of them.
//!
//! A model file is MessagePack, sealed with a CRC-32 ([`dslv_types::seal`]): a map with
//! `format` = [`MODEL_FORMAT`], `format_version`, `kind` (`svr`, `icr`, `arx`) and
//! `model`. Version 1 files (before the baselines) have no `kind` and hold an SVR model;
//! they are still read.

use std::path::Path;

use dslv_types::{CommandMode, Trajectory, TypesError, VehicleState};
use serde::{Deserialize, Serialize};

use crate::SvrError;
use crate::baseline::{ArxModel, IcrModel};
use crate::features::FeatureSet;
use crate::motion::{DataFingerprint, MotionModel};
use crate::pipeline;

/// The `format` field of a motion-model file.
pub const MODEL_FORMAT: &str = "dslv-motion-model";

/// The version of the motion-model file format written by this crate (2: a `kind` field).
pub const MODEL_FORMAT_VERSION: u32 = 2;

/// The oldest model file version this crate still reads.
pub const OLDEST_READABLE_MODEL_VERSION: u32 = 1;

/// Which kind of one-step model.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ModelKind {
    /// Six ε-SVRs tuned by a swarm ([`MotionModel`]).
    #[default]
    Svr,
    /// The tracked-vehicle kinematic model with identified instantaneous centres of
    /// rotation and a ground-frame drift ([`IcrModel`]).
    Icr,
    /// A linear model of the same features, least squares ([`ArxModel`]).
    Arx,
}

impl ModelKind {
    /// Every kind, in the order reports list them.
    pub const ALL: [ModelKind; 3] = [ModelKind::Svr, ModelKind::Icr, ModelKind::Arx];

    /// The name used on the command line and in files.
    pub fn name(self) -> &'static str {
        match self {
            Self::Svr => "svr",
            Self::Icr => "icr",
            Self::Arx => "arx",
        }
    }
}

impl std::fmt::Display for ModelKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// A model that predicts the vehicle state one sampling interval ahead from the current
/// state and the two tracks' drive inputs.
pub trait OneStepModel: Send + Sync {
    /// The kind of model.
    fn kind(&self) -> ModelKind;

    /// Which drive inputs it takes (see [`FeatureSet::drive_input`]).
    fn features(&self) -> FeatureSet;

    /// For [`FeatureSet::Commands`]: the command mode of its training data.
    fn command_mode(&self) -> Option<CommandMode>;

    /// The model's step: the sampling interval of its training data \[s\].
    fn sample_interval_s(&self) -> f64;

    /// The share of each training run (from its start) it was trained on.
    fn train_fraction(&self) -> f64;

    /// Fingerprints of the training trajectories.
    fn training_data(&self) -> &[DataFingerprint];

    /// The state one step after `state` under the drive inputs `drive` = `[left, right]`.
    fn predict_next(&self, state: &VehicleState, drive: [f64; 2]) -> VehicleState;

    /// Free run (recursive prediction): from `initial`, one state per drive input, each
    /// predicted from the previous prediction. `drives[k]` acts during step k.
    fn free_run(&self, initial: &VehicleState, drives: &[[f64; 2]]) -> Vec<VehicleState> {
        let mut s = *initial;
        drives
            .iter()
            .map(|d| {
                s = self.predict_next(&s, *d);
                s
            })
            .collect()
    }

    /// True when `trajectory` is one the model was trained on.
    fn was_trained_on(&self, trajectory: &Trajectory) -> bool {
        let h = format!("{:016x}", pipeline::fingerprint(trajectory));
        self.training_data()
            .iter()
            .any(|d| d.fnv1a64 == h && d.samples == trajectory.samples.len())
    }

    /// Checks that `trajectories` carry the drive inputs the model takes, in its command
    /// mode.
    ///
    /// Errors: [`SvrError::MissingInput`], [`SvrError::CommandModeMismatch`].
    fn check_inputs(&self, trajectories: &[Trajectory]) -> Result<(), SvrError> {
        let found = pipeline::check_inputs(self.features(), trajectories)?;
        match (self.command_mode(), found) {
            (Some(want), Some(got)) if want != got => Err(SvrError::CommandModeMismatch {
                expected: want.quantity(),
                found: got.quantity(),
            }),
            _ => Ok(()),
        }
    }
}

/// A model of any kind, as a model file holds it.
#[derive(Clone, Debug, PartialEq)]
pub enum AnyModel {
    /// A PSO-SVR model.
    Svr(Box<MotionModel>),
    /// An identified ICR kinematic model.
    Icr(IcrModel),
    /// A least-squares linear model.
    Arx(ArxModel),
}

#[derive(Serialize)]
struct FileOut<'a, M: Serialize> {
    format: &'a str,
    format_version: u32,
    kind: ModelKind,
    model: &'a M,
}

#[derive(Deserialize)]
struct FileHeader {
    format: Option<String>,
    format_version: Option<u32>,
    kind: Option<ModelKind>,
}

#[derive(Deserialize)]
struct FileIn<M> {
    model: M,
}

impl AnyModel {
    /// The model behind the common interface.
    pub fn as_model(&self) -> &dyn OneStepModel {
        match self {
            Self::Svr(m) => m.as_ref(),
            Self::Icr(m) => m,
            Self::Arx(m) => m,
        }
    }

    /// The kind of model.
    pub fn kind(&self) -> ModelKind {
        self.as_model().kind()
    }

    /// The model as MessagePack bytes (`format`, `format_version`, `kind`, `model`).
    pub fn to_bytes(&self) -> Result<Vec<u8>, SvrError> {
        fn enc<M: Serialize>(kind: ModelKind, m: &M) -> Result<Vec<u8>, SvrError> {
            rmp_serde::to_vec_named(&FileOut {
                format: MODEL_FORMAT,
                format_version: MODEL_FORMAT_VERSION,
                kind,
                model: m,
            })
            .map_err(|e| SvrError::ModelEncode {
                reason: e.to_string(),
            })
        }
        match self {
            Self::Svr(m) => enc(ModelKind::Svr, m.as_ref()),
            Self::Icr(m) => enc(ModelKind::Icr, m),
            Self::Arx(m) => enc(ModelKind::Arx, m),
        }
    }

    /// Reads a model from MessagePack bytes; `origin` names the source in errors.
    pub fn from_bytes(bytes: &[u8], origin: &str) -> Result<Self, SvrError> {
        let corrupt = |reason: String| SvrError::ModelDecode {
            origin: origin.to_string(),
            reason,
        };
        if bytes.starts_with(b"DSLVTRAJ") {
            return Err(corrupt(
                "this is a trajectory (dataset) file, not a model: give the file `dslv train -o` wrote"
                    .into(),
            ));
        }
        let header: FileHeader = rmp_serde::from_slice(bytes).map_err(|_| {
            corrupt(
                "not a dslv model file (it does not decode as MessagePack with a model header)"
                    .into(),
            )
        })?;
        if header.format.as_deref() != Some(MODEL_FORMAT) {
            return Err(corrupt(format!(
                "format is {:?}, expected {MODEL_FORMAT:?}",
                header.format.unwrap_or_default()
            )));
        }
        let kind = match header.format_version {
            Some(v) if (OLDEST_READABLE_MODEL_VERSION..=MODEL_FORMAT_VERSION).contains(&v) => {
                header.kind.unwrap_or(ModelKind::Svr)
            }
            found => {
                return Err(SvrError::ModelVersion {
                    origin: origin.to_string(),
                    found,
                    supported: MODEL_FORMAT_VERSION,
                });
            }
        };
        fn dec<M: serde::de::DeserializeOwned>(bytes: &[u8]) -> Result<M, String> {
            rmp_serde::from_slice::<FileIn<M>>(bytes)
                .map(|f| f.model)
                .map_err(|e| e.to_string())
        }
        let model = match kind {
            ModelKind::Svr => AnyModel::Svr(Box::new(dec(bytes).map_err(corrupt)?)),
            ModelKind::Icr => AnyModel::Icr(dec(bytes).map_err(corrupt)?),
            ModelKind::Arx => AnyModel::Arx(dec(bytes).map_err(corrupt)?),
        };
        model.check().map_err(corrupt)?;
        Ok(model)
    }

    /// Internal consistency of a decoded model.
    fn check(&self) -> Result<(), String> {
        let m = self.as_model();
        let dt = m.sample_interval_s();
        if !(dt.is_finite() && dt > 0.0) {
            return Err(format!("sample interval {dt} s"));
        }
        if m.features() == FeatureSet::Commands && m.command_mode().is_none() {
            return Err("a commands model without its command mode".into());
        }
        match self {
            Self::Svr(s) => s.check(),
            Self::Icr(i) => i.check(),
            Self::Arx(a) => a.check(),
        }
    }

    /// Writes the model atomically (a temporary file in the same folder, then renamed),
    /// sealed with a CRC-32 that [`AnyModel::load`] checks.
    pub fn save(&self, path: &Path) -> Result<(), SvrError> {
        let bytes = dslv_types::seal(self.to_bytes()?);
        dslv_types::write_atomic(path, &bytes).map_err(|e| match e {
            TypesError::Io { path, source, .. } => SvrError::Io { path, source },
            other => SvrError::Io {
                path: path.to_path_buf(),
                source: std::io::Error::other(other.to_string()),
            },
        })
    }

    /// Reads a model written by [`AnyModel::save`] (or by an older `MotionModel::save`).
    ///
    /// Errors: [`SvrError::Io`], [`SvrError::ModelDecode`] for a corrupt or foreign file,
    /// [`SvrError::ModelVersion`] for another format version.
    pub fn load(path: &Path) -> Result<Self, SvrError> {
        let bytes = std::fs::read(path).map_err(|source| SvrError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        let payload = dslv_types::unseal(path, &bytes).map_err(|e| SvrError::ModelDecode {
            origin: path.display().to_string(),
            reason: e.to_string(),
        })?;
        Self::from_bytes(payload, &path.display().to_string())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_version_1_header_without_kind_reads_as_svr_and_unknown_versions_are_refused() {
        #[derive(Serialize)]
        struct Head<'a> {
            format: &'a str,
            format_version: u32,
        }
        let v9 = rmp_serde::to_vec_named(&Head {
            format: MODEL_FORMAT,
            format_version: 9,
        })
        .expect("encode");
        let e = AnyModel::from_bytes(&v9, "m").expect_err("v9");
        assert!(
            matches!(e, SvrError::ModelVersion { found: Some(9), .. }),
            "{e}"
        );
        let v1 = rmp_serde::to_vec_named(&Head {
            format: MODEL_FORMAT,
            format_version: 1,
        })
        .expect("encode");
        // A v1 header is accepted; the missing model then makes it corrupt, not foreign.
        let e = AnyModel::from_bytes(&v1, "m").expect_err("no model");
        assert!(matches!(e, SvrError::ModelDecode { .. }), "{e}");
    }

    #[test]
    fn kind_names_are_the_command_line_names() {
        let names: Vec<&str> = ModelKind::ALL.iter().map(|k| k.name()).collect();
        assert_eq!(names, ["svr", "icr", "arx"]);
    }
}
