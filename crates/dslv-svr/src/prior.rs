//! The prior a motion model's six SVRs learn the residual of (`prior` in the training
//! config): nothing, a least-squares affine model of the inputs, or the identified ICR
//! kinematic model ([`IcrModel`]) — a grey-box model whose kernels learn what the
//! kinematics leaves (the drives' and the hull's transients, the slip the identified ICRs
//! do not describe).

use serde::{Deserialize, Serialize};

use crate::SvrError;
use crate::baseline::IcrModel;
use crate::features::FeatureSet;
use crate::pipeline;

/// What the six SVRs of a motion model learn the residual of (`prior` in the training
/// config; the older key `linear_prior = true | false` still reads as `"linear"` |
/// `"none"`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Prior {
    /// No prior: the SVRs learn the targets themselves (the paper's method).
    None,
    /// A least-squares affine model of the same inputs, fitted on the training block
    /// (a semi-parametric model: the linear part carries what extrapolates, the kernels
    /// the nonlinear rest).
    #[default]
    Linear,
    /// The tracked-vehicle ICR kinematic model with a ground-frame drift
    /// ([`IcrModel::identify`] on the same training block): all six increments of the
    /// kinematics (pose from the commanded belt speeds through the identified ICRs, the
    /// velocities set to the kinematic ones), so the kernels learn the transients and the
    /// slip it leaves, and fall back to the kinematics far from the data. Only for the
    /// `commands` features of belt-speed commanded runs.
    Icr,
}

impl Prior {
    /// The name used in configs.
    pub fn name(self) -> &'static str {
        match self {
            Self::None => "none",
            Self::Linear => "linear",
            Self::Icr => "icr",
        }
    }
}

/// A fitted prior.
#[derive(Clone, Debug, PartialEq)]
pub(crate) enum PriorModel {
    /// Per target: one coefficient per raw input, then the intercept.
    Linear(Vec<Vec<f64>>),
    /// The identified kinematic model; its increments are a function of the raw
    /// `commands` inputs ([`IcrModel::increments`]).
    Icr(IcrModel),
}

/// A fitted prior, borrowed from a model or a training set.
#[derive(Clone, Copy, Debug)]
pub(crate) enum PriorRef<'a> {
    Linear(&'a [Vec<f64>]),
    Icr(&'a IcrModel),
}

impl PriorModel {
    pub(crate) fn as_ref(&self) -> PriorRef<'_> {
        match self {
            Self::Linear(l) => PriorRef::Linear(l),
            Self::Icr(m) => PriorRef::Icr(m),
        }
    }
}

impl PriorRef<'_> {
    /// The six raw targets the prior predicts from the raw inputs `raw`.
    pub(crate) fn targets(self, raw: &[f64]) -> [f64; 6] {
        match self {
            Self::Linear(l) => std::array::from_fn(|j| pipeline::linear_eval(&l[j], raw)),
            Self::Icr(m) => m.increments(raw),
        }
    }

    /// The six raw targets and their derivatives w.r.t. the raw inputs
    /// (`out.1[j][i]` = ∂target_j/∂input_i).
    pub(crate) fn targets_with_gradient(self, raw: &[f64]) -> ([f64; 6], [Vec<f64>; 6]) {
        match self {
            Self::Linear(l) => (
                self.targets(raw),
                std::array::from_fn(|j| l[j][..raw.len()].to_vec()),
            ),
            Self::Icr(m) => {
                let (t, g) = m.increments_with_gradient(raw);
                (t, std::array::from_fn(|j| g[j].to_vec()))
            }
        }
    }
}

/// Checks that the ICR prior applies to `features` with commands of `mode`.
///
/// Errors: [`SvrError::InvalidTrainConfig`] on `prior`, saying what it needs.
pub(crate) fn check_icr_applies(
    features: FeatureSet,
    mode: Option<dslv_types::CommandMode>,
) -> Result<(), SvrError> {
    let reason = if features != FeatureSet::Commands {
        format!(
            "the ICR prior predicts from the commanded belt speeds, so it needs the `commands` \
             features; these are the `{}` features (set features = \"commands\" or \"auto\" \
             with belt-speed commanded runs, or prior = \"linear\")",
            features.name()
        )
    } else if mode != Some(dslv_types::CommandMode::Velocity) {
        "the ICR prior predicts from the commanded belt speeds, and these runs are commanded \
         in track forces (use prior = \"linear\")"
            .to_string()
    } else {
        return Ok(());
    };
    Err(SvrError::InvalidTrainConfig {
        field: "prior".into(),
        reason,
    })
}
