//! Times ε-SVR fits for `scripts/bench-svr`: reads a CSV (features then target in the last
//! column), fits it `REPEATS` times with the given C, ε, γ (and tolerance, default 1e-3)
//! and prints one line `n_sv rho iterations precomputed_median_ms precomputed_min_ms
//! full_median_ms full_min_ms peak_rss_mb` (wall clock), where "precomputed" times
//! `fit_precomputed` on a distance matrix built beforehand (the PSO case: one matrix shared
//! by every fit) and "full" times `SvrModel::fit` (kernel rows straight from the inputs,
//! in a row cache of `CACHE_MB` when the whole kernel does not fit). With `full` as the
//! last argument only `SvrModel::fit` runs (the n² distance matrix of a large n would not
//! fit in memory) and the two precomputed columns print as `nan`. `peak_rss_mb` is the
//! process's peak resident set (VmHWM), MiB.
//!
//! Usage: `svr_timing FILE.csv C EPSILON GAMMA REPEATS [TOLERANCE [CACHE_MB [full]]]`

use std::time::Instant;

use dslv_svr::{SquaredDistances, SvrModel, SvrParams, fit_precomputed};

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v.get(v.len() / 2).copied().unwrap_or(f64::NAN)
}

fn minimum(v: &[f64]) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    v.iter().copied().fold(f64::INFINITY, f64::min)
}

/// CPU time this thread has run, ms: `clock_gettime(CLOCK_THREAD_CPUTIME_ID)`, the clock
/// behind Python's `time.thread_time` that the grid uses for LIBSVM and scikit-learn (Linux
/// x86-64; NaN elsewhere). `/proc/thread-self/schedstat`, read before, advanced only at
/// scheduler ticks on some kernels (4 ms steps), so a fit of a few ms read as 0.
#[cfg(all(target_os = "linux", target_arch = "x86_64"))]
fn thread_cpu_ms() -> f64 {
    /// `struct timespec` on x86-64 Linux (`time_t` and `long` are 64-bit).
    #[repr(C)]
    struct Timespec {
        tv_sec: i64,
        tv_nsec: i64,
    }
    const CLOCK_THREAD_CPUTIME_ID: i32 = 3;
    #[allow(unsafe_code)]
    // SAFETY: the C library the standard library links declares
    // `int clock_gettime(clockid_t, struct timespec *)` with `clockid_t` = int; `Timespec`
    // has that struct's layout on this target.
    unsafe extern "C" {
        fn clock_gettime(clock: i32, ts: *mut Timespec) -> i32;
    }
    let mut ts = Timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    #[allow(unsafe_code)]
    // SAFETY: `ts` is a valid, writable `Timespec` for the duration of the call.
    let rc = unsafe { clock_gettime(CLOCK_THREAD_CPUTIME_ID, &mut ts) };
    if rc == 0 {
        ts.tv_sec as f64 * 1e3 + ts.tv_nsec as f64 / 1e6
    } else {
        f64::NAN
    }
}

#[cfg(not(all(target_os = "linux", target_arch = "x86_64")))]
fn thread_cpu_ms() -> f64 {
    f64::NAN
}

/// Peak resident set of this process in MiB (Linux; NaN elsewhere).
fn peak_rss_mb() -> f64 {
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("VmHWM:"))
                .and_then(|l| l.split_whitespace().nth(1))
                .and_then(|kb| kb.parse::<f64>().ok())
        })
        .map_or(f64::NAN, |kb| kb / 1024.0)
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().collect();
    if !(6..=9).contains(&args.len()) {
        return Err(
            "usage: svr_timing FILE.csv C EPSILON GAMMA REPEATS [TOLERANCE [CACHE_MB [full]]]"
                .into(),
        );
    }
    let text = std::fs::read_to_string(&args[1])?;
    let mut x = Vec::new();
    let mut y = Vec::new();
    for line in text.lines().skip(1) {
        let v: Vec<f64> = line.split(',').map(str::parse).collect::<Result<_, _>>()?;
        let (t, f) = v.split_last().ok_or("empty line")?;
        y.push(*t);
        x.push(f.to_vec());
    }
    let mut params = SvrParams {
        c: args[2].parse()?,
        epsilon: args[3].parse()?,
        gamma: args[4].parse()?,
        ..SvrParams::default()
    };
    if let Some(t) = args.get(6) {
        params.tolerance = t.parse()?;
    }
    if let Some(m) = args.get(7) {
        params.cache_mb = m.parse()?;
    }
    let full_only = args.get(8).is_some_and(|a| a == "full");
    let repeats: usize = args[5].parse()?;
    let dist = if full_only {
        None
    } else {
        Some(SquaredDistances::new(&x)?)
    };
    let (mut pre, mut full, mut full_cpu) = (vec![], vec![], vec![]);
    let mut last = None;
    for _ in 0..repeats {
        if let Some(dist) = &dist {
            let t = Instant::now();
            let fit = fit_precomputed(dist, &x, &y, &params, None)?;
            pre.push(t.elapsed().as_secs_f64() * 1e3);
            last = Some(fit);
        }
        let (t, c) = (Instant::now(), thread_cpu_ms());
        let fit2 = SvrModel::fit(&x, &y, &params)?;
        full.push(t.elapsed().as_secs_f64() * 1e3);
        full_cpu.push(thread_cpu_ms() - c);
        if let Some(fit) = &last {
            assert_eq!(fit.model, fit2.model);
        }
        last = Some(fit2);
    }
    let fit = last.ok_or("REPEATS must be at least 1")?;
    println!(
        "{} {:.17e} {} {:.4} {:.4} {:.4} {:.4} {:.1} {:.4}",
        fit.model.n_support(),
        fit.model.rho(),
        fit.iterations,
        median(pre.clone()),
        minimum(&pre),
        median(full.clone()),
        minimum(&full),
        peak_rss_mb(),
        median(full_cpu)
    );
    Ok(())
}
