//! Kernels, the resident squared-distance matrix and the lazily filled kernel matrix the
//! solver reads.

use serde::{Deserialize, Serialize};

use crate::SvrError;

/// Kernel function of an SVR model.
///
/// `Rbf`: K(u, v) = exp(−γ‖u − v‖²), LIBSVM's convention (γ = 1/(2σ²) for a Gaussian of
/// width σ). `Linear`: K(u, v) = u·v (γ is ignored).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Kernel {
    /// Radial basis function exp(−γ‖u − v‖²).
    #[default]
    Rbf,
    /// Plain dot product u·v.
    Linear,
}

/// Checks that `rows` is a non-empty, rectangular, finite feature matrix; returns the
/// number of features.
pub(crate) fn check_rows(rows: &[Vec<f64>]) -> Result<usize, SvrError> {
    let first = rows.first().ok_or(SvrError::EmptyData)?;
    let d = first.len();
    if d == 0 {
        return Err(SvrError::NoFeatures);
    }
    for (r, row) in rows.iter().enumerate() {
        if row.len() != d {
            return Err(SvrError::RaggedRow {
                row: r,
                expected: d,
                found: row.len(),
            });
        }
        if let Some((c, &v)) = row.iter().enumerate().find(|(_, v)| !v.is_finite()) {
            return Err(SvrError::NonFiniteFeature {
                row: r,
                column: c,
                value: v,
            });
        }
    }
    Ok(d)
}

/// FNV-1a over the bit patterns of every value: lets a fit check cheaply that the rows it
/// is given are the rows a [`SquaredDistances`] was built from.
pub(crate) fn fingerprint(rows: &[Vec<f64>]) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for row in rows {
        for v in row {
            h ^= v.to_bits();
            h = h.wrapping_mul(0x0000_0100_0000_01b3);
        }
        h ^= 0xff;
        h = h.wrapping_mul(0x0000_0100_0000_01b3);
    }
    h
}

/// The full matrix of squared Euclidean distances D_ij = ‖x_i − x_j‖² of a data set.
///
/// Computed as ‖x_i‖² + ‖x_j‖² − 2 x_i·x_j, the expansion LIBSVM's training kernel uses, so
/// the kernel values (and hence the solver's path) agree with LIBSVM bit for bit; for
/// near-duplicate rows the value can be a rounding error below zero (K then rounds to 1).
///
/// It depends only on the inputs, so it is computed once per data set and shared (it is
/// `Sync`) by every hyperparameter candidate, iteration and output model; an RBF fit then
/// only needs exp(−γD). Stored densely (row-major f64, n² values: 12.7 MB at n = 1,260).
#[derive(Debug, Clone)]
pub struct SquaredDistances {
    n: usize,
    n_features: usize,
    fingerprint: u64,
    d: Vec<f64>,
}

impl SquaredDistances {
    /// Computes D for `rows` (one sample per row).
    ///
    /// # Errors
    /// [`SvrError::EmptyData`], [`SvrError::NoFeatures`], [`SvrError::RaggedRow`] or
    /// [`SvrError::NonFiniteFeature`].
    pub fn new(rows: &[Vec<f64>]) -> Result<Self, SvrError> {
        let n_features = check_rows(rows)?;
        let n = rows.len();
        let norms: Vec<f64> = rows.iter().map(|r| dot(r, r)).collect();
        let mut d = vec![0.0; n * n];
        // Blocks of BLOCK × BLOCK keep both the row and the mirrored column writes in cache.
        const BLOCK: usize = 64;
        for bi in (0..n).step_by(BLOCK) {
            for bj in (bi..n).step_by(BLOCK) {
                for i in bi..(bi + BLOCK).min(n) {
                    let xi = &rows[i];
                    for j in bj.max(i)..(bj + BLOCK).min(n) {
                        let s = norms[i] + norms[j] - 2.0 * dot(xi, &rows[j]);
                        d[i * n + j] = s;
                        d[j * n + i] = s;
                    }
                }
            }
        }
        Ok(Self {
            n,
            n_features,
            fingerprint: fingerprint(rows),
            d,
        })
    }

    /// Number of samples n (the matrix is n × n).
    pub fn len(&self) -> usize {
        self.n
    }

    /// Always false: a matrix is never built from zero rows.
    pub fn is_empty(&self) -> bool {
        self.n == 0
    }

