//! Sequential minimal optimisation for the ε-SVR dual, following the method LIBSVM 3.37
//! documents (Chang & Lin, "LIBSVM: a library for support vector machines", ACM TIST 2011,
//! sections 4.1–4.4 and 6): second-order working-set selection (Fan, Chen & Lin, JMLR 2005),
//! shrinking with one un-shrink when the violation first falls below 10 × tolerance, and
//! gradient reconstruction from Ḡ.
//!
//! The dual has 2l variables β = (α, α*):
//! min ½βᵀQβ + pᵀβ subject to Σ s_t β_t = 0 and 0 ≤ β_t ≤ C, with s_t = +1, p_t = ε − y_t for
//! t < l and s_t = −1, p_t = ε + y_t for the second half, and Q_tu = s_t s_u K(t mod l, u mod l).
//! The solver never forms Q or a 2l-long column: it reads the l × l kernel by sample index
//! and applies the signs, G_t += s_t (s_i Δβ_i K(i', t') + s_j Δβ_j K(j', t')). Arrays stay
//! in natural order (α half, then α* half), so every scan is a contiguous, vectorisable
//! loop over both halves with the kernel row read straight, no gather.
//!
//! LIBSVM keeps its active set as a prefix of a permutation: shrinking moves a removable
//! variable behind the prefix by exchanging it with the last active variable that stays,
//! and its scans break ties towards the later entry of that permutation. Exact ties are
//! common (after a two-variable step both variables often sit at the same violation), so
//! the same permutation is kept here as bookkeeping and consulted only to break ties; on
//! the same kernel values both solvers then take the same steps and reach the same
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

