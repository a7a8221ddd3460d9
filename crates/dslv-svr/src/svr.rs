//! Hyperparameters, fitting and the trained ε-SVR model.

use serde::{Deserialize, Serialize};

use crate::SvrError;
use crate::kernel::{self, DEFAULT_CACHE_MB, Kernel, KernelMatrix, Source, SquaredDistances};
use crate::smo::{self, SmoProblem};

/// ε-SVR hyperparameters.
///
/// Kernel width convention (LIBSVM's): K(u, v) = exp(−γ‖u − v‖²). A Gaussian of width σ has
/// γ = 1/(2σ²); use [`SvrParams::from_sigma`] for that form.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SvrParams {
    /// Box constraint C > 0 (penalty on deviations beyond ε). Default 1.
    pub c: f64,
    /// Half-width ε ≥ 0 of the insensitive tube, in target units. Default 0.1.
    pub epsilon: f64,
    /// RBF γ > 0, in 1/(feature unit)². Default 1. Ignored by the linear kernel.
    pub gamma: f64,
    /// Stopping tolerance on the maximal violating pair, > 0. Default 1e-3 (LIBSVM's).
    pub tolerance: f64,
    /// Shrinking heuristic on (LIBSVM's default); it changes speed, not the optimum.
    pub shrinking: bool,
    /// Kernel function. Default RBF.
    pub kernel: Kernel,
    /// Kernel storage of the fit, MiB (> 0; default [`DEFAULT_CACHE_MB`]): the whole l × l
    /// f32 kernel when it fits, otherwise an LRU cache of kernel rows of this size (as
    /// LIBSVM's `-m`). Changes the speed and memory of a fit, never its result. Not
    /// serialised (a setting of the machine, not of the model).
    #[serde(skip)]
    pub cache_mb: f64,
    /// SMO iteration limit; `None` (default) is LIBSVM's max(10⁷, 100 · 2l). A fit that
    /// reaches it stops with [`SvrFit::converged`] false. Not serialised.
    #[serde(skip)]
    pub max_iterations: Option<usize>,
}

impl Default for SvrParams {
    fn default() -> Self {
        Self {
            c: 1.0,
            epsilon: 0.1,
            gamma: 1.0,
            tolerance: 1e-3,
            shrinking: true,
            kernel: Kernel::Rbf,
            cache_mb: DEFAULT_CACHE_MB,
            max_iterations: None,
        }
    }
}

impl SvrParams {
    /// RBF parameters from a Gaussian width σ: γ = 1/(2σ²); tolerance and shrinking at
    /// their defaults. Not validated: call [`validate`](Self::validate) (σ = 0 gives γ = ∞).
    pub fn from_sigma(c: f64, epsilon: f64, sigma: f64) -> Self {
        Self {
            c,
            epsilon,
            gamma: 1.0 / (2.0 * sigma * sigma),
            ..Self::default()
        }
    }

    /// The Gaussian width σ = 1/√(2γ) matching `gamma`.
    pub fn sigma(&self) -> f64 {
        1.0 / (2.0 * self.gamma).sqrt()
    }

    /// Checks every field.
    ///
    /// # Errors
    /// [`SvrError::InvalidParameter`] naming the field when C ≤ 0, ε < 0, γ ≤ 0 (RBF only),
    /// tolerance ≤ 0, cache_mb ≤ 0, any of them not finite, or `max_iterations` = 0.
    pub fn validate(&self) -> Result<(), SvrError> {
        let bad = |parameter, value, expected| {
            Err(SvrError::InvalidParameter {
                parameter,
                value,
                expected,
            })
        };
        if !(self.c.is_finite() && self.c > 0.0) {
            return bad("c", self.c, "a finite value > 0");
        }
        if !(self.epsilon.is_finite() && self.epsilon >= 0.0) {
            return bad("epsilon", self.epsilon, "a finite value >= 0");
        }
        if self.kernel == Kernel::Rbf && !(self.gamma.is_finite() && self.gamma > 0.0) {
            return bad("gamma", self.gamma, "a finite value > 0");
        }
        if !(self.tolerance.is_finite() && self.tolerance > 0.0) {
            return bad("tolerance", self.tolerance, "a finite value > 0");
        }
        if !(self.cache_mb.is_finite() && self.cache_mb > 0.0) {
            return bad("cache_mb", self.cache_mb, "a finite value > 0");
        }
        if self.max_iterations == Some(0) {
            return bad("max_iterations", 0.0, "at least 1");
        }
        Ok(())
    }
}

