//! Validation of the virtual prototype against closed-form terramechanics (J. Y. Wong,
//! Theory of Ground Vehicles, ch. 2 and 7) and numerical contracts. The check numbers are
//! for the default vehicle: l = 2.0 m, b = 0.3 m, B = 1.3 m, A = 1.2 m², W = 490.5 N.

use dslv_types::{
    BeltSpeeds, DriveExpr, DriveForces, DriveReading, MetresPerSecond, Newtons, Seconds,
    TrackCommand, Trajectory,
};

use crate::simulator::BeltMode;
use crate::*;

/// Tolerance of the comparisons with Wong's closed forms (the 2 %).
const THEORY_REL_TOL: f64 = 0.02;
/// Energy balance tolerance, relative to the drive work.
const ENERGY_REL_TOL: f64 = 0.01;
/// Allowed move of a 20 s end point when dt is halved \[m\].
const DT_HALVING_TOL_M: f64 = 1e-3;
/// Yaw and lateral drift allowed with symmetric drives \[rad, m\] (f32 round-off).
const SYMMETRY_TOL: f64 = 1e-6;
const STEP_TOL: f64 = 1e-12;

/// No drive force on either belt.
fn idle() -> TrackCommand {
    TrackCommand::Forces(DriveForces::default())
}

/// Both belts held at these speeds \[m/s\] by the speed servos.
fn speeds(left: f64, right: f64) -> TrackCommand {
    TrackCommand::BeltSpeeds(BeltSpeeds {
        left: MetresPerSecond(left),
        right: MetresPerSecond(right),
    })
}

/// The drive program of a scenario under `config`'s reading.
fn program(config: &SimConfig, s: &Scenario) -> dslv_types::DriveProgram {
    config.program(s.left.clone(), s.right.clone())
}

fn rel_err(got: f64, want: f64) -> f64 {
    (got - want).abs() / want.abs()
}

fn run(config: &SimConfig, left: &str, right: &str, secs: f64) -> Trajectory {
    let l = DriveExpr::parse(left).expect("left");
    let r = DriveExpr::parse(right).expect("right");
    simulate(config, &l, &r, Seconds(secs), &mut |_| {}).expect("simulate")
}

fn quiet() -> SimConfig {
    let mut c = SimConfig::default();
    c.water.current_force_n = 0.0;
    c
}

/// `config` with the drive values read as track forces in N (the default reads sprocket
/// speeds).
fn force_reading(mut config: SimConfig) -> SimConfig {
    config.drive.unit = DriveReading::SprocketForceN;
    config
}

#[test]
fn step_drive_values_reach_the_tracks_with_the_configured_unit() {
    let e = DriveExpr::parse("STEP(Time,0,0,0.01,50)").expect("parse");
    let mut c = SimConfig::default();
    assert_eq!(
        c.drive.unit,
        DriveReading::SprocketSpeedDegps,
        "the default reading"
    );
    let speed = c.program(e.clone(), e.clone()).command(Seconds(1.0));
    assert!(
        matches!(speed, TrackCommand::BeltSpeeds(_)),
        "a speed is not a force: {speed:?}"
    );
    c.drive.unit = DriveReading::SprocketForceN;
    let p = c.program(e.clone(), e.clone());
    for (t, want) in [
        (0.0025, 7.8125),
        (0.005, 25.0),
        (0.0075, 42.1875),
        (0.01, 50.0),
    ] {
        let got = p.command(Seconds(t));
        assert!(
            matches!(got, TrackCommand::Forces(f) if (f.left.0 - want).abs() < STEP_TOL),
            "t = {t}: {got:?}"
        );
    }
    let force_at = |c: &SimConfig, raw: f64| {
        c.program(DriveExpr::constant(raw), DriveExpr::constant(raw))
            .command(Seconds(0.0))
    };
    c.drive.unit = DriveReading::SprocketTorqueNm;
    assert!(
        matches!(force_at(&c, 50.0), TrackCommand::Forces(f) if (f.left.0 - 50.0 / 0.15).abs() < 1e-9)
    );
    c.drive.unit = DriveReading::SprocketTorqueNmm;
    assert!(
        matches!(force_at(&c, 50_000.0), TrackCommand::Forces(f) if (f.left.0 - 50.0 / 0.15).abs() < 1e-9)
    );
}

#[test]
fn static_sinkage_and_normal_loads_balance_the_submerged_weight() {
    let c = SimConfig::default();
    let sim = Simulator::new(&c).expect("sim");
    let total: f64 = sim.normal_loads().iter().sum();
    assert!(rel_err(total, 490.5) < 1e-12, "Σ normal = {total}");
    // p = W/A = 408.8 Pa, z0 = (p/(k_c/b + k_φ))^(1/n) = 6.84 µm.
    let z = sim.tracks().left.sinkage.0;
    assert!(rel_err(z, 6.84e-6) < 5e-3, "z0 = {z}");
    assert_eq!(sim.tracks().left.sinkage, sim.tracks().right.sinkage);
}

/// Steady thrust of both tracks at slip `i` on a rig holding the belt speed and the
/// vehicle's forward speed u = V(1 − i).
fn rig_thrust(shoes: usize, i: f64) -> f64 {
    const BELT_MPS: f64 = 0.5;
    let mut c = quiet();
    c.tracks.shoes_per_track = shoes;
    c.water.drag_coefficient = 0.0;
    let mut sim = Simulator::new(&c).expect("sim");
    sim.set_belt_modes(BeltMode::Held(BELT_MPS), BeltMode::Held(BELT_MPS));
    // Three contact transit times (l/V = 4 s each), so that the upwind advection's
    // smeared front has passed.
    let steps = (12.0 / sim.dt().0) as usize;
    sim.hold_body_velocity(BELT_MPS * (1.0 - i), 0.0, 0.0);
    for _ in 0..steps {
        sim.step(idle()).expect("step");
    }
    let [l, r] = sim.tractions();
    l + r
}