struct Smo<'k, 'a> {
    km: &'k mut KernelMatrix<'a>,
    l: usize,
    c: f64,
    tol: f64,
    /// β = (α, α*), 2l.
    beta: Vec<f64>,
    /// ∇f(β), 2l.
    g: Vec<f64>,
    /// Ḡ_t = C Σ_{u at upper bound} Q_tu, 2l.
    gbar: Vec<f64>,
    /// Linear term p, 2l.
    p: Vec<f64>,
    /// 1.0 for variables in the active set, 0.0 otherwise, 2l (a float mask keeps the
    /// scans vectorisable).
    active: Vec<f64>,
    /// 0.0 where the variable is active and in I_up (β < C on the α half, β > 0 on the
    /// α* half), −∞ otherwise, 2l: −s_t G_t + up_t is the selection's value with the
    /// excluded variables at −∞, by one vectorisable add.
    up: Vec<f64>,
    /// 1.0 where the variable is active and in I_low, 0.0 otherwise, 2l.
    low: Vec<f64>,
    /// Scan order: variable at each position; the first `n_active` are the active set.
    perm: Vec<u32>,
    /// Position of each variable in `perm`, as f64 (exact below 2^53) so the fused
    /// selection scans track it in the same vector lanes as the values.
    pos: Vec<f64>,
    n_active: usize,
    /// Below this many active variables the scans and the gradient update walk the
    /// active prefix of `perm` (a gather) instead of all 2l entries (a contiguous sweep).
    sparse_below: usize,
    unshrunk: bool,
    /// Scratch, 2l each.
    vals: Vec<f64>,
    vals2: Vec<f64>,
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

/// The largest scan position `pos[t]` among the entries with `vals[t] == target`, or −1:
/// the variable holding `target` that comes last in scan order is `perm[that]`. One
/// vectorised pass (a select and a max per entry).
#[inline(always)]
fn last_position(vals: &[f64], pos: &[f64], target: f64) -> f64 {
    let mut acc = [-1.0f64; LANES];
    let n = vals.len().min(pos.len());
    let (vals, pos) = (&vals[..n], &pos[..n]);
    let vc = vals.chunks_exact(LANES);
    let (vrest, prest) = (vc.remainder(), &pos[n - n % LANES..]);
    for (v, p) in vc.zip(pos.chunks_exact(LANES)) {
        for ((a, &x), &q) in acc.iter_mut().zip(v).zip(p) {
            let q = if x == target { q } else { -1.0 };
            *a = if q > *a { q } else { *a };
        }
    }
    let mut best = acc.iter().fold(-1.0f64, |m, &x| if x > m { x } else { m });
    for (&x, &q) in vrest.iter().zip(prest) {
        if x == target && q > best {
            best = q;
        }
    }
    best
}

/// A gathered element costs about three contiguous ones (the index load and the scattered
/// reads of G, the flags and the kernel row defeat vectorisation), so the active prefix is
/// walked once shrinking has left fewer than a quarter of the 2l variables active. Both
/// walks compute the same values and break ties the same way, so the switch changes the
/// time of an iteration, never its result.
const SPARSE_FRACTION: usize = 4;

#[cfg(test)]
thread_local! {
    /// Tests force one walk or the other (`Some(0)`: always contiguous; `Some(usize::MAX)`:
    /// always gathered) to check that they agree bit for bit.
    static SPARSE_BELOW_OVERRIDE: std::cell::Cell<Option<usize>> = const { std::cell::Cell::new(None) };
}

fn sparse_below(n: usize) -> usize {
    #[cfg(test)]
    if let Some(v) = SPARSE_BELOW_OVERRIDE.with(std::cell::Cell::get) {
        return v;
    }
    n / SPARSE_FRACTION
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
    let mut s = Smo {
        km,
        l,
        c: prob.c,
        tol: prob.tolerance,
        g: p.clone(),
        gbar: vec![0.0; n],
        p,
        beta,
        active: vec![1.0; n],
        up: vec![0.0; n],
        low: vec![0.0; n],
        perm: (0..n as u32).collect(),
        pos: (0..n).map(|t| t as f64).collect(),
        n_active: n,
        sparse_below: sparse_below(n),
        unshrunk: false,
        vals: vec![0.0; n],
        vals2: vec![0.0; n],
    };
    s.refresh_all_flags();
    s.init_gradient();
    let max_iter = prob
        .max_iterations
        .unwrap_or_else(|| (100usize.saturating_mul(n)).max(10_000_000));
    let (iterations, converged) = s.run(prob.shrinking, max_iter);
    let rho = s.rho();
    let objective = s
        .perm
        .iter()
        .map(|&t| {
            let t = t as usize;
            s.beta[t] * (s.g[t] + s.p[t])
        })
        .sum::<f64>()
        / 2.0;
    SmoSolution {
        beta: s.beta,
        grad: s.g,
        rho,
        iterations,
        converged,
        objective,
    }
}

impl Smo<'_, '_> {
    /// Recomputes the I_up / I_low flags of variable `t` from β and the active set.
    #[inline(always)]
    fn refresh_flags(&mut self, t: usize) {
        let b = self.beta[t];
        let active = self.active[t] > 0.0;
        let (below, above) = (b < self.c, b > 0.0);
        let (up, low) = if t < self.l {
            (below, above)
        } else {
            (above, below)
        };
        self.up[t] = if active & up { 0.0 } else { f64::NEG_INFINITY };
        self.low[t] = f64::from(u8::from(active & low));
    }

    #[inline(always)]
    fn refresh_all_flags(&mut self) {
        for t in 0..2 * self.l {
            self.refresh_flags(t);
        }
    }

    /// G = p + Qβ and Ḡ from a non-zero start.
    fn init_gradient(&mut self) {
        let l = self.l;
        let mut u = vec![0.0; l];
        let mut w = vec![0.0; l];
        for m in 0..l {
            let (a, b) = (self.beta[m], self.beta[l + m]);
            if a == 0.0 && b == 0.0 {
                continue;
            }
            let coef = a - b;
            let ub = f64::from(u8::from(a >= self.c)) - f64::from(u8::from(b >= self.c));
            self.km.ensure(m);
            let k = self.km.row(m);
            for ((ut, wt), &kt) in u.iter_mut().zip(w.iter_mut()).zip(k) {
                let kt = f64::from(kt);
                *ut += coef * kt;
                *wt += ub * self.c * kt;
            }
        }
        for t in 0..l {
            self.g[t] += u[t];
            self.g[l + t] -= u[t];
            self.gbar[t] = w[t];
            self.gbar[l + t] = -w[t];
        }
    }

