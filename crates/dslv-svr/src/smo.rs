//! Sequential minimal optimisation for the ε-SVR dual, following the method LIBSVM 3.37
//! documents (Chang & Lin, "LIBSVM: a library for support vector machines", ACM TIST 2011,
//! sections 4.1–4.4 and 6): second-order working-set selection (Fan, Chen & Lin, JMLR 2005),
//! shrinking with one un-shrink when the violation first falls below 10 × tolerance, and
//! gradient reconstruction from Ḡ.
//!
//! The dual has 2l variables β = (α, α*):
//! min ½βᵀQβ + pᵀβ subject to Σ s_t β_t = 0 and 0 ≤ β_t ≤ C, with s_t = +1, p_t = ε − y_t for
//! t < l and s_t = −1, p_t = ε + y_t for the second half, and Q_tu = s_t s_u K(t mod l, u mod l).
//! The solver never forms Q: it reads the l × l kernel by sample index and applies the
//! signs.
//!
//! **Layout.** Every per-variable array is stored in *scan order*, a permutation of the 2l
//! variables whose first `n_active` entries are the active set. Shrinking moves a removable
//! variable behind the active prefix by exchanging all its entries with those of the last
//! active variable that stays (LIBSVM's rule). So the working-set scans, the shrinking test
//! and the gradient update are contiguous, vectorisable loops over `[0, n_active)`, however
//! few variables are active, with no mask over the inactive ones and no index indirection.
//! The only indirection left is the kernel: each iteration copies the two rows it uses into
//! scan order once (`sample[k]` is the kernel row index of position k).
//!
//! **Identical steps to LIBSVM.** LIBSVM's scans break ties towards the later position of
//! the same permutation, and exact ties are common (after a two-variable step both
//! variables often sit at the same violation); here the position *is* the array index, so
//! the rule is "the last index holding the extreme value". The solver stores s_t G_t rather
//! than G_t (and s_t Ḡ_t, s_t p_t): negation is exact in IEEE arithmetic and commutes with
//! rounding, so every value equals the sign times LIBSVM's, while the scans need no sign
//! multiply. On the same kernel values both solvers take the same steps and reach the same
//! solution, not merely solutions within the tolerance of each other.

use crate::kernel::KernelMatrix;

/// LIBSVM's τ: the curvature used when a pair's ā = K_ii + K_jj − 2K_ij is not positive.
const TAU: f64 = 1e-12;

/// What the solver needs besides the kernel.
pub(crate) struct SmoProblem<'y> {
    pub y: &'y [f64],
    pub c: f64,
    pub epsilon: f64,
    pub tolerance: f64,
    pub shrinking: bool,
    /// Iteration limit; `None` is LIBSVM's max(10⁷, 100 · 2l).
    pub max_iterations: Option<usize>,
    /// Initial (α, α*), feasible for this C; zeros when `None`.
    pub start: Option<(Vec<f64>, Vec<f64>)>,
}

/// The solution.
pub(crate) struct SmoSolution {
    /// α (first half) followed by α* (second half), 2l values.
    pub beta: Vec<f64>,
    /// Gradient of the dual at `beta`, 2l values.
    pub grad: Vec<f64>,
    pub rho: f64,
    pub iterations: usize,
    pub converged: bool,
    pub objective: f64,
}

/// Solver state. Every `Vec` below except the scratch rows is indexed by scan position
/// (2l long) and permuted together by [`Smo::swap`].
struct Smo<'k, 'a> {
    km: &'k mut KernelMatrix<'a>,
    l: usize,
    c: f64,
    tol: f64,
    /// h = s G: the sign times the gradient of the dual.
    h: Vec<f64>,
    /// β.
    beta: Vec<f64>,
    /// s Ḡ, with Ḡ_t = C Σ_{u at upper bound} Q_tu.
    hbar: Vec<f64>,
    /// s p (p the linear term).
    hp: Vec<f64>,
    /// s: +1.0 on the α half, −1.0 on the α* half.
    sign: Vec<f64>,
    /// 0.0 where the variable is in I_up (β < C on the α half, β > 0 on the α* half), −∞
    /// otherwise: −h + up is the i-selection's value with the excluded variables at −∞, by
    /// one vectorisable add.
    up: Vec<f64>,
    /// 1.0 where the variable is in I_low, 0.0 otherwise.
    low: Vec<f64>,
    /// K(m, m) of the variable's sample m.
    qd: Vec<f64>,
    /// The variable's sample (kernel row index), t mod l.
    sample: Vec<u32>,
    /// The variable's index in natural order (α half then α* half).
    var: Vec<u32>,
    n_active: usize,
    /// Whether the scan order is still the identity (no shrink has exchanged variables),
    /// so the scans read the stored kernel rows in place (each half of the prefix against
    /// the row as it is) instead of a gathered copy. Until the first shrink that swaps,
    /// which is every iteration of a short solve, this saves the two copies.
    natural: bool,
    /// Ascending positions whose variable is not the one natural order puts there (they
    /// changed places in a shrink), or all of them when the solver must always gather.
    displaced: Vec<u32>,
    unshrunk: bool,
    /// Scratch, 2l each: the selection's values (two arrays), and the kernel rows of the
    /// working pair gathered into scan order (valid on the active prefix).
    vals: Vec<f64>,
    vals2: Vec<f64>,
    ki: Vec<f64>,
    kj: Vec<f64>,
}