/// A previous solution of the dual, reusable as the starting point of another fit on the
/// same samples.
///
/// The dual's feasible set does not depend on ε or γ, and scaling every coefficient by
/// C'/C keeps it feasible for a smaller C' (for a larger C' the old point already is), so
/// any earlier solution is a valid start; the solver recomputes the gradient once and
/// continues from there. The optimum reached is the same as from a cold start (within the
/// tolerance); only the path differs.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct WarmStart {
    /// The C the solution was computed with.
    pub c: f64,
    /// α_i (one per sample).
    pub alpha: Vec<f64>,
    /// α*_i (one per sample).
    pub alpha_star: Vec<f64>,
}

impl WarmStart {
    /// Number of samples.
    pub fn len(&self) -> usize {
        self.alpha.len()
    }

    /// True for a warm start of zero samples.
    pub fn is_empty(&self) -> bool {
        self.alpha.is_empty()
    }

    /// (α, α*) made feasible for box `c`: multiplied by min(1, c/C) (scaling by c/C keeps
    /// Σ(α − α*) = 0 and the box; when the box grows the old point is already feasible and
    /// closer to the new optimum than a scaled one, since free coefficients need not grow).
    fn scaled(&self, c: f64) -> (Vec<f64>, Vec<f64>) {
        let f = (c / self.c).min(1.0);
        let scale = |v: &f64| {
            if !v.is_finite() || *v <= 0.0 {
                0.0
            } else if *v >= self.c && c <= self.c {
                c
            } else {
                (v * f).min(c)
            }
        };
        (
            self.alpha.iter().map(scale).collect(),
            self.alpha_star.iter().map(scale).collect(),
        )
    }
}

/// Result of one fit.
#[derive(Debug, Clone)]
pub struct SvrFit {
    /// The trained model.
    pub model: SvrModel,
    /// The dual solution, to warm-start a later fit on the same samples.
    pub warm: WarmStart,
    /// SMO iterations (two-variable updates).
    pub iterations: usize,
    /// False when the iteration limit ([`SvrParams::max_iterations`]; by default LIBSVM's
    /// max(10⁷, 200 l)) stopped the solver.
    pub converged: bool,
    /// Dual objective ½βᵀQβ + pᵀβ at the solution.
    pub objective: f64,
    /// In-sample predictions f(x_i), read off the solver's gradient (no extra kernel
    /// evaluations; the kernel there is single precision, so they agree with
    /// [`SvrModel::predict`] to about 1e-6 relative).
    pub train_predictions: Vec<f64>,
}

/// Fits an ε-SVR on rows `x` and targets `y`, reading the RBF kernel from a precomputed
/// squared-distance matrix of the same rows.
///
/// `warm`, if given, must come from a fit on the same samples (any C, ε or γ).
///
/// # Errors
/// [`SvrError::InvalidParameter`]; the data errors of [`SquaredDistances::new`];
/// [`SvrError::LengthMismatch`] when `y` differs in length from `x`;
/// [`SvrError::NonFiniteTarget`]; [`SvrError::DistanceMismatch`] when `dist` was built from
/// other rows; [`SvrError::WarmStartMismatch`] for a warm start of another size.
pub fn fit_precomputed(
    dist: &SquaredDistances,
    x: &[Vec<f64>],
    y: &[f64],
    params: &SvrParams,
    warm: Option<&WarmStart>,
) -> Result<SvrFit, SvrError> {
    params.validate()?;
    kernel::check_rows(x)?;
    if dist.len() != x.len()
        || dist.n_features() != x[0].len()
        || dist.fingerprint() != kernel::fingerprint(x)
    {
        return Err(SvrError::DistanceMismatch {
            expected: dist.len(),
            found: x.len(),
        });
    }
    let source = match params.kernel {
        Kernel::Rbf => Source::Rbf {
            dist,
            gamma: params.gamma,
        },
        Kernel::Linear => Source::Linear { rows: x },
    };
    fit_checked(source, x, y, params, warm)
}