    /// Number of features of the rows it was built from.
    pub fn n_features(&self) -> usize {
        self.n_features
    }

    /// D_ij = ‖x_i − x_j‖².
    ///
    /// # Panics
    /// If `i` or `j` is not below [`len`](Self::len).
    pub fn get(&self, i: usize, j: usize) -> f64 {
        self.d[i * self.n + j]
    }

    /// Row i of D (n values).
    pub(crate) fn row(&self, i: usize) -> &[f64] {
        &self.d[i * self.n..(i + 1) * self.n]
    }

    pub(crate) fn fingerprint(&self) -> u64 {
        self.fingerprint
    }
}

/// Largest kernel buffer a thread keeps between fits (64 MB, n ≈ 4,000).
const RETAINED_FLOATS: usize = 16 << 20;

/// Default size of the kernel storage of one fit, in MiB (2²⁰ bytes, LIBSVM's unit): the
/// whole l × l f32 matrix when it fits (l ≤ 7,240), otherwise an LRU cache of l-long rows
/// of that size. LIBSVM's default is 100 MiB of rows of the same length; twice that keeps
/// fits of l ≈ 10⁴ mostly out of the cache-miss regime while n = 50,000 still trains in
/// well under 2 GB.
pub const DEFAULT_CACHE_MB: f64 = 200.0;

/// Fewest rows a cache holds: the solver reads two rows at once (i and j of a step).
const MIN_CACHED_ROWS: usize = 2;

/// No row (in `slot_of`) / no owner (in the cache).
const NONE: u32 = u32::MAX;

thread_local! {
    static KERNEL_BUFFER: std::cell::RefCell<Vec<f32>> = const { std::cell::RefCell::new(Vec::new()) };
}

impl Drop for KernelMatrix<'_> {
    fn drop(&mut self) {
        let data = std::mem::take(&mut self.data);
        KERNEL_BUFFER.with(|b| {
            let mut b = b.borrow_mut();
            if data.capacity() >= b.capacity() && data.capacity() <= RETAINED_FLOATS {
                *b = data;
            }
        });
    }
}

/// Where the kernel values come from.
pub(crate) enum Source<'a> {
    /// exp(−γD) from a shared distance matrix.
    Rbf {
        dist: &'a SquaredDistances,
        gamma: f64,
    },
    /// exp(−γ(‖x_i‖² + ‖x_j‖² − 2x_i·x_j)) computed row by row from the inputs (a single
    /// fit, where building all of D would cost more than the rows the solver touches).
    RbfRows {
        rows: &'a [Vec<f64>],
        /// Feature-major copy of the rows (n_features × n), so a kernel row is built by
        /// contiguous, vectorised passes over the samples.
        columns: Vec<f64>,
        norms: Vec<f64>,
        gamma: f64,
    },
    /// x_i·x_j.
    Linear { rows: &'a [Vec<f64>] },
}

/// Least-recently-used bookkeeping of a row cache: which row each slot holds and when it
/// was last read. Eviction scans the stamps (a few thousand slots at most, far cheaper
/// than the l kernel values a refill computes), and the choice depends only on the order
/// of reads, so a fit is deterministic whatever the cache size.
struct RowCache {
    owner: Vec<u32>,
    stamp: Vec<u64>,
    clock: u64,
    used: usize,
}

impl RowCache {
    #[inline(always)]
    fn touch(&mut self, slot: usize) {
        self.clock += 1;
        self.stamp[slot] = self.clock;
    }

    /// A free slot, or the least recently used one (its row is returned for eviction).
    fn claim(&mut self) -> (usize, Option<usize>) {
        if self.used < self.owner.len() {
            self.used += 1;
            return (self.used - 1, None);
        }
        let mut best = 0;
        for (s, &t) in self.stamp.iter().enumerate() {
            if t < self.stamp[best] {
                best = s;
            }
        }
        (best, Some(self.owner[best] as usize))
    }
}

