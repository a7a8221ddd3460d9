//! Generated excitation programs for system identification: seeded random-level steps
//! and multisines over the vehicle's range in both directions (Ljung's persistently
//! exciting inputs), written out as ordinary RecurDyn drive expressions (sums of `STEP`
//! and `SIN` terms), so that a generated scenario runs, records and drives like any other.

use std::f64::consts::TAU;
use std::fmt::Write as _;

use rand::rngs::Xoshiro256PlusPlus;
use rand::{RngExt, SeedableRng};
use serde::{Deserialize, Serialize};

use dslv_types::{DriveExpr, Seconds};

use crate::error::SimError;

/// How a scenario's drive program is generated (the `[generator]` table of a scenario
/// file, `kind = "random-steps"` or `kind = "multisine"`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "kebab-case")]
pub enum Generator {
    /// Seeded random manoeuvres held for random times, joined by STEP ramps.
    RandomSteps(RandomSteps),
    /// A sum of sines with random phases in the mean speed and in the track difference.
    Multisine(Multisine),
}

/// The random-steps generator. Levels are in the drive reading's unit (deg/s of sprocket
/// speed by default); the faster track's magnitude is drawn from `level_range`, the
/// slower track follows from the manoeuvre's ratio.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RandomSteps {
    /// Seed of the draws (xoshiro256++). Default 1.
    pub seed: u64,
    /// Magnitude of the faster track's level, [min, max] in the drive unit. Default
    /// [20, 150] deg/s: the seed paper's programs reach 50–130 deg/s; 150 deg/s is a
    /// 0.39 m/s belt at the 0.15 m sprocket, inside the gateway's 0.45 m/s limit.
    pub level_range: [f64; 2],
    /// Time a level is held after its ramp \[s\], [min, max], drawn uniformly. Default [3, 20].
    pub hold_s: [f64; 2],
    /// Ramp time of a transition \[s\], [min, max], drawn log-uniformly (fast ramps are as
    /// common as slow ones). Default [0.01, 2]: from the paper's STEP(Time,0,0,0.01,50) start
    /// to a two-second ramp.
    pub ramp_s: [f64; 2],
    /// Ramp time of a slow transition \[s\], [min, max], drawn uniformly. Default [5, 20], like
    /// the paper's variable program (30 deg/s over 20 s).
    pub slow_ramp_s: [f64; 2],
    /// Fraction of the transitions that ramp slowly (0..=1). Default 0.2.
    pub slow_ramp_fraction: f64,
    /// Fraction of the straight runs and turns driven backwards (0..=1). Default 0.3.
    pub reverse_fraction: f64,
    /// Slower-to-faster track ratio of a gentle turn, [min, max] in 0..=1. Default
    /// [0.5, 0.9] (the paper's 50/80 deg/s is 0.625).
    pub gentle_ratio: [f64; 2],
    /// Slower-to-faster track ratio of a tight turn, [min, max] in 0..=1. Default [0, 0.5]
    /// (0: one track stands still).
    pub tight_ratio: [f64; 2],
    /// How often each manoeuvre is drawn.
    pub weights: ManoeuvreWeights,
}

/// Relative frequencies of the random-steps manoeuvres (non-negative, not all zero).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ManoeuvreWeights {
    /// Both tracks at one level, forward or backward. Default 3.
    pub straight: f64,
    /// A turn at a `gentle_ratio`, either way. Default 3.
    pub gentle_turn: f64,
    /// A turn at a `tight_ratio`, either way. Default 2.
    pub tight_turn: f64,
    /// The tracks at opposite levels of one magnitude: a turn on the spot. Default 1.
    pub pivot: f64,
    /// Both tracks at zero. Default 1.
    pub stop: f64,
}