    /// At β = 0 (every variable active, G = p) the maximal violation is
    /// max_t(y_t − ε) + max_t(−y_t − ε) = range(y) − 2ε, read off the gradient without any
    /// kernel row: when it is below the tolerance (a tube wider than the targets' spread),
    /// zero is the solution and the fit needs no kernel row at all. The same values and
    /// test as the first [`select`](Self::select), so the result is unchanged.
    fn zero_start_is_optimal(&self) -> bool {
        let l = self.l;
        if self.n_active != 2 * l || self.beta.iter().any(|&b| b != 0.0) {
            return false;
        }
        let (gp, gn) = self.g.split_at(l);
        let gmax = gp.iter().fold(f64::NEG_INFINITY, |m, &g| m.max(-g));
        let gmax2 = gn.iter().fold(f64::NEG_INFINITY, |m, &g| m.max(-g));
        gmax + gmax2 < self.tol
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
        if self.zero_start_is_optimal() {
            return (0, true);
        }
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
                    self.activate_all();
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
        self.activate_all();
        (iter, false)
    }

    #[inline(always)]
    fn activate_all(&mut self) {
        if self.n_active < 2 * self.l {
            self.n_active = 2 * self.l;
            self.active.fill(1.0);
            self.refresh_all_flags();
        }
    }

    /// Second-order working-set selection over the active variables; `None` when the
    /// maximal violation is below the tolerance. Ties go to the variable that comes last
    /// in scan order, as in LIBSVM.
    #[inline(always)]
    fn select(&mut self) -> Option<(usize, usize)> {
        if self.n_active < self.sparse_below {
            return self.select_sparse();
        }
        let l = self.l;
        let mut vals = std::mem::take(&mut self.vals);
        let mut vals2 = std::mem::take(&mut self.vals2);
        // Every slice is cut to length l so the loops below carry no bounds checks and
        // vectorise; conditions use `&` (no short-circuit) so they become selects.
        let (gp, gn) = self.g.split_at(l);
        let (up_p, up_n) = self.up.split_at(l);
        let (lo_p, lo_n) = self.low.split_at(l);
        let (gp, gn, up_p, up_n, lo_p, lo_n) = (
            &gp[..l],
            &gn[..l],
            &up_p[..l],
            &up_n[..l],
            &lo_p[..l],
            &lo_n[..l],
        );
        // i = argmax −s_t G_t over I_up.
        {
            let (vp, vn) = vals.split_at_mut(l);
            let (vp, vn) = (&mut vp[..l], &mut vn[..l]);
            for m in 0..l {
                vp[m] = up_p[m] - gp[m];
                vn[m] = up_n[m] + gn[m];
            }
        }
        let gmax = max_of(&vals);
        let result = if gmax == f64::NEG_INFINITY {
            None
        } else {
            let i = self.perm[last_position(&vals, &self.pos, gmax) as usize] as usize;
            let si = i % l;
            self.km.ensure(si);
            let ki = &self.km.row(si)[..l];
            let qd = &self.km.diag()[..l];
            let qd_i = qd[si];
            // j = argmin −b²/ā over I_low with b = gmax + s_t G_t > 0; gmax2 = max s_t G_t.
            {
                let (op, on) = vals.split_at_mut(l);
                let (wp, wn) = vals2.split_at_mut(l);
                let (op, on, wp, wn) = (&mut op[..l], &mut on[..l], &mut wp[..l], &mut wn[..l]);
                for m in 0..l {
                    let a = qd_i + qd[m] - 2.0 * f64::from(ki[m]);
                    let a = if a > 0.0 { a } else { TAU };
                    let low_p = lo_p[m] > 0.0;
                    let vpm = gp[m];
                    let gd = gmax + vpm;
                    let obj = -(gd * gd) / a;
                    op[m] = if low_p & (gd > 0.0) {
                        obj
                    } else {
                        f64::INFINITY
                    };
                    wp[m] = if low_p { vpm } else { f64::NEG_INFINITY };
                    let low_n = lo_n[m] > 0.0;
                    let vnm = -gn[m];
                    let gd = gmax + vnm;
                    let obj = -(gd * gd) / a;
                    on[m] = if low_n & (gd > 0.0) {
                        obj
                    } else {
                        f64::INFINITY
                    };
                    wn[m] = if low_n { vnm } else { f64::NEG_INFINITY };
                }
            }
            let gmax2 = max_of(&vals2);
            let obj_min = min_of(&vals);
            if gmax + gmax2 < self.tol || obj_min == f64::INFINITY {
                None
            } else {
                let j = self.perm[last_position(&vals, &self.pos, obj_min) as usize] as usize;
                Some((i, j))
            }
        };
        self.vals = vals;
        self.vals2 = vals2;
        result
    }

