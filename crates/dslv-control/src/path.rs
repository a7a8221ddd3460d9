//! The reference path: a densely sampled polyline with cumulative arc length and a speed
//! per point, its built-ins, its waypoint file, and the projection of a pose onto it.

use std::f64::consts::PI;
use std::path::Path as FsPath;

use dslv_types::VehicleState;

use crate::error::PathError;

/// Spacing of the dense samples of the built-ins' arcs and of long straight segments \[m\].
const SAMPLE_SPACING_M: f64 = 0.05;

/// Names of the built-in paths, in the order error messages list them.
pub const BUILTIN_PATHS: [&str; 4] = ["line", "square", "survey", "circle"];

/// How far behind the progress hint the projection searches \[m\].
const SEARCH_BACK_M: f64 = 1.0;

/// A point of the path at arc length `s`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PathPoint {
    /// Ground-frame X \[m\].
    pub x: f64,
    /// Ground-frame Y \[m\].
    pub y: f64,
    /// Path tangent direction \[rad\] from the X axis (the segment's at a vertex).
    pub heading: f64,
    /// Desired speed there \[m/s\].
    pub speed: f64,
    /// Arc length from the path's start \[m\].
    pub s: f64,
}

/// Where a pose lies relative to the path.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Projection {
    /// The closest point of the path (within the search window).
    pub point: PathPoint,
    /// Signed cross-track error \[m\]: the pose's distance from the path, positive to the
    /// left of the path's direction.
    pub cross_track: f64,
    /// Vehicle heading minus path heading, wrapped into (−π, π] \[rad\].
    pub heading_error: f64,
}

/// A reference path: a polyline in the ground frame with cumulative arc length and a
/// desired speed at every point.
///
/// Built-ins and waypoint files describe the path relative to the start pose (x forward,
/// y to the left of the vehicle at the start); [`Path::anchored`] places it in the ground
/// frame.
#[derive(Clone, Debug, PartialEq)]
pub struct Path {
    name: String,
    x: Vec<f64>,
    y: Vec<f64>,
    s: Vec<f64>,
    speed: Vec<f64>,
}

impl Path {
    /// A path through `points` (x, y) \[m\] with a desired speed per point \[m/s\]; `name`
    /// names it in errors and metrics. Consecutive points must differ.
    ///
    /// Errors: [`PathError::TooFewPoints`], [`PathError::InvalidValue`] for a non-finite
    /// coordinate or a speed that is not > 0, [`PathError::DuplicatePoint`] (line = index
    /// + 1).
    pub fn from_points(name: &str, points: &[[f64; 2]], speeds: &[f64]) -> Result<Self, PathError> {
        if points.len() < 2 {
            return Err(PathError::TooFewPoints {
                origin: name.to_string(),
                found: points.len(),
            });
        }
        if speeds.len() != points.len() {
            return Err(PathError::TooFewPoints {
                origin: format!("{name} (speeds)"),
                found: speeds.len(),
            });
        }
        let mut s = Vec::with_capacity(points.len());
        let mut acc = 0.0;
        for (i, p) in points.iter().enumerate() {
            if !(p[0].is_finite() && p[1].is_finite()) {
                return Err(PathError::InvalidValue {
                    what: "a waypoint coordinate",
                    value: if p[0].is_finite() { p[1] } else { p[0] },
                });
            }
            let v = speeds[i];
            if !(v.is_finite() && v > 0.0) {
                return Err(PathError::InvalidValue {
                    what: "a waypoint speed",
                    value: v,
                });
            }
            if i > 0 {
                let d = (p[0] - points[i - 1][0]).hypot(p[1] - points[i - 1][1]);
                if d == 0.0 {
                    return Err(PathError::DuplicatePoint {
                        path: name.into(),
                        line: i as u64 + 1,
                        x: p[0],
                        y: p[1],
                    });
                }
                acc += d;
            }
            s.push(acc);
        }
        Ok(Self {
            name: name.to_string(),
            x: points.iter().map(|p| p[0]).collect(),
            y: points.iter().map(|p| p[1]).collect(),
            s,
            speed: speeds.to_vec(),
        })
    }