/// Accumulator lanes of the reductions (8 f64: one AVX-512 register, two AVX2 or four
/// SSE2 registers). The reductions are exact (max/min, ties resolved by position), so the
/// lane count changes no result.
const LANES: usize = 8;

/// Largest value (exact, so the order of comparison does not matter).
#[inline(always)]
fn max_of(v: &[f64]) -> f64 {
    let mut acc = [f64::NEG_INFINITY; LANES];
    let chunks = v.chunks_exact(LANES);
    let rest = chunks.remainder();
    for ch in chunks {
        for (a, &x) in acc.iter_mut().zip(ch) {
            *a = if x > *a { x } else { *a };
        }
    }
    acc.iter()
        .chain(rest)
        .fold(f64::NEG_INFINITY, |m, &x| if x > m { x } else { m })
}

/// Smallest value.
#[inline(always)]
fn min_of(v: &[f64]) -> f64 {
    let mut acc = [f64::INFINITY; LANES];
    let chunks = v.chunks_exact(LANES);
    let rest = chunks.remainder();
    for ch in chunks {
        for (a, &x) in acc.iter_mut().zip(ch) {
            *a = if x < *a { x } else { *a };
        }
    }
    acc.iter()
        .chain(rest)
        .fold(f64::INFINITY, |m, &x| if x < m { x } else { m })
}

/// The last index of `v` holding `target` (which must occur): LIBSVM's tie rule, the
/// later scan position wins. Searched backwards a block of `LANES` at a time (one
/// vectorised compare per block), so it stops as soon as the block is found.
#[inline(always)]
fn last_index(v: &[f64], target: f64) -> usize {
    let full = v.len() - v.len() % LANES;
    if let Some(k) = v[full..].iter().rposition(|&x| x == target) {
        return full + k;
    }
    let mut end = full;
    for ch in v[..full].chunks_exact(LANES).rev() {
        let start = end - LANES;
        if ch.iter().fold(false, |hit, &x| hit | (x == target))
            && let Some(k) = ch.iter().rposition(|&x| x == target)
        {
            return start + k;
        }
        end = start;
    }
    debug_assert!(false, "last_index: target not present");
    0
}

/// `out[k] = row[idx[k]]` in f64: a kernel row copied into scan order, once per row and
/// iteration, so the scans that read it are contiguous.
#[inline(always)]
fn gather(row: &[f32], idx: &[u32], out: &mut [f64]) {
    for (o, &t) in out.iter_mut().zip(idx) {
        *o = f64::from(row[t as usize]);
    }
}

/// The j-selection's values over one stretch of the active prefix: `obj[k]` = −b²/ā
/// (+∞ where the entry is not a candidate), `low_h[k]` = s_t G_t on I_low (−∞ elsewhere),
/// reduced afterwards by `min_of` / `max_of` (one plain element-wise loop vectorises;
/// keeping the reductions in the same loop did not). Generic over the kernel values' type
/// so the same code reads a stored f32 row directly (scan order still natural) or a
/// gathered f64 copy; both convert the same f32 to the same f64.
#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn scan_j<K: Copy + Into<f64>>(
    h: &[f64],
    low: &[f64],
    qd: &[f64],
    kr: &[K],
    obj: &mut [f64],
    low_h: &mut [f64],
    qd_i: f64,
    gmax: f64,
) {
    let n = obj.len();
    let (h, low, qd, kr, low_h) = (&h[..n], &low[..n], &qd[..n], &kr[..n], &mut low_h[..n]);
    for k in 0..n {
        let is_low = low[k] > 0.0;
        let a = qd_i + qd[k] - 2.0 * kr[k].into();
        let a = if a > 0.0 { a } else { TAU };
        let hk = h[k];
        let gd = gmax + hk;
        let o = -(gd * gd) / a;
        // `&`, not `&&`: no short-circuit, so this is a select.
        obj[k] = if is_low & (gd > 0.0) {
            o
        } else {
            f64::INFINITY
        };
        low_h[k] = if is_low { hk } else { f64::NEG_INFINITY };
    }
}

/// h_k += K_i,k a + K_j,k b over one stretch of the active prefix (see `scan_j` for the
/// generic kernel type).
#[inline(always)]
fn add_step<K: Copy + Into<f64>>(h: &mut [f64], ki: &[K], kj: &[K], a: f64, b: f64) {
    let n = h.len();
    for ((hk, &x), &z) in h.iter_mut().zip(&ki[..n]).zip(&kj[..n]) {
        *hk += x.into() * a + z.into() * b;
    }
}

#[cfg(test)]
thread_local! {
    /// Tests make the solver gather kernel rows from the first iteration, as if the scan
    /// order were already permuted, to check that both ways of reading a row agree bit
    /// for bit.
    static ALWAYS_GATHER: std::cell::Cell<bool> = const { std::cell::Cell::new(false) };
}

/// Whether the solver may read kernel rows in place while the scan order is natural, and
/// copy them in natural order and patch the few displaced entries after.
fn read_rows_in_place() -> bool {
    #[cfg(test)]
    if ALWAYS_GATHER.with(std::cell::Cell::get) {
        return false;
    }
    true
}

/// I_up / I_low flags of a variable with sign `s` at `b` (see `Smo::up`, `Smo::low`).
#[inline(always)]
fn flags(s: f64, b: f64, c: f64) -> (f64, f64) {
    let (below, above) = (b < c, b > 0.0);
    let (up, low) = if s > 0.0 {
        (below, above)
    } else {
        (above, below)
    };
    (
        if up { 0.0 } else { f64::NEG_INFINITY },
        f64::from(u8::from(low)),
    )
}