/// The l × l kernel matrix in f32 (LIBSVM also keeps its kernel columns in single
/// precision), rows computed on first use, so a fit that touches few samples pays for few
/// rows. Stored whole when l² floats fit in the configured size, otherwise as an LRU cache
/// of as many rows as fit (at least two); a row evicted and needed again is recomputed
/// with the same bits, so the cache size changes the speed of a fit, never its result.
pub(crate) struct KernelMatrix<'a> {
    n: usize,
    source: Source<'a>,
    /// Row storage: slot s holds n values at s·n.
    data: Vec<f32>,
    /// Slot of each row, or `NONE`.
    slot_of: Vec<u32>,
    /// `None`: every row has its own slot (slot = row).
    cache: Option<RowCache>,
    fills: usize,
    diag: Vec<f64>,
    scratch: Vec<f64>,
}

impl<'a> KernelMatrix<'a> {
    /// Kernel storage of at most `cache_bytes` (and at least two rows).
    pub(crate) fn new(n: usize, source: Source<'a>, cache_bytes: usize) -> Self {
        let diag = match &source {
            Source::Rbf { .. } | Source::RbfRows { .. } => vec![1.0; n],
            Source::Linear { rows } => rows.iter().map(|r| dot(r, r)).collect(),
        };
        debug_assert!(match &source {
            Source::RbfRows { columns, rows, .. } => columns.len() == rows.len() * rows[0].len(),
            _ => true,
        });
        let row_bytes = n.max(1) * std::mem::size_of::<f32>();
        let rows_that_fit = (cache_bytes / row_bytes).max(MIN_CACHED_ROWS);
        let (slots, cache) = if rows_that_fit >= n {
            (n, None)
        } else {
            (
                rows_that_fit,
                Some(RowCache {
                    owner: vec![NONE; rows_that_fit],
                    stamp: vec![0; rows_that_fit],
                    clock: 0,
                    used: 0,
                }),
            )
        };
        // Reuse this thread's buffer from the previous fit: rows are written before they are
        // read (`slot_of`), so stale contents are harmless, and a swarm's thousands of fits
        // skip allocating and page-faulting n² floats each time.
        let mut data = KERNEL_BUFFER.with(|b| std::mem::take(&mut *b.borrow_mut()));
        if data.capacity() < slots * n {
            // No buffer large enough: a fresh zeroed allocation (the allocator's zeroed
            // pages, mapped on first write) instead of growing by writing zeros, so a fit
            // faults in only the rows it fills. At n = 12,000 writing the whole 200 MiB
            // first was a third of a short solve's time.
            data = vec![0.0; slots * n];
        } else {
            data.resize(slots * n, 0.0);
        }
        Self {
            n,
            source,
            data,
            slot_of: vec![NONE; n],
            cache,
            fills: 0,
            diag,
            scratch: vec![0.0; n],
        }
    }

    /// K(i, i) in double precision.
    #[inline]
    pub(crate) fn diag(&self) -> &[f64] {
        &self.diag
    }

    /// Makes sure row `i` is held (and, in a cache, marks it most recently used).
    #[inline(always)]
    pub(crate) fn ensure(&mut self, i: usize) {
        let s = self.slot_of[i];
        if s == NONE {
            self.fill(i);
        } else if let Some(c) = &mut self.cache {
            c.touch(s as usize);
        }
    }

