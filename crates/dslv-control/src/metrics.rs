//! How well a run tracked its path: accumulated per control period, reported as JSON.

use serde::{Deserialize, Serialize};

use crate::controller::ControlStep;

/// The summary of one tracking run (serialised to JSON with exactly these fields).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrackingMetrics {
    /// The controller's name (`pure-pursuit`, `mpc`).
    pub controller: String,
    /// The path's name.
    pub path: String,
    /// True when the vehicle reached the path's end within the goal tolerance (0.5 m by
    /// default).
    pub completed: bool,
    /// From the first sample to the last (or to the first `done` one) \[s\].
    pub duration_s: f64,
    /// The path's length \[m\].
    pub path_length_m: f64,
    /// Root mean square of the cross-track error over the samples \[m\].
    pub cross_track_rms_m: f64,
    /// Largest magnitude of the cross-track error \[m\].
    pub cross_track_max_m: f64,
    /// Root mean square of the heading error \[deg\].
    pub heading_rms_deg: f64,
    /// Median wall time of one command \[ms\].
    pub solve_ms_median: f64,
    /// 99th percentile of that time \[ms\] (nearest rank).
    pub solve_ms_p99: f64,
    /// ∫ Σ_tracks |F·v| dt \[J\]: the mechanical work of both tracks, from the track
    /// force and belt speed the caller supplies per sample (0 without them).
    pub energy_j: f64,
}

/// Accumulates [`TrackingMetrics`] one control period at a time.
#[derive(Clone, Debug, Default)]
pub struct MetricsRecorder {
    controller: String,
    path: String,
    path_length_m: f64,
    first_t: Option<f64>,
    last_t: f64,
    done_t: Option<f64>,
    sum_ct2: f64,
    max_ct: f64,
    sum_h2: f64,
    samples: usize,
    solve_ms: Vec<f64>,
    energy_j: f64,
    last_power_w: Option<f64>,
}

impl MetricsRecorder {
    /// An empty record for `controller` tracking the path `path` of `path_length_m` \[m\].
    pub fn new(controller: &str, path: &str, path_length_m: f64) -> Self {
        Self {
            controller: controller.to_string(),
            path: path.to_string(),
            path_length_m,
            ..Self::default()
        }
    }

    /// Adds the control step at time `t` \[s\]. `tracks` = `[(force N, belt speed m/s);
    /// 2]` of the left and right track at that time, when known; the power |F·v| summed
    /// over the tracks is integrated by the trapezoid rule between samples that have it.
    /// Samples after the first `done` one still count in the errors but not in the
    /// duration.
    pub fn record(&mut self, t: f64, step: &ControlStep, tracks: Option<[(f64, f64); 2]>) {
        if self.first_t.is_none() {
            self.first_t = Some(t);
        }
        let dt = (t - self.last_t).max(0.0);
        let power = tracks.map(|tr| tr.iter().map(|(f, v)| (f * v).abs()).sum::<f64>());
        if let (Some(p), Some(q)) = (power, self.last_power_w)
            && self.samples > 0
            && dt.is_finite()
        {
            self.energy_j += 0.5 * (p + q) * dt;
        }
        self.last_power_w = power;
        self.last_t = t;
        if step.done && self.done_t.is_none() {
            self.done_t = Some(t);
        }
        let ct = step.cross_track_m;
        self.sum_ct2 += ct * ct;
        self.max_ct = self.max_ct.max(ct.abs());
        self.sum_h2 += step.heading_error_rad.powi(2);
        self.samples += 1;
        self.solve_ms.push(step.solve_time_s * 1e3);
    }

    /// Samples recorded.
    pub fn samples(&self) -> usize {
        self.samples
    }