#[test]
fn thrust_versus_slip_matches_wong_within_two_percent() {
    let soil = SoilParameters::seed();
    for i in [0.001, 0.0025, 0.005, 0.01, 0.02, 0.05, 0.1, 0.2, 0.5, 1.0] {
        let want = soil.wong_thrust(1.2, 490.5, 2.0, i);
        let got = rig_thrust(24, i);
        assert!(
            rel_err(got, want) < THEORY_REL_TOL,
            "i = {i}: sim {got:.1} N, Wong {want:.1} N"
        );
    }
    // Reference table values at two slips.
    assert!(rel_err(soil.wong_thrust(1.2, 490.5, 2.0, 0.05), 1762.6) < 1e-3);
    assert!(rel_err(soil.wong_thrust(1.2, 490.5, 2.0, 0.5), 2277.5) < 1e-3);
}

#[test]
fn thrust_converges_to_wong_as_the_shoe_count_grows() {
    let soil = SoilParameters::seed();
    let i = 0.5;
    let want = soil.wong_thrust(1.2, 490.5, 2.0, i);
    let errs: Vec<f64> = [4usize, 8, 16, 32]
        .iter()
        .map(|&n| rel_err(rig_thrust(n, i), want))
        .collect();
    for w in errs.windows(2) {
        assert!(w[1] < w[0], "errors not decreasing: {errs:?}");
    }
    assert!(errs[3] < errs[0] / 4.0, "not converging: {errs:?}");
}

#[test]
fn straight_line_terminal_speed_and_time_constant_match_the_drag_law() {
    // Two tracks at 50 N: F = 100 N, v∞ = √(F/k_d) = 0.3317 m/s, v(t) = v∞ tanh(t/τ).
    let mut c = force_reading(quiet());
    c.tracks.internal_resistance_n = 0.0;
    c.tracks.internal_damping_n_per_mps = 0.0;
    let traj = run(&c, "50", "50", 60.0);
    let k_d = c.water.drag_constant();
    let v_inf = (100.0 / k_d).sqrt();
    assert!(rel_err(v_inf, 0.3317) < 1e-3);
    let v_end = traj.samples.last().expect("samples").state.vx.0;
    assert!(
        rel_err(v_end, v_inf) < THEORY_REL_TOL,
        "v∞ {v_end} vs {v_inf}"
    );
    // The belts circulate at about the vehicle speed, so their mass adds to the inertia.
    let m_eff = c.vehicle.mass_kg + 2.0 * c.tracks.belt_mass_kg;
    let tau = m_eff / (100.0 * k_d).sqrt();
    let target = v_inf * 1f64.tanh();
    let crossing = traj
        .samples
        .windows(2)
        .find(|w| w[0].state.vx.0 < target && w[1].state.vx.0 >= target)
        .expect("crosses v∞ tanh 1");
    let (a, b) = (&crossing[0], &crossing[1]);
    let t = a.t.0 + (target - a.state.vx.0) / (b.state.vx.0 - a.state.vx.0) * (b.t.0 - a.t.0);
    assert!(rel_err(t, tau) < THEORY_REL_TOL, "τ {t} vs {tau}");

    // Against a 25 N head current: v∞ = √(75/909) = 0.2872 m/s.
    c.water.current_force_n = 25.0;
    c.water.current_direction_deg = 180.0;
    let traj = run(&c, "50", "50", 60.0);
    let v_end = traj.samples.last().expect("samples").state.vx.0;
    assert!(rel_err(v_end, 0.2872) < THEORY_REL_TOL, "v∞ {v_end}");
}

/// Pulls the vehicle backwards with locked belts, ramping the pull in over 10 s, and
/// returns the mean displacement over 15–20 s and over 20–25 s. The Janosi–Hanamoto curve
/// has no hysteresis or damping, so the vehicle rocks gently about the plateau after the
/// ramp; the means over several periods are the plateau.
fn creep(pull_n: f64) -> (f64, f64) {
    let mut c = quiet();
    c.water.current_force_n = pull_n;
    c.water.current_direction_deg = 180.0;
    let mut sim = Simulator::new(&c).expect("sim");
    sim.set_belt_modes(BeltMode::Held(0.0), BeltMode::Held(0.0));
    let dt = sim.dt().0;
    let mean_until = |t_end: f64, sim: &mut Simulator| {
        let (mut sum, mut n) = (0.0, 0.0);
        while sim.time().0 < t_end - 0.5 * dt {
            sim.set_pull_fraction(dslv_types::step(sim.time().0, 0.0, 0.0, 10.0, 1.0));
            sim.step(idle()).expect("step");
            if sim.time().0 > t_end - 5.0 {
                sum += -sim.state().x.0;
                n += 1.0;
            }
        }
        sum / n
    };
    mean_until(15.0, &mut sim);
    let a = mean_until(20.0, &mut sim);
    let b = mean_until(25.0, &mut sim);
    (a, b)
}

