//! The approximate kernel model: Nyström fits (landmarks, features, dual coordinate
//! descent) on the parity fixture's vehicle data (1,260 × 8) and on 20,000 rows of a
//! slowly varying 8-feature time series, and one prediction with its gradient of a
//! Nyström model beside the exact SVR fitted on the same data (the tracking MPC's inner
//! loop: docs/performance.md).

use std::hint::black_box;

use criterion::{Criterion, criterion_group, criterion_main};
use dslv_svr::{KernelModel, ModelConfig, SvrModel, SvrParams, fit_nystroem};

mod common;
use common::vehicle;

/// n rows of eight slowly varying sinusoids in [0, 1] and a smooth target of them.
fn time_series(n: usize) -> (Vec<Vec<f64>>, Vec<f64>) {
    let x: Vec<Vec<f64>> = (0..n)
        .map(|i| {
            let t = i as f64 * 0.1;
            (0..8)
                .map(|j| 0.5 + 0.5 * (t * (0.013 + 0.007 * j as f64) + j as f64).sin())
                .collect()
        })
        .collect();
    let y = x
        .iter()
        .map(|r| (3.0 * r[0]).sin() * r[1] + 0.3 * r[2] * r[3] - 0.2 * r[4])
        .collect();
    (x, y)
}

fn nystroem(m: usize) -> ModelConfig {
    ModelConfig {
        kernel: KernelModel::Nystroem,
        features: m,
        ..ModelConfig::default()
    }
}

fn fits(c: &mut Criterion) {
    let p = SvrParams::from_sigma(5.0, 0.01, 0.5);
    let mut g = c.benchmark_group("nystroem_fit");
    g.sample_size(10);
    let (x, y) = vehicle();
    for m in [100, 200] {
        g.bench_function(format!("vehicle_1260/m{m}"), |b| {
            b.iter(|| fit_nystroem(&x, &y, black_box(&p), &nystroem(m)).expect("fit"))
        });
    }
    let (x, y) = time_series(20_000);
    g.bench_function("series_20000/m200", |b| {
        b.iter(|| fit_nystroem(&x, &y, black_box(&p), &nystroem(200)).expect("fit"))
    });
    g.finish();
}

fn gradients(c: &mut Criterion) {
    let (x, y) = vehicle();
    let p = SvrParams::from_sigma(5.0, 0.005, 0.5);
    let exact = SvrModel::fit(&x, &y, &p).expect("fit").model;
    let mut g = c.benchmark_group("predict_with_gradient");
    let q = x[x.len() / 2].clone();
    let mut grad = vec![0.0; q.len()];
    for m in [100, 200] {
        let approx = fit_nystroem(&x, &y, &p, &nystroem(m)).expect("fit");
        g.bench_function(format!("nystroem_m{m}"), |b| {
            b.iter(|| approx.predict_with_gradient(black_box(&q), &mut grad))
        });
    }
    g.bench_function(
        format!("exact_{}_support_vectors", exact.n_support()),
        |b| b.iter(|| exact.predict_with_gradient(black_box(&q), &mut grad)),
    );
    g.finish();
}

criterion_group!(benches, fits, gradients);
criterion_main!(benches);