    /// The summary so far.
    pub fn finish(&self) -> TrackingMetrics {
        let n = self.samples.max(1) as f64;
        let mut times = self.solve_ms.clone();
        times.sort_by(f64::total_cmp);
        let rank = |p: f64| -> f64 {
            if times.is_empty() {
                return 0.0;
            }
            let k = ((p * times.len() as f64).ceil() as usize).clamp(1, times.len());
            times[k - 1]
        };
        let median = if times.is_empty() {
            0.0
        } else if times.len() % 2 == 1 {
            times[times.len() / 2]
        } else {
            0.5 * (times[times.len() / 2 - 1] + times[times.len() / 2])
        };
        let start = self.first_t.unwrap_or(0.0);
        TrackingMetrics {
            controller: self.controller.clone(),
            path: self.path.clone(),
            completed: self.done_t.is_some(),
            duration_s: self.done_t.unwrap_or(self.last_t) - start,
            path_length_m: self.path_length_m,
            cross_track_rms_m: (self.sum_ct2 / n).sqrt(),
            cross_track_max_m: self.max_ct,
            heading_rms_deg: (self.sum_h2 / n).sqrt().to_degrees(),
            solve_ms_median: median,
            solve_ms_p99: rank(0.99),
            energy_j: self.energy_j,
        }
    }
}

impl std::fmt::Display for TrackingMetrics {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        writeln!(
            f,
            "{} on {} ({:.1} m): {} in {:.1} s",
            self.controller,
            self.path,
            self.path_length_m,
            if self.completed {
                "completed"
            } else {
                "NOT completed"
            },
            self.duration_s
        )?;
        writeln!(
            f,
            "  cross-track RMS {:.3} m, max {:.3} m; heading RMS {:.2} deg",
            self.cross_track_rms_m, self.cross_track_max_m, self.heading_rms_deg
        )?;
        write!(
            f,
            "  solve median {:.2} ms, p99 {:.2} ms; track energy {:.0} J",
            self.solve_ms_median, self.solve_ms_p99, self.energy_j
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::path::PathPoint;

    fn step(ct: f64, done: bool, ms: f64) -> ControlStep {
        ControlStep {
            drive: [0.0; 2],
            reference: PathPoint {
                x: 0.0,
                y: 0.0,
                heading: 0.0,
                speed: 0.3,
                s: 0.0,
            },
            cross_track_m: ct,
            heading_error_rad: 0.0,
            progress_m: 0.0,
            done,
            solve_time_s: ms * 1e-3,
            iterations: 1,
            disturbance_mps: [0.0; 2],
        }
    }

    #[test]
    fn json_has_exactly_the_documented_fields() {
        let mut r = MetricsRecorder::new("mpc", "line", 20.0);
        r.record(
            0.0,
            &step(0.1, false, 1.0),
            Some([(100.0, 0.3), (-50.0, 0.2)]),
        );
        r.record(
            1.0,
            &step(-0.3, true, 3.0),
            Some([(100.0, 0.3), (-50.0, 0.2)]),
        );
        let m = r.finish();
        let v: serde_json::Value = serde_json::to_value(&m).expect("json");
        let mut keys: Vec<&str> = v
            .as_object()
            .expect("object")
            .keys()
            .map(String::as_str)
            .collect();
        keys.sort_unstable();
        let mut want = vec![
            "controller",
            "path",
            "completed",
            "duration_s",
            "path_length_m",
            "cross_track_rms_m",
            "cross_track_max_m",
            "heading_rms_deg",
            "solve_ms_median",
            "solve_ms_p99",
            "energy_j",
        ];
        want.sort_unstable();
        assert_eq!(keys, want);
        assert!(m.completed);
        assert!((m.cross_track_max_m - 0.3).abs() < 1e-12);
        assert!((m.cross_track_rms_m - (0.05f64).sqrt()).abs() < 1e-12);
        // 40 W for 1 s.
        assert!((m.energy_j - 40.0).abs() < 1e-9, "{}", m.energy_j);
        assert!((m.solve_ms_median - 2.0).abs() < 1e-12);
        assert!((m.solve_ms_p99 - 3.0).abs() < 1e-12);
        let back: TrackingMetrics = serde_json::from_value(v).expect("back");
        assert_eq!(back, m);
        assert!(m.to_string().contains("completed"));
    }
}