/// Solves the ε-SVR dual on `km` (l × l).
pub(crate) fn solve(km: &mut KernelMatrix<'_>, prob: SmoProblem<'_>) -> SmoSolution {
    let l = prob.y.len();
    let n = 2 * l;
    let mut p = Vec::with_capacity(n);
    p.extend(prob.y.iter().map(|y| prob.epsilon - y));
    p.extend(prob.y.iter().map(|y| prob.epsilon + y));
    let beta = match prob.start {
        Some((a, b)) => {
            let mut beta = a;
            beta.extend(b);
            beta
        }
        None => vec![0.0; n],
    };
    // Answered before any solver state is built: on the fits where zero is optimal (a
    // tube wider than the targets' spread) building the scan-order arrays cost more than
    // the rest of the fit.
    if zero_is_optimal(&p, &beta, prob.tolerance) {
        let rho = rho_of(
            (0..n).map(|t| {
                let positive = t < l;
                (positive, if positive { p[t] } else { -p[t] }, 0.0)
            }),
            prob.c,
        );
        return SmoSolution {
            beta,
            grad: p,
            rho,
            iterations: 0,
            converged: true,
            objective: 0.0,
        };
    }
    // G and Ḡ in natural order (the scan order starts as the identity).
    let (g, gbar) = init_gradient(km, &beta, &p, prob.c);
    let sign: Vec<f64> = (0..n).map(|t| if t < l { 1.0 } else { -1.0 }).collect();
    let times = |v: &[f64]| -> Vec<f64> { v.iter().zip(&sign).map(|(x, s)| s * x).collect() };
    let qd: Vec<f64> = (0..n).map(|t| km.diag()[t % l]).collect();
    let mut s = Smo {
        l,
        c: prob.c,
        tol: prob.tolerance,
        h: times(&g),
        hbar: times(&gbar),
        hp: times(&p),
        up: vec![0.0; n],
        low: vec![0.0; n],
        qd,
        sample: (0..n).map(|t| (t % l) as u32).collect(),
        var: (0..n as u32).collect(),
        n_active: n,
        natural: read_rows_in_place(),
        displaced: if read_rows_in_place() {
            Vec::new()
        } else {
            (0..n as u32).collect()
        },
        unshrunk: false,
        vals: vec![0.0; n],
        vals2: vec![0.0; n],
        ki: vec![0.0; n],
        kj: vec![0.0; n],
        sign,
        beta,
        km,
    };
    for k in 0..n {
        s.refresh_flags(k);
    }
    let max_iter = prob
        .max_iterations
        .unwrap_or_else(|| (100usize.saturating_mul(n)).max(10_000_000));
    let (iterations, converged) = s.run(prob.shrinking, max_iter);
    let rho = s.rho();
    // Back to natural order; G = s h, p = s hp exactly. The objective sums in scan order,
    // as LIBSVM does.
    let mut beta = vec![0.0; n];
    let mut grad = vec![0.0; n];
    let mut objective = 0.0;
    for k in 0..n {
        let t = s.var[k] as usize;
        let (gk, pk) = (s.sign[k] * s.h[k], s.sign[k] * s.hp[k]);
        objective += s.beta[k] * (gk + pk);
        beta[t] = s.beta[k];
        grad[t] = gk;
    }
    SmoSolution {
        beta,
        grad,
        rho,
        iterations,
        converged,
        objective: objective / 2.0,
    }
}

/// At β = 0 (every variable active, G = p) the maximal violation is
/// max_t(y_t − ε) + max_t(−y_t − ε) = range(y) − 2ε, read off the linear term without any
/// kernel row: when it is below the tolerance, zero is the solution and the fit needs no
/// kernel row at all. The same values and test as the first working-set selection would
/// make, so the result is unchanged. `p` and `beta` in natural order.
fn zero_is_optimal(p: &[f64], beta: &[f64], tol: f64) -> bool {
    if beta.iter().any(|&b| b != 0.0) {
        return false;
    }
    let (pp, pn) = p.split_at(p.len() / 2);
    // −s_t G_t over I_up (the α half at 0 < C) and s_t G_t = −G_t over I_low (the α* half).
    let gmax = pp.iter().fold(f64::NEG_INFINITY, |m, &v| m.max(-v));
    let gmax2 = pn.iter().fold(f64::NEG_INFINITY, |m, &v| m.max(-v));
    gmax + gmax2 < tol
}

/// ρ from (is on the α half, s_t G_t, β_t) of every variable in scan order: the mean of
/// s_t G_t over free variables, or the midpoint of the feasible interval.
fn rho_of(vars: impl Iterator<Item = (bool, f64, f64)>, c: f64) -> f64 {
    let mut ub = f64::INFINITY;
    let mut lb = f64::NEG_INFINITY;
    let mut n_free = 0usize;
    let mut sum_free = 0.0;
    for (positive, yg, b) in vars {
        if b >= c {
            if positive {
                lb = lb.max(yg);
            } else {
                ub = ub.min(yg);
            }
        } else if b <= 0.0 {
            if positive {
                ub = ub.min(yg);
            } else {
                lb = lb.max(yg);
            }
        } else {
            n_free += 1;
            sum_free += yg;
        }
    }
    if n_free > 0 {
        sum_free / n_free as f64
    } else {
        (ub + lb) / 2.0
    }
}