fn fit_checked(
    source: Source<'_>,
    x: &[Vec<f64>],
    y: &[f64],
    params: &SvrParams,
    warm: Option<&WarmStart>,
) -> Result<SvrFit, SvrError> {
    let l = x.len();
    if y.len() != l {
        return Err(SvrError::LengthMismatch {
            rows: l,
            targets: y.len(),
        });
    }
    if let Some((row, &value)) = y.iter().enumerate().find(|(_, v)| !v.is_finite()) {
        return Err(SvrError::NonFiniteTarget { row, value });
    }
    let start = match warm {
        Some(w) => {
            if w.alpha.len() != l || w.alpha_star.len() != l {
                return Err(SvrError::WarmStartMismatch {
                    expected: l,
                    found: w.alpha.len().min(w.alpha_star.len()),
                });
            }
            if !(w.c.is_finite() && w.c > 0.0) {
                return Err(SvrError::InvalidParameter {
                    parameter: "warm.c",
                    value: w.c,
                    expected: "a finite value > 0",
                });
            }
            Some(w.scaled(params.c))
        }
        None => None,
    };
    // Saturating float-to-int cast: a huge cache is simply the whole matrix.
    let cache_bytes = (params.cache_mb * 1_048_576.0) as usize;
    let mut km = KernelMatrix::new(l, source, cache_bytes);
    let sol = smo::solve(
        &mut km,
        SmoProblem {
            y,
            c: params.c,
            epsilon: params.epsilon,
            tolerance: params.tolerance,
            shrinking: params.shrinking,
            max_iterations: params.max_iterations,
            start,
        },
    );
    let (alpha, alpha_star) = sol.beta.split_at(l);
    let d = x[0].len();
    let mut support = Vec::new();
    let mut coef = Vec::new();
    for m in 0..l {
        let cm = alpha[m] - alpha_star[m];
        if cm != 0.0 {
            support.extend_from_slice(&x[m]);
            coef.push(cm);
        }
    }
    // G_i = ε − y_i + Σ_m coef_m K_im for the first half, so f(x_i) = G_i − ε + y_i − ρ.
    let train_predictions = (0..l)
        .map(|m| sol.grad[m] - params.epsilon + y[m] - sol.rho)
        .collect();
    Ok(SvrFit {
        model: SvrModel {
            kernel: params.kernel,
            gamma: params.gamma,
            n_features: d,
            lanes: Lanes::new(&support, &coef, d),
            support,
            coef,
            rho: sol.rho,
        },
        warm: WarmStart {
            c: params.c,
            alpha: alpha.to_vec(),
            alpha_star: alpha_star.to_vec(),
        },
        iterations: sol.iterations,
        converged: sol.converged,
        objective: sol.objective,
        train_predictions,
    })
}

/// A trained ε-SVR: f(x) = Σ_i coef_i K(sv_i, x) − ρ.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(try_from = "ModelRepr", into = "ModelRepr")]
pub struct SvrModel {
    kernel: Kernel,
    gamma: f64,
    n_features: usize,
    /// Support vectors, row-major (n_support × n_features).
    support: Vec<f64>,
    /// α_i − α*_i per support vector.
    coef: Vec<f64>,
    rho: f64,
    /// The support vectors again, transposed in blocks of [`LANES`] for the gradient
    /// (derived from `support` and `coef`, never stored in a file).
    lanes: Lanes,
}

/// Support vectors per block of [`Lanes`].
const LANES: usize = 8;

/// coef_l · exp(−γ‖x − s_l‖²) for the [`LANES`] support vectors of one block (`block[j]`
/// holds feature j of each).
#[inline(always)]
fn rbf_block(block: &[[f64; LANES]], cs: &[f64; LANES], x: &[f64], gamma: f64) -> [f64; LANES] {
    let mut d2 = [0.0; LANES];
    for (col, xj) in block.iter().zip(x) {
        for l in 0..LANES {
            let t = xj - col[l];
            d2[l] += t * t;
        }
    }
    let mut ck = [0.0; LANES];
    for l in 0..LANES {
        ck[l] = cs[l] * kernel::exp_nonpositive(-gamma * d2[l]);
    }
    ck
}

/// Support vectors in blocks of [`LANES`], feature-major inside a block
/// (`values[(block·d + j)·LANES + lane]`), the last block padded with zero coefficients,
/// so the kernel sums of a block vectorise across support vectors.
#[derive(Debug, Clone, PartialEq, Default)]
struct Lanes {
    values: Vec<f64>,
    coef: Vec<f64>,
}