#[test]
fn pull_below_the_thrust_limit_creeps_to_a_plateau_and_above_it_slides() {
    let soil = SoilParameters::seed();
    let f_max = 1.2 * soil.cohesion_pa + 490.5 * soil.friction_angle_deg.to_radians().tan();
    assert!(rel_err(f_max, 2335.9) < 1e-3);
    for (pull, want) in [(1000.0, 13.97e-3), (2000.0, 48.5e-3)] {
        let j_star = -soil.shear_modulus_m * (1.0 - pull / f_max).ln();
        assert!(rel_err(j_star, want) < 5e-3);
        let (a, b) = creep(pull);
        assert!(
            rel_err(a, j_star) < THEORY_REL_TOL,
            "{pull} N: {a} vs {j_star}"
        );
        assert!(
            (b - a).abs() < THEORY_REL_TOL * j_star,
            "{pull} N still creeping: {a} -> {b}"
        );
    }
    let (a, b) = creep(1.2 * f_max);
    assert!(b - a > 1.0, "above the limit it must slide: {a} -> {b}");
}

/// Steady turning radius v_x/ω with both belt speeds held.
fn held_turn(config: &SimConfig, v_inner: f64, v_outer: f64) -> f64 {
    let mut sim = Simulator::new(config).expect("sim");
    sim.set_belt_modes(BeltMode::Held(v_inner), BeltMode::Held(v_outer));
    while sim.time().0 < 40.0 {
        sim.step(idle()).expect("step");
    }
    let s = sim.state();
    s.vx.0 / s.omega.0
}

#[test]
fn skid_steering_follows_kinematics_on_stiff_soil_and_widens_with_slip() {
    let (vi, vo) = (0.2, 0.4);
    let b = 1.3;
    let r_theory = 0.5 * b * (vo + vi) / (vo - vi);
    // Stiff, strong soil: the forces needed are a small fraction of the shear strength,
    // so slip vanishes.
    let mut stiff = quiet();
    stiff.soil.cohesion_pa = 50e3;
    stiff.soil.shear_modulus_m = 0.005;
    let r = held_turn(&stiff, vi, vo);
    assert!(
        rel_err(r, r_theory) < THEORY_REL_TOL,
        "stiff: R {r} vs {r_theory}"
    );
    // The seed soil with isotropic lateral shear: the turning moment needs large opposite
    // track forces, the tracks slip (outer forwards, inner backwards) and the turn widens.
    let mut slippy = quiet();
    slippy.tracks.lateral_shear_factor = 1.0;
    let r_seed = held_turn(&slippy, vi, vo);
    assert!(
        r_seed > r_theory * (1.0 + 5.0 * THEORY_REL_TOL),
        "seed soil: R {r_seed}"
    );
}

#[test]
fn force_driven_energy_balances_within_one_percent() {
    let s = Scenario::named("constant").expect("constant");
    let c = force_reading(s.config.clone());
    let p = program(&c, &s);
    let mut sim = Simulator::new(&c).expect("sim");
    let e0 = sim.kinetic_energy();
    while sim.time().0 < 30.0 {
        sim.step(p.command(sim.time())).expect("step");
    }
    let e = sim.energy();
    let ke = sim.kinetic_energy() - e0;
    let budget = e.drive - e.internal - e.soil + e.drag + e.current;
    assert!(e.drive > 100.0, "{e:?}");
    assert!(
        (ke - budget).abs() < ENERGY_REL_TOL * e.drive,
        "ΔKE {ke} vs budget {budget}: {e:?}"
    );
    assert!(e.soil > 0.0 && e.internal > 0.0 && e.drag < 0.0, "{e:?}");
}

#[test]
fn halving_dt_moves_the_20_s_end_point_by_less_than_a_millimetre() {
    let s = Scenario::named("constant").expect("constant");
    let end = |dt_ms: f64| {
        let mut c = s.config.clone();
        c.integration.dt_ms = dt_ms;
        let t = simulate(&c, &s.left, &s.right, Seconds(20.0), &mut |_| {}).expect("run");
        t.samples.last().expect("samples").state
    };
    let dt = s.config.integration.dt_ms;
    let (a, b) = (end(dt), end(dt / 2.0));
    let moved = ((a.x.0 - b.x.0).powi(2) + (a.y.0 - b.y.0).powi(2)).sqrt();
    assert!(moved < DT_HALVING_TOL_M, "moved {moved} m");
}

/// Contract: the same config and drives give bit-identical trajectories.
#[test]
fn identical_runs_are_bit_identical() {
    let s = Scenario::named("variable").expect("variable");
    let a = simulate(&s.config, &s.left, &s.right, Seconds(10.0), &mut |_| {}).expect("a");
    let b = simulate(&s.config, &s.left, &s.right, Seconds(10.0), &mut |_| {}).expect("b");
    assert_eq!(a.samples, b.samples);
}

#[test]
fn equal_drives_without_current_give_zero_yaw() {
    // 80 deg/s (0.209 m/s belts) under the default reading, 80 N per track under the force one.
    for c in [quiet(), force_reading(quiet())] {
        let traj = run(&c, "STEP(Time,0,0,0.01,80)", "STEP(Time,0,0,0.01,80)", 20.0);
        let last = traj.samples.last().expect("samples").state;
        assert!(last.x.0 > 3.5, "{:?}: x {}", c.drive.unit, last.x.0);
        assert!(last.theta.0.abs() < SYMMETRY_TOL, "θ {}", last.theta.0);
        assert!(last.y.0.abs() < SYMMETRY_TOL, "y {}", last.y.0);
    }
}