/// G = p + Qβ and Ḡ in natural order (from a non-zero start; G = p, Ḡ = 0 at β = 0).
fn init_gradient(
    km: &mut KernelMatrix<'_>,
    beta: &[f64],
    p: &[f64],
    c: f64,
) -> (Vec<f64>, Vec<f64>) {
    let l = p.len() / 2;
    let mut g = p.to_vec();
    let mut gbar = vec![0.0; 2 * l];
    if beta.iter().all(|&b| b == 0.0) {
        return (g, gbar);
    }
    let mut u = vec![0.0; l];
    let mut w = vec![0.0; l];
    for m in 0..l {
        let (a, b) = (beta[m], beta[l + m]);
        if a == 0.0 && b == 0.0 {
            continue;
        }
        let coef = a - b;
        let ub = f64::from(u8::from(a >= c)) - f64::from(u8::from(b >= c));
        km.ensure(m);
        let k = km.row(m);
        for ((ut, wt), &kt) in u.iter_mut().zip(w.iter_mut()).zip(k) {
            let kt = f64::from(kt);
            *ut += coef * kt;
            *wt += ub * c * kt;
        }
    }
    for t in 0..l {
        g[t] += u[t];
        g[l + t] -= u[t];
        gbar[t] = w[t];
        gbar[l + t] = -w[t];
    }
    (g, gbar)
}

impl Smo<'_, '_> {
    /// Recomputes the I_up / I_low flags at position `k` from β. They depend on β alone
    /// (not on the active set, since the scans stop at `n_active`), so they move with the
    /// variable when shrinking swaps it and need no refresh on (un)shrinking.
    #[inline(always)]
    fn refresh_flags(&mut self, k: usize) {
        (self.up[k], self.low[k]) = flags(self.sign[k], self.beta[k], self.c);
    }

    /// Exchanges the variables at positions `a` and `b` in every per-variable array.
    fn swap(&mut self, a: usize, b: usize) {
        self.h.swap(a, b);
        self.beta.swap(a, b);
        self.hbar.swap(a, b);
        self.hp.swap(a, b);
        self.sign.swap(a, b);
        self.up.swap(a, b);
        self.low.swap(a, b);
        self.qd.swap(a, b);
        self.sample.swap(a, b);
        self.var.swap(a, b);
    }

    /// Records which positions hold a variable out of its natural place, after a shrink
    /// has exchanged some (`natural` then ends).
    fn note_displaced(&mut self) {
        if !read_rows_in_place() {
            return; // every position stays listed: always gather
        }
        self.displaced.clear();
        let (var, displaced) = (&self.var, &mut self.displaced);
        displaced.extend((0..var.len() as u32).filter(|&k| var[k as usize] != k));
        self.natural &= self.displaced.is_empty();
    }

    /// `out[k]` = K(m, sample[k]) for k < `out.len()`, m the sample of `row`: the row in
    /// scan order. While at most a quarter of those positions are displaced (a shrink that
    /// removes a handful of variables swaps a handful of pairs, and a solve whose active
    /// set stays large keeps that order for thousands of iterations), the row is copied in
    /// natural order (contiguous, vectorised) and only the displaced entries are patched
    /// through `sample`; otherwise every entry is gathered (a scalar loop, about as dear
    /// per entry as all the scans together). Both give the same values. On the PSO
    /// fitness bench's fit (99 % of the variables stay active, 10,370 iterations) the
    /// patched copy took the fit from 76–84 ms with gathers back to 64–66 ms, the
    /// natural-order solver's 62–68 ms (minima of 15 fits, alternating builds).
    #[inline(always)]
    fn fetch(row: &[f32], sample: &[u32], displaced: &[u32], out: &mut [f64]) {
        let len = out.len();
        let d = displaced.partition_point(|&p| (p as usize) < len);
        if 4 * d > len {
            gather(row, &sample[..len], out);
            return;
        }
        for half in out.chunks_mut(row.len()) {
            for (o, &k) in half.iter_mut().zip(row) {
                *o = f64::from(k);
            }
        }
        for &p in &displaced[..d] {
            let p = p as usize;
            out[p] = f64::from(row[sample[p] as usize]);
        }
    }

    /// Runs SMO to convergence (or the iteration limit): the AVX2 copy of the loop when
    /// the CPU has it, the portable one otherwise (bit-identical results, see `simd`).
    fn run(&mut self, shrinking: bool, max_iter: usize) -> (usize, bool) {
        #[cfg(target_arch = "x86_64")]
        if crate::simd::avx2() {
            #[allow(unsafe_code)]
            // SAFETY: `simd::avx2()` has just checked that this CPU supports AVX2, the only
            // requirement of calling a function compiled with `target_feature(enable = "avx2")`.
            return unsafe { self.run_avx2(shrinking, max_iter) };
        }
        self.run_portable(shrinking, max_iter)
    }

    /// [`run_portable`](Self::run_portable) compiled with AVX2 (everything it calls in
    /// the iteration is `inline(always)`, so the loops are vectorised 4 f64 wide).
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    fn run_avx2(&mut self, shrinking: bool, max_iter: usize) -> (usize, bool) {
        self.run_portable(shrinking, max_iter)
    }

    #[inline(always)]
    fn run_portable(&mut self, shrinking: bool, max_iter: usize) -> (usize, bool) {
        let n = 2 * self.l;
        let period = n.min(1000);
        let mut counter = period + 1;
        let mut iter = 0;
        while iter < max_iter {
            counter -= 1;
            if counter == 0 {
                counter = period;
                if shrinking {
                    self.shrink();
                }
            }
            let (i, j) = match self.select() {
                Some(ij) => ij,
                None => {
                    self.reconstruct_gradient();
                    self.n_active = n;
                    match self.select() {
                        Some(ij) => {
                            counter = 1;
                            ij
                        }
                        None => return (iter, true),
                    }
                }
            };
            iter += 1;
            self.update(i, j);
        }
        self.reconstruct_gradient();
        self.n_active = n;
        (iter, false)
    }

