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

/// `config` with the shear model of before issue 14: Janosi–Hanamoto on the belt-carried
/// displacement, no unloading, and its 0.025 lateral calibration
/// (`configs/vehicle/displacement.toml`).
fn displacement(mut config: SimConfig) -> SimConfig {
    config.soil.shear_model = ShearModel::Displacement;
    config.tracks.lateral_shear_factor = 0.025;
    config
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
    let mut c = quiet();
    c.tracks.shoes_per_track = shoes;
    rig_thrust_of(c, i)
}

/// Total traction \[N\] of both tracks of `c` (drag off) with the belts held at 0.5 m/s and
/// the hull at V(1 − i), after 12 s.
fn rig_thrust_of(mut c: SimConfig, i: f64) -> f64 {
    const BELT_MPS: f64 = 0.5;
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
    let v_end = mean_vx(&traj, 30.0, 60.0);
    eprintln!("v∞ measured {v_end} vs {v_inf}");
    assert!(
        rel_err(v_end, v_inf) < THEORY_REL_TOL,
        "v∞ {v_end} vs {v_inf}"
    );
    // The belts circulate at about the vehicle speed, so their mass adds to the inertia.
    let m_eff = c.vehicle.mass_kg + 2.0 * c.belt_inertia_kg();
    let tau = m_eff / (100.0 * k_d).sqrt();
    // The time constant of the least-squares fit of v∞ tanh(t/τ) to the first 30 s (five
    // time constants): a fit over many periods of the rocking is not moved by its phase, as
    // a single crossing of v∞ tanh 1 is (±5 % in v shifts that crossing by ±12 % of τ).
    let misfit = |tau: f64| -> f64 {
        traj.samples
            .iter()
            .filter(|s| s.t.0 <= 30.0)
            .map(|s| (s.state.vx.0 - v_inf * (s.t.0 / tau).tanh()).powi(2))
            .sum()
    };
    let (mut lo, mut hi) = (1.0, 20.0);
    let golden = 0.5 * (5f64.sqrt() - 1.0);
    while hi - lo > 1e-6 {
        let (a, b) = (hi - golden * (hi - lo), lo + golden * (hi - lo));
        if misfit(a) < misfit(b) {
            hi = b;
        } else {
            lo = a;
        }
    }
    let t = 0.5 * (lo + hi);
    eprintln!("τ fitted {t} vs {tau}");
    assert!(rel_err(t, tau) < THEORY_REL_TOL, "τ {t} vs {tau}");

    // Against a 25 N head current: v∞ = √(75/909) = 0.2872 m/s.
    c.water.current_force_n = 25.0;
    c.water.current_direction_deg = 180.0;
    let traj = run(&c, "50", "50", 60.0);
    let v_end = mean_vx(&traj, 30.0, 60.0);
    assert!(rel_err(v_end, 0.2872) < THEORY_REL_TOL, "v∞ {v_end}");
}

/// Mean forward speed over the samples in [from, to] s. Without internal damping the belts
/// and the hull keep rocking on the soil's elastic unloading branch (±5 % of v∞ after 60 s
/// of this test's force drive), so a terminal speed is the mean, not the last sample.
fn mean_vx(traj: &Trajectory, from: f64, to: f64) -> f64 {
    let seg = window(traj, from, to);
    seg.iter().map(|s| s.vx.0).sum::<f64>() / seg.len() as f64
}

/// The states of a trajectory's samples in `from..=to` \[s\].
fn window(traj: &Trajectory, from: f64, to: f64) -> Vec<dslv_types::VehicleState> {
    traj.samples
        .iter()
        .filter(|s| (from..=to).contains(&s.t.0))
        .map(|s| s.state)
        .collect()
}