/// The multisine generator: the mean of the two tracks is `mean_level` plus a sum of
/// sines of peak `mean_amplitude`, the difference right − left a sum of sines of peak
/// `differential_amplitude`, every component with its own seeded random phase, all
/// faded in over `fade_in_s` (so the run starts from rest). Values in the drive unit.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Multisine {
    /// Seed of the phases (xoshiro256++). Default 1.
    pub seed: u64,
    /// Offset of the mean track level. Default 20 deg/s.
    pub mean_level: f64,
    /// Bound of the mean level's swing about `mean_level` (the components share it
    /// equally). Default 80 deg/s, so the mean runs from −60 to 100 deg/s.
    pub mean_amplitude: f64,
    /// Bound of the difference right − left. Default 60 deg/s: |track| ≤ 130 deg/s.
    pub differential_amplitude: f64,
    /// Lowest and highest component frequency \[Hz\], log-spaced. Default [0.005, 0.1].
    pub frequency_range_hz: [f64; 2],
    /// Sines in the mean and in the difference each (1..=64). Default 6.
    pub components: usize,
    /// Time of the STEP that fades the program in from zero \[s\]. Default 2.
    pub fade_in_s: f64,
}

impl Default for RandomSteps {
    fn default() -> Self {
        Self {
            seed: 1,
            level_range: [20.0, 150.0],
            hold_s: [3.0, 20.0],
            ramp_s: [0.01, 2.0],
            slow_ramp_s: [5.0, 20.0],
            slow_ramp_fraction: 0.2,
            reverse_fraction: 0.3,
            gentle_ratio: [0.5, 0.9],
            tight_ratio: [0.0, 0.5],
            weights: ManoeuvreWeights::default(),
        }
    }
}

impl Default for ManoeuvreWeights {
    fn default() -> Self {
        Self {
            straight: 3.0,
            gentle_turn: 3.0,
            tight_turn: 2.0,
            pivot: 1.0,
            stop: 1.0,
        }
    }
}

impl Default for Multisine {
    fn default() -> Self {
        Self {
            seed: 1,
            mean_level: 20.0,
            mean_amplitude: 80.0,
            differential_amplitude: 60.0,
            frequency_range_hz: [0.005, 0.1],
            components: 6,
            fade_in_s: 2.0,
        }
    }
}

/// Most segments a random-steps program may have (its expressions stay below a few MB).
const MAX_SEGMENTS: f64 = 100_000.0;

/// Terms per parenthesised group of a generated sum: the sum becomes a tree of groups, so
/// that evaluating (and dropping) a long program does not recurse once per term.
const GROUP: usize = 32;

fn invalid(field: &'static str, value: String, expected: &'static str) -> SimError {
    SimError::InvalidConfig {
        field,
        value,
        expected,
        location: None,
    }
}

fn show_range(r: [f64; 2]) -> String {
    format!("[{}, {}]", r[0], r[1])
}

/// `r` is finite, ordered and within `lo..=hi` (`positive`: its minimum above 0).
fn check_range(
    field: &'static str,
    r: [f64; 2],
    (lo, hi): (f64, f64),
    positive: bool,
    expected: &'static str,
) -> Result<(), SimError> {
    let ok = r.iter().all(|v| v.is_finite() && *v >= lo && *v <= hi)
        && r[0] <= r[1]
        && (!positive || r[0] > 0.0);
    if ok {
        Ok(())
    } else {
        Err(invalid(field, show_range(r), expected))
    }
}

fn check_fraction(field: &'static str, v: f64) -> Result<(), SimError> {
    if (0.0..=1.0).contains(&v) {
        Ok(())
    } else {
        Err(invalid(field, v.to_string(), "a fraction in 0..=1"))
    }
}