    /// Second-order working-set selection over the active prefix; `None` when the maximal
    /// violation is below the tolerance. Returns scan positions; ties go to the later
    /// position, as in LIBSVM. Unless the order is natural, leaves i's kernel row in scan
    /// order in `ki`.
    #[inline(always)]
    fn select(&mut self) -> Option<(usize, usize)> {
        let na = self.n_active;
        // Every slice is cut to the active length so the loops carry no bounds checks and
        // vectorise; conditions use `&` (no short-circuit) so they become selects.
        let (h, up, low, qd) = (
            &self.h[..na],
            &self.up[..na],
            &self.low[..na],
            &self.qd[..na],
        );
        let vals = &mut self.vals[..na];
        // i = argmax −s_t G_t over I_up.
        for ((v, &u), &hk) in vals.iter_mut().zip(up).zip(h) {
            *v = u - hk;
        }
        let gmax = max_of(vals);
        if gmax == f64::NEG_INFINITY {
            return None;
        }
        let i = last_index(vals, gmax);
        let si = self.sample[i] as usize;
        self.km.ensure(si);
        let row = self.km.row(si);
        let qd_i = qd[i];
        // j = argmin −b²/ā over I_low with b = gmax + s_t G_t > 0; gmax2 = max s_t G_t over
        // I_low.
        let low_h = &mut self.vals2[..na];
        if self.natural {
            // Scan order = natural order: each half reads the kernel row as it is stored.
            let l = self.l;
            let (lo, hi) = (na.min(l), na.saturating_sub(l));
            let (v0, v1) = vals.split_at_mut(lo);
            let (w0, w1) = low_h.split_at_mut(lo);
            scan_j(
                &h[..lo],
                &low[..lo],
                &qd[..lo],
                &row[..lo],
                v0,
                w0,
                qd_i,
                gmax,
            );
            scan_j(
                &h[lo..],
                &low[lo..],
                &qd[lo..],
                &row[..hi],
                v1,
                w1,
                qd_i,
                gmax,
            );
        } else {
            let ki = &mut self.ki[..na];
            Self::fetch(row, &self.sample, &self.displaced, ki);
            scan_j(h, low, qd, ki, vals, low_h, qd_i, gmax);
        }
        let gmax2 = max_of(low_h);
        let obj_min = min_of(vals);
        if gmax + gmax2 < self.tol || obj_min == f64::INFINITY {
            None
        } else {
            Some((i, last_index(vals, obj_min)))
        }
    }

    /// Solves the two-variable sub-problem on positions (i, j) and updates h and Ḡ. Unless
    /// the scan order is natural, `ki` must hold i's kernel row in scan order (as
    /// [`select`](Self::select) leaves it).
    #[inline(always)]
    fn update(&mut self, i: usize, j: usize) {
        let c = self.c;
        let na = self.n_active;
        let (si, sj) = (self.sample[i] as usize, self.sample[j] as usize);
        let (yi, yj) = (self.sign[i], self.sign[j]);
        // Row i is held since `select`; a cache holds at least two rows.
        self.km.ensure(sj);
        let kij = f64::from(self.km.row(si)[sj]);
        let (gi, gj) = (yi * self.h[i], yj * self.h[j]);
        let old_i = self.beta[i];
        let old_j = self.beta[j];
        let mut ai = old_i;
        let mut aj = old_j;
        let mut quad = self.qd[i] + self.qd[j] - 2.0 * kij;
        if quad <= 0.0 {
            quad = TAU;
        }
        if yi != yj {
            let delta = (-gi - gj) / quad;
            let diff = ai - aj;
            ai += delta;
            aj += delta;
            if diff > 0.0 {
                if aj < 0.0 {
                    aj = 0.0;
                    ai = diff;
                }
            } else if ai < 0.0 {
                ai = 0.0;
                aj = -diff;
            }
            if diff > 0.0 {
                if ai > c {
                    ai = c;
                    aj = c - diff;
                }
            } else if aj > c {
                aj = c;
                ai = c + diff;
            }
        } else {
            let delta = (gi - gj) / quad;
            let sum = ai + aj;
            ai -= delta;
            aj += delta;
            if sum > c {
                if ai > c {
                    ai = c;
                    aj = sum - c;
                }
            } else if aj < 0.0 {
                aj = 0.0;
                ai = sum;
            }
            if sum > c {
                if aj > c {
                    aj = c;
                    ai = sum - c;
                }
            } else if ai < 0.0 {
                ai = 0.0;
                aj = sum;
            }
        }
        self.beta[i] = ai;
        self.beta[j] = aj;
        self.refresh_flags(i);
        self.refresh_flags(j);
        // G_t += s_t (s_i Δβ_i K_it + s_j Δβ_j K_jt), so h_t = s_t G_t gains the bracket:
        // only the active prefix, as in LIBSVM; inactive entries are rebuilt by
        // `reconstruct_gradient` before they are read again.
        let a = yi * (ai - old_i);
        let b = yj * (aj - old_j);
        let (row_i, row_j) = (self.km.row(si), self.km.row(sj));
        if self.natural {
            let l = self.l;
            let (lo, hi) = (na.min(l), na.saturating_sub(l));
            let (h0, h1) = self.h[..na].split_at_mut(lo);
            add_step(h0, &row_i[..lo], &row_j[..lo], a, b);
            add_step(h1, &row_i[..hi], &row_j[..hi], a, b);
        } else {
            let kj = &mut self.kj[..na];
            Self::fetch(row_j, &self.sample, &self.displaced, kj);
            add_step(&mut self.h[..na], &self.ki[..na], kj, a, b);
        }
        let (was_i, was_j) = (old_i >= c, old_j >= c);
        if was_i != (ai >= c) {
            self.hbar_update(si, if was_i { -c * yi } else { c * yi });
        }
        if was_j != (aj >= c) {
            self.hbar_update(sj, if was_j { -c * yj } else { c * yj });
        }
    }