    /// Computes row `i` into its slot: the AVX2 copy of the loops when the CPU has it
    /// (bit-identical, see `simd`).
    #[inline(never)]
    fn fill(&mut self, i: usize) {
        let slot = match &mut self.cache {
            None => i,
            Some(c) => {
                let (slot, evicted) = c.claim();
                if let Some(old) = evicted {
                    self.slot_of[old] = NONE;
                }
                c.owner[slot] = i as u32;
                c.touch(slot);
                slot
            }
        };
        #[cfg(target_arch = "x86_64")]
        if crate::simd::avx2() {
            #[allow(unsafe_code)]
            // SAFETY: `simd::avx2()` has just checked that this CPU supports AVX2, the only
            // requirement of calling a function compiled with `target_feature(enable = "avx2")`.
            unsafe {
                self.fill_avx2(i, slot);
            }
        } else {
            self.fill_portable(i, slot);
        }
        #[cfg(not(target_arch = "x86_64"))]
        self.fill_portable(i, slot);
        self.slot_of[i] = slot as u32;
        self.fills += 1;
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    fn fill_avx2(&mut self, i: usize, slot: usize) {
        self.fill_portable(i, slot);
    }

    #[inline(always)]
    fn fill_portable(&mut self, i: usize, slot: usize) {
        let n = self.n;
        let out = &mut self.data[slot * n..(slot + 1) * n];
        match &self.source {
            Source::Rbf { dist, gamma } => {
                let g = -*gamma;
                for (o, &d) in out.iter_mut().zip(dist.row(i)) {
                    *o = exp_nonpositive(g * d) as f32;
                }
            }
            Source::RbfRows {
                rows,
                columns,
                norms,
                gamma,
            } => {
                let g = -*gamma;
                let (xi, ni) = (&rows[i], norms[i]);
                // Same summation order as `dot`, so values equal the precomputed path's.
                let acc = &mut self.scratch;
                acc.fill(0.0);
                for (col, &xik) in columns.chunks_exact(n).zip(xi) {
                    for (a, &xjk) in acc.iter_mut().zip(col) {
                        *a += xik * xjk;
                    }
                }
                for ((o, &a), &nj) in out.iter_mut().zip(acc.iter()).zip(norms) {
                    *o = exp_nonpositive(g * (ni + nj - 2.0 * a)) as f32;
                }
            }
            Source::Linear { rows } => {
                let xi = &rows[i];
                for (o, xj) in out.iter_mut().zip(rows.iter()) {
                    *o = dot(xi, xj) as f32;
                }
            }
        }
    }

    /// How many rows have been computed (refills of evicted rows included).
    #[cfg(test)]
    pub(crate) fn rows_filled(&self) -> usize {
        self.fills
    }

    /// Row `i`; must have been [`ensure`](Self::ensure)d, with at most one other row
    /// ensured since (a cache holds at least two).
    #[inline]
    pub(crate) fn row(&self, i: usize) -> &[f32] {
        let s = self.slot_of[i];
        debug_assert!(s != NONE);
        let s = s as usize;
        &self.data[s * self.n..(s + 1) * self.n]
    }
}

/// Feature-major copy of `rows` (n_features × n).
pub(crate) fn columns(rows: &[Vec<f64>]) -> Vec<f64> {
    let d = rows.first().map_or(0, Vec::len);
    let mut out = Vec::with_capacity(d * rows.len());
    for k in 0..d {
        out.extend(rows.iter().map(|r| r[k]));
    }
    out
}

#[inline]
pub(crate) fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

#[inline]
pub(crate) fn squared_distance(a: &[f64], b: &[f64]) -> f64 {
    a.iter()
        .zip(b)
        .map(|(x, y)| {
            let t = x - y;
            t * t
        })
        .sum()
}

/// e^x for the kernel's arguments x = −γD ≤ 0 (also correct for small positive x), without
/// branches so the compiler vectorises whole rows: x = k ln 2 + r with |r| ≤ ln 2 / 2
/// (Cody–Waite split of ln 2), e^r by its Taylor polynomial of degree 12 (truncation error
/// below 2e-16 relative), and 2^k assembled in the exponent bits. Results below e^−708
/// flush to about 3e-308 instead of going subnormal.
#[inline(always)]
pub(crate) fn exp_nonpositive(x: f64) -> f64 {
    const LOG2E: f64 = std::f64::consts::LOG2_E;
    const LN2_HI: f64 = 6.931_471_803_691_238e-1;
    const LN2_LO: f64 = 1.908_214_929_270_587_7e-10;
    // 1.5 · 2^52: adding it rounds to an integer held in the low mantissa bits.
    const SHIFTER: f64 = 6_755_399_441_055_744.0;
    let x = x.clamp(-708.0, 708.0);
    let t = x * LOG2E + SHIFTER;
    let k = t - SHIFTER;
    let r = (x - k * LN2_HI) - k * LN2_LO;
    let mut p = 1.0 / 479_001_600.0;
    p = p * r + 1.0 / 39_916_800.0;
    p = p * r + 1.0 / 3_628_800.0;
    p = p * r + 1.0 / 362_880.0;
    p = p * r + 1.0 / 40_320.0;
    p = p * r + 1.0 / 5_040.0;
    p = p * r + 1.0 / 720.0;
    p = p * r + 1.0 / 120.0;
    p = p * r + 1.0 / 24.0;
    p = p * r + 1.0 / 6.0;
    p = p * r + 0.5;
    p = p * r + 1.0;
    p = p * r + 1.0;
    // The low bits of t hold k; shifting k + 1023 into the exponent field gives 2^k.
    let scale = f64::from_bits(t.to_bits().wrapping_add(1023) << 52);
    p * scale
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    /// Largest relative error of [`exp_nonpositive`] against the platform's `exp`.
    const EXP_REL_TOL: f64 = 1e-15;

    fn rows_strategy() -> impl Strategy<Value = Vec<Vec<f64>>> {
        (2usize..14, 1usize..5).prop_flat_map(|(n, d)| {
            proptest::collection::vec(proptest::collection::vec(-3.0f64..3.0, d), n)
        })
    }

    proptest! {
        /// The RBF kernel matrix is symmetric with a unit diagonal and values in (0, 1].
        #[test]
        fn rbf_kernel_is_symmetric_with_unit_diagonal(rows in rows_strategy(), gamma in 0.01f64..10.0) {
            let n = rows.len();
            let dist = SquaredDistances::new(&rows).unwrap();
            let mut km = KernelMatrix::new(n, Source::Rbf { dist: &dist, gamma }, usize::MAX);
            for i in 0..n {
                km.ensure(i);
            }
            for i in 0..n {
                prop_assert_eq!(km.row(i)[i], 1.0);
                prop_assert_eq!(km.diag()[i], 1.0);
                for j in 0..n {
                    prop_assert_eq!(km.row(i)[j], km.row(j)[i]);
                    prop_assert!(km.row(i)[j] > 0.0 || dist.get(i, j) * gamma > 80.0);
                    prop_assert!(km.row(i)[j] <= 1.0);
                }
            }
        }

        /// Kernel rows computed from the inputs equal those from the shared matrix, bit
        /// for bit (so `SvrModel::fit` and `fit_precomputed` agree exactly).
        #[test]
        fn kernel_rows_from_inputs_equal_rows_from_distances(rows in rows_strategy(), gamma in 0.01f64..10.0) {
            let n = rows.len();
            let dist = SquaredDistances::new(&rows).unwrap();
            let mut a = KernelMatrix::new(n, Source::Rbf { dist: &dist, gamma }, usize::MAX);
            let norms = rows.iter().map(|r| dot(r, r)).collect();
            let mut b = KernelMatrix::new(
                n,
                Source::RbfRows { rows: &rows, columns: columns(&rows), norms, gamma },
                usize::MAX,
            );
            for i in 0..n {
                a.ensure(i);
                b.ensure(i);
                prop_assert_eq!(a.row(i), b.row(i));
            }
        }
    }

    #[test]
    fn fast_exp_matches_libm_over_the_kernel_range() {
        let mut worst = 0.0f64;
        for k in 0..=200_000 {
            let x = -708.0 + 709.0 * f64::from(k) / 200_000.0;
            let e = x.exp();
            worst = worst.max((exp_nonpositive(x) - e).abs() / e);
        }
        assert!(worst < EXP_REL_TOL, "worst relative error {worst:e}");
        assert_eq!(exp_nonpositive(0.0), 1.0);
        assert_eq!(exp_nonpositive(-1e6) as f32, 0.0);
    }

    #[test]
    fn squared_distances_reject_bad_rows() {
        assert!(matches!(
            SquaredDistances::new(&[]),
            Err(SvrError::EmptyData)
        ));
        assert!(matches!(
            SquaredDistances::new(&[vec![], vec![]]),
            Err(SvrError::NoFeatures)
        ));
        assert!(matches!(
            SquaredDistances::new(&[vec![1.0, 2.0], vec![1.0]]),
            Err(SvrError::RaggedRow {
                row: 1,
                expected: 2,
                found: 1
            })
        ));
        assert!(matches!(
            SquaredDistances::new(&[vec![1.0], vec![f64::NAN]]),
            Err(SvrError::NonFiniteFeature {
                row: 1,
                column: 0,
                ..
            })
        ));
    }

    #[test]
    fn squared_distances_hold_every_pair() {
        let rows = vec![vec![0.0, 0.0], vec![3.0, 4.0], vec![1.0, 1.0]];
        let d = SquaredDistances::new(&rows).unwrap();
        assert_eq!(d.len(), 3);
        assert_eq!(d.get(0, 1), 25.0);
        assert_eq!(d.get(1, 0), 25.0);
        assert_eq!(d.get(2, 2), 0.0);
        assert_eq!(d.get(1, 2), 13.0);
    }
}