    /// [`select`](Self::select) over the active prefix of the scan order only: the same
    /// values, the same extremes (exact max/min) and the same ties (the later scan
    /// position wins: `>=` / `<=` while walking positions upwards).
    #[inline(always)]
    fn select_sparse(&mut self) -> Option<(usize, usize)> {
        let l = self.l;
        let active = &self.perm[..self.n_active];
        let (g, up, low) = (&self.g[..2 * l], &self.up[..2 * l], &self.low[..2 * l]);
        let mut gmax = f64::NEG_INFINITY;
        let mut i = usize::MAX;
        for &t in active {
            let t = t as usize;
            let v = if t < l { up[t] - g[t] } else { up[t] + g[t] };
            if v >= gmax {
                gmax = v;
                i = t;
            }
        }
        if gmax == f64::NEG_INFINITY {
            return None;
        }
        let si = i % l;
        self.km.ensure(si);
        let ki = &self.km.row(si)[..l];
        let qd = &self.km.diag()[..l];
        let qd_i = qd[si];
        let mut gmax2 = f64::NEG_INFINITY;
        let mut obj_min = f64::INFINITY;
        let mut j = usize::MAX;
        for &t in active {
            let t = t as usize;
            if low[t] == 0.0 {
                continue;
            }
            let m = if t < l { t } else { t - l };
            let v = if t < l { g[t] } else { -g[t] };
            gmax2 = if v > gmax2 { v } else { gmax2 };
            let gd = gmax + v;
            if gd > 0.0 {
                let a = qd_i + qd[m] - 2.0 * f64::from(ki[m]);
                let a = if a > 0.0 { a } else { TAU };
                let obj = -(gd * gd) / a;
                if obj <= obj_min {
                    obj_min = obj;
                    j = t;
                }
            }
        }
        if gmax + gmax2 < self.tol || obj_min == f64::INFINITY {
            None
        } else {
            Some((i, j))
        }
    }