impl Generator {
    /// The kind as in scenario files: `random-steps` or `multisine`.
    pub fn kind(&self) -> &'static str {
        match self {
            Self::RandomSteps(_) => "random-steps",
            Self::Multisine(_) => "multisine",
        }
    }

    /// The generator's seed.
    pub fn seed(&self) -> u64 {
        match self {
            Self::RandomSteps(g) => g.seed,
            Self::Multisine(g) => g.seed,
        }
    }

    /// The same generator with another seed.
    pub fn with_seed(&self, seed: u64) -> Self {
        let mut g = self.clone();
        match &mut g {
            Self::RandomSteps(r) => r.seed = seed,
            Self::Multisine(m) => m.seed = seed,
        }
        g
    }

    /// Rejects parameters no program can be drawn from: unordered or negative ranges,
    /// non-positive hold or ramp times, fractions outside 0..=1, weights that are
    /// negative or all zero. Errors name the field (`generator.hold_s`) and the value.
    pub fn validate(&self) -> Result<(), SimError> {
        match self {
            Self::RandomSteps(g) => {
                let any = (0.0, f64::INFINITY);
                check_range(
                    "generator.level_range",
                    g.level_range,
                    any,
                    false,
                    "[min, max] with 0 <= min <= max, max > 0",
                )?;
                if g.level_range[1] <= 0.0 {
                    return Err(invalid(
                        "generator.level_range",
                        show_range(g.level_range),
                        "[min, max] with 0 <= min <= max, max > 0",
                    ));
                }
                check_range(
                    "generator.hold_s",
                    g.hold_s,
                    any,
                    true,
                    "[min, max] seconds with 0 < min <= max",
                )?;
                check_range(
                    "generator.ramp_s",
                    g.ramp_s,
                    any,
                    true,
                    "[min, max] seconds with 0 < min <= max",
                )?;
                check_range(
                    "generator.slow_ramp_s",
                    g.slow_ramp_s,
                    any,
                    true,
                    "[min, max] seconds with 0 < min <= max",
                )?;
                check_fraction("generator.slow_ramp_fraction", g.slow_ramp_fraction)?;
                check_fraction("generator.reverse_fraction", g.reverse_fraction)?;
                check_range(
                    "generator.gentle_ratio",
                    g.gentle_ratio,
                    (0.0, 1.0),
                    false,
                    "[min, max] with 0 <= min <= max <= 1",
                )?;
                check_range(
                    "generator.tight_ratio",
                    g.tight_ratio,
                    (0.0, 1.0),
                    false,
                    "[min, max] with 0 <= min <= max <= 1",
                )?;
                let w = &g.weights;
                for (field, v) in [
                    ("generator.weights.straight", w.straight),
                    ("generator.weights.gentle_turn", w.gentle_turn),
                    ("generator.weights.tight_turn", w.tight_turn),
                    ("generator.weights.pivot", w.pivot),
                    ("generator.weights.stop", w.stop),
                ] {
                    if !(v.is_finite() && v >= 0.0) {
                        return Err(invalid(field, v.to_string(), "a finite weight >= 0"));
                    }
                }
                if w.all().iter().sum::<f64>() <= 0.0 {
                    return Err(invalid(
                        "generator.weights",
                        "all 0".into(),
                        "at least one weight > 0",
                    ));
                }
            }
            Self::Multisine(g) => {
                if !g.mean_level.is_finite() {
                    return Err(invalid(
                        "generator.mean_level",
                        g.mean_level.to_string(),
                        "a finite number",
                    ));
                }
                for (field, v) in [
                    ("generator.mean_amplitude", g.mean_amplitude),
                    ("generator.differential_amplitude", g.differential_amplitude),
                    ("generator.fade_in_s", g.fade_in_s),
                ] {
                    if !(v.is_finite() && v >= 0.0) {
                        return Err(invalid(field, v.to_string(), "a finite number >= 0"));
                    }
                }
                check_range(
                    "generator.frequency_range_hz",
                    g.frequency_range_hz,
                    (0.0, f64::INFINITY),
                    true,
                    "[min, max] Hz with 0 < min <= max",
                )?;
                if !(1..=64).contains(&g.components) {
                    return Err(invalid(
                        "generator.components",
                        g.components.to_string(),
                        "an integer in 1..=64",
                    ));
                }
            }
        }
        Ok(())
    }

    /// The left and right drive expressions of a program `duration` long (validated
    /// first; the same generator and duration always give the same text).
    ///
    /// Errors: [`SimError::InvalidConfig`] for bad parameters, [`SimError::InvalidDuration`].
    pub fn generate(&self, duration: Seconds) -> Result<(DriveExpr, DriveExpr), SimError> {
        self.validate()?;
        if !(duration.0.is_finite() && duration.0 >= 0.0) {
            return Err(SimError::InvalidDuration(duration.0));
        }
        let (left, right) = match self {
            Self::RandomSteps(g) => g.program(duration.0)?,
            Self::Multisine(g) => g.program(),
        };
        let parse = |text: String| {
            DriveExpr::parse(&text).map_err(|e| SimError::Toml {
                what: "a generated drive program".into(),
                message: e.to_string(),
            })
        };
        Ok((parse(left)?, parse(right)?))
    }
}

impl ManoeuvreWeights {
    fn all(&self) -> [f64; 5] {
        [
            self.straight,
            self.gentle_turn,
            self.tight_turn,
            self.pivot,
            self.stop,
        ]
    }
}