    /// A built-in path by name, every point at `default_speed` \[m/s\], relative to the
    /// start pose:
    /// - `line`: 20 m straight ahead;
    /// - `square`: 10 m sides, turning left at each corner, back to the start (40 m);
    /// - `survey`: a lawnmower of four 20 m legs 3 m apart, the first straight ahead,
    ///   joined by half circles of 1.5 m radius (left, right, left), legs alternating
    ///   direction (80 m + 3·π·1.5 m);
    /// - `circle`: radius 5 m counter-clockwise, starting tangent to the heading (10π m).
    ///
    /// Errors: [`PathError::UnknownBuiltin`] listing the valid names,
    /// [`PathError::InvalidValue`] for a speed that is not finite and > 0.
    pub fn builtin(name: &str, default_speed: f64) -> Result<Self, PathError> {
        if !(default_speed.is_finite() && default_speed > 0.0) {
            return Err(PathError::InvalidValue {
                what: "the default speed",
                value: default_speed,
            });
        }
        let mut pts: Vec<[f64; 2]> = vec![[0.0, 0.0]];
        match name {
            "line" => straight(&mut pts, [20.0, 0.0]),
            "square" => {
                for c in [[10.0, 0.0], [10.0, 10.0], [0.0, 10.0], [0.0, 0.0]] {
                    straight(&mut pts, c);
                }
            }
            "survey" => {
                const LEG_M: f64 = 20.0;
                const SPACING_M: f64 = 3.0;
                let r = SPACING_M / 2.0;
                for leg in 0..4 {
                    let y = leg as f64 * SPACING_M;
                    let (x_end, dir) = if leg % 2 == 0 {
                        (LEG_M, 1.0)
                    } else {
                        (0.0, -1.0)
                    };
                    straight(&mut pts, [x_end, y]);
                    if leg < 3 {
                        // Half circle about (x_end, y + r): left turn after an eastward leg,
                        // right turn after a westward one.
                        arc(&mut pts, [x_end, y + r], r, -PI / 2.0, dir * PI);
                    }
                }
            }
            "circle" => {
                const R_M: f64 = 5.0;
                arc(&mut pts, [0.0, R_M], R_M, -PI / 2.0, 2.0 * PI);
                // The arc closes on the start point; keep it as the end, not a duplicate.
            }
            _ => {
                return Err(PathError::UnknownBuiltin {
                    name: name.to_string(),
                    valid: BUILTIN_PATHS.join(", "),
                });
            }
        }
        let speeds = vec![default_speed; pts.len()];
        Self::from_points(name, &pts, &speeds)
    }

    /// Reads waypoints from a CSV file with the header `x_m,y_m` and optionally
    /// `speed_mps` (any column order); rows without a speed take `default_speed`
    /// \[m/s\]. The path is named after the file's stem. Segments are kept as given (no
    /// resampling).
    ///
    /// Errors, each naming the file (and the line where there is one):
    /// [`PathError::Io`], [`PathError::Header`], [`PathError::BadRow`] (a cell that is
    /// not a number, a missing cell), [`PathError::NonFinite`], [`PathError::DuplicatePoint`],
    /// [`PathError::TooFewPoints`], [`PathError::InvalidValue`] for the default speed.
    pub fn from_csv(path: &FsPath, default_speed: f64) -> Result<Self, PathError> {
        if !(default_speed.is_finite() && default_speed > 0.0) {
            return Err(PathError::InvalidValue {
                what: "the default speed",
                value: default_speed,
            });
        }
        let file = std::fs::File::open(path).map_err(|source| PathError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        let mut reader = csv::ReaderBuilder::new()
            .trim(csv::Trim::All)
            .flexible(true)
            .from_reader(file);
        let header = reader
            .headers()
            .map_err(|e| PathError::Header {
                path: path.to_path_buf(),
                reason: e.to_string(),
            })?
            .clone();
        let mut cols: [Option<usize>; 3] = [None; 3];
        const NAMES: [&str; 3] = ["x_m", "y_m", "speed_mps"];
        for (i, h) in header.iter().enumerate() {
            match NAMES.iter().position(|n| *n == h) {
                Some(k) if cols[k].is_none() => cols[k] = Some(i),
                Some(_) => {
                    return Err(PathError::Header {
                        path: path.to_path_buf(),
                        reason: format!("column {h:?} appears twice"),
                    });
                }
                None => {
                    return Err(PathError::Header {
                        path: path.to_path_buf(),
                        reason: format!("unknown column {h:?}"),
                    });
                }
            }
        }
        let (Some(cx), Some(cy)) = (cols[0], cols[1]) else {
            return Err(PathError::Header {
                path: path.to_path_buf(),
                reason: format!(
                    "missing x_m or y_m in {:?}",
                    header.iter().collect::<Vec<_>>()
                ),
            });
        };
        let mut pts: Vec<[f64; 2]> = Vec::new();
        let mut speeds = Vec::new();
        for record in reader.records() {
            let record = record.map_err(|e| PathError::BadRow {
                path: path.to_path_buf(),
                line: e.position().map_or(0, |p| p.line()),
                reason: e.to_string(),
            })?;
            let line = record.position().map_or(0, |p| p.line());
            let cell = |c: usize, name: &'static str| -> Result<f64, PathError> {
                let text = record.get(c).ok_or_else(|| PathError::BadRow {
                    path: path.to_path_buf(),
                    line,
                    reason: format!("no {name} value"),
                })?;
                let v: f64 = text.parse().map_err(|_| PathError::BadRow {
                    path: path.to_path_buf(),
                    line,
                    reason: format!("{name} = {text:?} is not a number"),
                })?;
                if !v.is_finite() || (name == "speed_mps" && v <= 0.0) {
                    return Err(PathError::NonFinite {
                        path: path.to_path_buf(),
                        line,
                        column: name,
                        value: v,
                    });
                }
                Ok(v)
            };
            let p = [cell(cx, "x_m")?, cell(cy, "y_m")?];
            let v = match cols[2] {
                Some(c) if record.get(c).is_some_and(|t| !t.is_empty()) => cell(c, "speed_mps")?,
                _ => default_speed,
            };
            if pts.last() == Some(&p) {
                return Err(PathError::DuplicatePoint {
                    path: path.to_path_buf(),
                    line,
                    x: p[0],
                    y: p[1],
                });
            }
            pts.push(p);
            speeds.push(v);
        }
        if pts.len() < 2 {
            return Err(PathError::TooFewPoints {
                origin: path.display().to_string(),
                found: pts.len(),
            });
        }
        let name = path
            .file_stem()
            .map_or_else(|| "waypoints".into(), |s| s.to_string_lossy().into_owned());
        Self::from_points(&name, &pts, &speeds)
    }