impl Lanes {
    fn new(support: &[f64], coef: &[f64], d: usize) -> Self {
        let blocks = coef.len().div_ceil(LANES);
        let mut values = vec![0.0; blocks * d * LANES];
        let mut padded = vec![0.0; blocks * LANES];
        for (i, (sv, c)) in support.chunks_exact(d.max(1)).zip(coef).enumerate() {
            let (b, l) = (i / LANES, i % LANES);
            padded[i] = *c;
            for (j, v) in sv.iter().enumerate() {
                values[(b * d + j) * LANES + l] = *v;
            }
        }
        Self {
            values,
            coef: padded,
        }
    }
}

#[derive(Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct ModelRepr {
    kernel: Kernel,
    gamma: f64,
    n_features: usize,
    support: Vec<f64>,
    coef: Vec<f64>,
    rho: f64,
}

impl From<SvrModel> for ModelRepr {
    fn from(m: SvrModel) -> Self {
        Self {
            kernel: m.kernel,
            gamma: m.gamma,
            n_features: m.n_features,
            support: m.support,
            coef: m.coef,
            rho: m.rho,
        }
    }
}

impl TryFrom<ModelRepr> for SvrModel {
    type Error = SvrError;

    fn try_from(r: ModelRepr) -> Result<Self, SvrError> {
        let bad = |reason: String| Err(SvrError::InvalidModel { reason });
        if r.n_features == 0 {
            return bad("zero features".into());
        }
        if Some(r.support.len()) != r.coef.len().checked_mul(r.n_features) {
            return bad(format!(
                "{} support-vector values do not make {} vectors of {} features",
                r.support.len(),
                r.coef.len(),
                r.n_features
            ));
        }
        if !r
            .support
            .iter()
            .chain(&r.coef)
            .chain([&r.rho])
            .all(|v| v.is_finite())
        {
            return bad("non-finite value".into());
        }
        if r.kernel == Kernel::Rbf && !(r.gamma.is_finite() && r.gamma > 0.0) {
            return bad(format!("gamma {} is not > 0", r.gamma));
        }
        Ok(Self {
            kernel: r.kernel,
            gamma: r.gamma,
            n_features: r.n_features,
            lanes: Lanes::new(&r.support, &r.coef, r.n_features),
            support: r.support,
            coef: r.coef,
            rho: r.rho,
        })
    }
}

impl SvrModel {
    /// An RBF kernel expansion f(x) = Σ_k coef_k exp(−γ‖c_k − x‖²) − ρ over any centres
    /// (row-major, `n_features` per centre): the form the Nyström model folds into.
    ///
    /// Errors: [`SvrError::InvalidModel`] for inconsistent sizes or non-finite values.
    pub(crate) fn rbf_expansion(
        gamma: f64,
        n_features: usize,
        centres: Vec<f64>,
        coef: Vec<f64>,
        rho: f64,
    ) -> Result<Self, SvrError> {
        Self::try_from(ModelRepr {
            kernel: Kernel::Rbf,
            gamma,
            n_features,
            support: centres,
            coef,
            rho,
        })
    }
}

impl SvrModel {
    /// Fits an ε-SVR on rows `x` and targets `y`, computing only the kernel rows the solver
    /// touches; use [`fit_precomputed`] to share one distance matrix across many fits. Both
    /// give identical models.
    ///
    /// # Errors
    /// As [`fit_precomputed`].
    pub fn fit(x: &[Vec<f64>], y: &[f64], params: &SvrParams) -> Result<SvrFit, SvrError> {
        params.validate()?;
        match params.kernel {
            Kernel::Rbf => {
                kernel::check_rows(x)?;
                let norms = x.iter().map(|r| kernel::dot(r, r)).collect();
                let source = Source::RbfRows {
                    rows: x,
                    columns: kernel::columns(x),
                    norms,
                    gamma: params.gamma,
                };
                fit_checked(source, x, y, params, None)
            }
            Kernel::Linear => {
                kernel::check_rows(x)?;
                fit_checked(Source::Linear { rows: x }, x, y, params, None)
            }
        }
    }