/// Under the force reading (80 and 50 N: 0.38 m/s, R ≈ 1.9 m) the constant drives loop
/// several times, each loop centre further along the current.
#[test]
fn force_reading_constant_scenario_loops_more_than_once_and_drifts_with_the_current() {
    let s = Scenario::named("constant").expect("constant");
    let c = force_reading(s.config.clone());
    let traj = simulate(&c, &s.left, &s.right, s.duration, &mut |_| {}).expect("run");
    let last = traj.samples.last().expect("samples").state;
    assert!(
        last.theta.0 > 2.0 * std::f64::consts::PI,
        "θ {}",
        last.theta.0
    );
    // Loop centres: the mean position over each full turn.
    let mut centres = Vec::new();
    let mut start = 0;
    for (k, smp) in traj.samples.iter().enumerate() {
        let turned = smp.state.theta.0 - traj.samples[start].state.theta.0;
        if turned >= 2.0 * std::f64::consts::PI {
            let seg = &traj.samples[start..=k];
            let n = seg.len() as f64;
            let cx = seg.iter().map(|s| s.state.x.0).sum::<f64>() / n;
            let cy = seg.iter().map(|s| s.state.y.0).sum::<f64>() / n;
            centres.push((cx, cy));
            start = k;
        }
    }
    assert!(centres.len() >= 2, "{centres:?}");
    // The current pushes towards +Y (90°): successive loop centres move that way.
    for w in centres.windows(2) {
        assert!(w[1].1 > w[0].1 + 0.5, "centres {centres:?}");
    }
}

/// The seed's Figure 10b shows a spiral of increasing radius. Under the force reading this
/// model does not reproduce the growth (measured per loop: 2.37, 1.91, 1.91 m): the drive difference
/// stays 50 N throughout, the yaw balance is mostly the saturated lateral soil shear, and
/// the yaw rate settles later than the speed, so R = V/ω falls after the first loop. None
/// of the mechanisms evaluated (added mass, Kitano's μ_t(R), rate-dependent lateral
/// resistance, larger yaw drag) widens it with defensible values; see docs/simulator.md,
/// "Why the variable spiral does not widen", and the mechanism test below. What the
/// force reading does show: a tighter turn than the constant scenario, looping several
/// times with a radius that stays bounded. (The default speed reading widens it: below.)
#[test]
fn force_reading_variable_scenario_loops_tighter_than_the_constant_one() {
    let radius_after = |name: &str, t0: f64| {
        let s = Scenario::named(name).expect("scenario");
        let c = force_reading(s.config.clone());
        let traj = simulate(&c, &s.left, &s.right, s.duration, &mut |_| {}).expect("run");
        let seg: Vec<_> = traj.samples.iter().filter(|x| x.t.0 >= t0).collect();
        let v = seg.iter().map(|x| x.state.vx.0).sum::<f64>();
        let w = seg.iter().map(|x| x.state.omega.0).sum::<f64>();
        let turned = traj.samples.last().expect("samples").state.theta.0;
        (v / w, turned)
    };
    let (r_var, turned) = radius_after("variable", 20.0);
    let (r_const, _) = radius_after("constant", 20.0);
    assert!(
        turned > 4.0 * std::f64::consts::PI,
        "variable turned {turned}"
    );
    assert!(
        r_var > 0.5 && r_var < r_const,
        "R variable {r_var}, constant {r_const}"
    );
}

/// Radius of curvature (mean speed over mean yaw rate) in the window [t0, t1).
fn window_radius(traj: &Trajectory, t0: f64, t1: f64) -> f64 {
    let seg: Vec<_> = traj
        .samples
        .iter()
        .filter(|x| x.t.0 >= t0 && x.t.0 < t1)
        .collect();
    let v = seg
        .iter()
        .map(|x| x.state.vx.0.hypot(x.state.vy.0))
        .sum::<f64>();
    let w = seg.iter().map(|x| x.state.omega.0).sum::<f64>();
    v / w
}

/// Radii of curvature over the consecutive `width`-second windows numbered `windows`.
fn window_radii(traj: &Trajectory, width: f64, windows: std::ops::Range<usize>) -> Vec<f64> {
    windows
        .map(|k| window_radius(traj, width * k as f64, width * (k + 1) as f64))
        .collect()
}

/// The radii over the five 5 s windows of 0–25 s (the variable drives' 0.1–20 s ramp),
/// each checked to exceed the one before by more than `growth_min`.
fn assert_ramp_widens(traj: &Trajectory, growth_min: f64) -> Vec<f64> {
    let ramp = window_radii(traj, 5.0, 0..5);
    for w in ramp.windows(2) {
        assert!(w[1] > w[0] * (1.0 + growth_min), "ramp R {ramp:?}");
    }
    ramp
}

/// The mechanism by which the variable drives could widen the spiral of Figure 10b, alone:
/// when the yaw balance is set by a rate-dependent resistance (here only the hydrodynamic
/// yaw drag, no lateral soil shear, no current), the yaw rate follows the constant drive
/// difference within a few seconds while the speed follows the growing drive sum, so
/// R = V/ω grows through the 0.1–20 s ramp and then holds. With the default soil-dominated
/// yaw balance the yaw rate settles more slowly than the speed and the radius falls instead
/// (docs/simulator.md, "Why the variable spiral does not widen").
#[test]
fn radius_follows_the_drive_ramp_when_a_rate_dependent_yaw_resistance_dominates() {
    /// Least growth of R from one 5 s window of the ramp to the next (measured 2–10 %).
    const RAMP_GROWTH_MIN: f64 = 0.01;
    /// Spread allowed between the 10 s windows after the ramp (measured < 0.1 %).
    const PLATEAU_REL_TOL: f64 = 0.005;
    let s = Scenario::named("variable").expect("variable");
    let mut c = force_reading(quiet());
    c.tracks.lateral_shear_factor = 0.0;
    c.water.yaw_drag_nms2 = 2000.0;
    let traj = simulate(&c, &s.left, &s.right, Seconds(60.0), &mut |_| {}).expect("run");
    let ramp = assert_ramp_widens(&traj, RAMP_GROWTH_MIN);
    let plateau = window_radii(&traj, 10.0, 3..6);
    for r in &plateau {
        assert!(
            rel_err(*r, plateau[0]) < PLATEAU_REL_TOL && *r > ramp[4],
            "ramp {ramp:?}, plateau {plateau:?}"
        );
    }
}