    /// The path placed in the ground frame with its origin at `start`'s position and its
    /// x axis along `start`'s heading (a start-relative path made absolute).
    pub fn anchored(&self, start: &VehicleState) -> Self {
        let (sin, cos) = start.theta.0.sin_cos();
        let (x0, y0) = (start.x.0, start.y.0);
        Self {
            name: self.name.clone(),
            x: self
                .x
                .iter()
                .zip(&self.y)
                .map(|(x, y)| x0 + cos * x - sin * y)
                .collect(),
            y: self
                .x
                .iter()
                .zip(&self.y)
                .map(|(x, y)| y0 + sin * x + cos * y)
                .collect(),
            s: self.s.clone(),
            speed: self.speed.clone(),
        }
    }

    /// The path's name (the built-in's, or the waypoint file's stem).
    pub fn name(&self) -> &str {
        &self.name
    }

    /// Total arc length \[m\].
    pub fn length(&self) -> f64 {
        self.s.last().copied().unwrap_or(0.0)
    }

    /// Number of polyline points.
    pub fn len(&self) -> usize {
        self.x.len()
    }

    /// Never true: a path has at least two points.
    pub fn is_empty(&self) -> bool {
        self.x.is_empty()
    }

    /// The first point.
    pub fn start(&self) -> PathPoint {
        self.at(0.0)
    }

    /// The last point.
    pub fn end(&self) -> PathPoint {
        self.at(self.length())
    }

    /// The point at arc length `s` \[m\], clamped to \[0, length\]; speed interpolated.
    pub fn at(&self, s: f64) -> PathPoint {
        let s = if s.is_nan() {
            0.0
        } else {
            s.clamp(0.0, self.length())
        };
        let i = self.segment_at(s);
        self.on_segment(i, s)
    }

    /// The point `distance` \[m\] ahead of arc length `s` (clamped to the end).
    pub fn lookahead(&self, s: f64, distance: f64) -> PathPoint {
        self.at(s + distance)
    }