    /// f(x) = Σ coef_i K(sv_i, x) − ρ, in double precision.
    ///
    /// Returns NaN when `x` does not have [`n_features`](Self::n_features) values; use
    /// [`try_predict`](Self::try_predict) for a typed error instead.
    pub fn predict(&self, x: &[f64]) -> f64 {
        if x.len() != self.n_features {
            return f64::NAN;
        }
        let sum = match self.kernel {
            Kernel::Rbf => self.rbf_sums(x, None),
            Kernel::Linear => self
                .support
                .chunks_exact(self.n_features)
                .zip(&self.coef)
                .map(|(sv, c)| c * kernel::dot(sv, x))
                .sum(),
        };
        sum - self.rho
    }

    /// f(x) as [`predict`](Self::predict) gives it, and its gradient ∂f/∂x written into
    /// `gradient` (one value per feature).
    ///
    /// RBF: ∂/∂x exp(−γ‖x − s‖²) = −2γ(x − s)·exp(−γ‖x − s‖²), summed with the dual
    /// coefficients; linear: Σ coef_i s_i.
    ///
    /// Returns NaN (and leaves `gradient` untouched) when `x` or `gradient` does not have
    /// [`n_features`](Self::n_features) values (or the model has none).
    pub fn predict_with_gradient(&self, x: &[f64], gradient: &mut [f64]) -> f64 {
        let d = self.n_features;
        if d == 0 || x.len() != d || gradient.len() != d {
            return f64::NAN;
        }
        let sum = match self.kernel {
            Kernel::Rbf => {
                let mut lanes = vec![[0.0; LANES]; d];
                let sum = self.rbf_sums(x, Some(&mut lanes));
                let g2 = -2.0 * self.gamma;
                for (g, l) in gradient.iter_mut().zip(&lanes) {
                    *g = g2 * l.iter().sum::<f64>();
                }
                sum
            }
            Kernel::Linear => {
                gradient.fill(0.0);
                let mut sum = 0.0;
                for (sv, c) in self.support.chunks_exact(d).zip(&self.coef) {
                    sum += c * kernel::dot(sv, x);
                    for (g, si) in gradient.iter_mut().zip(sv) {
                        *g += c * si;
                    }
                }
                sum
            }
        };
        sum - self.rho
    }