// ---- The default speed reading of the drives (`drive.unit = "sprocket_speed_degps"`) ----

/// A belt's speed under the servo may differ from its command by round-off only \[m/s\]
/// (the servo is an exact velocity constraint while below its force limit).
const SERVO_SPEED_TOL_MPS: f64 = 1e-9;

#[test]
fn speed_reading_holds_the_belts_at_the_commanded_speed_and_records_the_servo_force() {
    let s = Scenario::named("constant").expect("constant");
    let c = s.config.clone();
    // 50 and 80 deg/s at the 0.15 m sprocket.
    let (want_l, want_r) = (50f64.to_radians() * 0.15, 80f64.to_radians() * 0.15);
    assert!(
        (DriveReading::SprocketSpeedDegps.to_si(50.0, dslv_types::Metres(0.15)) - 0.1309).abs()
            < 1e-4
    );
    let traj = simulate(&c, &s.left, &s.right, Seconds(10.0), &mut |_| {}).expect("run");
    // Steady state (the STEP reaches its value at 0.01 s): the belts run at the command.
    for smp in traj.samples.iter().filter(|x| x.t.0 >= 0.1) {
        let tr = smp.tracks.expect("telemetry");
        assert!(
            (tr.left.belt_speed.0 - want_l).abs() < SERVO_SPEED_TOL_MPS
                && (tr.right.belt_speed.0 - want_r).abs() < SERVO_SPEED_TOL_MPS,
            "t = {}: belts {} {} vs {want_l} {want_r}",
            smp.t.0,
            tr.left.belt_speed.0,
            tr.right.belt_speed.0
        );
    }
    // The recorded drive is the force the servo applies in the step starting at the
    // sample time, to the bit: replay the run with `Simulator::step`.
    let p = program(&c, &s);
    let mut sim = Simulator::new(&c).expect("sim");
    let per_sample = 20;
    let mut moving = false;
    for (i, smp) in traj.samples.iter().enumerate() {
        for k in 0..per_sample {
            let applied = sim.step(p.command(sim.time())).expect("step");
            if k == 0 {
                assert_eq!(applied, smp.drive, "sample {i} at {} s", smp.t.0);
            }
        }
        moving |= smp.drive.right.0 > 10.0;
    }
    assert!(moving, "the servo must push: {:?}", traj.samples[50].drive);
}

#[test]
fn speed_servo_force_is_clipped_at_the_motor_capacity() {
    // 2 N·m at the 0.15 m sprocket: 13.3 N, below the ≈ 30–50 N the outer track needs.
    const LIMIT_N: f64 = 2.0 / 0.15;
    let s = Scenario::named("constant").expect("constant");
    let mut c = s.config.clone();
    c.drive.servo_max_torque_nm = 2.0;
    let traj = simulate(&c, &s.left, &s.right, Seconds(10.0), &mut |_| {}).expect("run");
    for smp in &traj.samples {
        for f in [smp.drive.left.0, smp.drive.right.0] {
            assert!(f.abs() <= LIMIT_N * (1.0 + 1e-12), "t = {}: {f} N", smp.t.0);
        }
    }
    let last = traj.samples.last().expect("samples");
    let want_r = DriveReading::SprocketSpeedDegps.to_si(80.0, dslv_types::Metres(0.15));
    let got_r = last.tracks.expect("telemetry").right.belt_speed.0;
    assert!(
        (last.drive.right.0 - LIMIT_N).abs() < 1e-9 && got_r < 0.9 * want_r,
        "saturated servo: {} N, belt {got_r} vs {want_r} m/s",
        last.drive.right.0
    );
    let mut bad = c.clone();
    for v in [f64::NAN, -1.0, 0.0, f64::INFINITY] {
        bad.drive.servo_max_torque_nm = v;
        let e = Simulator::new(&bad).expect_err("bad limit");
        assert!(
            matches!(e, SimError::InvalidConfig { field, .. } if field == "drive.servo_max_torque_nm"),
            "{v}: {e}"
        );
    }
    let mut sim = Simulator::new(&c).expect("sim");
    let e = sim.step(speeds(f64::NAN, 0.1)).expect_err("nan speed");
    assert!(matches!(e, SimError::NonFiniteDrive { .. }), "{e}");
}

#[test]
fn speed_servo_energy_balances_within_one_percent() {
    let s = Scenario::named("constant").expect("constant");
    let c = s.config.clone();
    let p = program(&c, &s);
    let mut sim = Simulator::new(&c).expect("sim");
    let e0 = sim.kinetic_energy();
    while sim.time().0 < 30.0 {
        sim.step(p.command(sim.time())).expect("step");
    }
    let e = sim.energy();
    let ke = sim.kinetic_energy() - e0;
    let budget = e.drive - e.internal - e.soil + e.drag + e.current;
    assert!(e.drive > 10.0, "{e:?}");
    assert!(
        (ke - budget).abs() < ENERGY_REL_TOL * e.drive,
        "ΔKE {ke} vs budget {budget}: {e:?}"
    );
}