/// A track level or a time, rounded so that the expression's text is short and its value
/// is what the text says.
fn round_to(v: f64, digits: i32) -> f64 {
    let f = 10f64.powi(digits);
    let r = (v * f).round() / f;
    if r == 0.0 { 0.0 } else { r }
}

/// `terms` joined by `+` in parenthesised groups of [`GROUP`]; `0` when there are none.
fn sum(terms: &[String]) -> String {
    match terms.len() {
        0 => "0".into(),
        n if n <= GROUP => terms.join(" + "),
        n => {
            let size = n.div_ceil(GROUP).max(GROUP);
            let groups: Vec<String> = terms
                .chunks(size)
                .map(|c| format!("({})", sum(c)))
                .collect();
            sum(&groups)
        }
    }
}

impl RandomSteps {
    fn program(&self, duration: f64) -> Result<(String, String), SimError> {
        if duration / self.hold_s[0] > MAX_SEGMENTS {
            return Err(invalid(
                "generator.hold_s",
                show_range(self.hold_s),
                "a minimum hold long enough for at most 100000 segments in the run",
            ));
        }
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(self.seed);
        let mut uniform = move || rng.random::<f64>();
        let within = |u: f64, r: [f64; 2]| r[0] + (r[1] - r[0]) * u;
        let weights = self.weights.all();
        let total: f64 = weights.iter().sum();
        let (mut left, mut right) = (Vec::new(), Vec::new());
        let mut level = [0.0f64; 2];
        let mut t = 0.0f64;
        while t < duration || t == 0.0 {
            let mut pick = uniform() * total;
            let mut manoeuvre = weights.len() - 1;
            for (i, w) in weights.iter().enumerate() {
                if pick < *w {
                    manoeuvre = i;
                    break;
                }
                pick -= w;
            }
            let faster = within(uniform(), self.level_range);
            let ratio = match manoeuvre {
                0 => 1.0,
                1 => within(uniform(), self.gentle_ratio),
                2 => within(uniform(), self.tight_ratio),
                3 => -1.0,
                _ => 0.0,
            };
            let sign = if manoeuvre < 3 && uniform() < self.reverse_fraction {
                -1.0
            } else {
                1.0
            };
            let (fast, slow) = if manoeuvre == 4 {
                (0.0, 0.0)
            } else {
                (
                    round_to(sign * faster, 2),
                    round_to(sign * faster * ratio, 2),
                )
            };
            let next = if uniform() < 0.5 {
                [slow, fast]
            } else {
                [fast, slow]
            };
            let ramp = if uniform() < self.slow_ramp_fraction {
                within(uniform(), self.slow_ramp_s)
            } else {
                let [lo, hi] = self.ramp_s;
                (lo.ln() + (hi.ln() - lo.ln()) * uniform()).exp()
            };
            let ramp = round_to(ramp, 3).max(0.001);
            let hold = round_to(within(uniform(), self.hold_s), 3);
            for (terms, (now, to)) in [&mut left, &mut right]
                .into_iter()
                .zip(level.iter().zip(next))
            {
                let delta = round_to(to - now, 2);
                if delta != 0.0 {
                    let mut term = String::new();
                    let _ = write!(
                        term,
                        "STEP(TIME,{},0,{},{delta})",
                        round_to(t, 3),
                        round_to(t + ramp, 3)
                    );
                    terms.push(term);
                }
            }
            level = next;
            t = round_to(t + ramp + hold, 3);
        }
        Ok((sum(&left), sum(&right)))
    }
}