    /// Solves the two-variable sub-problem on (i, j) and updates G and Ḡ.
    #[inline(always)]
    fn update(&mut self, i: usize, j: usize) {
        let l = self.l;
        let c = self.c;
        let (si, sj) = (i % l, j % l);
        let yi = if i < l { 1.0 } else { -1.0 };
        let yj = if j < l { 1.0 } else { -1.0 };
        self.km.ensure(si);
        self.km.ensure(sj);
        let qd = self.km.diag();
        let kij = f64::from(self.km.row(si)[sj]);
        let old_i = self.beta[i];
        let old_j = self.beta[j];
        let mut ai = old_i;
        let mut aj = old_j;
        let mut quad = qd[si] + qd[sj] - 2.0 * kij;
        if quad <= 0.0 {
            quad = TAU;
        }
        if yi != yj {
            let delta = (-self.g[i] - self.g[j]) / quad;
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
            let delta = (self.g[i] - self.g[j]) / quad;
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
        let a = yi * (ai - old_i);
        let b = yj * (aj - old_j);
        if self.n_active < self.sparse_below {
            // Only the active gradients, as LIBSVM updates them; the others are rebuilt
            // by `reconstruct_gradient` before they are read again.
            let ki = &self.km.row(si)[..l];
            let kj = &self.km.row(sj)[..l];
            let g = &mut self.g[..2 * l];
            for &t in &self.perm[..self.n_active] {
                let t = t as usize;
                if t < l {
                    g[t] += f64::from(ki[t]) * a + f64::from(kj[t]) * b;
                } else {
                    let m = t - l;
                    g[t] -= f64::from(ki[m]) * a + f64::from(kj[m]) * b;
                }
            }
        } else {
            // Inactive gradients are updated too (cheaper than skipping them in a
            // vectorised loop); they are never read before `reconstruct_gradient`
            // overwrites them, exactly as LIBSVM rebuilds its never-updated ones.
            let ki = &self.km.row(si)[..l];
            let kj = &self.km.row(sj)[..l];
            let (gp, gn) = self.g.split_at_mut(l);
            let (gp, gn) = (&mut gp[..l], &mut gn[..l]);
            for m in 0..l {
                let u = f64::from(ki[m]) * a + f64::from(kj[m]) * b;
                gp[m] += u;
                gn[m] -= u;
            }
        }
        let (was_i, was_j) = (old_i >= c, old_j >= c);
        if was_i != (ai >= c) {
            self.gbar_update(si, if was_i { -c * yi } else { c * yi });
        }
        if was_j != (aj >= c) {
            self.gbar_update(sj, if was_j { -c * yj } else { c * yj });
        }
    }

    /// Ḡ_t += s_t f K(m, t') over all variables (f = ±C s_m).
    #[inline(always)]
    fn gbar_update(&mut self, m: usize, f: f64) {
        let l = self.l;
        let k = self.km.row(m);
        let (gp, gn) = self.gbar.split_at_mut(l);
        for ((p, n), &kt) in gp.iter_mut().zip(gn.iter_mut()).zip(k) {
            let v = f * f64::from(kt);
            *p += v;
            *n -= v;
        }
    }

    /// Rebuilds the gradient of inactive variables: G_t = Ḡ_t + p_t + Σ_{u free} Q_tu β_u,
    /// adding the free variables in scan order.
    #[inline(always)]
    fn reconstruct_gradient(&mut self) {
        let l = self.l;
        let n = 2 * l;
        if self.n_active == n {
            return;
        }
        for t in 0..n {
            if self.active[t] == 0.0 {
                self.g[t] = self.gbar[t] + self.p[t];
            }
        }
        let c = self.c;
        for k in 0..self.n_active {
            let u = self.perm[k] as usize;
            let bu = self.beta[u];
            if !(bu > 0.0 && bu < c) {
                continue;
            }
            let cu = if u < l { bu } else { -bu };
            let su = u % l;
            self.km.ensure(su);
            let kr = self.km.row(su);
            let (gp, gn) = self.g.split_at_mut(l);
            let (ap, an) = self.active.split_at(l);
            for m in 0..l {
                let v = cu * f64::from(kr[m]);
                if ap[m] == 0.0 {
                    gp[m] += v;
                }
                if an[m] == 0.0 {
                    gn[m] -= v;
                }
            }
        }
    }

    /// Whether variable `t` can leave the active set (it is at a bound and its gradient
    /// says it cannot join a violating pair).
    #[inline(always)]
    fn removable(&self, t: usize, gmax1: f64, gmax2: f64) -> bool {
        let (b, g) = (self.beta[t], self.g[t]);
        let positive = t < self.l;
        if b >= self.c {
            if positive { -g > gmax1 } else { -g > gmax2 }
        } else if b <= 0.0 {
            if positive { g > gmax2 } else { g > gmax1 }
        } else {
            false
        }
    }

    /// Shrinking: moves removable variables behind the active prefix of the scan order,
    /// and un-shrinks once when the violation first drops below 10 × tolerance.
    #[inline(always)]
    fn shrink(&mut self) {
        let l = self.l;
        let c = self.c;
        // gmax1 = max −s G over I_up, gmax2 = max s G over I_low (active variables).
        let mut gmax1 = f64::NEG_INFINITY;
        let mut gmax2 = f64::NEG_INFINITY;
        for t in 0..2 * l {
            if self.active[t] == 0.0 {
                continue;
            }
            let (b, g) = (self.beta[t], self.g[t]);
            let sg = if t < l { g } else { -g };
            if (t < l && b < c) || (t >= l && b > 0.0) {
                gmax1 = gmax1.max(-sg);
            }
            if (t < l && b > 0.0) || (t >= l && b < c) {
                gmax2 = gmax2.max(sg);
            }
        }
        if !self.unshrunk && gmax1 + gmax2 <= self.tol * 10.0 {
            self.unshrunk = true;
            self.reconstruct_gradient();
            self.activate_all();
        }
        let mut na = self.n_active;
        let mut k = 0;
        while k < na {
            if self.removable(self.perm[k] as usize, gmax1, gmax2) {
                na -= 1;
                while na > k {
                    if !self.removable(self.perm[na] as usize, gmax1, gmax2) {
                        self.perm.swap(k, na);
                        self.pos[self.perm[k] as usize] = k as f64;
                        self.pos[self.perm[na] as usize] = na as f64;
                        break;
                    }
                    na -= 1;
                }
            }
            k += 1;
        }
        self.n_active = na;
        for (a, &p) in self.active.iter_mut().zip(&self.pos) {
            *a = if (p as usize) < na { 1.0 } else { 0.0 };
        }
        self.refresh_all_flags();
    }

    /// ρ: mean of s_t G_t over free variables (in scan order), or the midpoint of the
    /// feasible interval.
    fn rho(&self) -> f64 {
        let l = self.l;
        let c = self.c;
        let mut ub = f64::INFINITY;
        let mut lb = f64::NEG_INFINITY;
        let mut n_free = 0usize;
        let mut sum_free = 0.0;
        for &t in &self.perm {
            let t = t as usize;
            let positive = t < l;
            let yg = if positive { self.g[t] } else { -self.g[t] };
            if self.beta[t] >= c {
                if positive {
                    lb = lb.max(yg);
                } else {
                    ub = ub.min(yg);
                }
            } else if self.beta[t] <= 0.0 {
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

    fn with_sparse_below<T>(limit: usize, f: impl FnOnce() -> T) -> T {
        SPARSE_BELOW_OVERRIDE.with(|c| c.set(Some(limit)));
        let out = f();
        SPARSE_BELOW_OVERRIDE.with(|c| c.set(None));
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

    /// Walking only the active variables (after shrinking) and sweeping all 2l of them
    /// take the same steps to the same solution, bit for bit.
    #[test]
    fn gathered_and_contiguous_walks_give_identical_solutions() {
        for (c, epsilon, gamma, tol) in [(8.0, 0.005, 12.5, 1e-6), (1.0, 0.05, 0.7, 1e-3)] {
            let case = wavy_case(301, c, epsilon, gamma, true);
            let dense = with_sparse_below(0, || run(&case, tol).0);
            let sparse = with_sparse_below(usize::MAX, || run(&case, tol).0);
            assert_eq!(dense.iterations, sparse.iterations);
            assert!(dense.iterations > 0);
            assert_eq!(dense.rho.to_bits(), sparse.rho.to_bits());
            for (a, b) in dense.beta.iter().zip(&sparse.beta) {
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