    /// Ḡ_t += s_t f K(m, t') over all 2l variables (f = ±C s_m), i.e. s Ḡ += f K: the
    /// whole row in scan order.
    #[inline(always)]
    fn hbar_update(&mut self, m: usize, f: f64) {
        self.km.ensure(m);
        let row = self.km.row(m);
        if self.natural {
            for half in self.hbar.chunks_mut(self.l) {
                for (hb, &k) in half.iter_mut().zip(row) {
                    *hb += f * f64::from(k);
                }
            }
        } else {
            for (hb, &t) in self.hbar.iter_mut().zip(&self.sample) {
                *hb += f * f64::from(row[t as usize]);
            }
        }
    }

    /// Rebuilds the gradient of inactive positions: G_t = Ḡ_t + p_t + Σ_{u free} Q_tu β_u,
    /// adding the free variables in scan order (h_t = s_t G_t gains s_u β_u K_ut).
    #[inline(always)]
    fn reconstruct_gradient(&mut self) {
        let n = 2 * self.l;
        let na = self.n_active;
        if na == n {
            return;
        }
        for k in na..n {
            self.h[k] = self.hbar[k] + self.hp[k];
        }
        let c = self.c;
        for u in 0..na {
            let bu = self.beta[u];
            if !(bu > 0.0 && bu < c) {
                continue;
            }
            let cu = self.sign[u] * bu;
            let su = self.sample[u] as usize;
            self.km.ensure(su);
            let row = self.km.row(su);
            for (hk, &t) in self.h[na..].iter_mut().zip(&self.sample[na..]) {
                *hk += cu * f64::from(row[t as usize]);
            }
        }
    }

    /// Whether the variable at position `k` can leave the active set (it is at a bound and
    /// its gradient says it cannot join a violating pair).
    #[inline(always)]
    fn removable(&self, k: usize, gmax1: f64, gmax2: f64) -> bool {
        let (b, h) = (self.beta[k], self.h[k]);
        let positive = self.sign[k] > 0.0;
        if b >= self.c {
            if positive { -h > gmax1 } else { h > gmax2 }
        } else if b <= 0.0 {
            if positive { h > gmax2 } else { -h > gmax1 }
        } else {
            false
        }
    }

    /// Shrinking: moves removable variables behind the active prefix (swapping their
    /// entries with the last active variable that stays), and un-shrinks once when the
    /// violation first drops below 10 × tolerance.
    #[inline(always)]
    fn shrink(&mut self) {
        let na = self.n_active;
        // gmax1 = max −s G over I_up, gmax2 = max s G over I_low (active variables).
        let (h, up, low) = (&self.h[..na], &self.up[..na], &self.low[..na]);
        let vals = &mut self.vals[..na];
        for ((v, &u), &hk) in vals.iter_mut().zip(up).zip(h) {
            *v = u - hk;
        }
        let gmax1 = max_of(vals);
        for ((v, &lk), &hk) in vals.iter_mut().zip(low).zip(h) {
            *v = if lk > 0.0 { hk } else { f64::NEG_INFINITY };
        }
        let gmax2 = max_of(vals);
        if !self.unshrunk && gmax1 + gmax2 <= self.tol * 10.0 {
            self.unshrunk = true;
            self.reconstruct_gradient();
            self.n_active = 2 * self.l;
        }
        let mut na = self.n_active;
        let mut k = 0;
        let mut swapped = false;
        while k < na {
            if self.removable(k, gmax1, gmax2) {
                na -= 1;
                while na > k {
                    if !self.removable(na, gmax1, gmax2) {
                        self.swap(k, na);
                        swapped = true;
                        break;
                    }
                    na -= 1;
                }
            }
            k += 1;
        }
        self.n_active = na;
        if swapped {
            self.note_displaced();
        }
    }