impl Multisine {
    fn program(&self) -> (String, String) {
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(self.seed);
        let n = self.components;
        // 2n log-spaced frequencies, alternating between the mean and the difference so
        // that the two never share a frequency.
        let [f0, f1] = self.frequency_range_hz;
        let freq = |k: usize| {
            if n == 1 && k == 0 {
                f0
            } else {
                f0 * (f1 / f0).powf(k as f64 / (2 * n - 1) as f64)
            }
        };
        let mut mean = Vec::new();
        let mut diff = Vec::new();
        for k in 0..2 * n {
            let phase = round_to(TAU * rng.random::<f64>(), 4);
            let omega = round_to(TAU * freq(k), 6);
            let sine = format!("SIN({omega}*TIME+{phase})");
            if k % 2 == 0 {
                mean.push(sine);
            } else {
                diff.push(sine);
            }
        }
        let a = round_to(self.mean_amplitude / n as f64, 4);
        let b = round_to(self.differential_amplitude / (2 * n) as f64, 4);
        let track = |sign: &str| {
            let mut terms = vec![format!("{}", self.mean_level)];
            terms.extend(mean.iter().map(|s| format!("{a}*{s}")));
            terms.extend(diff.iter().map(|s| format!("{sign}{b}*{s}")));
            format!(
                "STEP(TIME,0,0,{},1)*({})",
                self.fade_in_s,
                sum(&terms).replace("+ -", "- ")
            )
        };
        (track("-"), track(""))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const LEVEL_TOL: f64 = 1e-9;

    fn random_steps() -> Generator {
        Generator::RandomSteps(RandomSteps::default())
    }

    /// Both tracks' values every `dt` over `duration`.
    fn values(g: &Generator, duration: f64, dt: f64) -> Vec<(f64, f64, f64)> {
        let (l, r) = g.generate(Seconds(duration)).expect("generate");
        (0..=(duration / dt) as usize)
            .map(|k| {
                let t = k as f64 * dt;
                (t, l.eval(t), r.eval(t))
            })
            .collect()
    }

    #[test]
    fn the_same_seed_gives_the_same_program_and_another_seed_another() {
        let g = random_steps();
        let (a, b) = g.generate(Seconds(600.0)).expect("generate");
        let (c, d) = g.generate(Seconds(600.0)).expect("generate");
        assert_eq!((a.source(), b.source()), (c.source(), d.source()));
        let (e, _) = g.with_seed(2).generate(Seconds(600.0)).expect("generate");
        assert_ne!(a.source(), e.source());
        let m = Generator::Multisine(Multisine::default());
        let (x, _) = m.generate(Seconds(60.0)).expect("multisine");
        let (y, _) = m.with_seed(2).generate(Seconds(60.0)).expect("multisine");
        assert_ne!(x.source(), y.source());
        assert_eq!(m.with_seed(2).seed(), 2);
    }

    #[test]
    fn random_steps_cover_every_manoeuvre_within_the_level_range() {
        let pts = values(&random_steps(), 600.0, 0.05);
        let max = RandomSteps::default().level_range[1];
        let (mut fwd, mut rev, mut pivot, mut stop, mut turn_l, mut turn_r) =
            (false, false, false, false, false, false);
        for &(t, l, r) in &pts {
            assert!(
                l.abs() <= max + LEVEL_TOL && r.abs() <= max + LEVEL_TOL,
                "t {t}: {l} {r}"
            );
            fwd |= l > 20.0 && (l - r).abs() < LEVEL_TOL;
            rev |= l < -20.0 && (l - r).abs() < LEVEL_TOL;
            pivot |= l.abs() > 10.0 && (l + r).abs() < LEVEL_TOL;
            stop |= t > 1.0 && l == 0.0 && r == 0.0;
            turn_l |= r > l + 10.0 && l > 0.0;
            turn_r |= l > r + 10.0 && r > 0.0;
        }
        assert!(
            fwd && rev && pivot && stop && turn_l && turn_r,
            "{fwd} {rev} {pivot} {stop} {turn_l} {turn_r}"
        );
        assert_eq!(pts[0].1, 0.0, "starts from rest");
    }

    #[test]
    fn random_steps_hold_their_levels_and_ramp_fast_and_slow() {
        let g = RandomSteps::default();
        let (l, _) = Generator::RandomSteps(g.clone())
            .generate(Seconds(600.0))
            .expect("generate");
        // Each term is STEP(TIME,t0,0,t1,delta): its ramp is t1 - t0.
        let ramps: Vec<f64> = l
            .source()
            .split("STEP(TIME,")
            .skip(1)
            .map(|s| {
                let v: Vec<f64> = s
                    .split(',')
                    .take(3)
                    .map(|x| x.parse().expect("number"))
                    .collect();
                v[2] - v[0]
            })
            .collect();
        assert!(ramps.len() > 20, "{}", ramps.len());
        assert!(ramps.iter().any(|&r| r < 0.05), "a fast ramp");
        assert!(ramps.iter().any(|&r| r > 5.0), "a slow ramp");
        assert!(
            ramps
                .iter()
                .all(|&r| r > 0.0 && r <= g.slow_ramp_s[1] + 1e-9)
        );
    }

    #[test]
    fn a_long_program_is_grouped_so_it_evaluates_without_deep_recursion() {
        let g = Generator::RandomSteps(RandomSteps {
            hold_s: [0.5, 1.0],
            ramp_s: [0.01, 0.1],
            slow_ramp_fraction: 0.0,
            ..RandomSteps::default()
        });
        let (l, _) = g.generate(Seconds(12_000.0)).expect("generate");
        let terms = l.source().matches("STEP").count();
        assert!(terms > 10_000, "{terms}");
        assert!(l.eval(11_999.0).is_finite());
    }

    #[test]
    fn multisine_stays_within_its_bounds_and_starts_from_rest() {
        let m = Multisine::default();
        let pts = values(&Generator::Multisine(m.clone()), 600.0, 0.1);
        let bound = m.mean_level.abs() + m.mean_amplitude + m.differential_amplitude / 2.0;
        let mut reverse = false;
        for &(t, l, r) in &pts {
            assert!(
                l.abs() <= bound + 1e-6 && r.abs() <= bound + 1e-6,
                "t {t}: {l} {r}"
            );
            assert!((r - l).abs() <= m.differential_amplitude + 1e-6);
            reverse |= l < -10.0 && r < -10.0;
        }
        assert!(reverse, "the mean swings backwards too");
        assert_eq!((pts[0].1, pts[0].2), (0.0, 0.0));
        let (l, _) = Generator::Multisine(m)
            .generate(Seconds(1.0))
            .expect("generate");
        assert_eq!(l.source().matches("SIN(").count(), 12);
    }

    #[test]
    fn bad_parameters_are_named_with_their_value() {
        let steps = |f: fn(&mut RandomSteps)| {
            let mut g = RandomSteps::default();
            f(&mut g);
            Generator::RandomSteps(g).validate().expect_err("invalid")
        };
        /// A change to the defaults, the field it makes invalid and its value as shown.
        type Case = (fn(&mut RandomSteps), &'static str, &'static str);
        let cases: [Case; 7] = [
            (|g| g.hold_s = [5.0, 2.0], "generator.hold_s", "[5, 2]"),
            (|g| g.hold_s = [0.0, 2.0], "generator.hold_s", "[0, 2]"),
            (
                |g| g.ramp_s = [f64::NAN, 2.0],
                "generator.ramp_s",
                "[NaN, 2]",
            ),
            (
                |g| g.level_range = [-10.0, 100.0],
                "generator.level_range",
                "[-10, 100]",
            ),
            (
                |g| g.gentle_ratio = [0.5, 1.5],
                "generator.gentle_ratio",
                "[0.5, 1.5]",
            ),
            (|g| g.weights.pivot = -1.0, "generator.weights.pivot", "-1"),
            (
                |g| {
                    g.weights = ManoeuvreWeights {
                        straight: 0.0,
                        gentle_turn: 0.0,
                        tight_turn: 0.0,
                        pivot: 0.0,
                        stop: 0.0,
                    }
                },
                "generator.weights",
                "all 0",
            ),
        ];
        for (set, want_field, want_value) in cases {
            match steps(set) {
                SimError::InvalidConfig { field, value, .. } => {
                    assert_eq!((field, value.as_str()), (want_field, want_value));
                }
                other => panic!("{other}"),
            }
        }
        assert!(
            steps(|g| g.reverse_fraction = 2.0)
                .to_string()
                .contains("reverse_fraction")
        );
        let m = Generator::Multisine(Multisine {
            components: 0,
            ..Multisine::default()
        });
        assert!(
            m.validate()
                .expect_err("0")
                .to_string()
                .contains("generator.components = 0")
        );
        let zero_low = RandomSteps {
            level_range: [0.0, 100.0],
            ..RandomSteps::default()
        };
        Generator::RandomSteps(zero_low)
            .validate()
            .expect("0 is a valid lowest level");
        let e = random_steps()
            .generate(Seconds(-1.0))
            .expect_err("negative");
        assert!(matches!(e, SimError::InvalidDuration(_)), "{e}");
    }
}