    /// Σ coef_i K(sv_i, x) over the RBF model's support vectors, and with `gradient` the
    /// per-feature sums Σ coef_i K(sv_i, x)·(x_j − s_ij), each kept per lane. The AVX2
    /// copy when the CPU has it (the same operations in the same order, so bit-identical;
    /// see `simd`).
    fn rbf_sums(&self, x: &[f64], gradient: Option<&mut [[f64; LANES]]>) -> f64 {
        #[cfg(target_arch = "x86_64")]
        if crate::simd::avx2() {
            #[allow(unsafe_code)]
            // SAFETY: `simd::avx2()` has just checked that this CPU supports AVX2, the only
            // requirement of calling a function compiled with `target_feature(enable = "avx2")`.
            return unsafe { self.rbf_sums_avx2(x, gradient) };
        }
        self.rbf_sums_portable(x, gradient)
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    fn rbf_sums_avx2(&self, x: &[f64], gradient: Option<&mut [[f64; LANES]]>) -> f64 {
        self.rbf_sums_portable(x, gradient)
    }

    /// Blocks of [`LANES`] support vectors, transposed: every inner loop runs across the
    /// block's support vectors on fixed-size arrays, so it vectorises, and every sum is
    /// kept per lane until the end (no reduction inside the loop).
    #[inline(always)]
    fn rbf_sums_portable(&self, x: &[f64], gradient: Option<&mut [[f64; LANES]]>) -> f64 {
        let d = self.n_features;
        let (columns, _) = self.lanes.values.as_chunks::<LANES>();
        let (coef, _) = self.lanes.coef.as_chunks::<LANES>();
        let mut sums = [0.0; LANES];
        match gradient {
            None => {
                for (block, cs) in columns.chunks_exact(d).zip(coef) {
                    let ck = rbf_block(block, cs, x, self.gamma);
                    for l in 0..LANES {
                        sums[l] += ck[l];
                    }
                }
            }
            Some(g) => {
                // The kernel values first, then one pass per feature with its lane sums in
                // registers (accumulating all features per block would go through memory).
                let mut cks = Vec::with_capacity(coef.len());
                for (block, cs) in columns.chunks_exact(d).zip(coef) {
                    let ck = rbf_block(block, cs, x, self.gamma);
                    for l in 0..LANES {
                        sums[l] += ck[l];
                    }
                    cks.push(ck);
                }
                for (j, (gl, xj)) in g.iter_mut().zip(x).enumerate() {
                    let mut acc = [0.0; LANES];
                    for (ck, block) in cks.iter().zip(columns.chunks_exact(d)) {
                        let col = &block[j];
                        for l in 0..LANES {
                            acc[l] += ck[l] * (xj - col[l]);
                        }
                    }
                    *gl = acc;
                }
            }
        }
        sums.iter().sum()
    }

    /// [`predict`](Self::predict) with a check of the dimension.
    ///
    /// # Errors
    /// [`SvrError::DimensionMismatch`] when `x` has the wrong number of features.
    pub fn try_predict(&self, x: &[f64]) -> Result<f64, SvrError> {
        if x.len() != self.n_features {
            return Err(SvrError::DimensionMismatch {
                expected: self.n_features,
                found: x.len(),
            });
        }
        Ok(self.predict(x))
    }

    /// Number of support vectors (samples with α_i ≠ α*_i).
    pub fn n_support(&self) -> usize {
        self.coef.len()
    }

    /// The bias ρ (LIBSVM's sign: f(x) = Σ coef K − ρ).
    pub fn rho(&self) -> f64 {
        self.rho
    }

    /// Number of input features.
    pub fn n_features(&self) -> usize {
        self.n_features
    }

    /// Kernel function.
    pub fn kernel(&self) -> Kernel {
        self.kernel
    }

    /// RBF γ the model was trained with.
    pub fn gamma(&self) -> f64 {
        self.gamma
    }

    /// Dual coefficients α_i − α*_i, one per support vector.
    pub fn coefficients(&self) -> &[f64] {
        &self.coef
    }

    /// Support vector `k` (its feature values).
    ///
    /// # Panics
    /// If `k >= n_support()`.
    pub fn support_vector(&self, k: usize) -> &[f64] {
        &self.support[k * self.n_features..(k + 1) * self.n_features]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Agreement of the solver's in-sample predictions with `predict` (f32 kernel inside).
    const TRAIN_PREDICTION_TOL: f64 = 1e-5;

    fn data() -> (Vec<Vec<f64>>, Vec<f64>) {
        let x: Vec<Vec<f64>> = (0..80)
            .map(|i| {
                let t = f64::from(i) / 79.0;
                vec![t, (3.0 * t).cos()]
            })
            .collect();
        let y = x.iter().map(|r| (5.0 * r[0]).sin() + 0.3 * r[1]).collect();
        (x, y)
    }

    /// The blocked, lane-summed prediction against the plain sum Σ coef_i K(sv_i, x) − ρ;
    /// its gradient against central differences; the value of `predict_with_gradient` is
    /// `predict`'s bit for bit; the AVX2 and portable copies agree bit for bit.
    #[test]
    fn blocked_prediction_and_gradient_match_the_plain_sum_and_finite_differences() {
        let (x, y) = data();
        // 80 rows with a small ε: most are support vectors, so the last block is partial.
        let m = SvrModel::fit(&x, &y, &SvrParams::from_sigma(10.0, 0.001, 0.4))
            .unwrap()
            .model;
        assert!(
            !m.n_support().is_multiple_of(LANES) && m.n_support() > 2 * LANES,
            "{}",
            m.n_support()
        );
        let plain = |q: &[f64]| -> f64 {
            m.support
                .chunks_exact(m.n_features)
                .zip(&m.coef)
                .map(|(sv, c)| {
                    let d2: f64 = sv.iter().zip(q).map(|(a, b)| (a - b) * (a - b)).sum();
                    c * (-m.gamma * d2).exp()
                })
                .sum::<f64>()
                - m.rho
        };
        for q in [[0.1, 0.9], [0.5, -0.2], [0.93, 0.0], [2.0, 3.0]] {
            let f = m.predict(&q);
            assert!((f - plain(&q)).abs() < 1e-12 * (1.0 + f.abs()), "{q:?}");
            let mut g = [0.0; 2];
            assert_eq!(m.predict_with_gradient(&q, &mut g).to_bits(), f.to_bits());
            for j in 0..2 {
                let h: f64 = 1e-6;
                let (mut a, mut b) = (q, q);
                a[j] += h;
                b[j] -= h;
                let fd: f64 = (m.predict(&a) - m.predict(&b)) / (2.0 * h);
                assert!(
                    (g[j] - fd).abs() < 1e-6 * (1.0 + fd.abs()),
                    "{q:?} {j}: {} vs {fd}",
                    g[j]
                );
            }
            let mut gp = [0.0; 2];
            let (fp, ap) =
                crate::simd::portable(|| (m.predict(&q), m.predict_with_gradient(&q, &mut gp)));
            assert_eq!((fp.to_bits(), ap.to_bits()), (f.to_bits(), f.to_bits()));
            assert_eq!(gp.map(f64::to_bits), g.map(f64::to_bits));
        }
    }

    #[test]
    fn validate_names_the_bad_parameter() {
        let ok = SvrParams::from_sigma(1.0, 0.1, 0.5);
        assert_eq!(ok.gamma, 2.0);
        assert!((ok.sigma() - 0.5).abs() < 1e-15);
        ok.validate().unwrap();
        let bad = |p: SvrParams| match p.validate() {
            Err(SvrError::InvalidParameter { parameter, .. }) => parameter,
            other => panic!("{other:?}"),
        };
        assert_eq!(bad(SvrParams { c: 0.0, ..ok }), "c");
        assert_eq!(bad(SvrParams { c: f64::NAN, ..ok }), "c");
        assert_eq!(
            bad(SvrParams {
                epsilon: -1e-9,
                ..ok
            }),
            "epsilon"
        );
        assert_eq!(bad(SvrParams { gamma: 0.0, ..ok }), "gamma");
        assert_eq!(bad(SvrParams::from_sigma(1.0, 0.1, 0.0)), "gamma");
        assert_eq!(
            bad(SvrParams {
                tolerance: 0.0,
                ..ok
            }),
            "tolerance"
        );
        SvrParams {
            gamma: 0.0,
            kernel: Kernel::Linear,
            ..ok
        }
        .validate()
        .unwrap();
    }

    #[test]
    fn fit_rejects_bad_data() {
        let p = SvrParams::default();
        assert!(matches!(
            SvrModel::fit(&[], &[], &p),
            Err(SvrError::EmptyData)
        ));
        assert!(matches!(
            SvrModel::fit(&[vec![1.0], vec![2.0]], &[1.0], &p),
            Err(SvrError::LengthMismatch {
                rows: 2,
                targets: 1
            })
        ));
        assert!(matches!(
            SvrModel::fit(&[vec![1.0], vec![2.0]], &[1.0, f64::INFINITY], &p),
            Err(SvrError::NonFiniteTarget { row: 1, .. })
        ));
        assert!(matches!(
            SvrModel::fit(&[vec![1.0], vec![2.0, 3.0]], &[1.0, 2.0], &p),
            Err(SvrError::RaggedRow { row: 1, .. })
        ));
        let (x, y) = data();
        let other = SquaredDistances::new(&x[..40]).unwrap();
        assert!(matches!(
            fit_precomputed(&other, &x, &y, &p, None),
            Err(SvrError::DistanceMismatch { .. })
        ));
        let mut moved = x.clone();
        moved[3][0] += 1e-9;
        let dist = SquaredDistances::new(&x).unwrap();
        assert!(matches!(
            fit_precomputed(&dist, &moved, &y, &p, None),
            Err(SvrError::DistanceMismatch { .. })
        ));
    }

    #[test]
    fn precomputed_and_direct_fits_give_identical_models() {
        let (x, y) = data();
        let p = SvrParams {
            c: 5.0,
            epsilon: 0.01,
            gamma: 4.0,
            ..SvrParams::default()
        };
        let dist = SquaredDistances::new(&x).unwrap();
        let a = fit_precomputed(&dist, &x, &y, &p, None).unwrap();
        let b = SvrModel::fit(&x, &y, &p).unwrap();
        assert_eq!(a.model, b.model);
        assert_eq!(a.iterations, b.iterations);
        for (xi, f) in x.iter().zip(&a.train_predictions) {
            assert!((a.model.predict(xi) - f).abs() < TRAIN_PREDICTION_TOL);
        }
    }

    #[test]
    fn warm_start_reaches_the_cold_start_optimum() {
        let (x, y) = data();
        let dist = SquaredDistances::new(&x).unwrap();
        let first = SvrParams {
            c: 10.0,
            epsilon: 0.02,
            gamma: 3.0,
            tolerance: 1e-6,
            ..SvrParams::default()
        };
        let warm = fit_precomputed(&dist, &x, &y, &first, None).unwrap().warm;
        for next in [
            SvrParams {
                c: 2.0,
                epsilon: 0.05,
                gamma: 5.0,
                ..first
            },
            SvrParams {
                c: 40.0,
                epsilon: 0.01,
                gamma: 2.0,
                ..first
            },
        ] {
            let cold = fit_precomputed(&dist, &x, &y, &next, None).unwrap();
            let hot = fit_precomputed(&dist, &x, &y, &next, Some(&warm)).unwrap();
            assert!(hot.converged);
            let rel = (hot.objective - cold.objective).abs() / cold.objective.abs();
            assert!(
                rel < 1e-6,
                "objectives {} vs {}",
                hot.objective,
                cold.objective
            );
            for xi in &x {
                assert!((hot.model.predict(xi) - cold.model.predict(xi)).abs() < 1e-3);
            }
        }
        let short = WarmStart {
            alpha: vec![0.0; 3],
            alpha_star: vec![0.0; 3],
            c: 1.0,
        };
        assert!(matches!(
            fit_precomputed(&dist, &x, &y, &first, Some(&short)),
            Err(SvrError::WarmStartMismatch {
                expected: 80,
                found: 3
            })
        ));
    }

    #[test]
    fn warm_start_scaled_to_a_smaller_box_stays_feasible() {
        let w = WarmStart {
            c: 4.0,
            alpha: vec![4.0, 1.0, 0.0],
            alpha_star: vec![0.0, 2.0, 3.0],
        };
        let (a, b) = w.scaled(2.0);
        assert_eq!(a, vec![2.0, 0.5, 0.0]);
        assert_eq!(b, vec![0.0, 1.0, 1.5]);
        let (a, b) = w.scaled(8.0);
        assert_eq!((a, b), (w.alpha.clone(), w.alpha_star.clone()));
    }

    #[test]
    fn saved_model_predicts_bit_identically_and_corruption_is_an_error() {
        let (x, y) = data();
        let fit = SvrModel::fit(
            &x,
            &y,
            &SvrParams {
                c: 3.0,
                epsilon: 0.05,
                gamma: 2.0,
                ..SvrParams::default()
            },
        )
        .unwrap();
        let bytes = rmp_serde::to_vec_named(&fit.model).unwrap();
        let back: SvrModel = rmp_serde::from_slice(&bytes).unwrap();
        for xi in &x {
            assert_eq!(back.predict(xi).to_bits(), fit.model.predict(xi).to_bits());
        }
        let mut repr = ModelRepr::from(fit.model.clone());
        repr.coef.push(1.0);
        let bytes = rmp_serde::to_vec_named(&repr).unwrap();
        assert!(rmp_serde::from_slice::<SvrModel>(&bytes).is_err());
        assert!(fit.model.predict(&[1.0]).is_nan());
        assert!(matches!(
            fit.model.try_predict(&[1.0]),
            Err(SvrError::DimensionMismatch {
                expected: 2,
                found: 1
            })
        ));
    }

    #[test]
    fn linear_kernel_recovers_a_linear_function() {
        let x: Vec<Vec<f64>> = (0..30)
            .map(|i| vec![f64::from(i) / 29.0, f64::from(i % 5)])
            .collect();
        let y: Vec<f64> = x.iter().map(|r| 2.0 * r[0] - 0.5 * r[1] + 1.0).collect();
        let p = SvrParams {
            c: 100.0,
            epsilon: 0.001,
            kernel: Kernel::Linear,
            tolerance: 1e-6,
            ..SvrParams::default()
        };
        let fit = SvrModel::fit(&x, &y, &p).unwrap();
        for (xi, yi) in x.iter().zip(&y) {
            assert!((fit.model.predict(xi) - yi).abs() < 0.01);
        }
    }
}