/// Pulls the vehicle backwards with locked belts, ramping the pull in over `RAMP_S`, and
/// returns the mean displacement over the two 5 s windows after a 5 s wait. The ramp is
/// slow against the vehicle's rocking on the soil (about 0.5 Hz at 2000 N): the hysteretic
/// soil keeps the largest slip path it has seen, so a faster ramp's overshoot would stay
/// in the plateau (10 s: +2.7 % at 2000 N).
fn creep(pull_n: f64) -> (f64, f64) {
    const RAMP_S: f64 = 40.0;
    let mut c = quiet();
    c.water.current_force_n = pull_n;
    c.water.current_direction_deg = 180.0;
    let mut sim = Simulator::new(&c).expect("sim");
    sim.set_belt_modes(BeltMode::Held(0.0), BeltMode::Held(0.0));
    let dt = sim.dt().0;
    let mean_until = |t_end: f64, sim: &mut Simulator| {
        let (mut sum, mut n) = (0.0, 0.0);
        while sim.time().0 < t_end - 0.5 * dt {
            sim.set_pull_fraction(dslv_types::step(sim.time().0, 0.0, 0.0, RAMP_S, 1.0));
            sim.step(idle()).expect("step");
            if sim.time().0 > t_end - 5.0 {
                sum += -sim.state().x.0;
                n += 1.0;
            }
        }
        sum / n
    };
    mean_until(RAMP_S + 5.0, &mut sim);
    let a = mean_until(RAMP_S + 10.0, &mut sim);
    let b = mean_until(RAMP_S + 15.0, &mut sim);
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

/// The steady-turn problem of `config` with these belt speeds (left, right) \[m/s\], for
/// the independent solver.
fn turn_problem(c: &SimConfig, belts: [f64; 2]) -> crate::steady_turn::TurnProblem {
    crate::steady_turn::TurnProblem {
        length: c.tracks.contact_length_m,
        width: c.tracks.shoe_width_m,
        tread: c.tracks.centre_distance_m,
        load: c.vehicle.submerged_weight_n,
        mass: c.vehicle.mass_kg + c.vehicle.added_mass_kg,
        cohesion: c.soil.cohesion_pa,
        tan_phi: c.soil.friction_angle_deg.to_radians().tan(),
        shear_modulus: c.soil.shear_modulus_m,
        drag: c.water.drag_constant(),
        yaw_drag: c.water.yaw_drag_nms2,
        belts,
        external: [0.0; 2],
        unloading_ratio: None,
        bulldozing: 0.0,
        grousers: [1.0, 1.0],
    }
}

/// Mean body-frame (u, v, ω) over 30–40 s with the belts held at (left, right) by the speed
/// servos.
fn servo_turn(config: &SimConfig, left: f64, right: f64) -> [f64; 3] {
    let mut sim = Simulator::new(config).expect("sim");
    let (mut sum, mut n) = ([0.0; 3], 0.0);
    while sim.time().0 < 40.0 {
        sim.step(speeds(left, right)).expect("step");
        if sim.time().0 > 30.0 {
            let st = sim.state();
            sum[0] += st.vx.0;
            sum[1] += st.vy.0;
            sum[2] += st.omega.0;
            n += 1.0;
        }
    }
    sum.map(|x| x / n)
}

/// Issue 14, validation 2: steady turns at three belt-speed ratios on the seed soil against
/// an independent steady-state solution of Wong's skid-steering analysis (`steady_turn`:
/// the slip path integrated along the contact in closed form, Newton on the three
/// equations of motion), within 15 %. The radius u/Ω is checked against Wong's classical
/// analysis (stress against the local sliding velocity); the sideslip atan(v/u), a small
/// difference of lateral forces (2–8 mrad), against the same analysis with each element's
/// stress following Wong's unloading–reloading rule through the contact (the simulator's
/// soil law; the classical analysis differs from both by 30–150 % there). The sideslip is
/// checked at dt = 1 ms with the default 24 (moving) shoes: it converges to the solver's at
/// first order in the step (the 0.2/0.4 m/s turn: 1.99, 2.23, 2.35, 2.37 mrad at 5, 2.5, 1,
/// 0.5 ms against 2.40; the same with 64 shoes), so at the default 5 ms it is 3 %, 17 %,
/// 10 % off and at 1 ms 0.6 %, 2.2 %, 1.2 %; each turn's sideslip gap must shrink from
/// 5 ms to 1 ms. The radius is checked at both steps. With the shear against the sliding
/// velocity the turn never reaches the kinematic radius (B/2)(V_o + V_i)/(V_o − V_i), not
/// even on a stiff, strong soil (the last case): the moment balance needs a fixed
/// longitudinal slip length (docs/simulator.md).
#[test]
fn steady_turns_match_an_independent_solution_of_wongs_skid_steering() {
    /// Issue 14's tolerance on radius and sideslip.
    const TURN_REL_TOL: f64 = 0.15;
    // The solver holds the belts at their speeds: a motor strong enough for that (the
    // default 270 W at the sprocket limits the 0.4 m/s outer track to 675 N).
    let mut strong = quiet();
    strong.drive.servo_max_torque_nm = 1e5;
    strong.motor.rated_power_w = 1e6;
    let mut fine = strong.clone();
    fine.integration.dt_ms = 1.0;
    let mut stiff = strong.clone();
    stiff.soil.cohesion_pa = 50e3;
    stiff.soil.shear_modulus_m = 0.005;
    let outer = 0.4;
    let mut fails = Vec::new();
    // What each run checks: the radius always; `Step5` runs give the sideslip gap the 1 ms
    // runs must beat, `Step1` runs check the sideslip itself.
    #[derive(PartialEq)]
    enum Run {
        Step5,
        Step1,
        RadiusOnly,
    }
    let (mut coarse_gaps, mut fine_gaps) = (Vec::new(), Vec::new());
    for (c, inner, run) in [
        (&strong, 0.3, Run::Step5),
        (&strong, 0.2, Run::Step5),
        (&strong, 0.1, Run::Step5),
        (&fine, 0.3, Run::Step1),
        (&fine, 0.2, Run::Step1),
        (&fine, 0.1, Run::Step1),
        (&stiff, 0.2, Run::RadiusOnly),
    ] {
        let classic = turn_problem(c, [inner, outer]);
        let want = classic.solve().expect("solver converges");
        let hyst = crate::steady_turn::TurnProblem {
            unloading_ratio: Some(c.soil.shear_unloading_ratio),
            ..classic
        }
        .solve()
        .expect("solver converges");
        let [u, v, omega] = servo_turn(c, inner, outer);
        let (r, beta) = (u / omega, v.atan2(u));
        let kinematic = 0.5 * c.tracks.centre_distance_m * (outer + inner) / (outer - inner);
        let gap = rel_err(beta, hyst.sideslip());
        match run {
            Run::Step5 => coarse_gaps.push((inner, gap)),
            Run::Step1 => fine_gaps.push((inner, gap)),
            Run::RadiusOnly => {}
        }
        eprintln!(
            "turn {inner}/{outer} m/s, {} shoes, dt {} ms, c = {} Pa: R {r:.4} m (Wong {:.4}, \
             with unloading {:.4}, kinematic {kinematic:.4}), sideslip {beta:.5} rad (Wong \
             {:.5}, with unloading {:.5}: {:+.1} %)",
            c.tracks.shoes_per_track,
            c.integration.dt_ms,
            c.soil.cohesion_pa,
            want.radius(),
            hyst.radius(),
            want.sideslip(),
            hyst.sideslip(),
            100.0 * (beta / hyst.sideslip() - 1.0)
        );
        if rel_err(r, want.radius()) > TURN_REL_TOL
            || (run == Run::Step1 && gap > TURN_REL_TOL)
            || r < kinematic * 1.1
        {
            fails.push((inner, c.integration.dt_ms, r, beta, want, hyst));
        }
    }
    assert!(fails.is_empty(), "{fails:?}");
    // The sideslip converges in the step: each turn's gap to the solver is smaller at 1 ms
    // than at the default 5 ms.
    assert_eq!(coarse_gaps.len(), fine_gaps.len());
    for ((inner, coarse), (_, fine)) in coarse_gaps.iter().zip(&fine_gaps) {
        assert!(
            fine < coarse,
            "turn {inner}/{outer}: sideslip gap {fine} at 1 ms, {coarse} at 5 ms"
        );
    }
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

/// The gaps between the 60 s end points of scenario `s` run on `config` at dt = 5 and
/// 2.5 ms, and at 2.5 and 1 ms \[m\].
fn end_point_gaps(s: &Scenario, config: SimConfig) -> (f64, f64) {
    let end = |dt_ms: f64| {
        let mut c = config.clone();
        c.integration.dt_ms = dt_ms;
        let t = simulate(&c, &s.left, &s.right, Seconds(60.0), &mut |_| {}).expect("run");
        t.samples.last().expect("samples").state
    };
    let gap = |a: &dslv_types::VehicleState, b: &dslv_types::VehicleState| {
        (a.x.0 - b.x.0).hypot(a.y.0 - b.y.0)
    };
    let (a, b, c) = (end(5.0), end(2.5), end(1.0));
    (gap(&a, &b), gap(&b, &c))
}

/// Issue 14: the 60 s end point of `constant` converges as the step shrinks: the gap
/// between the 2.5 and 1 ms runs is no larger than the one between 5 and 2.5 ms, and below
/// 20 mm. (Before the f64 build of rapier, f32 round-off made the 1 ms run worse than the
/// 2.5 ms one.)
#[test]
fn end_points_converge_as_the_step_shrinks() {
    /// Largest 2.5–1 ms gap of the 60 s end point \[m\] (issue 14).
    const CONVERGED_GAP_M: f64 = 0.02;
    let s = Scenario::named("constant").expect("constant");
    let (coarse, fine) = end_point_gaps(&s, s.config.clone());
    eprintln!("60 s end point: 5–2.5 ms gap {coarse} m, 2.5–1 ms gap {fine} m");
    assert!(
        fine <= coarse && fine < CONVERGED_GAP_M,
        "gaps 5–2.5 ms {coarse} m, 2.5–1 ms {fine} m"
    );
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

/// Under the force reading the seed's drives differ by 30 N (constant) and 50 N (variable):
/// a moment ΔF·B/2 of 19.5 and 32.5 N·m, 1.7 % and 2.8 % of the turning resistance
/// M_r = μ_t W l/4 = 1168 N·m of the soil's isotropic strength. So the vehicle cannot skid
/// round: the heading creeps by a fraction of a radian in the run while the speed reaches
/// the drag law's v∞. (Figure 10's helix under the force reading needed the displacement
/// model's 0.025 lateral calibration, which makes the same drives loop: checked too, so
/// that this test can tell the two apart. docs/simulator.md, "Switching the default shear
/// model".)
#[test]
fn force_reading_figure_10_drives_cannot_overcome_the_turning_resistance() {
    /// Largest heading change in the run \[rad\] (measured 0.23 constant, 0.24 variable).
    const CREEP_MAX_RAD: f64 = 1.0;
    for name in ["constant", "variable"] {
        let s = Scenario::named(name).expect("scenario");
        let c = force_reading(s.config.clone());
        let m_r = wong_turning_moment(&c);
        let dmax = c
            .program(s.left.clone(), s.right.clone())
            .command(s.duration);
        let [fl, fr] = dmax.values();
        assert!((fr - fl) * 0.65 < 0.03 * m_r, "{name}: ΔF {}", fr - fl);
        let traj = simulate(&c, &s.left, &s.right, s.duration, &mut |_| {}).expect("run");
        let last = traj.samples.last().expect("samples").state;
        eprintln!(
            "force reading {name}: θ {} rad, vx {} m/s",
            last.theta.0, last.vx.0
        );
        assert!(
            last.theta.0.abs() < CREEP_MAX_RAD,
            "{name}: θ {}",
            last.theta.0
        );
        // Straight-line speed of the drive sum against the drag and the tracks' internal
        // resistance, R_int = 5 N + 10 N·s/m · V per track (slip below 1 %).
        let k_d = c.water.drag_constant();
        let sum = fl + fr;
        let mut v = (sum / k_d).sqrt();
        for _ in 0..50 {
            v = ((sum - 2.0 * (5.0 + 10.0 * v)) / k_d).sqrt();
        }
        let speed = last.vx.0.hypot(last.vy.0);
        assert!(
            rel_err(speed, v) < 0.05,
            "{name}: speed {speed} vs drag law {v}"
        );
        let old = simulate(
            &displacement(c.clone()),
            &s.left,
            &s.right,
            s.duration,
            &mut |_| {},
        )
        .expect("run");
        let turned = old.samples.last().expect("samples").state.theta.0;
        assert!(
            turned > 2.0 * std::f64::consts::PI,
            "{name}, displacement model: θ {turned}"
        );
    }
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
    // Saturated, the servo pushes at its limit while the belt falls behind (measured over
    // 5–10 s: at +13.3 N in every sample, belt 0.061 m/s). With the 40 kg belt of before
    // commit 1789cb6 the belt rang on the soil's stiff unloading–reloading line (about
    // 150 rad/s) and the servo's one-step (deadbeat) demand swung with it between the
    // limits (at +13.3 N in 73 % of the samples, mean 6.1 N, belt 0.048 m/s); the loop's
    // 118.6 kg of shoes ring slower than the servo's step, so the mean is asserted, which
    // holds for both.
    let want_r = DriveReading::SprocketSpeedDegps.to_si(80.0, dslv_types::Metres(0.15));
    let late: Vec<_> = traj.samples.iter().filter(|x| x.t.0 >= 5.0).collect();
    let n = late.len() as f64;
    let force = late.iter().map(|x| x.drive.right.0).sum::<f64>() / n;
    let at_limit = late
        .iter()
        .filter(|x| (x.drive.right.0 - LIMIT_N).abs() < 1e-9)
        .count() as f64
        / n;
    let belt = late
        .iter()
        .map(|x| x.tracks.expect("telemetry").right.belt_speed.0)
        .sum::<f64>()
        / n;
    eprintln!("saturated servo: mean {force} N, at the limit {at_limit}, belt {belt} m/s");
    assert!(
        force > 0.0 && at_limit > 0.5 && belt < 0.9 * want_r,
        "saturated servo: mean {force} N, at the limit {at_limit}, belt {belt} vs {want_r} m/s"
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

/// The constant drives under the speed reading (50 and 80 deg/s: 0.131 and 0.209 m/s
/// belts). With the soil's isotropic strength the turn is wider than the kinematic 2.82 m
/// and slow (a loop in about 160 s), and the current cannot push the vehicle bodily across
/// the 2336 N of lateral strength; but every contact point is sliding in the turn, so a
/// small force shifts the sliding velocities and the loop drifts with it. Both are checked
/// against the independent steady-state solver: the radius within 15 %, and the loop centre's
/// move over one full turn under the 25 N current against the quasi-steady drift
/// (`steady_turn::loop_drift`). (Figure 10a's 0.45 m drift per loop came from the
/// displacement model's 0.025 lateral calibration.)
#[test]
fn constant_scenario_turns_as_the_steady_solution_and_drifts_with_the_current() {
    /// Tolerance on the radius (issue 14's for steady turns).
    const TURN_REL_TOL: f64 = 0.15;
    /// Tolerance on the drift per loop, relative to its magnitude.
    const DRIFT_REL_TOL: f64 = 0.3;
    let s = Scenario::named("constant").expect("constant");
    assert!(s.config.drive.unit.is_speed(), "the scenario reads speeds");
    let c = &s.config;
    let belts = [
        DriveReading::SprocketSpeedDegps.to_si(50.0, dslv_types::Metres(0.15)),
        DriveReading::SprocketSpeedDegps.to_si(80.0, dslv_types::Metres(0.15)),
    ];
    let problem = turn_problem(c, belts);
    let want = problem.solve().expect("solver");
    let dir = c.water.current_direction_deg.to_radians();
    let force = [
        c.water.current_force_n * dir.cos(),
        c.water.current_force_n * dir.sin(),
    ];
    let drift = crate::steady_turn::loop_drift(&problem, force).expect("drift");
    let turn = 2.0 * std::f64::consts::PI;
    // Past the start-up, two consecutive full turns.
    let from = 0.5;
    let traj = simulate(c, &s.left, &s.right, Seconds(420.0), &mut |_| {}).expect("run");
    let centre = |lo: f64| {
        let seg: Vec<_> = traj
            .samples
            .iter()
            .filter(|x| x.state.theta.0 >= lo && x.state.theta.0 < lo + turn)
            .collect();
        let n = seg.len() as f64;
        [
            seg.iter().map(|x| x.state.x.0).sum::<f64>() / n,
            seg.iter().map(|x| x.state.y.0).sum::<f64>() / n,
        ]
    };
    let end = traj.samples.last().expect("samples").state.theta.0;
    assert!(end > from + 2.0 * turn, "θ {end}");
    let (a, b) = (centre(from), centre(from + turn));
    let moved = [b[0] - a[0], b[1] - a[1]];
    let r = window_radius(&traj, 100.0, 400.0);
    eprintln!(
        "constant: R {r} m (solver {}), sideslip solver {}; loop centre moved {moved:?} m \
         (quasi-steady solver {drift:?})",
        want.radius(),
        want.sideslip()
    );
    assert!(
        rel_err(r, want.radius()) < TURN_REL_TOL,
        "R {r} vs {}",
        want.radius()
    );
    let miss = (moved[0] - drift[0]).hypot(moved[1] - drift[1]);
    assert!(
        drift[1] > 0.0 && miss < DRIFT_REL_TOL * drift[0].hypot(drift[1]),
        "loop centre moved {moved:?} m, solver {drift:?}"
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

/// The strength variation field (`soil.strength_variation` σ on `variation_cell_m` cells):
/// its node values, drawn from rand_distr's `Uniform` on [−√3, √3] per node, give the
/// strength factor 1 + σ·u mean 1 and standard deviation σ over 200 × 200 nodes (within
/// 4 standard errors and 3 %); bilinear between the nodes, one point at a uniformly random
/// place in each cell has mean 1 and standard deviation (2/3)σ (the mean of the squared
/// weights is (2/3)², within 5 %); no factor leaves [1 − √3 σ, 1 + √3 σ]; the same seed
/// gives the same field, another seed another.
#[test]
fn soil_strength_field_has_the_documented_mean_and_standard_deviation() {
    use rand::{RngExt, SeedableRng};
    const NODES: i64 = 200;
    let sigma = 0.3;
    let mut c = SimConfig::default();
    c.soil.strength_variation = sigma;
    c.seed = 7;
    let cell = c.soil.variation_cell_m;
    let sim = Simulator::new(&c).expect("sim");
    let stats = |v: &[f64]| {
        let n = v.len() as f64;
        let mean = v.iter().sum::<f64>() / n;
        let var = v.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (n - 1.0);
        (mean, var.sqrt())
    };
    let nodes: Vec<f64> = (0..NODES * NODES)
        .map(|i| sim.strength_factor_at((i % NODES) as f64 * cell, (i / NODES) as f64 * cell))
        .collect();
    let (mean, std) = stats(&nodes);
    let n = nodes.len() as f64;
    eprintln!("strength field nodes: mean {mean:.5}, std {std:.5} (σ = {sigma})");
    assert!(
        (mean - 1.0).abs() < 4.0 * sigma / n.sqrt(),
        "node mean {mean}"
    );
    assert!(rel_err(std, sigma) < 0.03, "node std {std}");
    let bound = 3f64.sqrt() * sigma;
    assert!(nodes.iter().all(|f| (f - 1.0).abs() <= bound + 1e-12));

    let mut rng = rand::rngs::Xoshiro256PlusPlus::seed_from_u64(3);
    let points: Vec<f64> = (0..NODES * NODES)
        .map(|i| {
            let (ix, iy) = ((i % NODES) as f64, (i / NODES) as f64);
            let (tx, ty): (f64, f64) = (rng.random(), rng.random());
            sim.strength_factor_at((ix + tx) * cell, (iy + ty) * cell)
        })
        .collect();
    let (mean, std) = stats(&points);
    eprintln!(
        "strength field, random points: mean {mean:.5}, std {std:.5} (2σ/3 = {:.5})",
        2.0 * sigma / 3.0
    );
    assert!(
        (mean - 1.0).abs() < 4.0 * sigma / n.sqrt(),
        "point mean {mean}"
    );
    assert!(rel_err(std, 2.0 * sigma / 3.0) < 0.05, "point std {std}");

    let again = Simulator::new(&c).expect("sim");
    c.seed = 8;
    let other = Simulator::new(&c).expect("sim");
    let at = |s: &Simulator| s.strength_factor_at(1.3, -2.7);
    assert_eq!(at(&sim).to_bits(), at(&again).to_bits());
    assert_ne!(at(&sim), at(&other));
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
    let c = quiet();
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
    let seg = window(traj, from, to);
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
    let c = s.config.clone();
    let parked = run(&c, "0", "0", 60.0);
    let (pos, _) = sway(&parked, 30.0, 60.0);
    assert!(pos < PARKED_STD_MAX_M, "parked: position std {pos} m");
    let traj = simulate(&c, &s.left, &s.right, Seconds(15.0), &mut |_| {}).expect("run");
    let (_, vx) = sway(&traj, 8.0, 15.0);
    let (_, vx_old) = sway(
        &simulate(
            &displacement(s.config.clone()),
            &s.left,
            &s.right,
            Seconds(15.0),
            &mut |_| {},
        )
        .expect("run"),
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
    for base in [displacement(quiet()), quiet()] {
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

/// Issue 14, motor and reducer: under the speed reading each track's speed controller
/// applies at most the sprocket torque limit T/r (1133 N) and, at belt speed V, the
/// motor's sprocket power η P/|V| (0.6 × 450 W = 270 W: 540 N at 0.5 m/s). A tight fast
/// turn (belts 0.05 and 0.5 m/s) needs more than that on the outer track, so the power
/// limit binds and the outer belt falls behind; with the power limit lifted the same turn
/// draws more than 270 W (the check can fail).
#[test]
fn motor_force_is_limited_by_torque_and_by_power() {
    /// Relative slack on the limits (round-off).
    const LIMIT_REL_TOL: f64 = 1e-12;
    let run = |c: &SimConfig| {
        let p_out = c.motor.sprocket_power_w();
        let torque = c.drive.servo_max_torque_nm / c.tracks.sprocket_radius_m;
        let mut sim = Simulator::new(c).expect("sim");
        let (mut at_power, mut peak_power, mut worst) = (0usize, 0.0f64, 0.0f64);
        while sim.time().0 < 20.0 {
            let tr = sim.tracks();
            let belts = [tr.left.belt_speed.0, tr.right.belt_speed.0];
            let f = sim.step(speeds(0.05, 0.5)).expect("step");
            for (force, v) in [f.left.0, f.right.0].into_iter().zip(belts) {
                let limit = torque.min(if v != 0.0 {
                    p_out / v.abs()
                } else {
                    f64::INFINITY
                });
                worst = worst.max(force.abs() / limit);
                peak_power = peak_power.max((force * v).abs());
                if limit < torque && (force.abs() - limit).abs() < 1e-9 * limit {
                    at_power += 1;
                }
            }
        }
        (worst, at_power, peak_power, sim.tracks().right.belt_speed.0)
    };
    let c = quiet();
    assert!(rel_err(c.motor.sprocket_power_w(), 270.0) < 1e-12);
    let (worst, at_power, peak, belt) = run(&c);
    eprintln!(
        "motor: largest |F|/limit {worst}, steps at the power limit {at_power}, peak |F V| \
         {peak} W, outer belt after 20 s {belt} m/s"
    );
    assert!(
        worst <= 1.0 + LIMIT_REL_TOL,
        "force over the limit: {worst}"
    );
    assert!(
        at_power > 100,
        "the power limit never bound: {at_power} steps"
    );
    assert!(peak <= 270.0 * (1.0 + LIMIT_REL_TOL), "peak power {peak} W");
    assert!(belt < 0.5, "the saturated belt falls behind: {belt} m/s");
    let mut strong = quiet();
    strong.motor.rated_power_w = 1e6;
    let (_, _, peak, _) = run(&strong);
    assert!(peak > 270.0, "the turn needs more than the motor: {peak} W");
}

/// Issue 14, sensors: with noise on, the recorded samples differ from the truth by Gaussian
/// noise of the configured standard deviations (sample standard deviation within 10 % over
/// 601 samples, mean within 4 standard errors), drawn from the run's seed (same seed, same
/// noise; another seed, other noise) without changing the physics (drives and belt speeds
/// stay the truth's, bit for bit); the encoders quantise the sprocket angle to whole counts.
/// Each noisy sample carries the truth beside it (format version 4), bit for bit the
/// noise-free run's state and sprocket angles. Off by default: the default sensors record
/// the truth, and no truth beside it (version 3).
#[test]
fn sensors_add_seeded_gaussian_noise_and_encoder_quantisation() {
    /// Tolerance on a measured standard deviation (3.4 standard errors at 601 samples).
    const SIGMA_REL_TOL: f64 = 0.1;
    let s = Scenario::named("constant").expect("constant");
    let secs = Seconds(60.0);
    assert!(s.config.sensors.is_exact(), "sensors are off by default");
    let truth = simulate(&s.config, &s.left, &s.right, secs, &mut |_| {}).expect("truth");
    let mut c = s.config.clone();
    c.sensors = SensorParameters {
        position_sigma_m: 0.05,
        heading_sigma_rad: 0.01,
        speed_sigma_mps: 0.02,
        yaw_rate_sigma_radps: 0.005,
        encoder_counts_per_rev: 12,
    };
    let a = simulate(&c, &s.left, &s.right, secs, &mut |_| {}).expect("a");
    let b = simulate(&c, &s.left, &s.right, secs, &mut |_| {}).expect("b");
    assert!(!truth.has_truth() && a.has_truth());
    assert_eq!((truth.meta.format_version, a.meta.format_version), (3, 4));
    assert_eq!(a.format_version().expect("truth on every sample"), 4);
    assert_eq!(a.samples, b.samples, "same seed, same noise");
    let mut other = c.clone();
    other.seed += 1;
    let o = simulate(&other, &s.left, &s.right, secs, &mut |_| {}).expect("other");
    assert_ne!(
        a.samples[10].state, o.samples[10].state,
        "another seed, other noise"
    );
    type Channel = fn(&dslv_types::VehicleState) -> f64;
    let channels: [(&str, Channel, f64); 6] = [
        ("x", |s| s.x.0, 0.05),
        ("y", |s| s.y.0, 0.05),
        ("theta", |s| s.theta.0, 0.01),
        ("vx", |s| s.vx.0, 0.02),
        ("vy", |s| s.vy.0, 0.02),
        ("omega", |s| s.omega.0, 0.005),
    ];
    for (name, get, sigma) in channels {
        let err: Vec<f64> = a
            .samples
            .iter()
            .zip(&truth.samples)
            .map(|(m, t)| get(&m.state) - get(&t.state))
            .collect();
        let n = err.len() as f64;
        let mean = err.iter().sum::<f64>() / n;
        let std = (err.iter().map(|e| (e - mean).powi(2)).sum::<f64>() / (n - 1.0)).sqrt();
        assert!(
            rel_err(std, sigma) < SIGMA_REL_TOL,
            "{name}: std {std} vs {sigma}"
        );
        assert!(mean.abs() < 4.0 * sigma / n.sqrt(), "{name}: mean {mean}");
    }
    let count = 2.0 * std::f64::consts::PI / (12.0 * c.motor.reduction_ratio);
    for (m, t) in a.samples.iter().zip(&truth.samples) {
        assert_eq!(m.drive, t.drive, "t = {}: the physics is unchanged", m.t.0);
        let (mt, tt) = (m.tracks.expect("telemetry"), t.tracks.expect("telemetry"));
        let recorded = m.truth.expect("a noisy sample carries its truth");
        assert_eq!(recorded.state, t.state, "t = {}", m.t.0);
        assert_eq!(recorded.sprocket_angle_left, tt.left.sprocket_angle);
        assert_eq!(recorded.sprocket_angle_right, tt.right.sprocket_angle);
        assert_eq!(mt.right.belt_speed, tt.right.belt_speed);
        for (ma, ta) in [
            (mt.left.sprocket_angle.0, tt.left.sprocket_angle.0),
            (mt.right.sprocket_angle.0, tt.right.sprocket_angle.0),
        ] {
            let counts = ma / count;
            assert!(
                (counts - counts.round()).abs() < 1e-6,
                "{ma} is not whole counts"
            );
            assert!(ta - ma >= 0.0 && ta - ma < count, "{ta} read as {ma}");
        }
    }
}

/// Issue 14: the 2:1 prototype is in air by default, as the seed tested it: its tracks carry
/// the full weight 200 kg × g = 1961.33 N, the Bekker sinkage on the sandy loam is
/// z0 = (p/(k_c/b + k_φ))^(1/n) with p = W/(2bl), no water force does work (no drag, no
/// current), and the `prototype` scenario turns. The underwater variant keeps the seed soil,
/// the submerged weight 61.3 N and the drag.
#[test]
fn prototype_is_in_air_by_default_with_an_underwater_variant() {
    let air = SimConfig::prototype();
    let w = 200.0 * crate::config::G;
    let sim = Simulator::new(&air).expect("sim");
    let total: f64 = sim.normal_loads().iter().sum();
    assert!(rel_err(total, w) < 1e-12, "Σ normal {total} vs {w}");
    let (b, l) = (0.15, 1.0);
    let p = w / (2.0 * b * l);
    let z0 = (p / (5.27e3 / b + 1515.04e3)).powf(1.0 / 0.7);
    assert!(rel_err(z0, 0.405e-3) < 5e-3, "{z0}");
    let z = sim.tracks().left.sinkage.0;
    assert!(rel_err(z, z0) < 1e-9, "sinkage {z} vs {z0}");
    let s = Scenario::named("prototype").expect("prototype");
    assert_eq!(s.config, air, "the scenario runs the in-air prototype");
    let prog = program(&s.config, &s);
    let mut sim = Simulator::new(&s.config).expect("sim");
    while sim.time().0 < 20.0 {
        sim.step(prog.command(sim.time())).expect("step");
    }
    let e = sim.energy();
    assert!(e.drag == 0.0 && e.current == 0.0, "{e:?}");
    let st = sim.state();
    assert!(st.theta.0 > 0.1 && st.vx.0 > 0.05, "{st:?}");
    let wet = SimConfig::prototype_underwater();
    assert_eq!(wet.soil, SoilParameters::seed());
    assert!(rel_err(wet.vehicle.submerged_weight_n, 61.3125) < 1e-12);
    assert!(wet.water.drag_constant() > 0.0 && wet.water.current_force_n > 0.0);
}

// Moving track shoes (issue 14, `tracks.shoes = "moving"`).

/// `config` with the shoes riding on their belts (`ShoeMotion::Moving`, the default since
/// commit 1789cb6; named where a test is about the moving shoes themselves).
fn moving(mut config: SimConfig) -> SimConfig {
    config.tracks.shoes = ShoeMotion::Moving;
    config
}

/// `config` with the shoes welded to the hull (`ShoeMotion::Welded`, the former default):
/// the tests below check the welded model against the same references as the default's.
fn welded(mut config: SimConfig) -> SimConfig {
    config.tracks.shoes = ShoeMotion::Welded;
    config
}

/// Moving shoes: rapier places every shoe body where the force field takes it, the belt
/// body's joint coordinate is the belt's offset, which stays within half a spacing of the
/// stations (the shoes are recycled from the rear to the front), and on a straight run at
/// slip i each shoe's shear displacement is its own contact history from the entry edge,
/// j = i·(l/2 − x) (Wong), to within the one step's travel by which a recycled shoe may
/// enter behind the edge: both for the displacement model's j and the sliding-velocity
/// model's slip path.
#[test]
fn moving_shoes_ride_on_the_belt_and_carry_their_own_contact_history() {
    /// Agreement of rapier's shoe positions with the force field's \[m\].
    const POSITION_TOL_M: f64 = 1e-9;
    let (belt, i) = (0.5, 0.1);
    for base in [displacement(moving(quiet())), moving(quiet())] {
        let mut c = base.clone();
        c.water.drag_coefficient = 0.0;
        let mut sim = Simulator::new(&c).expect("sim");
        sim.set_belt_modes(BeltMode::Held(belt), BeltMode::Held(belt));
        sim.hold_body_velocity(belt * (1.0 - i), 0.0, 0.0);
        let spacing = c.tracks.contact_length_m / c.tracks.shoes_per_track as f64;
        let steps = (6.0 / sim.dt().0) as usize;
        for step in 0..steps {
            sim.step(idle()).expect("step");
            if step % 37 == 0 {
                for (rapier, field) in sim.shoe_positions() {
                    assert!(
                        (rapier - field).abs() < POSITION_TOL_M,
                        "step {step}: rapier x {rapier} m, force field x {field} m"
                    );
                }
                for (offset, coord) in sim.belt_offsets() {
                    assert!(
                        (offset - coord).abs() < POSITION_TOL_M,
                        "{offset} vs {coord}"
                    );
                    assert!(offset.abs() <= 0.5 * spacing, "offset {offset} m");
                }
            }
        }
        let half = 0.5 * c.tracks.contact_length_m;
        let tol = i * belt * sim.dt().0 + 1e-9;
        for (x, j, path) in sim.shoe_histories() {
            let want = i * (half - x);
            let got = match c.soil.shear_model {
                ShearModel::Displacement => {
                    assert!(j[1].abs() < 1e-12, "no lateral slip: {j:?}");
                    -j[0]
                }
                ShearModel::SlidingVelocity => path,
            };
            assert!(
                (got - want).abs() < tol,
                "{:?}: x {x} m: j {got} m vs i(l/2 − x) = {want} m",
                c.soil.shear_model
            );
        }
    }
}

/// Welded shoes (the former default, `ShoeMotion::Welded`) meet Wong's thrust–slip curve within 2 % with 24 shoes per track.
#[test]
fn welded_shoes_thrust_versus_slip_matches_wong_within_two_percent() {
    let soil = SoilParameters::seed();
    for i in [0.001, 0.0025, 0.005, 0.01, 0.02, 0.05, 0.1, 0.2, 0.5, 1.0] {
        let want = soil.wong_thrust(1.2, 490.5, 2.0, i);
        let got = rig_thrust_of(welded(quiet()), i);
        eprintln!("welded shoes, i = {i}: {got:.1} N vs Wong {want:.1} N");
        assert!(
            rel_err(got, want) < THEORY_REL_TOL,
            "i = {i}: sim {got:.1} N, Wong {want:.1} N"
        );
    }
}

/// Welded shoes, issue 14's validations 1 and 2: the pivot turn's soil moment within 25 %
/// of Wong's M_r, and steady turns at three belt-speed ratios against the independent
/// steady-turn solver, the radius within 15 % and the sideslip within 20 %. The turns use
/// 64 shoes: the welded shoes' advected histories are smeared by the upwind scheme, and
/// with the default 24 the sideslip of the 0.1/0.4 m/s turn is −8.12 mrad against the
/// solver's −6.17 (+32 %; the moving shoes' own histories give −6.80 with 24).
#[test]
fn welded_shoes_pivot_and_steady_turns_match_wong() {
    const PIVOT_REL_TOL: f64 = 0.25;
    const TURN_REL_TOL: f64 = 0.15;
    /// The sideslip is 2–8 mrad, a small difference of lateral forces.
    const SIDESLIP_REL_TOL: f64 = 0.20;
    let c = welded(quiet());
    let m_r = wong_turning_moment(&c);
    let v = 50f64.to_radians() * c.tracks.sprocket_radius_m;
    let [fl, fr, omega] = held_means(&c, speeds(-v, v), 20.0, 30.0);
    let yaw_drag = c.water.yaw_drag_nms2 * omega.abs() * omega;
    let moment = (fr - fl) * 0.5 * c.tracks.centre_distance_m - yaw_drag;
    eprintln!("welded shoes, pivot: soil moment {moment} N·m (ω {omega} rad/s), Wong {m_r}");
    assert!(
        omega > 0.0 && rel_err(moment, m_r) < PIVOT_REL_TOL,
        "{moment} vs {m_r}"
    );

    let mut strong = c.clone();
    strong.drive.servo_max_torque_nm = 1e5;
    strong.motor.rated_power_w = 1e6;
    strong.tracks.shoes_per_track = 64;
    let outer = 0.4;
    let mut fails = Vec::new();
    for inner in [0.3, 0.2, 0.1] {
        let classic = turn_problem(&strong, [inner, outer]);
        let want = classic.solve().expect("solver converges");
        let hyst = crate::steady_turn::TurnProblem {
            unloading_ratio: Some(strong.soil.shear_unloading_ratio),
            ..classic
        }
        .solve()
        .expect("solver converges");
        let [u, v, omega] = servo_turn(&strong, inner, outer);
        let (r, beta) = (u / omega, v.atan2(u));
        eprintln!(
            "welded shoes (64), turn {inner}/{outer} m/s: R {r:.4} m (Wong {:.4}), sideslip \
             {beta:.5} rad (with unloading {:.5})",
            want.radius(),
            hyst.sideslip()
        );
        if rel_err(r, want.radius()) > TURN_REL_TOL
            || rel_err(beta, hyst.sideslip()) > SIDESLIP_REL_TOL
        {
            fails.push((inner, r, beta, want.radius(), hyst.sideslip()));
        }
    }
    assert!(fails.is_empty(), "{fails:?}");
}

/// Welded shoes, issue 14's validations 3 and 5: the parked vehicle settles under the
/// current (position std over 30–60 s below 1 mm), the start-up rocking of `constant` has
/// decayed by 8 s (vx std over 8–15 s below 0.01 m/s), and driving up a 10° slope costs
/// W sin α (85.2 N) more track force within 30 %.
#[test]
fn welded_shoes_settle_decay_and_climb_as_the_moving_ones() {
    const PARKED_STD_MAX_M: f64 = 1e-3;
    const START_UP_STD_MAX_MPS: f64 = 0.01;
    const SLOPE_REL_TOL: f64 = 0.30;
    let s = Scenario::named("constant").expect("constant");
    let c = welded(s.config.clone());
    let parked = run(&c, "0", "0", 60.0);
    let (pos, _) = sway(&parked, 30.0, 60.0);
    let traj = simulate(&c, &s.left, &s.right, Seconds(15.0), &mut |_| {}).expect("run");
    let (_, vx) = sway(&traj, 8.0, 15.0);
    eprintln!("welded shoes: parked position std {pos} m; start-up vx std {vx} m/s");
    assert!(pos < PARKED_STD_MAX_M, "parked: position std {pos} m");
    assert!(vx < START_UP_STD_MAX_MPS, "start-up: vx std {vx} m/s");

    let flat = welded(quiet());
    let mut up = flat.clone();
    up.terrain.slope_deg = 10.0;
    let v = 0.2;
    let total = |c: &SimConfig| {
        let [fl, fr, _] = held_means(c, speeds(v, v), 20.0, 30.0);
        fl + fr
    };
    let want = up.vehicle.submerged_weight_n * 10f64.to_radians().sin();
    let extra = total(&up) - total(&flat);
    eprintln!("welded shoes, slope: extra force {extra} N vs W sin 10° = {want} N");
    assert!(
        rel_err(extra, want) < SLOPE_REL_TOL,
        "extra {extra} N vs {want} N"
    );
}

/// Welded shoes, energy: over 30 s of `constant` read as forces, ΔKE = drive − internal −
/// soil + drag + current within 1 % of the drive work.
#[test]
fn welded_shoes_energy_balances_within_one_percent() {
    let s = Scenario::named("constant").expect("constant");
    let c = welded(force_reading(s.config.clone()));
    let p = program(&c, &s);
    let mut sim = Simulator::new(&c).expect("sim");
    let e0 = sim.kinetic_energy();
    while sim.time().0 < 30.0 {
        sim.step(p.command(sim.time())).expect("step");
    }
    let e = sim.energy();
    let ke = sim.kinetic_energy() - e0;
    let budget = e.drive - e.internal - e.soil + e.drag + e.current;
    eprintln!("welded shoes: ΔKE {ke} J vs budget {budget} J ({e:?})");
    assert!(e.drive > 100.0, "{e:?}");
    assert!(
        (ke - budget).abs() < ENERGY_REL_TOL * e.drive,
        "ΔKE {ke} vs budget {budget}: {e:?}"
    );
}

/// Welded shoes, issue 14's validation 4: the 60 s end points of `constant` at dt = 5, 2.5
/// and 1 ms approach each other (the 2.5–1 ms gap no larger than the 5–2.5 ms one, and
/// below 20 mm).
#[test]
fn welded_shoes_end_points_converge_as_the_step_shrinks() {
    const CONVERGED_GAP_M: f64 = 0.02;
    let s = Scenario::named("constant").expect("constant");
    let (coarse, fine) = end_point_gaps(&s, welded(s.config.clone()));
    eprintln!("welded shoes, 60 s end point: 5–2.5 ms gap {coarse} m, 2.5–1 ms gap {fine} m");
    assert!(
        fine <= coarse && fine < CONVERGED_GAP_M,
        "gaps 5–2.5 ms {coarse} m, 2.5–1 ms {fine} m"
    );
}

/// Terrain memory (`terrain.memory_cell_m`): the 2:1 prototype in air (sinkage 0.405 mm)
/// drives 3 m forwards over virgin soil, where each track's compaction resistance is
/// Bekker's R_c = b k z0^(n+1)/(n+1), then 2 m back over its own rut, which rebounded to
/// z0(1 − r_s) and reloads along RecurDyn's unloading–reloading line: ½ b p r_s z0, the
/// fraction ½ r_s (n + 1) = 4.25 % of the first pass's (r_s = `soil.sinkage_ratio` 0.05,
/// n = 0.7). Without memory the second pass costs what the first did.
#[test]
fn terrain_memory_makes_a_second_pass_over_the_rut_reload_disturbed_soil() {
    /// Agreement with the closed forms (the stations sample the cells exactly once the
    /// whole track is on virgin soil or on the rut).
    const MEMORY_REL_TOL: f64 = 1e-9;
    let mut c = SimConfig::prototype();
    c.terrain.memory_cell_m = 0.05;
    let t = &c.tracks;
    let p = c.vehicle.submerged_weight_n / (2.0 * t.shoe_width_m * t.contact_length_m);
    let z0 = c.soil.sinkage(p, t.shoe_width_m);
    let first = c.soil.compaction_resistance(p, t.shoe_width_m);
    let second = 0.5 * t.shoe_width_m * p * c.soil.sinkage_ratio * z0;
    assert!(rel_err(second / first, 0.5 * 0.05 * 1.7) < 1e-9);
    let pass = |c: &SimConfig| {
        let speed = 0.3;
        let mut sim = Simulator::new(c).expect("sim");
        sim.set_belt_modes(BeltMode::Held(speed), BeltMode::Held(speed));
        sim.hold_body_velocity(speed, 0.0, 0.0);
        while sim.time().0 < 10.0 {
            sim.step(idle()).expect("step");
        }
        let out = (sim.compactions(), sim.tracks().left.sinkage.0);
        sim.set_belt_modes(BeltMode::Held(-speed), BeltMode::Held(-speed));
        sim.hold_body_velocity(-speed, 0.0, 0.0);
        while sim.time().0 < 10.0 + 2.0 / speed {
            sim.step(idle()).expect("step");
        }
        (out, (sim.compactions(), sim.tracks().left.sinkage.0))
    };
    let ((out, z_out), (back, z_back)) = pass(&c);
    eprintln!(
        "terrain memory: compaction per track {out:?} N forwards (Bekker {first} N), {back:?} N \
         back over the rut (reloading {second} N); sinkage {z_out} / {z_back} m (z0 {z0})"
    );
    for (got, want) in [
        (out[0], first),
        (out[1], first),
        (back[0], second),
        (back[1], second),
    ] {
        assert!(rel_err(got, want) < MEMORY_REL_TOL, "{got} N vs {want} N");
    }
    assert!(rel_err(z_out, z0) < MEMORY_REL_TOL && rel_err(z_back, z0) < MEMORY_REL_TOL);
    c.terrain.memory_cell_m = 0.0;
    let ((out, _), (back, _)) = pass(&c);
    assert!(rel_err(out[0], first) < MEMORY_REL_TOL && rel_err(back[0], first) < MEMORY_REL_TOL);
}

/// Bulldozing (`soil.bulldozing`), the closed form: on the seed soil (c = 1.72 kPa, φ = 29°,
/// γ_s = 8 kN/m³) at a sinkage of 10 mm Wong's 0.67 c z K_pc + 0.5 z² γ_s K_pγ, worked by
/// hand with the tabulated bearing capacity factors at 29° (N_c = 27.86, N_q = 16.44, Vesić's
/// N_γ = 19.34: K_pc = (27.86 − 0.5543) × 0.7650 = 20.888, K_pγ = (2 × 19.34/0.5543 + 1) ×
/// 0.7650 = 54.144), is 240.71 + 21.66 = 262.37 N/m; it grows as z + z² (zero at z = 0, and
/// no negative sinkage), and at φ = 0 (a purely cohesive clay) the factors stay finite,
/// N_c = π + 2, K_pγ = 9.
#[test]
fn bulldozing_resistance_matches_wongs_formula_worked_by_hand() {
    /// The hand computation's rounding of the tabulated factors (4 significant digits).
    const HAND_REL_TOL: f64 = 1e-4;
    let seed = SoilParameters::seed();
    assert_eq!(seed.unit_weight_n_m3, 8000.0);
    let (n_c, n_q, n_g) = seed.bearing_capacity_factors();
    // To the table's two decimals.
    assert!(
        (n_c - 27.86).abs() < 0.005 && (n_q - 16.44).abs() < 0.005 && (n_g - 19.34).abs() < 0.005,
        "{n_c} {n_q} {n_g}"
    );
    let r = seed.bulldozing_resistance(0.01);
    eprintln!("bulldozing, seed soil at z = 10 mm: {r} N/m (hand 262.37 N/m)");
    assert!(rel_err(r, 262.37) < HAND_REL_TOL, "{r} N/m");
    assert_eq!(seed.bulldozing_resistance(0.0), 0.0);
    assert_eq!(seed.bulldozing_resistance(-0.01), 0.0);
    let clay = SoilParameters {
        friction_angle_deg: 0.0,
        cohesion_pa: 3000.0,
        unit_weight_n_m3: 4000.0,
        ..SoilParameters::deep_sea()
    };
    let (n_c, n_q, n_g) = clay.bearing_capacity_factors();
    assert!(rel_err(n_q, 1.0) < 1e-12 && n_g == 0.0, "{n_q} {n_g}");
    assert!(rel_err(n_c, std::f64::consts::PI + 2.0) < 1e-12, "{n_c}");
    let want = 0.67 * 3000.0 * 0.01 * (std::f64::consts::PI + 2.0) + 0.5 * 1e-4 * 4000.0 * 9.0;
    assert!(rel_err(clay.bulldozing_resistance(0.01), want) < 1e-12);
    // Near φ = 0 the cotangent form joins the limit.
    let tiny = SoilParameters {
        friction_angle_deg: 1e-4,
        ..clay.clone()
    };
    assert!(rel_err(tiny.bulldozing_resistance(0.01), want) < 1e-5);
}

/// A pivot turn with the sprockets at ∓50 deg/s: the track-force moment (F_r − F_l)·B/2
/// \[N·m\] and the yaw rate \[rad/s\], means over 10–20 s.
fn pivot_moment(c: &SimConfig) -> (f64, f64) {
    let v = 50f64.to_radians() * c.tracks.sprocket_radius_m;
    let [fl, fr, omega] = held_means(c, speeds(-v, v), 10.0, 20.0);
    ((fr - fl) * 0.5 * c.tracks.centre_distance_m, omega)
}

/// `config` with Wong's bulldozing resistance on.
fn bulldozing(mut config: SimConfig) -> SimConfig {
    config.soil.bulldozing = true;
    config
}

/// Bulldozing, in the simulator: the 2:1 prototype in air on the sandy loam (sinkage
/// z0 = 0.405 mm, c = 1.72 kPa, φ = 29°, γ_s = 15 kN/m³) held sliding sideways at 0.1 m/s
/// with the belts stopped: the bulldozing adds, on each track, l(0.67 c z0 K_pc + 0.5 z0²
/// γ_s K_pγ) (Wong; 9.8 N) against the sliding, on top of the same shear, for the welded and
/// the moving shoes and with terrain memory (virgin soil: the same sinkage).
#[test]
fn bulldozing_adds_wongs_resistance_against_sideways_sliding() {
    /// Agreement with the closed form (a Coulomb force: the whole resistance while sliding).
    const BULLDOZING_REL_TOL: f64 = 1e-9;
    let proto = SimConfig::prototype();
    let mut memory = proto.clone();
    memory.terrain.memory_cell_m = 0.05;
    for base in [proto.clone(), welded(proto), memory] {
        let t = &base.tracks;
        let p = base.vehicle.submerged_weight_n / (2.0 * t.shoe_width_m * t.contact_length_m);
        let z0 = base.soil.sinkage(p, t.shoe_width_m);
        assert!(rel_err(z0, 0.405e-3) < 2e-3, "{z0}");
        let v = 0.1;
        let want = t.contact_length_m * base.soil.bulldozing_resistance(z0);
        let lateral = |c: &SimConfig| {
            let mut sim = Simulator::new(c).expect("sim");
            sim.set_belt_modes(BeltMode::Held(0.0), BeltMode::Held(0.0));
            sim.hold_body_velocity(0.0, -v, 0.0);
            while sim.time().0 < 2.0 {
                sim.step(idle()).expect("step");
            }
            sim.lateral_forces()
        };
        let (with, without) = (lateral(&bulldozing(base.clone())), lateral(&base));
        eprintln!(
            "bulldozing ({:?}, memory {} m): lateral soil force per track {with:?} N with, \
             {without:?} N without; Wong {want} N per track",
            base.tracks.shoes, base.terrain.memory_cell_m
        );
        for i in 0..2 {
            let extra = with[i] - without[i];
            assert!(
                rel_err(extra, want) < BULLDOZING_REL_TOL,
                "{extra} N vs {want} N"
            );
        }
    }
}

/// Bulldozing in a pivot turn (the 2:1 prototype in air, sprockets at ∓50 deg/s): every
/// contact point slides sideways at about Ωx, so the side faces resist with about
/// Σ l/N R'|x| = R' l²/2 (R' Wong's resistance per unit length at z0: 4.9 N·m on the soil's
/// 324 N·m), and the track-force moment (F_right − F_left)·B/2 grows. It grows by less than
/// R' l²/2: the shear stays at its strength, so the larger longitudinal stress the tracks
/// need turns it away from the lateral. The extra moment is checked against the
/// independent steady-turn solver (Wong's analysis with unloading–reloading, with and
/// without R'), and it must exceed half of R' l²/2. With bulldozing off the default
/// outputs do not depend on the bulldozing parameters, bit for bit (the off switch skips the
/// term: the datasets made before it are unchanged).
#[test]
fn bulldozing_adds_its_moment_to_a_pivot_turn_and_is_off_by_default() {
    /// The extra moment against the steady solver's (measured 0.4 % apart; the moments
    /// themselves agree within 1.5 %).
    const PIVOT_EXTRA_REL_TOL: f64 = 0.05;
    let c = SimConfig::prototype();
    let v = 50f64.to_radians() * c.tracks.sprocket_radius_m;
    let ((with, w_with), (without, w_without)) =
        (pivot_moment(&bulldozing(c.clone())), pivot_moment(&c));
    let t = &c.tracks;
    let p = c.vehicle.submerged_weight_n / (2.0 * t.shoe_width_m * t.contact_length_m);
    let z0 = c.soil.sinkage(p, t.shoe_width_m);
    let r = c.soil.bulldozing_resistance(z0);
    let upper = r * t.contact_length_m.powi(2) / 2.0;
    let solver = |bulldozing: f64| {
        let p = crate::steady_turn::TurnProblem {
            unloading_ratio: Some(c.soil.shear_unloading_ratio),
            bulldozing,
            ..turn_problem(&c, [-v, v])
        };
        let s = p.solve().expect("steady pivot");
        // Σ x F_y: the moment the tracks' longitudinal forces balance (no yaw drag in air).
        (p.soil(s.u, s.v, s.omega)[3], s.omega)
    };
    let ((s_with, sw_with), (s_without, sw_without)) = (solver(r), solver(0.0));
    let (extra, want) = (with - without, s_without - s_with);
    eprintln!(
        "bulldozing, prototype pivot: moment {with} N·m (ω {w_with}) with, {without} N·m \
         (ω {w_without}) without: extra {extra} N·m; solver {s_with} (ω {sw_with}) and \
         {s_without} N·m (ω {sw_without}): extra {want} N·m; R' l²/2 = {upper} N·m"
    );
    assert!(w_with > 0.0 && w_without > 0.0, "{w_with} {w_without}");
    assert!(
        extra > 0.5 * upper && extra < upper,
        "extra {extra} N·m, R' l²/2 {upper}"
    );
    assert!(
        rel_err(extra, want) < PIVOT_EXTRA_REL_TOL,
        "extra {extra} N·m vs the solver's {want} N·m"
    );

    // Off by default, in every built-in soil and vehicle.
    for soil in [
        SoilParameters::seed(),
        SoilParameters::deep_sea(),
        SoilParameters::sandy_loam(),
    ] {
        assert!(!soil.bulldozing, "{}", soil.name);
    }
    for name in Scenario::NAMES {
        assert!(
            !Scenario::named(name).expect(name).config.soil.bulldozing,
            "{name}"
        );
    }
    // Off, the unit weight (what only the bulldozing reads) changes no output bit.
    for name in ["constant", "prototype"] {
        let s = Scenario::named(name).expect(name);
        let mut other = s.config.clone();
        other.soil.unit_weight_n_m3 *= 3.0;
        let run = |c: &SimConfig| {
            crate::simulate(c, &s.left, &s.right, Seconds(10.0), &mut |_| {}).expect("run")
        };
        assert_eq!(run(&s.config).samples, run(&other).samples, "{name}");
    }
}

/// Bulldozing never reverses the sliding: on a soil with no shear strength (c = 0, φ = 0)
/// but a huge unit weight (10⁹ N/m³: Wong's resistance l·0.5 z0² γ_s K_pγ ≈ 10⁵ N per track,
/// 10⁴ times what stops the hull in one step), the prototype launched sideways at 0.2 m/s
/// stops without swinging back, and while it slides it decelerates at no more than a
/// stop within one step; the yaw stays zero (symmetric).
#[test]
fn bulldozing_stops_a_sideways_slide_without_reversing_it() {
    let mut c = bulldozing(SimConfig::prototype());
    c.soil.cohesion_pa = 0.0;
    c.soil.friction_angle_deg = 0.0;
    c.soil.unit_weight_n_m3 = 1e9;
    let mut sim = Simulator::new(&c).expect("sim");
    sim.set_belt_modes(BeltMode::Held(0.0), BeltMode::Held(0.0));
    sim.set_body_velocity(0.0, 0.2, 0.0);
    let mut last = 0.2;
    for step in 0..400 {
        sim.step(idle()).expect("step");
        let st = sim.state();
        assert!(
            st.vy.0 >= -1e-12 && st.vy.0 <= last + 1e-12,
            "step {step}: vy {} m/s after {last} m/s",
            st.vy.0
        );
        assert!(st.omega.0.abs() < 1e-9, "ω {}", st.omega.0);
        last = st.vy.0;
    }
    eprintln!("bulldozing, sideways launch: vy {last} m/s after 2 s");
    assert!(last < 1e-3, "still sliding at {last} m/s");
}

/// Writes `field` to a height-field file in the temporary folder, named for the test
/// (`name`) and this process, and returns its path.
fn height_field_file(name: &str, field: &HeightField) -> TempFile {
    let file = TempFile::named(name);
    std::fs::write(&file.0, field.to_text()).expect("write the height field");
    file
}

/// A file in the temporary folder, named for the test and this process, removed when
/// dropped.
struct TempFile(std::path::PathBuf);

impl TempFile {
    fn named(name: &str) -> Self {
        Self(std::env::temp_dir().join(format!("dslv-sim-{}-{name}.csv", std::process::id())))
    }
}

impl Drop for TempFile {
    fn drop(&mut self) {
        let _ = std::fs::remove_file(&self.0);
    }
}

/// A grid of `cell` \[m\] cells over x in `xs`, y in `ys` \[m\] with the heights z(x, y).
fn height_grid(xs: [f64; 2], ys: [f64; 2], cell: f64, z: impl Fn(f64, f64) -> f64) -> HeightField {
    let nodes = |r: [f64; 2]| ((r[1] - r[0]) / cell).round() as usize + 1;
    let rows = (0..nodes(ys))
        .map(|i| {
            (0..nodes(xs))
                .map(|j| z(xs[0] + j as f64 * cell, ys[0] + i as f64 * cell))
                .collect()
        })
        .collect();
    HeightField::new([xs[0], ys[0]], cell, rows).expect("a valid grid")
}

/// Largest difference of any state between two runs of the same length.
fn largest_state_gap(a: &Trajectory, b: &Trajectory) -> f64 {
    assert_eq!(a.len(), b.len());
    a.samples
        .iter()
        .zip(&b.samples)
        .flat_map(|(p, q)| {
            p.state
                .to_array()
                .into_iter()
                .zip(q.state.to_array())
                .map(|(x, y)| (x - y).abs())
        })
        .fold(0.0, f64::max)
}

/// Height fields (`terrain.height_field`): a grid that is the plane of a 10° slope (rising
/// towards +X, and towards +Y) reproduces the plane-slope run driving up it and across it:
/// the plane fitted to the heights under the stations is the slope, so the pull, the normal
/// load and its transfer are the plane's to round-off. Both shear models, 30 s at 0.2 m/s.
#[test]
fn height_field_plane_reproduces_the_plane_slope_up_and_across() {
    /// Largest state difference allowed over the run \[m, rad, m/s, rad/s\] (round-off of
    /// the fit and of sin(atan(tan α)) against sin α).
    const PLANE_GRID_TOL: f64 = 1e-9;
    let degps = (0.2f64 / 0.15).to_degrees().to_string();
    let t = 10f64.to_radians().tan();
    for (azimuth, name) in [(0.0, "up"), (90.0, "across")] {
        let (s, c) = f64::to_radians(azimuth).sin_cos();
        let grid = height_grid([-10.0, 20.0], [-10.0, 10.0], 0.5, |x, y| {
            -30.0 + t * (c * x + s * y)
        });
        for base in [quiet(), displacement(quiet())] {
            let mut plane = base.clone();
            plane.terrain.slope_deg = 10.0;
            plane.terrain.slope_azimuth_deg = azimuth;
            let mut field = base.clone();
            let file = height_field_file(&format!("plane-{name}"), &grid);
            field.terrain.height_field = Some(file.0.clone());
            let (a, b) = (
                run(&plane, &degps, &degps, 30.0),
                run(&field, &degps, &degps, 30.0),
            );
            let gap = largest_state_gap(&a, &b);
            let end = a.samples.last().expect("samples").state;
            eprintln!(
                "height field plane {name} ({:?}): largest state gap {gap:e} over 30 s; \
                 end ({}, {}) m",
                base.soil.shear_model, end.x.0, end.y.0
            );
            assert!(gap < PLANE_GRID_TOL, "{name}: gap {gap}");
        }
    }
}

/// A level height field (at any depth), and one the vehicle never reaches (beyond its
/// corner every station reads the corner's height), give the flat default's run bit for bit.
#[test]
fn level_or_distant_height_field_is_the_flat_default_bit_for_bit() {
    let s = Scenario::named("constant").expect("constant");
    let flat = simulate(&s.config, &s.left, &s.right, Seconds(20.0), &mut |_| {}).expect("run");
    let level = height_grid([-20.0, 20.0], [-20.0, 20.0], 1.0, |_, _| -4512.25);
    let far = height_grid([100.0, 110.0], [100.0, 110.0], 0.5, |x, y| {
        0.2 * x - 0.1 * y
    });
    for (name, grid) in [("level", level), ("distant", far)] {
        let mut c = s.config.clone();
        let file = height_field_file(name, &grid);
        c.terrain.height_field = Some(file.0.clone());
        let got = simulate(&c, &s.left, &s.right, Seconds(20.0), &mut |_| {}).expect("run");
        assert_eq!(got.samples, flat.samples, "{name}");
    }
}

/// A bumpy height field (a 10° tilt towards +Y with bumps of ±0.1 m every 3 m): driving
/// along +X the vehicle stays finite and is pulled downhill (−Y), as on the plane, while
/// the normal load never exceeds the weight.
#[test]
fn bumpy_height_field_stays_finite_and_pulls_the_vehicle_downhill() {
    /// Least downhill drift over 30 s \[m\] (the plane slope across: 7.5 mm).
    const DRIFT_MIN_M: f64 = 0.005;
    let t = 10f64.to_radians().tan();
    let bumps = height_grid([-10.0, 20.0], [-10.0, 10.0], 0.25, |x, y| {
        t * y
            + 0.1
                * (std::f64::consts::TAU * x / 3.0).sin()
                * (std::f64::consts::TAU * y / 3.0).cos()
    });
    let mut c = quiet();
    let file = height_field_file("bumps", &bumps);
    c.terrain.height_field = Some(file.0.clone());
    let degps = (0.2f64 / 0.15).to_degrees().to_string();
    let traj = run(&c, &degps, &degps, 30.0);
    assert!(traj.samples.iter().all(|x| x.state.is_finite()));
    let end = traj.samples.last().expect("samples").state;
    eprintln!(
        "bumpy height field: end ({}, {}) m, θ {} rad",
        end.x.0, end.y.0, end.theta.0
    );
    assert!(end.y.0 < -DRIFT_MIN_M, "y {} m", end.y.0);
    assert!(end.x.0 > 5.0, "x {} m", end.x.0);
    let mut sim = Simulator::new(&c).expect("sim");
    for _ in 0..400 {
        sim.step(speeds(0.2, 0.2)).expect("step");
        let total: f64 = sim.normal_loads().iter().sum();
        assert!(
            total <= c.vehicle.submerged_weight_n * (1.0 + 1e-12),
            "{total}"
        );
        assert!(total > 0.9 * c.vehicle.submerged_weight_n, "{total}");
    }
}

/// Every bad height-field input is a typed error: a missing file names it; a malformed one
/// names the file and the line (the file format's own cases are in terrain.rs); a height
/// field together with a plane slope is a config error naming `terrain.slope_deg`; an
/// empty path names `terrain.height_field`.
#[test]
fn bad_height_fields_are_typed_errors() {
    let mut c = SimConfig::default();
    c.terrain.height_field = Some("/no/such/dslv/terrain.csv".into());
    let e = Simulator::new(&c).expect_err("missing");
    assert!(
        matches!(&e, SimError::Io { path, .. } if path.ends_with("terrain.csv")),
        "{e}"
    );
    let ragged = TempFile::named("ragged");
    let bad = ragged.0.clone();
    std::fs::write(
        &bad,
        "# dslv height field v1\norigin_x_m,origin_y_m,cell_m\n0,0,1\n0,0,0\n0,0\n",
    )
    .expect("write");
    c.terrain.height_field = Some(bad.clone());
    let e = Simulator::new(&c).expect_err("ragged");
    assert!(
        matches!(&e, SimError::HeightField { path, line: Some(5), .. } if *path == bad),
        "{e}"
    );
    assert!(e.to_string().contains("line 5"), "{e}");
    c.terrain.slope_deg = 5.0;
    let e = c.validate().expect_err("both");
    assert!(
        matches!(&e, SimError::InvalidConfig { field, .. } if *field == "terrain.slope_deg"),
        "{e}"
    );
    let e = SimConfig::from_toml("[terrain]\nheight_field = \"x.csv\"\nslope_deg = 3.0\n")
        .expect_err("both in TOML");
    assert!(e.to_string().contains("line 3"), "{e}");
    c.terrain.slope_deg = 0.0;
    c.terrain.height_field = Some("".into());
    let e = c.validate().expect_err("empty");
    assert!(
        matches!(&e, SimError::InvalidConfig { field, .. } if *field == "terrain.height_field"),
        "{e}"
    );
}

/// Grousers (`tracks.grouser_height_m` h): at 100 % slip the drawbar pull rises by Bekker's
/// factors on the cohesion and friction parts, F_max = A c (1 + 2h/b) + W tan φ (1 + 0.64
/// (h/b) arccot(h/b)) (Bekker 1956, in Wong, Theory of Ground Vehicles), worked here from
/// the formula alone: the simulated ratio with and without grousers is the formula's (the
/// pressure is uniform, so every station's strength rises by the same ratio), and the pull
/// is Wong's thrust at i = 1 with that F_max. Both shear models; h = 50 mm on b = 0.3 m.
#[test]
fn grousers_raise_the_full_slip_pull_by_bekkers_factors() {
    /// The ratio is exact to round-off: every station's longitudinal strength is scaled.
    const RATIO_REL_TOL: f64 = 1e-9;
    let h = 0.05;
    let soil = SoilParameters::seed();
    let (area, w, b) = (1.2, 490.5, 0.3);
    let arccot = |x: f64| std::f64::consts::FRAC_PI_2 - x.atan();
    let tan_phi = soil.friction_angle_deg.to_radians().tan();
    let f_max = area * soil.cohesion_pa + w * tan_phi;
    let f_max_h = area * soil.cohesion_pa * (1.0 + 2.0 * h / b)
        + w * tan_phi * (1.0 + 0.64 * (h / b) * arccot(h / b));
    let want_ratio = f_max_h / f_max;
    let slip_factor = soil.wong_thrust(area, w, 2.0, 1.0) / f_max;
    for base in [quiet(), displacement(quiet())] {
        let mut with = base.clone();
        with.tracks.grouser_height_m = h;
        let (f0, fh) = (rig_thrust_of(base.clone(), 1.0), rig_thrust_of(with, 1.0));
        let want = f_max_h * slip_factor;
        eprintln!(
            "grousers h = {h} m ({:?}): pull at i = 1 {f0} → {fh} N, ratio {} vs Bekker's {want_ratio}; \
             Wong with Bekker's F_max {want} N",
            base.soil.shear_model,
            fh / f0
        );
        assert!(rel_err(fh / f0, want_ratio) < RATIO_REL_TOL, "{}", fh / f0);
        if base.soil.shear_model == ShearModel::SlidingVelocity {
            assert!(rel_err(fh, want) < THEORY_REL_TOL, "{fh} vs {want}");
        }
    }
}

/// Grousers and bulldozing in a pivot turn (the 2:1 prototype in air on the sandy loam,
/// sprockets at ∓50 deg/s, h = 20 mm on b = 0.15 m): the side faces push soil as deep as
/// z0 + h instead of z0 (Wong's R' grows from 9.8 to 660 N/m), so the track-force moment
/// rises; without bulldozing grousers change only the longitudinal strength. The rise is
/// checked against the independent steady-turn solver (Wong's analysis with
/// unloading–reloading, the elliptic envelope of Bekker's factors and R'(z0 + h)) at
/// dt = 1 ms and at the default 5 ms, and the two against each other (the bulldozing is
/// an implicit Coulomb force, `crate::coulomb`, so the step does not change it). With h = 0 every output is the same bit for bit as without the
/// key, and the default's recorded TOML does not name it.
#[test]
fn grousers_raise_the_pivot_moment_with_bulldozing_and_change_nothing_at_zero() {
    /// The extra moment at 5 and 1 ms against the steady solver's (measured 0.07 % apart).
    const PIVOT_EXTRA_REL_TOL: f64 = 0.05;
    /// The extra moment at 5 ms against 1 ms (measured 1.5e-5 apart).
    const STEP_REL_TOL: f64 = 0.01;
    let c = SimConfig::prototype();
    let v = 50f64.to_radians() * c.tracks.sprocket_radius_m;
    let grousers = |mut c: SimConfig| {
        c.tracks.grouser_height_m = 0.02;
        c
    };
    let (plain, with) = (
        pivot_moment(&bulldozing(c.clone())),
        pivot_moment(&bulldozing(grousers(c.clone()))),
    );
    let (no_dozing, no_dozing_with) = (pivot_moment(&c), pivot_moment(&grousers(c.clone())));
    let t = &c.tracks;
    let p = c.vehicle.submerged_weight_n / (2.0 * t.shoe_width_m * t.contact_length_m);
    let z0 = c.soil.sinkage(p, t.shoe_width_m);
    let (r0, rh) = (
        c.soil.bulldozing_resistance(z0),
        c.soil.bulldozing_resistance(z0 + 0.02),
    );
    eprintln!(
        "grousers, prototype pivot with bulldozing: moment {} N·m (ω {}) → {} N·m (ω {}); \
         R' {r0} → {rh} N/m (R' l²/2 {} → {} N·m); without bulldozing {} → {} N·m",
        plain.0,
        plain.1,
        with.0,
        with.1,
        r0 * t.contact_length_m.powi(2) / 2.0,
        rh * t.contact_length_m.powi(2) / 2.0,
        no_dozing.0,
        no_dozing_with.0
    );
    assert!(with.0 > plain.0 + 0.1 * (rh - r0) * t.contact_length_m.powi(2) / 2.0);
    assert!(with.1 > 0.0, "still turns: ω {}", with.1);

    // Against the independent steady-turn solver (unloading–reloading with the elliptic
    // envelope of Bekker's factors, bulldozing R'(z0 + h)), at the default 5 ms and at 1 ms.
    let h_b = 0.02 / t.shoe_width_m;
    let factors = [
        1.0 + 2.0 * h_b,
        1.0 + 0.64 * h_b * (std::f64::consts::FRAC_PI_2 - h_b.atan()),
    ];
    let solver = |bulldozing: f64, grousers: [f64; 2]| {
        let p = crate::steady_turn::TurnProblem {
            unloading_ratio: Some(c.soil.shear_unloading_ratio),
            bulldozing,
            grousers,
            ..turn_problem(&c, [-v, v])
        };
        let s = p.solve().expect("steady pivot");
        (-p.soil(s.u, s.v, s.omega)[3], s.omega)
    };
    let (s_plain, s_with) = (solver(r0, [1.0, 1.0]), solver(rh, factors));
    let mut fine = c.clone();
    fine.integration.dt_ms = 1.0;
    let (f_plain, f_with) = (
        pivot_moment(&bulldozing(fine.clone())),
        pivot_moment(&bulldozing(grousers(fine))),
    );
    eprintln!(
        "grousers, pivot vs the steady solver: extra moment {} N·m (5 ms), {} N·m (1 ms: {} \
         → {}, ω {} → {}); solver {} N·m ({} → {}, ω {} → {})",
        with.0 - plain.0,
        f_with.0 - f_plain.0,
        f_plain.0,
        f_with.0,
        f_plain.1,
        f_with.1,
        s_with.0 - s_plain.0,
        s_plain.0,
        s_with.0,
        s_plain.1,
        s_with.1
    );
    let (coarse_extra, fine_extra, solver_extra) =
        (with.0 - plain.0, f_with.0 - f_plain.0, s_with.0 - s_plain.0);
    assert!(
        rel_err(fine_extra, solver_extra) < PIVOT_EXTRA_REL_TOL,
        "1 ms: extra {fine_extra} N·m vs the solver's {solver_extra} N·m"
    );
    // The bulldozing is implicit (`crate::coulomb`): the rise does not depend on the step
    // (measured 202.669 N·m at 5 ms, 202.672 N·m at 1 ms; an explicit force capped per
    // station gave 133.5 N·m at 5 ms).
    assert!(
        rel_err(coarse_extra, solver_extra) < PIVOT_EXTRA_REL_TOL,
        "5 ms: extra {coarse_extra} N·m vs the solver's {solver_extra} N·m"
    );
    assert!(
        rel_err(coarse_extra, fine_extra) < STEP_REL_TOL,
        "5 ms: extra {coarse_extra} N·m vs {fine_extra} N·m at 1 ms"
    );

    // h = 0 is no grousers, bit for bit, and stays out of the recorded config.
    let s = Scenario::named("constant").expect("constant");
    let mut zero = bulldozing(s.config.clone());
    zero.tracks.grouser_height_m = 0.0;
    let run = |c: &SimConfig| {
        crate::simulate(c, &s.left, &s.right, Seconds(10.0), &mut |_| {}).expect("run")
    };
    assert_eq!(
        run(&bulldozing(s.config.clone())).samples,
        run(&zero).samples
    );
    let recorded = SimConfig::default().to_toml();
    assert!(
        !recorded.contains("grouser") && !recorded.contains("height_field"),
        "{recorded}"
    );
}