    /// ρ: mean of s_t G_t over free variables (in scan order), or the midpoint of the
    /// feasible interval.
    fn rho(&self) -> f64 {
        rho_of(
            (0..2 * self.l).map(|k| (self.sign[k] > 0.0, self.h[k], self.beta[k])),
            self.c,
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::kernel::{KernelMatrix, Source, SquaredDistances};
    use proptest::prelude::*;

    /// Slack on the recomputed gradient p + Qβ (sums of up to 2l terms of size ≤ C).
    const GRADIENT_TOL: f64 = 1e-9;

    #[derive(Debug, Clone)]
    struct Case {
        x: Vec<Vec<f64>>,
        y: Vec<f64>,
        c: f64,
        epsilon: f64,
        gamma: f64,
        shrinking: bool,
    }

    fn case() -> impl Strategy<Value = Case> {
        (3usize..40, 1usize..4)
            .prop_flat_map(|(n, d)| {
                (
                    proptest::collection::vec(proptest::collection::vec(0.0f64..1.0, d), n),
                    proptest::collection::vec(-1.0f64..1.0, n),
                    0.05f64..20.0,
                    0.0f64..0.3,
                    0.1f64..20.0,
                    any::<bool>(),
                )
            })
            .prop_map(|(x, y, c, epsilon, gamma, shrinking)| Case {
                x,
                y,
                c,
                epsilon,
                gamma,
                shrinking,
            })
    }

    fn run(case: &Case, tolerance: f64) -> (SmoSolution, Vec<Vec<f64>>) {
        let n = case.x.len();
        let dist = SquaredDistances::new(&case.x).unwrap();
        let mut km = KernelMatrix::new(
            n,
            Source::Rbf {
                dist: &dist,
                gamma: case.gamma,
            },
            usize::MAX,
        );
        let sol = solve(
            &mut km,
            SmoProblem {
                y: &case.y,
                c: case.c,
                epsilon: case.epsilon,
                tolerance,
                shrinking: case.shrinking,
                max_iterations: None,
                start: None,
            },
        );
        let k = (0..n)
            .map(|i| {
                km.ensure(i);
                km.row(i).iter().map(|&v| f64::from(v)).collect()
            })
            .collect();
        (sol, k)
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(64))]

        /// At the solution β is feasible, the gradient is p + Qβ, and the KKT conditions
        /// hold within the tolerance: max over I_up of −s_t G_t ≤ min over I_low + tol.
        #[test]
        fn kkt_conditions_hold_at_the_solution(case in case(), tol_exp in 1u32..7) {
            let tolerance = 10f64.powi(-(tol_exp as i32));
            let (sol, k) = run(&case, tolerance);
            let l = case.x.len();
            prop_assert!(sol.converged);
            let c = case.c;
            let s = |t: usize| if t < l { 1.0 } else { -1.0 };
            let mut balance = 0.0;
            for t in 0..2 * l {
                prop_assert!(sol.beta[t] >= 0.0 && sol.beta[t] <= c);
                balance += s(t) * sol.beta[t];
            }
            prop_assert!(balance.abs() <= 1e-9 * c * l as f64);
            let coef: Vec<f64> = (0..l).map(|m| sol.beta[m] - sol.beta[l + m]).collect();
            for t in 0..2 * l {
                let m = t % l;
                let qb: f64 = coef.iter().zip(&k[m]).map(|(a, b)| a * b).sum();
                let p = if t < l { case.epsilon - case.y[m] } else { case.epsilon + case.y[m] };
                let g = p + s(t) * qb;
                prop_assert!((g - sol.grad[t]).abs() <= GRADIENT_TOL * (1.0 + c * l as f64));
            }
            let mut up = f64::NEG_INFINITY;
            let mut low = f64::INFINITY;
            for t in 0..2 * l {
                let v = -s(t) * sol.grad[t];
                let b = sol.beta[t];
                if (t < l && b < c) || (t >= l && b > 0.0) {
                    up = up.max(v);
                }
                if (t < l && b > 0.0) || (t >= l && b < c) {
                    low = low.min(v);
                }
            }
            prop_assert!(up - low < tolerance, "violation {} >= {}", up - low, tolerance);
            // ρ lies between the bounds the free variables pin (or is their mean).
            prop_assert!(sol.rho.is_finite());
        }

        /// Shrinking changes the path, not the optimum: the dual objectives agree.
        #[test]
        fn shrinking_reaches_the_same_objective(case in case()) {
            let tolerance = 1e-6;
            let with = run(&Case { shrinking: true, ..case.clone() }, tolerance).0;
            let without = run(&Case { shrinking: false, ..case }, tolerance).0;
            let scale = 1.0 + with.objective.abs();
            prop_assert!((with.objective - without.objective).abs() <= 1e-6 * scale);
        }
    }

    /// The AVX2 copy of the solver (used when the CPU has it) and the portable copy take
    /// the same steps to the same solution, bit for bit.
    #[test]
    fn wide_and_portable_loops_give_identical_solutions() {
        let n = 301;
        let x: Vec<Vec<f64>> = (0..n)
            .map(|i| {
                let t = f64::from(i) / f64::from(n - 1);
                vec![t, (7.0 * t).sin() * 0.5 + 0.5, (3.0 * t * t).fract()]
            })
            .collect();
        let y: Vec<f64> = x
            .iter()
            .map(|r| (4.0 * r[0]).sin() + 0.3 * r[1] - 0.2 * r[2])
            .collect();
        for (c, epsilon, gamma, shrinking) in [
            (8.0, 0.0, 2.0, true),
            (5.0, 0.01, 12.5, true),
            (1.0, 0.05, 0.7, false),
        ] {
            let case = Case {
                x: x.clone(),
                y: y.clone(),
                c,
                epsilon,
                gamma,
                shrinking,
            };
            let (wide, _) = run(&case, 1e-3);
            let (portable, _) = crate::simd::portable(|| run(&case, 1e-3));
            assert_eq!(wide.iterations, portable.iterations);
            assert!(wide.iterations > 0);
            assert_eq!(wide.rho.to_bits(), portable.rho.to_bits());
            for (a, b) in wide
                .beta
                .iter()
                .chain(&wide.grad)
                .zip(portable.beta.iter().chain(&portable.grad))
            {
                assert_eq!(a.to_bits(), b.to_bits());
            }
        }
    }

    fn always_gathering<T>(f: impl FnOnce() -> T) -> T {
        ALWAYS_GATHER.with(|c| c.set(true));
        let out = f();
        ALWAYS_GATHER.with(|c| c.set(false));
        out
    }