/// Figure 10b under the speed reading: the belt speeds ramp with the drives (inner
/// 50 → 80 deg/s, outer 100 → 130 deg/s over 0.1–20 s) while their difference stays
/// 50 deg/s, so the kinematic radius (B/2)(V_o + V_i)/(V_o − V_i) grows 1.95 → 2.73 m and
/// the yaw rate, set by the speed difference, stays ≈ 0.1 rad/s: R = V/ω grows with the
/// ramp (measured per 5 s window 1.93, 2.34, 2.57, 2.79, 2.84 m), then holds (10 s windows
/// 2.78–2.87 m to 120 s, the current modulating it by ±2 %).
#[test]
fn variable_scenario_spiral_widens_through_the_ramp_then_holds() {
    /// Least growth of R from one 5 s window of 0–25 s to the next (measured ≥ 1.9 %).
    const RAMP_GROWTH_MIN: f64 = 0.01;
    /// Largest shrink allowed after the ramp, relative to the 20–30 s window (measured
    /// 2.5 %, the current's modulation).
    const PLATEAU_SHRINK_TOL: f64 = 0.05;
    let s = Scenario::named("variable").expect("variable");
    assert!(s.config.drive.unit.is_speed(), "the scenario reads speeds");
    let traj = simulate(&s.config, &s.left, &s.right, s.duration, &mut |_| {}).expect("run");
    let ramp = assert_ramp_widens(&traj, RAMP_GROWTH_MIN);
    let after = window_radii(&traj, 10.0, 2..12);
    for r in &after {
        assert!(
            *r > after[0] * (1.0 - PLATEAU_SHRINK_TOL) && *r > ramp[2],
            "ramp {ramp:?}, after {after:?}"
        );
        assert!(
            *r < after[0] * (1.0 + PLATEAU_SHRINK_TOL),
            "ramp {ramp:?}, after {after:?}"
        );
    }
    // The speeds stay in the seed's 0.1–0.4 m/s CFD range after the start.
    for smp in traj.samples.iter().filter(|x| x.t.0 >= 2.0) {
        let v = smp.state.vx.0.hypot(smp.state.vy.0);
        assert!((0.1..0.4).contains(&v), "t = {}: {v} m/s", smp.t.0);
    }
}

/// The constant drives under the speed reading (50 and 80 deg/s: 0.131 and 0.209 m/s belts,
/// R ≈ 2.85 m, a loop every 105 s): the heading passes a full turn and the loop centre
/// moves with the 25 N current (+Y), measured 0.45 m from the first full turn to the last
/// (one 2.4 mm without the current).
#[test]
fn constant_scenario_loops_and_drifts_with_the_current() {
    /// Least move of the loop centre towards the current (+Y) between the first and the
    /// last full turn \[m\].
    const DRIFT_MIN_M: f64 = 0.3;
    /// Largest move of the loop centre without the current \[m\].
    const STILL_MAX_M: f64 = 0.05;
    let s = Scenario::named("constant").expect("constant");
    let turn = 2.0 * std::f64::consts::PI;
    // Centres of the first and of the last full turn: the mean positions over them.
    let drift = |c: &SimConfig| {
        let traj = simulate(c, &s.left, &s.right, s.duration, &mut |_| {}).expect("run");
        let end = traj.samples.last().expect("samples").state.theta.0;
        assert!(end > turn, "θ {end}");
        let centre = |from: f64| {
            let seg: Vec<_> = traj
                .samples
                .iter()
                .filter(|x| x.state.theta.0 >= from && x.state.theta.0 < from + turn)
                .collect();
            let n = seg.len() as f64;
            [
                seg.iter().map(|x| x.state.x.0).sum::<f64>() / n,
                seg.iter().map(|x| x.state.y.0).sum::<f64>() / n,
            ]
        };
        let (a, b) = (centre(0.0), centre(end - turn));
        [b[0] - a[0], b[1] - a[1]]
    };
    assert!(s.config.drive.unit.is_speed(), "the scenario reads speeds");
    let with = drift(&s.config);
    assert!(with[1] > DRIFT_MIN_M, "centre moved {with:?}");
    let without = drift(&quiet());
    assert!(
        without[0].hypot(without[1]) < STILL_MAX_M,
        "centre moved {without:?} without the current"
    );
}

/// Steady radius v_x/ω with both belts held by the speed servos.
fn servo_turn(config: &SimConfig, v_inner: f64, v_outer: f64) -> f64 {
    let mut sim = Simulator::new(config).expect("sim");
    while sim.time().0 < 40.0 {
        sim.step(speeds(v_inner, v_outer)).expect("step");
    }
    let s = sim.state();
    s.vx.0 / s.omega.0
}

#[test]
fn speed_reading_skid_steer_radius_approaches_kinematics_from_above_as_the_soil_stiffens() {
    /// The excess of R over theory at the stiffest soil, relative to the seed soil's
    /// (measured 0.57).
    const EXCESS_SHRINK: f64 = 0.75;
    let (vi, vo) = (0.2, 0.4);
    let r_theory = 0.5 * 1.3 * (vo + vi) / (vo - vi);
    let mut radii = Vec::new();
    // A lateral shear factor of 0.1 (4× the default: the turning moment needs track forces
    // of a visible fraction of the thrust limit, so the tracks slip) and a servo strong
    // enough for it; the soil stiffens as the shear deformation modulus K falls from the
    // seed's 25 mm. Measured R: 1.985, 1.978, 1.973, 1.970 m.
    for k in [0.025, 0.01, 0.004, 0.0015] {
        let mut c = quiet();
        c.tracks.lateral_shear_factor = 0.1;
        c.drive.servo_max_torque_nm = 1e4;
        c.soil.shear_modulus_m = k;
        radii.push(servo_turn(&c, vi, vo));
    }
    for w in radii.windows(2) {
        assert!(w[1] < w[0], "R must fall towards theory: {radii:?}");
    }
    assert!(
        radii.iter().all(|r| *r > r_theory),
        "{radii:?} vs {r_theory}"
    );
    assert!(
        radii[3] - r_theory < EXCESS_SHRINK * (radii[0] - r_theory),
        "{radii:?} vs {r_theory}"
    );
    let last = radii[radii.len() - 1];
    assert!(
        rel_err(last, r_theory) < THEORY_REL_TOL,
        "stiff: R {last} vs {r_theory}"
    );
}