    /// The closest point of the path to `pose`, searched from 1 m behind `hint` (the
    /// previous progress, \[m\]) to `window` \[m\] ahead of it, so a closed path or the
    /// survey's parallel legs do not pull the projection onto another part of the path.
    pub fn project(&self, pose: &VehicleState, hint: f64, window: f64) -> Projection {
        let (px, py) = (pose.x.0, pose.y.0);
        let lo = self.segment_at((hint - SEARCH_BACK_M).max(0.0));
        let hi = self.segment_at((hint + window.max(0.0)).min(self.length()));
        let mut best = (f64::INFINITY, 0.0);
        for i in lo..=hi {
            let (ax, ay) = (self.x[i], self.y[i]);
            let (bx, by) = (self.x[i + 1], self.y[i + 1]);
            let (dx, dy) = (bx - ax, by - ay);
            let len2 = dx * dx + dy * dy;
            let u = (((px - ax) * dx + (py - ay) * dy) / len2).clamp(0.0, 1.0);
            let (cx, cy) = (ax + u * dx, ay + u * dy);
            let d2 = (px - cx).powi(2) + (py - cy).powi(2);
            if d2 < best.0 {
                best = (d2, self.s[i] + u * (self.s[i + 1] - self.s[i]));
            }
        }
        let point = self.at(best.1);
        let (sin, cos) = point.heading.sin_cos();
        let cross_track = -sin * (px - point.x) + cos * (py - point.y);
        Projection {
            point,
            cross_track,
            heading_error: wrap_angle(pose.theta.0 - point.heading),
        }
    }

    /// Index i of the segment \[i, i + 1\] holding arc length `s` (in range).
    fn segment_at(&self, s: f64) -> usize {
        let n = self.s.len();
        let i = self.s.partition_point(|v| *v <= s);
        i.saturating_sub(1).min(n - 2)
    }

    fn on_segment(&self, i: usize, s: f64) -> PathPoint {
        let l = self.s[i + 1] - self.s[i];
        let u = ((s - self.s[i]) / l).clamp(0.0, 1.0);
        let (dx, dy) = (self.x[i + 1] - self.x[i], self.y[i + 1] - self.y[i]);
        PathPoint {
            x: self.x[i] + u * dx,
            y: self.y[i] + u * dy,
            heading: dy.atan2(dx),
            speed: self.speed[i] + u * (self.speed[i + 1] - self.speed[i]),
            s,
        }
    }
}

/// Appends a straight run to `to`, sampled every [`SAMPLE_SPACING_M`].
fn straight(pts: &mut Vec<[f64; 2]>, to: [f64; 2]) {
    let from = pts.last().copied().unwrap_or([0.0, 0.0]);
    let len = (to[0] - from[0]).hypot(to[1] - from[1]);
    let n = ((len / SAMPLE_SPACING_M).ceil() as usize).max(1);
    for k in 1..=n {
        let u = k as f64 / n as f64;
        pts.push([
            from[0] + u * (to[0] - from[0]),
            from[1] + u * (to[1] - from[1]),
        ]);
    }
}

/// Appends an arc about `centre` of radius `r` from polar angle `start` through `sweep`
/// \[rad\] (positive counter-clockwise), without its first point.
fn arc(pts: &mut Vec<[f64; 2]>, centre: [f64; 2], r: f64, start: f64, sweep: f64) {
    let n = ((r * sweep.abs() / SAMPLE_SPACING_M).ceil() as usize).max(1);
    for k in 1..=n {
        let a = start + sweep * k as f64 / n as f64;
        pts.push([centre[0] + r * a.cos(), centre[1] + r * a.sin()]);
    }
}