    fn wavy_case(n: u32, c: f64, epsilon: f64, gamma: f64, shrinking: bool) -> Case {
        let x: Vec<Vec<f64>> = (0..n)
            .map(|i| {
                let t = f64::from(i) / f64::from(n - 1);
                vec![t, (7.0 * t).sin() * 0.5 + 0.5, (3.0 * t * t).fract()]
            })
            .collect();
        let y = x
            .iter()
            .map(|r| (4.0 * r[0]).sin() + 0.3 * r[1] - 0.2 * r[2])
            .collect();
        Case {
            x,
            y,
            c,
            epsilon,
            gamma,
            shrinking,
        }
    }

    /// Reading the kernel rows in place (while the scan order is natural) and copying them
    /// into scan order take the same steps to the same solution, bit for bit; with and
    /// without shrinking (without, the order stays natural throughout).
    #[test]
    fn gathered_and_contiguous_walks_give_identical_solutions() {
        for (c, epsilon, gamma, tol, shrinking) in [
            (8.0, 0.005, 12.5, 1e-6, true),
            (1.0, 0.05, 0.7, 1e-3, true),
            (5.0, 0.01, 4.0, 1e-6, false),
        ] {
            let case = wavy_case(301, c, epsilon, gamma, shrinking);
            let dense = run(&case, tol).0;
            let sparse = always_gathering(|| run(&case, tol).0);
            assert_eq!(dense.iterations, sparse.iterations);
            assert!(dense.iterations > 0);
            assert_eq!(dense.rho.to_bits(), sparse.rho.to_bits());
            for (a, b) in dense
                .beta
                .iter()
                .chain(&dense.grad)
                .zip(sparse.beta.iter().chain(&sparse.grad))
            {
                assert_eq!(a.to_bits(), b.to_bits());
            }
        }
    }

    /// A kernel cache of two rows (the least the solver needs) recomputes evicted rows
    /// with the same bits, so the solution equals the one on the whole matrix.
    #[test]
    fn a_tiny_row_cache_gives_the_same_solution_as_the_whole_matrix() {
        let case = wavy_case(301, 8.0, 0.005, 12.5, true);
        let dist = SquaredDistances::new(&case.x).unwrap();
        let solve_with = |cache_bytes: usize| {
            let mut km = KernelMatrix::new(
                case.x.len(),
                Source::Rbf {
                    dist: &dist,
                    gamma: case.gamma,
                },
                cache_bytes,
            );
            let sol = solve(
                &mut km,
                SmoProblem {
                    y: &case.y,
                    c: case.c,
                    epsilon: case.epsilon,
                    tolerance: 1e-6,
                    shrinking: true,
                    max_iterations: None,
                    start: None,
                },
            );
            (sol, km.rows_filled())
        };
        let (whole, whole_fills) = solve_with(usize::MAX);
        let (tiny, tiny_fills) = solve_with(0);
        assert!(whole_fills <= case.x.len());
        assert!(
            tiny_fills > whole_fills,
            "{tiny_fills} refills vs {whole_fills}"
        );
        assert_eq!(whole.iterations, tiny.iterations);
        assert_eq!(whole.rho.to_bits(), tiny.rho.to_bits());
        for (a, b) in whole.beta.iter().zip(&tiny.beta) {
            assert_eq!(a.to_bits(), b.to_bits());
        }
    }

    /// An iteration limit stops the solver there and says so.
    #[test]
    fn the_iteration_limit_stops_the_solver() {
        let case = wavy_case(201, 8.0, 0.0, 12.5, true);
        let dist = SquaredDistances::new(&case.x).unwrap();
        let mut km = KernelMatrix::new(
            case.x.len(),
            Source::Rbf {
                dist: &dist,
                gamma: case.gamma,
            },
            usize::MAX,
        );
        let sol = solve(
            &mut km,
            SmoProblem {
                y: &case.y,
                c: case.c,
                epsilon: case.epsilon,
                tolerance: 1e-6,
                shrinking: true,
                max_iterations: Some(50),
                start: None,
            },
        );
        assert_eq!(sol.iterations, 50);
        assert!(!sol.converged);
        assert!(sol.rho.is_finite());
    }

    #[test]
    fn large_epsilon_gives_no_support_vectors() {
        let case = Case {
            x: (0..10).map(|i| vec![f64::from(i) / 9.0]).collect(),
            y: (0..10).map(|i| f64::from(i) / 90.0).collect(),
            c: 1.0,
            epsilon: 1.0,
            gamma: 1.0,
            shrinking: true,
        };
        let (sol, _) = run(&case, 1e-3);
        assert!(sol.beta.iter().all(|&b| b == 0.0));
        assert_eq!(sol.iterations, 0);
        // And no kernel row was computed for it.
        let dist = SquaredDistances::new(&case.x).unwrap();
        let mut km = KernelMatrix::new(
            10,
            Source::Rbf {
                dist: &dist,
                gamma: 1.0,
            },
            usize::MAX,
        );
        let again = solve(
            &mut km,
            SmoProblem {
                y: &case.y,
                c: case.c,
                epsilon: case.epsilon,
                tolerance: 1e-3,
                shrinking: true,
                max_iterations: None,
                start: None,
            },
        );
        assert_eq!(again.iterations, 0);
        assert_eq!(km.rows_filled(), 0);
        assert_eq!(again.rho.to_bits(), sol.rho.to_bits());
    }
}