#[test]
fn bad_drives_are_typed_errors_not_panics() {
    let mut sim = Simulator::new(&SimConfig::default()).expect("sim");
    let e = sim
        .step(TrackCommand::Forces(DriveForces {
            left: Newtons(f64::NAN),
            right: Newtons(0.0),
        }))
        .expect_err("nan");
    assert!(matches!(e, SimError::NonFiniteDrive { .. }), "{e}");
    let l = DriveExpr::parse("1/0").expect("parse");
    let e = simulate(&SimConfig::default(), &l, &l, Seconds(1.0), &mut |_| {}).expect_err("inf");
    assert!(matches!(e, SimError::NonFiniteDrive { .. }), "{e}");
    let e = simulate(&SimConfig::default(), &l, &l, Seconds(-1.0), &mut |_| {}).expect_err("dur");
    assert!(matches!(e, SimError::InvalidDuration(_)), "{e}");
}

#[test]
fn soil_strength_variation_is_seeded_and_changes_the_path() {
    let s = Scenario::named("constant").expect("constant");
    let mut c = s.config.clone();
    c.soil.strength_variation = 0.3;
    let run_seed = |seed: u64| {
        let mut c = c.clone();
        c.seed = seed;
        simulate(&c, &s.left, &s.right, Seconds(20.0), &mut |_| {})
            .expect("run")
            .samples
            .last()
            .expect("samples")
            .state
    };
    assert_eq!(run_seed(1), run_seed(1));
    assert_ne!(run_seed(1), run_seed(2));
}

mod props {
    use super::*;
    use proptest::prelude::*;

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(64))]
        #[test]
        fn sinkage_grows_with_load(p in 1.0..1e5f64, dp in 1.0..1e4f64) {
            let s = SoilParameters::seed();
            prop_assert!(s.sinkage(p + dp, 0.3) > s.sinkage(p, 0.3));
        }

        #[test]
        fn shear_is_bounded_by_the_strength(p in 0.0..1e5f64, j in -1.0..1.0f64) {
            let s = SoilParameters::deep_sea();
            let tau = s.shear_stress(p, j);
            prop_assert!(tau >= 0.0 && tau <= s.shear_strength(p));
        }

        #[test]
        fn zero_slip_gives_zero_thrust(area in 0.1..5.0f64, load in 1.0..1e4f64) {
            prop_assert_eq!(SoilParameters::seed().wong_thrust(area, load, 2.0, 0.0), 0.0);
        }
    }
}

/// `config` with the shear against the sliding velocity (Wong's skid-steering theory) and
/// unloading–reloading, and the soil's own isotropic lateral strength.
fn wong(mut config: SimConfig) -> SimConfig {
    config.soil.shear_model = ShearModel::SlidingVelocity;
    config.tracks.lateral_shear_factor = 1.0;
    config
}

/// Wong's turning resistance moment of a skid-steered vehicle with uniform pressure,
/// M_r = μ_t W l/4, with the lateral resistance μ_t W of isotropic Mohr–Coulomb shear,
/// c A + W tan φ (J. Y. Wong, Theory of Ground Vehicles, ch. 7): 1168 N·m for the defaults.
fn wong_turning_moment(c: &SimConfig) -> f64 {
    let t = &c.tracks;
    let area = 2.0 * t.shoe_width_m * t.contact_length_m;
    let w = c.vehicle.submerged_weight_n;
    let lateral = area * c.soil.cohesion_pa + w * c.soil.friction_angle_deg.to_radians().tan();
    lateral * t.contact_length_m / 4.0
}

/// Means over `from..to` \[s\] of a pivot or parked run: (left force, right force, ω).
fn held_means(c: &SimConfig, command: TrackCommand, from: f64, to: f64) -> [f64; 3] {
    let mut sim = Simulator::new(c).expect("sim");
    let (mut sum, mut n) = ([0.0; 3], 0.0);
    while sim.time().0 < to {
        let f = sim.step(command).expect("step");
        if sim.time().0 > from {
            sum[0] += f.left.0;
            sum[1] += f.right.0;
            sum[2] += sim.state().omega.0;
            n += 1.0;
        }
    }
    sum.map(|x| x / n)
}

/// Issue 14, validation 1: a pivot turn (sprockets at ∓50 deg/s, no current) on the seed
/// soil. With the shear against each contact point's sliding velocity the soil resists with
/// the moment of Wong's theory; the track-force moment (F_right − F_left)·B/2 minus the yaw
/// drag is that moment in steady rotation.
#[test]
fn pivot_turn_resists_with_wongs_turning_moment() {
    /// Issue 14's tolerance on M_r.
    const PIVOT_REL_TOL: f64 = 0.25;
    let c = wong(quiet());
    let m_r = wong_turning_moment(&c);
    assert!(rel_err(m_r, 1168.0) < 1e-3, "{m_r}");
    let v = 50f64.to_radians() * c.tracks.sprocket_radius_m;
    let [fl, fr, omega] = held_means(&c, speeds(-v, v), 20.0, 30.0);
    let yaw_drag = c.water.yaw_drag_nms2 * omega.abs() * omega;
    let moment = (fr - fl) * 0.5 * c.tracks.centre_distance_m - yaw_drag;
    eprintln!("pivot: soil moment {moment} N·m, forces {fl} / {fr} N, ω {omega} rad/s, Wong {m_r}");
    assert!(omega > 0.0, "turns left: ω {omega}");
    assert!(
        rel_err(moment, m_r) < PIVOT_REL_TOL,
        "soil moment {moment} N·m (forces {fl} / {fr} N, ω {omega} rad/s) vs Wong {m_r}"
    );
}