/// An angle wrapped into (−π, π] \[rad\].
pub(crate) fn wrap_angle(a: f64) -> f64 {
    let r = a.rem_euclid(2.0 * PI);
    if r > PI { r - 2.0 * PI } else { r }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Polyline length of a sampled arc vs the true arc: chord error of 5 cm samples.
    const ARC_LENGTH_TOL_M: f64 = 1e-3;
    const GEOMETRY_TOL_M: f64 = 1e-9;

    fn pose(x: f64, y: f64, theta: f64) -> VehicleState {
        VehicleState::from_array([x, y, theta, 0.0, 0.0, 0.0])
    }

    #[test]
    fn builtin_lengths_match_their_geometry() {
        for (name, want) in [
            ("line", 20.0),
            ("square", 40.0),
            ("survey", 80.0 + 3.0 * PI * 1.5),
            ("circle", 10.0 * PI),
        ] {
            let p = Path::builtin(name, 0.3).expect(name);
            assert!(
                (p.length() - want).abs() < ARC_LENGTH_TOL_M,
                "{name}: {} vs {want}",
                p.length()
            );
            assert_eq!(p.name(), name);
        }
    }

    #[test]
    fn builtin_end_points_are_where_the_geometry_says() {
        let e = Path::builtin("survey", 0.3).expect("survey").end();
        assert!(
            e.x.abs() < GEOMETRY_TOL_M && (e.y - 9.0).abs() < GEOMETRY_TOL_M,
            "{e:?}"
        );
        let c = Path::builtin("circle", 0.3).expect("circle");
        let top = c.at(5.0 * PI);
        assert!(top.x.abs() < 1e-2 && (top.y - 10.0).abs() < 1e-3, "{top:?}");
        let l = Path::builtin("line", 0.3).expect("line").end();
        assert!((l.x - 20.0).abs() < GEOMETRY_TOL_M && l.y == 0.0);
    }

    #[test]
    fn unknown_builtin_lists_the_valid_names() {
        let e = Path::builtin("spiral", 0.3).expect_err("unknown");
        let text = e.to_string();
        for n in BUILTIN_PATHS {
            assert!(text.contains(n), "{text}");
        }
    }

    #[test]
    fn cross_track_is_positive_to_the_left() {
        let p = Path::builtin("line", 0.3).expect("line");
        let left = p.project(&pose(5.0, 0.4, 0.0), 0.0, 20.0);
        assert!((left.cross_track - 0.4).abs() < GEOMETRY_TOL_M);
        assert!((left.point.s - 5.0).abs() < GEOMETRY_TOL_M);
        let right = p.project(&pose(5.0, -0.3, 0.2), 0.0, 20.0);
        assert!((right.cross_track + 0.3).abs() < GEOMETRY_TOL_M);
        assert!((right.heading_error - 0.2).abs() < GEOMETRY_TOL_M);
        // Inside the counter-clockwise circle is its left.
        let c = Path::builtin("circle", 0.3).expect("circle");
        let inside = c.project(&pose(0.0, 0.5, 0.0), 0.0, 5.0);
        assert!(inside.cross_track > 0.49, "{inside:?}");
    }

    #[test]
    fn projection_follows_the_hint_across_parallel_legs() {
        let p = Path::builtin("survey", 0.3).expect("survey");
        // Halfway between legs 1 and 2 at x = 10: with a hint on leg 2 (s ≈ 34.7) it stays
        // on leg 2, not the first leg's s = 10.
        let leg2 = 20.0 + PI * 1.5 + 10.0;
        let q = p.project(&pose(10.0, 1.6, PI), leg2 - 0.5, 5.0);
        assert!((q.point.s - leg2).abs() < ARC_LENGTH_TOL_M, "{q:?}");
        // Heading west, south of the leg is its left.
        assert!((q.cross_track - 1.4).abs() < 1e-6, "{q:?}");
        // The circle's end does not capture a pose at its start.
        let c = Path::builtin("circle", 0.3).expect("circle");
        assert!(c.project(&pose(0.0, 0.0, 0.0), 0.0, 5.0).point.s < 0.1);
    }

    proptest::proptest! {
        #![proptest_config(proptest::prelude::ProptestConfig::with_cases(64))]

        /// A pose offset by e perpendicular to the survey at arc length s (on a leg or in
        /// a turn, |e| ≤ 1 m, two thirds of the turns' radius) projects back onto s with
        /// cross-track e, given a progress hint within a metre behind it.
        #[test]
        fn an_offset_pose_projects_back_to_its_point(
            s in 0.5f64..93.0, e in -1.0f64..1.0, lag in 0.0f64..1.0,
        ) {
            let p = Path::builtin("survey", 0.3).expect("survey");
            let q = p.at(s);
            let (sin, cos) = q.heading.sin_cos();
            let pose = pose(q.x - sin * e, q.y + cos * e, q.heading);
            let proj = p.project(&pose, (s - lag).max(0.0), 3.0);
            // Inside a turn the foot on the chords moves by up to a sample spacing times
            // r/(r − e) = 3 at e = 1 m, r = 1.5 m.
            proptest::prop_assert!((proj.point.s - s).abs() < 3.0 * SAMPLE_SPACING_M, "{proj:?}");
            proptest::prop_assert!((proj.cross_track - e).abs() < 0.01, "{proj:?}");
        }
    }

    #[test]
    fn anchoring_rotates_and_translates() {
        let p = Path::builtin("line", 0.3)
            .expect("line")
            .anchored(&pose(1.0, 2.0, PI / 2.0));
        let e = p.end();
        assert!((e.x - 1.0).abs() < GEOMETRY_TOL_M && (e.y - 22.0).abs() < GEOMETRY_TOL_M);
        assert!((e.heading - PI / 2.0).abs() < GEOMETRY_TOL_M);
    }

    #[test]
    fn lookahead_clamps_at_the_end() {
        let p = Path::builtin("line", 0.3).expect("line");
        assert!((p.lookahead(19.5, 2.0).x - 20.0).abs() < GEOMETRY_TOL_M);
        assert!((p.lookahead(3.0, 1.5).x - 4.5).abs() < GEOMETRY_TOL_M);
    }
}