/// Standard deviation of the distance from the mean position over `from..to` \[s\], and of
/// vx, of a trajectory.
fn sway(traj: &Trajectory, from: f64, to: f64) -> (f64, f64) {
    let seg: Vec<_> = traj
        .samples
        .iter()
        .filter(|x| x.t.0 >= from && x.t.0 <= to)
        .map(|x| x.state)
        .collect();
    let n = seg.len() as f64;
    let mean = |f: &dyn Fn(&dslv_types::VehicleState) -> f64| seg.iter().map(f).sum::<f64>() / n;
    let (mx, my, mv) = (mean(&|s| s.x.0), mean(&|s| s.y.0), mean(&|s| s.vx.0));
    let var = |f: &dyn Fn(&dslv_types::VehicleState) -> f64| mean(&|s| f(s).powi(2));
    let pos = var(&|s| (s.x.0 - mx).hypot(s.y.0 - my)).sqrt();
    let vx = var(&|s| s.vx.0 - mv).sqrt();
    (pos, vx)
}

/// Issue 14, validation 3: with Wong's unloading–reloading rule the soil dissipates when
/// the slip reverses, so a parked vehicle (sprockets held at 0 deg/s) under the 25 N current
/// settles, and the start-up rocking of the `constant` scenario has decayed by 8 s.
#[test]
fn parked_vehicle_settles_under_the_current_and_the_start_up_rocking_decays() {
    /// Largest position standard deviation of the parked vehicle over 30–60 s \[m\].
    const PARKED_STD_MAX_M: f64 = 1e-3;
    /// Largest vx standard deviation of `constant` over 8–15 s \[m/s\].
    const START_UP_STD_MAX_MPS: f64 = 0.01;
    let s = Scenario::named("constant").expect("constant");
    let c = wong(s.config.clone());
    let parked = run(&c, "0", "0", 60.0);
    let (pos, _) = sway(&parked, 30.0, 60.0);
    assert!(pos < PARKED_STD_MAX_M, "parked: position std {pos} m");
    let traj = simulate(&c, &s.left, &s.right, Seconds(15.0), &mut |_| {}).expect("run");
    let (_, vx) = sway(&traj, 8.0, 15.0);
    let (_, vx_old) = sway(
        &simulate(&s.config, &s.left, &s.right, Seconds(15.0), &mut |_| {}).expect("run"),
        8.0,
        15.0,
    );
    eprintln!(
        "parked: position std {pos} m; start-up vx std {vx} m/s (displacement model {vx_old})"
    );
    assert!(vx < START_UP_STD_MAX_MPS, "start-up: vx std {vx} m/s");
}

/// Issue 14, validation 5: on a 10° plane slope, driving straight up at a constant sprocket
/// speed needs more track force than on the flat by the along-slope weight W sin α
/// (85.2 N); driving across it, the vehicle drifts downhill. The normal load moves to the
/// rear shoes going up (load transfer by the centre of mass's height).
#[test]
fn ten_degree_slope_costs_w_sin_alpha_uphill_and_drifts_the_vehicle_downhill_across() {
    /// Issue 14's tolerance on the extra force.
    const SLOPE_REL_TOL: f64 = 0.30;
    /// Least downhill drift over 30 s across the slope \[m\] (measured 3.33 m with the
    /// displacement model and its 0.025 lateral factor, 7.5 mm with the sliding-velocity
    /// model and the soil's isotropic strength: 85 N against 2336 N).
    const DRIFT_MIN_M: f64 = 0.005;
    let v = 0.2;
    let degps = (v / 0.15f64).to_degrees();
    for base in [quiet(), wong(quiet())] {
        let total = |c: &SimConfig| {
            let [fl, fr, _] = held_means(c, speeds(v, v), 20.0, 30.0);
            fl + fr
        };
        let mut up = base.clone();
        up.terrain.slope_deg = 10.0;
        let want = up.vehicle.submerged_weight_n * 10f64.to_radians().sin();
        assert!(rel_err(want, 85.17) < 1e-3, "{want}");
        let extra = total(&up) - total(&base);
        eprintln!(
            "slope ({:?}): extra force {extra} N vs W sin 10° = {want} N",
            base.soil.shear_model
        );
        assert!(
            rel_err(extra, want) < SLOPE_REL_TOL,
            "{:?}: extra {extra} N vs {want} N",
            base.soil.shear_model
        );
        let mut sim = Simulator::new(&up).expect("sim");
        sim.step(speeds(0.0, 0.0)).expect("step");
        let loads = sim.normal_loads();
        let (front, rear) = (loads[0], loads[base.tracks.shoes_per_track - 1]);
        assert!(
            rear > front,
            "load moves to the rear uphill: {front} / {rear} N"
        );
        let mut across = up.clone();
        across.terrain.slope_azimuth_deg = 90.0;
        let d = format!("{degps}");
        let traj = run(&across, &d, &d, 30.0);
        let y = traj.samples.last().expect("samples").state.y.0;
        eprintln!(
            "slope ({:?}): across, y after 30 s {y} m",
            base.soil.shear_model
        );
        assert!(y < -DRIFT_MIN_M, "{:?}: y {y} m", base.soil.shear_model);
    }
}
