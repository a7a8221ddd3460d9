//! The virtual prototype: a rapier2d hull with two rows of ground-contact shoe bodies, two
//! belts, and the terramechanics and hydrodynamic force field applied every step.
//!
//! Bodies: the hull is rapier's one dynamic body and carries the mass properties of the
//! whole rigid vehicle, shoes included; each shoe (and with moving shoes each belt) is a
//! kinematic rapier body that the simulator places every step where the hull and its belt
//! carry it. The soil forces act at the shoes' positions: their sum and their moment about
//! the centre of mass go to the hull (docs/simulator.md, "Shoe bodies").
//!
//! Frames: ground O-XY; body o-xy with x forward and y to the left, origin at the centre of
//! mass. The left track runs along y = +B/2, the right along y = −B/2. Shoe k of a track sits
//! at x_k = l/2 − (k + ½)l/N (k = 0 at the front).
//!
//! Shear-displacement convention: j is carried by the belt. Each shoe station holds the
//! shear displacement j_k (a 2-vector in the body frame) of the belt element currently over
//! it; the belt carries it rearwards (forwards in reverse) at the belt speed, a new element
//! enters contact at the leading edge with j = 0, and j grows by the element's slip
//! velocity over the ground. This is RecurDyn's per-node-on-the-shoe convention, and in
//! steady turning it reproduces Wong's j_x = (u − Ωy − V_t)(l/2 − x)/V_t and
//! j_y = \[v(l/2 − x) + Ω(l²/4 − x²)/2\]/V_t exactly at the stations.

use rapier2d_f64::prelude::{
    MassProperties, PhysicsWorld, Pose, RigidBodyBuilder, RigidBodyHandle, Vector,
};

use dslv_types::{
    DriveForces, Metres, MetresPerSecond, Newtons, Radians, RadiansPerSecond, Seconds,
    TrackCommand, TrackPair, TrackTelemetry, VehicleState,
};

use rand::SeedableRng;
use rand::rngs::Xoshiro256PlusPlus;
use rand_distr::{Distribution, Uniform};

use crate::config::{ShearModel, ShoeMotion, SimConfig};
use crate::error::SimError;
use crate::terrain::HeightField;

/// Speed below which Coulomb-type resistances are smoothed to zero \[m/s\].
const COULOMB_SMOOTHING_MPS: f64 = 1e-3;
/// How far behind a track's trailing edge the terrain memory is written, in cells: more
/// than a cell's diagonal, so the cell written is never under a station of the same pass.
const MEMORY_CLEARANCE_CELLS: f64 = 1.5;
/// A state beyond this speed \[m/s\] means the integration diverged.
const DIVERGED_SPEED_MPS: f64 = 1e3;

/// How a belt's speed evolves (tests prescribe it; the vehicle drives it).
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) enum BeltMode {
    /// The belt speed follows the drive force through the belt's inertia.
    Driven,
    /// The belt speed is held at this value \[m/s\] (a speed-controlled test rig).
    #[cfg_attr(not(test), allow(dead_code))]
    Held(f64),
}

/// Hull kinematics at a step's start time (see `Simulator::start_kinematics`).
#[derive(Clone, Copy, Debug)]
struct Kinematics {
    /// Ground-frame position \[m\].
    pos: [f64; 2],
    /// Ground-frame velocity at the last half step \[m/s\].
    vel: [f64; 2],
    /// Yaw rate at the last half step \[rad/s\].
    omega: f64,
    /// Heading \[rad\] and its sine and cosine.
    angle: f64,
    s: f64,
    c: f64,
    /// Velocity and yaw rate extrapolated to the step's start.
    vel_n: [f64; 2],
    omega_n: f64,
    /// Body-frame surge and sway speeds at the step's start \[m/s\].
    u: f64,
    v: f64,
    /// Body-frame sway speed at the last half step \[m/s\] (what this step's impulses
    /// change).
    v_half: f64,
}

/// The ground's inclination under the vehicle in one step: the plane slope, or the plane
/// the tracks rest on over a height field.
#[derive(Clone, Copy, Debug)]
struct Slope {
    /// Along-slope pull of the submerged weight, W sin α downhill, ground frame \[N\].
    ground: [f64; 2],
    /// The same in the body frame \[N\].
    body: [f64; 2],
    /// Normal load W cos α \[N\].
    normal: f64,
}

/// Work done over the run \[J\], for the energy balance.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub(crate) struct EnergyLedger {
    /// Work of the drive forces on the belts.
    pub drive: f64,
    /// Work lost in the tracks' internal resistance.
    pub internal: f64,
    /// Work lost in soil shear and compaction.
    pub soil: f64,
    /// Work done by hydrodynamic drag on the vehicle (negative).
    pub drag: f64,
    /// Work done by the current force on the vehicle.
    pub current: f64,
    /// Work done by the along-slope pull of the submerged weight (zero on the flat).
    pub gravity: f64,
    /// Work of the rig that holds belt speeds (zero when the belts are driven).
    pub rig: f64,
}

/// The soil's shear state under one belt element: the stress it carries and the slip path
/// it has accumulated while loading (zero when the element enters contact).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
struct Shear {
    /// Shear stress of the soil on the element, body frame \[Pa\].
    tau: [f64; 2],
    /// Slip path accumulated while loading (the j of Janosi–Hanamoto) \[m\].
    path: f64,
}

impl Shear {
    /// `self` moved by the upwind advection weights: (1 − h)·self + h·(a + b), over (1 + h).
    fn blend(self, h: f64, a: Shear, b: Shear) -> Shear {
        let mix = |x: f64, y: f64, z: f64| (x * (1.0 - h) + h * (y + z)) / (1.0 + h);
        Shear {
            tau: [
                mix(self.tau[0], a.tau[0], b.tau[0]),
                mix(self.tau[1], a.tau[1], b.tau[1]),
            ],
            path: mix(self.path, a.path, b.path),
        }
    }

    /// The stress vector rotated by `(sin, cos)` of an angle.
    fn rotated(self, s: f64, c: f64) -> Shear {
        Shear {
            tau: [
                c * self.tau[0] - s * self.tau[1],
                s * self.tau[0] + c * self.tau[1],
            ],
            ..self
        }
    }
}

/// Terrain memory: a ground-fixed grid of square cells, each holding the largest normal
/// pressure a track has left on it \[Pa\] (its plastic sinkage follows from Bekker's curve).
/// A cell is written when a track's trailing station passes over it, so the pass that loads
/// it does not read it back; later passes, and a turning track's own front, do.
#[derive(Clone, Debug)]
struct TerrainMemory {
    cell: f64,
    loaded: std::collections::HashMap<(i64, i64), f64, CellHasher>,
}

/// A fast hasher for the terrain memory's cell keys (two integers; no adversary): a
/// multiply–rotate mix instead of the default SipHash. The memory is only looked up, never
/// iterated, so the hasher changes no result.
#[derive(Clone, Copy, Debug, Default)]
struct CellHasher(u64);

impl std::hash::BuildHasher for CellHasher {
    type Hasher = CellHasher;
    fn build_hasher(&self) -> CellHasher {
        CellHasher(0)
    }
}

impl std::hash::Hasher for CellHasher {
    fn finish(&self) -> u64 {
        self.0
    }
    fn write(&mut self, bytes: &[u8]) {
        for &b in bytes {
            self.write_u64(u64::from(b));
        }
    }
    fn write_i64(&mut self, v: i64) {
        self.write_u64(v as u64);
    }
    fn write_u64(&mut self, v: u64) {
        self.0 = (self.0.rotate_left(5) ^ v).wrapping_mul(0x517C_C1B7_2722_0A95);
    }
}

impl TerrainMemory {
    fn key(&self, p: [f64; 2]) -> (i64, i64) {
        (
            (p[0] / self.cell).floor() as i64,
            (p[1] / self.cell).floor() as i64,
        )
    }

    /// The largest pressure left on the cell at ground point `p` \[Pa\] (0 = virgin).
    fn pressure(&self, p: [f64; 2]) -> f64 {
        self.loaded.get(&self.key(p)).copied().unwrap_or(0.0)
    }

    /// Records a pressure on the cell at ground point `p`.
    fn load(&mut self, p: [f64; 2], pressure: f64) {
        let e = self.loaded.entry(self.key(p)).or_insert(0.0);
        *e = e.max(pressure);
    }
}

#[derive(Clone, Debug)]
struct Track {
    /// Lateral position of the track centre line in the body frame \[m\].
    y: f64,
    belt_speed: f64,
    sprocket_angle: f64,
    mode: BeltMode,
    /// Shear displacement at each station, body frame \[m\] (`ShearModel::Displacement`).
    j: Vec<[f64; 2]>,
    /// Scratch for the advection.
    j_prev: Vec<[f64; 2]>,
    /// Shear state of the belt element over each station (`ShearModel::SlidingVelocity`).
    shear: Vec<Shear>,
    /// Scratch for the advection.
    shear_prev: Vec<Shear>,
    /// Body-frame x of each shoe at the step's start \[m\]: the fixed stations when welded,
    /// the stations shifted by the belt's offset when moving.
    x: Vec<f64>,
    /// The belt's offset from the stations, in \[−spacing/2, spacing/2) \[m\]
    /// (`ShoeMotion::Moving`; zero when welded).
    offset: f64,
    /// Body-frame soil forces on the stations in the last step \[N\].
    force: Vec<[f64; 2]>,
    /// Normal pressure under each station \[Pa\] (uniform on the flat; shifted by the load
    /// transfer on a slope).
    pressure: Vec<f64>,
    /// Compaction resistance on each station in the last step \[N\] (terrain memory).
    compaction: Vec<f64>,
    /// Bulldozing resistance of each station's share of the side face, l/N times Wong's
    /// resistance per unit length at the station's sinkage \[N\] (`soil.bulldozing`; kept
    /// at the static value on the flat without terrain memory).
    bulldoze: Vec<f64>,
    /// Mean sinkage of the stations in the last step \[m\] (the static sinkage without
    /// terrain memory).
    sinkage: f64,
    /// Sum of the longitudinal soil forces in the last step \[N\].
    traction: f64,
    drive: f64,
    slip: f64,
}

/// Constants derived once from the configuration (plain SI).
#[derive(Clone, Debug)]
struct Derived {
    dt: f64,
    n: usize,
    spacing: f64,
    station_x: Vec<f64>,
    station_area: f64,
    pressure: f64,
    sinkage: f64,
    /// Bekker's work per unit area of sinking to `sinkage` \[J/m²\] (`virgin_work`).
    virgin_work: f64,
    tan_phi: f64,
    cohesion: f64,
    /// Bekker's grouser factors on the cohesion, 1 + 2h/b, and on the friction,
    /// 1 + 0.64 (h/b) arccot(h/b), of the longitudinal strength (`tracks.grouser_height_m`
    /// h > 0; both 1 without grousers).
    grouser_cohesion: f64,
    grouser_friction: f64,
    /// Whether the shoes have grousers (h > 0).
    grousers: bool,
    /// Grouser height h \[m\]: with bulldozing the side faces push soil as deep as z + h.
    grouser_height: f64,
    shear_modulus: f64,
    unloading_ratio: f64,
    model: ShearModel,
    /// Cell size of the terrain memory \[m\] (0 = none).
    memory_cell: f64,
    /// Whether the shoes ride on their belts (`ShoeMotion::Moving`).
    moving: bool,
    lateral_factor: f64,
    compaction_per_station: f64,
    /// Whether a shoe sliding sideways pushes a soil wedge (`soil.bulldozing`).
    bulldozing: bool,
    /// The soil's passive earth pressure coefficients (K_pc, K_pγ) for the bulldozing
    /// resistance, computed once.
    bulldozing_coefficients: (f64, f64),
    /// The inverse of the vehicle's total mass \[1/kg\] and yaw inertia \[1/(kg·m²)\], for
    /// the bulldozing problem.
    inv_mass: f64,
    inv_inertia: f64,
    belt_mass: f64,
    sprocket_radius: f64,
    servo_max_force: f64,
    /// The motor's power at the sprocket, η P \[W\].
    servo_max_power: f64,
    internal_coulomb: f64,
    internal_viscous: f64,
    drag_constant: f64,
    yaw_drag_constant: f64,
    current_force: [f64; 2],
    /// Along-slope pull of the submerged weight, ground frame \[N\] (zero on the flat).
    slope_force: [f64; 2],
    /// Normal load W cos α \[N\] and the centre of mass's height \[m\].
    normal_load: f64,
    cg_height: f64,
    /// The submerged weight W \[N\].
    weight: f64,
    /// The bathymetry (`terrain.height_field`), replacing the plane slope.
    height_field: Option<HeightField>,
    /// Σ x² and Σ y² over the 2N stations \[m²\], for the plane fitted to a height field.
    station_x2: f64,
    station_y2: f64,
    /// Whether the ground is inclined anywhere (a plane slope or a height field): the
    /// stations' pressures then change from step to step.
    uneven: bool,
    half_length: f64,
    centre_distance: f64,
    shoe_width: f64,
    soil: crate::config::SoilParameters,
    water_velocity: [f64; 2],
    variation: f64,
    variation_cell: f64,
    seed: u64,
}

/// The virtual prototype, advanced one fixed step at a time.
///
/// ```
/// use dslv_sim::{SimConfig, Simulator};
/// use dslv_types::{DriveForces, Newtons, TrackCommand};
/// let mut sim = Simulator::new(&SimConfig::default())?;
/// let drive = TrackCommand::Forces(DriveForces { left: Newtons(100.0), right: Newtons(100.0) });
/// for _ in 0..200 {
///     sim.step(drive)?;
/// }
/// assert!((sim.time().0 - 1.0).abs() < 1e-9); // 200 steps of the default 5 ms
/// assert!(sim.state().vx.0 > 0.0);
/// # Ok::<(), dslv_sim::SimError>(())
/// ```
pub struct Simulator {
    d: Derived,
    world: PhysicsWorld,
    hull: RigidBodyHandle,
    shoes: Vec<RigidBodyHandle>,
    /// Each track's belt body, which carries its shoes (`ShoeMotion::Moving`; empty when
    /// welded).
    belts: Vec<RigidBodyHandle>,
    /// The ground cells that earlier passes have loaded (`terrain.memory_cell_m` > 0).
    memory: Option<TerrainMemory>,
    tracks: [Track; 2],
    steps: u64,
    theta: f64,
    last_angle: f64,
    prev_vel: [f64; 2],
    prev_omega: f64,
    /// Factor on the current force (1; test rigs ramp it).
    current_scale: f64,
    /// Body-frame velocity (u, v, ω) a test rig holds, if any.
    #[cfg_attr(not(test), allow(dead_code))]
    rig_velocity: Option<[f64; 3]>,
    energy: EnergyLedger,
    /// Scratch for the bulldozing problem: station x, bound, force.
    dozing_scratch: (Vec<f64>, Vec<f64>, Vec<f64>),
}

impl std::fmt::Debug for Simulator {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Simulator")
            .field("time", &self.time())
            .field("state", &self.state())
            .finish_non_exhaustive()
    }
}

fn v2(x: f64, y: f64) -> Vector {
    Vector::new(x, y)
}

/// Rotates a body-frame vector into the ground frame.
fn to_world(c: f64, s: f64, a: [f64; 2]) -> [f64; 2] {
    [c * a[0] - s * a[1], s * a[0] + c * a[1]]
}

/// Bekker's work per unit area of sinking to `z` \[m\] on the curve p = k zⁿ:
/// k z^(n+1)/(n+1) \[J/m²\].
fn virgin_work(k: f64, n: f64, z: f64) -> f64 {
    k * z.powf(n + 1.0) / (n + 1.0)
}

/// A smooth sign: v/√(v² + ε²).
fn smooth_sign(v: f64) -> f64 {
    v / (v * v + COULOMB_SMOOTHING_MPS * COULOMB_SMOOTHING_MPS).sqrt()
}

/// The value of the variation field at grid node (ix, iy): drawn from rand_distr's
/// `Uniform` on \[−√3, √3\] (mean 0, variance 1) by a Xoshiro256++ generator seeded from
/// the run's seed and the node, so every node has its own independent, reproducible draw
/// whatever order the nodes are visited in.
fn cell_noise(seed: u64, ix: i64, iy: i64) -> f64 {
    let mut h = seed ^ 0x9E37_79B9_7F4A_7C15;
    for v in [ix as u64, iy as u64] {
        h ^= v
            .wrapping_add(0x9E37_79B9_7F4A_7C15)
            .wrapping_add(h << 6)
            .wrapping_add(h >> 2);
        h = h.wrapping_mul(0xBF58_476D_1CE4_E5B9);
        h ^= h >> 31;
    }
    let mut rng = Xoshiro256PlusPlus::seed_from_u64(h);
    let bound = 3f64.sqrt();
    // The bounds are finite and ordered: `new_inclusive` cannot fail (0 would be no
    // variation).
    Uniform::new_inclusive(-bound, bound).map_or(0.0, |u| u.sample(&mut rng))
}

impl Derived {
    fn new(cfg: &SimConfig, height_field: Option<HeightField>) -> Self {
        let t = &cfg.tracks;
        let s = &cfg.soil;
        let n = t.shoes_per_track;
        let spacing = t.contact_length_m / n as f64;
        let half_length = 0.5 * t.contact_length_m;
        let station_x: Vec<f64> = (0..n)
            .map(|k| half_length - (k as f64 + 0.5) * spacing)
            .collect();
        let station_area = t.shoe_width_m * spacing;
        let pressure = cfg.vehicle.submerged_weight_n / (2.0 * n as f64 * station_area);
        let compaction_track = s.compaction_resistance(pressure, t.shoe_width_m);
        let dir = cfg.water.current_direction_deg.to_radians();
        let (sd, cd) = dir.sin_cos();
        // Bekker's grouser effect on a track's maximum thrust (Theory of Land Locomotion,
        // 1956; as given in Wong, Theory of Ground Vehicles): F_max = A c (1 + 2h/b) +
        // W tan φ (1 + 0.64 (h/b) arccot(h/b)).
        let h_b = t.grouser_height_m / t.shoe_width_m;
        let (grouser_cohesion, grouser_friction) = if h_b > 0.0 {
            (1.0 + 2.0 * h_b, 1.0 + 0.64 * h_b * (1.0 / h_b).atan())
        } else {
            (1.0, 1.0)
        };
        let station_x2 = 2.0 * station_x.iter().map(|x| x * x).sum::<f64>();
        let station_y2 = 2.0 * n as f64 * (0.5 * t.centre_distance_m).powi(2);
        let uneven = cfg.terrain.slope_deg != 0.0 || height_field.is_some();
        Self {
            dt: cfg.integration.dt_s(),
            n,
            spacing,
            station_x,
            station_area,
            pressure,
            sinkage: s.sinkage(pressure, t.shoe_width_m),
            virgin_work: virgin_work(
                s.bekker_modulus(t.shoe_width_m),
                s.n,
                s.sinkage(pressure, t.shoe_width_m),
            ),
            tan_phi: s.friction_angle_deg.to_radians().tan(),
            cohesion: s.cohesion_pa,
            grouser_cohesion,
            grouser_friction,
            grousers: h_b > 0.0,
            grouser_height: t.grouser_height_m,
            shear_modulus: s.shear_modulus_m,
            unloading_ratio: s.shear_unloading_ratio,
            model: s.shear_model,
            memory_cell: cfg.terrain.memory_cell_m,
            moving: t.shoes == ShoeMotion::Moving,
            lateral_factor: t.lateral_shear_factor,
            compaction_per_station: compaction_track / n as f64,
            bulldozing: s.bulldozing,
            bulldozing_coefficients: s.bulldozing_pressure_coefficients(),
            inv_mass: 1.0 / (cfg.vehicle.mass_kg + cfg.vehicle.added_mass_kg),
            inv_inertia: 1.0 / (cfg.vehicle.yaw_inertia_kgm2 + cfg.vehicle.added_yaw_inertia_kgm2),
            belt_mass: cfg.belt_inertia_kg(),
            sprocket_radius: t.sprocket_radius_m,
            servo_max_force: cfg.drive.servo_max_torque_nm / t.sprocket_radius_m,
            servo_max_power: cfg.motor.sprocket_power_w(),
            internal_coulomb: t.internal_resistance_n,
            internal_viscous: t.internal_damping_n_per_mps,
            drag_constant: cfg.water.drag_constant(),
            yaw_drag_constant: cfg.water.yaw_drag_nms2,
            slope_force: {
                let (a, az) = (
                    cfg.terrain.slope_deg.to_radians(),
                    cfg.terrain.slope_azimuth_deg.to_radians(),
                );
                let f = cfg.vehicle.submerged_weight_n * a.sin();
                [-f * az.cos(), -f * az.sin()]
            },
            normal_load: cfg.vehicle.submerged_weight_n * cfg.terrain.slope_deg.to_radians().cos(),
            cg_height: cfg.vehicle.cg_height_m,
            weight: cfg.vehicle.submerged_weight_n,
            height_field,
            station_x2,
            station_y2,
            uneven,
            half_length,
            centre_distance: t.centre_distance_m,
            shoe_width: t.shoe_width_m,
            soil: s.clone(),
            current_force: [
                cfg.water.current_force_n * cd,
                cfg.water.current_force_n * sd,
            ],
            water_velocity: [
                cfg.water.current_speed_mps * cd,
                cfg.water.current_speed_mps * sd,
            ],
            variation: s.strength_variation,
            variation_cell: s.variation_cell_m,
            seed: cfg.seed,
        }
    }

    /// Body-frame soil force \[N\] on station `k` of `track`: the shear (the lateral
    /// component scaled by `tracks.lateral_shear_factor`) plus compaction resistance against
    /// the station's ground motion, plus with `soil.bulldozing` the bulldozing resistance
    /// against its sideways sliding. Under `ShearModel::SlidingVelocity` the shear is the
    /// stress the station's belt element carries over its area; under
    /// `ShearModel::Displacement` Janosi–Hanamoto on the belt-carried j, against j.
    fn soil_force(&self, track: &Track, k: usize, kin: &Kinematics) -> [f64; 2] {
        let x = track.x[k];
        let mut f = match self.model {
            ShearModel::SlidingVelocity => {
                let tau = track.shear[k].tau;
                [
                    tau[0] * self.station_area,
                    self.lateral_factor * tau[1] * self.station_area,
                ]
            }
            ShearModel::Displacement => {
                let j = track.j[k];
                let jm = (j[0] * j[0] + j[1] * j[1]).sqrt();
                if jm > 0.0 {
                    let tau_max =
                        self.strength(x, track.y, track.pressure[k], kin.pos, kin.s, kin.c);
                    let mag =
                        tau_max * self.station_area * (1.0 - (-jm / self.shear_modulus).exp());
                    let along = self.grouser_ratio(track.pressure[k]);
                    [
                        -along * mag * j[0] / jm,
                        -self.lateral_factor * mag * j[1] / jm,
                    ]
                } else {
                    [0.0, 0.0]
                }
            }
        };
        // Compaction resistance against the station's motion over the ground.
        let gx = kin.u - kin.omega_n * track.y;
        let gy = kin.v + kin.omega_n * x;
        let gm = (gx * gx + gy * gy).sqrt();
        if gm > 0.0 {
            let per_station = self.station_compaction(track, k);
            let rc = per_station * smooth_sign(gm);
            f[0] -= rc * gx / gm;
            f[1] -= rc * gy / gm;
        }
        // Bulldozing (`soil.bulldozing`) is added by `Simulator::bulldoze`, once every other
        // force of the step is known.
        f
    }

    /// Bulldozing resistance \[N\] of a station's share l/N of the side face at sinkage
    /// `z` \[m\]; with grousers of height h the face reaches z + h (the soil caught between
    /// the grousers moves with the track, so the face pushing soil sideways is that deep
    /// even at no sinkage).
    fn station_bulldozing(&self, z: f64) -> f64 {
        let (k_pc, k_pg) = self.bulldozing_coefficients;
        let depth = if self.grousers {
            z + self.grouser_height
        } else {
            z
        };
        self.spacing * self.soil.bulldozing_resistance_with(depth, k_pc, k_pg)
    }

    /// Ratio of a station's longitudinal strength with grousers to its lateral (the soil's)
    /// strength at pressure `p` \[Pa\]: (c f_c + p tan φ f_φ)/(c + p tan φ) with Bekker's
    /// factors f_c = 1 + 2h/b, f_φ = 1 + 0.64 (h/b) arccot(h/b); 1 without grousers or
    /// strength. The strength variation field scales both alike, so it drops out.
    fn grouser_ratio(&self, p: f64) -> f64 {
        let friction = p * self.tan_phi;
        let base = self.cohesion + friction;
        if self.grousers && base > 0.0 {
            (self.cohesion * self.grouser_cohesion + friction * self.grouser_friction) / base
        } else {
            1.0
        }
    }

    /// The inclination under the vehicle with the hull at `kin`: the plane slope, or over
    /// a height field the plane fitted to the heights under the 2N stations; `None` on
    /// level ground.
    fn slope(&self, kin: &Kinematics) -> Option<Slope> {
        if let Some(grid) = &self.height_field {
            return self.grid_slope(grid, kin);
        }
        if self.slope_force == [0.0, 0.0] {
            return None;
        }
        let (s, c) = (kin.s, kin.c);
        let f = self.slope_force;
        Some(Slope {
            ground: f,
            body: [c * f[0] + s * f[1], -s * f[0] + c * f[1]],
            normal: self.normal_load,
        })
    }

    /// The plane the tracks rest on over the height field: the least-squares plane through
    /// the heights under the 2N stations (at their fixed body-frame places (x_k, ±B/2),
    /// whose x and y sum to zero, so its body-frame gradient is (Σ x z/Σ x², Σ y z/Σ y²));
    /// the rigid tracks bridge what is shorter than they are. With gradient G, tan α = |G|:
    /// the pull −W G/√(1 + |G|²) (W sin α downhill) and the normal load W/√(1 + |G|²)
    /// (W cos α). `None` where the heights under the stations are all equal.
    fn grid_slope(&self, grid: &HeightField, kin: &Kinematics) -> Option<Slope> {
        let half_b = 0.5 * self.centre_distance;
        let mut first = None;
        let (mut sx, mut sy) = (0.0, 0.0);
        for y in [half_b, -half_b] {
            for &x in &self.station_x {
                let w = to_world(kin.c, kin.s, [x, y]);
                let z = grid.height(kin.pos[0] + w[0], kin.pos[1] + w[1]);
                // Heights relative to the first station's: a level patch gives exactly 0.
                let dz = z - *first.get_or_insert(z);
                sx += x * dz;
                sy += y * dz;
            }
        }
        let g = [sx / self.station_x2, sy / self.station_y2];
        if g == [0.0, 0.0] {
            return None;
        }
        let inv = 1.0 / (1.0 + g[0] * g[0] + g[1] * g[1]).sqrt();
        let body = [-self.weight * g[0] * inv, -self.weight * g[1] * inv];
        Some(Slope {
            ground: to_world(kin.c, kin.s, body),
            body,
            normal: self.weight * inv,
        })
    }

    /// Compaction resistance on station `k` of `track` \[N\]: its share of the track's
    /// Bekker resistance under its pressure, or with terrain memory what sinking into its
    /// cell costs (`Derived::compaction_work`).
    fn station_compaction(&self, track: &Track, k: usize) -> f64 {
        if self.memory_cell > 0.0 {
            track.compaction[k]
        } else if !self.uneven {
            self.compaction_per_station
        } else {
            self.soil
                .compaction_resistance(track.pressure[k], self.shoe_width)
                / self.n as f64
        }
    }

    /// Mohr–Coulomb strength c + p tan φ \[Pa\] under the station at body-frame (x, y)
    /// \[m\] with the hull at `pos`, heading (sin, cos) = (`s`, `c`): scaled by the strength
    /// variation field at the station's ground point.
    fn strength(&self, x: f64, y: f64, p: f64, pos: [f64; 2], s: f64, c: f64) -> f64 {
        let base = self.cohesion + p * self.tan_phi;
        if self.variation > 0.0 {
            let w = to_world(c, s, [x, y]);
            self.strength_factor(pos[0] + w[0], pos[1] + w[1]) * base
        } else {
            base
        }
    }

    /// One step of the soil's shear response to a slip displacement `delta` \[m\] (body
    /// frame) of a belt element with strength `tau_max` \[Pa\]: Janosi–Hanamoto on the
    /// accumulated slip path, τ = τ_max(1 − e^(−j/K)), directed against the sliding, with
    /// Wong's unloading–reloading rule.
    ///
    /// Elastic predictor, plastic corrector: the trial stress τ − k_u·δ moves along the
    /// unloading–reloading line of slope k_u = τ_max/(K r_u) (`soil.shear_unloading_ratio`
    /// r_u). Inside the envelope τ_max(1 − e^(−j/K)) the soil unloads or reloads elastically
    /// and j stays; beyond it the element is loading: the excess over the envelope, over
    /// k_u, adds to j (under steady sliding exactly the slip distance, so j = i·x on a
    /// straight run) and the stress returns to the envelope in the trial's direction, which
    /// steady sliding turns against the sliding velocity.
    ///
    /// With grousers the longitudinal strength is `along` times the lateral `tau_max`
    /// (`Derived::grouser_ratio`): the envelope is an ellipse of semi-axes along·τ_max and
    /// τ_max, the longitudinal stiffness k_u along times the lateral. In the stress space
    /// with the longitudinal component divided by `along` that is the isotropic rule
    /// above, which is how it is computed; under longitudinal sliding the stress is then
    /// along·τ_max(1 − e^(−j/K)).
    fn shear_response(&self, state: Shear, delta: [f64; 2], tau_max: f64, along: f64) -> Shear {
        if along == 1.0 {
            return self.isotropic_response(state, delta, tau_max);
        }
        let scaled = Shear {
            tau: [state.tau[0] / along, state.tau[1]],
            ..state
        };
        let mut out = self.isotropic_response(scaled, delta, tau_max);
        out.tau[0] *= along;
        out
    }

    /// [`Derived::shear_response`] with the same strength in every direction.
    fn isotropic_response(&self, state: Shear, delta: [f64; 2], tau_max: f64) -> Shear {
        if tau_max <= 0.0 {
            return Shear::default();
        }
        let k = self.shear_modulus;
        let k_u = tau_max / (k * self.unloading_ratio);
        let trial = [state.tau[0] - k_u * delta[0], state.tau[1] - k_u * delta[1]];
        let mag = trial[0].hypot(trial[1]);
        let envelope = tau_max * (1.0 - (-state.path / k).exp());
        if mag <= envelope {
            return Shear {
                tau: trial,
                path: state.path,
            };
        }
        let path = state.path + (mag - envelope) / k_u;
        let scale = tau_max * (1.0 - (-path / k).exp()) / mag;
        Shear {
            tau: [trial[0] * scale, trial[1] * scale],
            path,
        }
    }

    /// The speed controller's sprocket force \[N\]: the force that takes the belt from
    /// `v_old` to `target` \[m/s\] in one step through the belt update of
    /// `Simulator::advance` (implicit viscous part), given the step's soil traction \[N\],
    /// clipped to the motor's capacity (`Derived::motor_force_limit`).
    fn servo_force(&self, v_old: f64, target: f64, traction: f64) -> f64 {
        let h = 0.5 * self.dt * self.internal_viscous / self.belt_mass;
        let coulomb = self.internal_coulomb * smooth_sign(v_old);
        let exact = self.belt_mass / self.dt * (target * (1.0 + h) - v_old * (1.0 - h))
            + coulomb
            + traction;
        let limit = self.motor_force_limit(v_old);
        exact.clamp(-limit, limit)
    }

    /// The largest belt force \[N\] the motor and reducer can apply at belt speed `v`
    /// \[m/s\]: the sprocket torque limit over the sprocket radius, and the sprocket power
    /// η P over |v| (the motor's constant-power range; motoring and braking alike).
    fn motor_force_limit(&self, v: f64) -> f64 {
        let power = if v != 0.0 {
            self.servo_max_power / v.abs()
        } else {
            f64::INFINITY
        };
        self.servo_max_force.min(power)
    }

    /// Work per unit area of sinking a shoe at pressure `p` \[Pa\] into soil that earlier
    /// passes have loaded to `p_u` \[Pa\] (0 = virgin), and the sinkage it reaches \[m\].
    /// Virgin soil: Bekker's k z0^(n+1)/(n+1) (the compaction resistance per unit width and
    /// length). Loaded soil rebounded to z_u(1 − r_s) (RecurDyn's unloading line of slope
    /// k_u = p_u/(z_u r_s), r_s = `soil.sinkage_ratio`) and reloads along it: up to p_u at
    /// the work ½ p (z − z_u(1 − r_s)), beyond p_u on along the virgin curve.
    ///
    /// At the static pressure (every station on the flat, and the cells it leaves) the
    /// sinkage and the virgin work are the ones `Derived::new` computed, by the same
    /// expressions: the same bits without Bekker's powers each step.
    fn compaction_work(&self, p: f64, p_u: f64) -> (f64, f64) {
        let s = &self.soil;
        let k = s.bekker_modulus(self.shoe_width);
        let sinkage = |q: f64| {
            if q == self.pressure {
                self.sinkage
            } else {
                s.sinkage(q, self.shoe_width)
            }
        };
        let virgin = |z: f64| {
            if z == self.sinkage {
                self.virgin_work
            } else {
                virgin_work(k, s.n, z)
            }
        };
        if p_u <= 0.0 {
            let z0 = sinkage(p);
            return (virgin(z0), z0);
        }
        let z_u = sinkage(p_u);
        let rebound = s.sinkage_ratio * z_u;
        if p <= p_u {
            let z = z_u - (p_u - p) * rebound / p_u;
            (0.5 * p * (z - (z_u - rebound)), z)
        } else {
            let z0 = sinkage(p);
            (0.5 * p_u * rebound + virgin(z0) - virgin(z_u), z0)
        }
    }

    /// Factor on the soil strength at ground point (x, y): 1 + σ times the bilinear
    /// interpolation of the node values (`cell_noise`) of the cell around the point.
    fn strength_factor(&self, x: f64, y: f64) -> f64 {
        if self.variation == 0.0 {
            return 1.0;
        }
        let (gx, gy) = (x / self.variation_cell, y / self.variation_cell);
        let (fx, fy) = (gx.floor(), gy.floor());
        let (tx, ty) = (gx - fx, gy - fy);
        let (ix, iy) = (fx as i64, fy as i64);
        let n00 = cell_noise(self.seed, ix, iy);
        let n10 = cell_noise(self.seed, ix + 1, iy);
        let n01 = cell_noise(self.seed, ix, iy + 1);
        let n11 = cell_noise(self.seed, ix + 1, iy + 1);
        let noise = (n00 * (1.0 - tx) + n10 * tx) * (1.0 - ty) + (n01 * (1.0 - tx) + n11 * tx) * ty;
        (1.0 + self.variation * noise).max(0.0)
    }
}

impl Simulator {
    /// Builds the world at rest at the origin, heading along +X, with the config validated.
    ///
    /// Errors: [`SimError::InvalidConfig`] naming the first bad field.
    pub fn new(config: &SimConfig) -> Result<Self, SimError> {
        config.validate()?;
        let grid = config
            .terrain
            .height_field
            .as_deref()
            .map(HeightField::load)
            .transpose()?;
        let d = Derived::new(config, grid);
        let v = &config.vehicle;
        let t = &config.tracks;
        let mut world = PhysicsWorld::new();
        world.gravity = Vector::ZERO;
        world.integration_parameters.dt = d.dt;
        world.integration_parameters.num_solver_iterations = config.integration.solver_iterations;

        let shoe_mass = t.shoe_mass_kg;
        let shoe_inertia = shoe_mass * (d.spacing.powi(2) + t.shoe_width_m.powi(2)) / 12.0;
        let half_b = 0.5 * t.centre_distance_m;
        let shoes_inertia_about_cm: f64 = d
            .station_x
            .iter()
            .map(|x| 2.0 * (shoe_inertia + shoe_mass * (x * x + half_b * half_b)))
            .sum();
        // The vehicle is one rigid body: the hull, its shoes (welded, or carried round a
        // closed belt loop whose mass distribution does not change as it circulates) and the
        // belts. Its mass is `vehicle.mass_kg` (+ added mass) and its yaw inertia the
        // vehicle's, but never below the shoes' own share plus 5 % (the hull keeps some).
        let total_mass = v.mass_kg + v.added_mass_kg;
        let total_inertia = v.yaw_inertia_kgm2 + v.added_yaw_inertia_kgm2;
        let hull_inertia = (total_inertia - shoes_inertia_about_cm).max(0.05 * total_inertia);

        let hull = world.bodies.insert(
            RigidBodyBuilder::dynamic()
                .can_sleep(false)
                .additional_mass_properties(MassProperties::new(
                    Vector::ZERO,
                    total_mass,
                    hull_inertia + shoes_inertia_about_cm,
                )),
        );
        // The shoes, and with moving shoes the belts, are kinematic bodies: the simulator
        // places them each step (`Simulator::place_shoe_bodies`); their mass is in the hull's.
        let mut shoes = Vec::with_capacity(2 * d.n);
        let mut belts = Vec::new();
        for y in [half_b, -half_b] {
            if d.moving {
                belts.push(
                    world.bodies.insert(
                        RigidBodyBuilder::kinematic_position_based().translation(v2(0.0, y)),
                    ),
                );
            }
            for &x in &d.station_x {
                shoes.push(
                    world
                        .bodies
                        .insert(RigidBodyBuilder::kinematic_position_based().translation(v2(x, y))),
                );
            }
        }
        let track = |y: f64| Track {
            y,
            belt_speed: 0.0,
            sprocket_angle: 0.0,
            mode: BeltMode::Driven,
            j: vec![[0.0; 2]; d.n],
            j_prev: vec![[0.0; 2]; d.n],
            shear: vec![Shear::default(); d.n],
            shear_prev: vec![Shear::default(); d.n],
            x: d.station_x.clone(),
            offset: 0.0,
            compaction: vec![d.compaction_per_station; d.n],
            bulldoze: vec![
                if d.bulldozing {
                    d.station_bulldozing(d.sinkage)
                } else {
                    0.0
                };
                d.n
            ],
            sinkage: d.sinkage,
            force: vec![[0.0; 2]; d.n],
            pressure: vec![d.pressure; d.n],
            traction: 0.0,
            drive: 0.0,
            slip: 0.0,
        };
        Ok(Self {
            tracks: [track(half_b), track(-half_b)],
            d,
            world,
            hull,
            shoes,
            belts,
            memory: (config.terrain.memory_cell_m > 0.0).then(|| TerrainMemory {
                cell: config.terrain.memory_cell_m,
                loaded: std::collections::HashMap::default(),
            }),
            steps: 0,
            theta: 0.0,
            last_angle: 0.0,
            prev_vel: [0.0; 2],
            prev_omega: 0.0,
            current_scale: 1.0,
            rig_velocity: None,
            energy: EnergyLedger::default(),
            dozing_scratch: Default::default(),
        })
    }

    /// The fixed integration step \[s\].
    pub fn dt(&self) -> Seconds {
        Seconds(self.d.dt)
    }

    /// Simulated time since the start \[s\].
    pub fn time(&self) -> Seconds {
        Seconds(self.steps as f64 * self.d.dt)
    }

    /// The vehicle state: ground-frame pose (θ unwrapped) and body-frame velocities.
    pub fn state(&self) -> VehicleState {
        let (pos, vel, omega) = self.hull_kinematics();
        let (s, c) = self.last_angle.sin_cos();
        VehicleState {
            x: Metres(pos[0]),
            y: Metres(pos[1]),
            theta: Radians(self.theta),
            vx: MetresPerSecond(c * vel[0] + s * vel[1]),
            vy: MetresPerSecond(-s * vel[0] + c * vel[1]),
            omega: RadiansPerSecond(omega),
        }
    }

    /// Per-track telemetry: belt speed, slip, mean sinkage and sprocket angle.
    pub fn tracks(&self) -> TrackPair {
        let tel = |t: &Track| TrackTelemetry {
            belt_speed: MetresPerSecond(t.belt_speed),
            slip: t.slip,
            sinkage: Metres(t.sinkage),
            sprocket_angle: Radians(t.sprocket_angle),
        };
        TrackPair {
            left: tel(&self.tracks[0]),
            right: tel(&self.tracks[1]),
        }
    }

    /// Hull position, ground-frame velocity and yaw rate.
    fn hull_kinematics(&self) -> ([f64; 2], [f64; 2], f64) {
        let b = &self.world.bodies[self.hull];
        let p = b.translation();
        let v = b.linvel();
        ([p.x, p.y], [v.x, v.y], b.angvel())
    }

    /// Places the kinematic shoe bodies (and the belt bodies of moving tracks) where the
    /// hull and the belts carry them: shoe k of a track at body-frame (x_k, y), the belt at
    /// (offset, y).
    fn place_shoe_bodies(&mut self) {
        let hull = *self.world.bodies[self.hull].position();
        let n = self.d.n;
        for (ti, track) in self.tracks.iter().enumerate() {
            for k in 0..n {
                let at = hull.transform_point(v2(track.x[k], track.y));
                self.world.bodies[self.shoes[ti * n + k]]
                    .set_position(Pose::from_parts(at, hull.rotation), false);
            }
            if let Some(&belt) = self.belts.get(ti) {
                let at = hull.transform_point(v2(track.offset, track.y));
                self.world.bodies[belt].set_position(Pose::from_parts(at, hull.rotation), false);
            }
        }
    }

    /// This step's bulldozing forces on all 2N stations at once, added to each station's
    /// soil force; returns their body-frame lateral sum \[N\] and moment \[N·m\]. Each side
    /// face resists its sideways sliding with at most Wong's resistance of its share of the
    /// face (a Coulomb bound, with no smoothing at zero sliding: a face holds the hull
    /// against a smaller push), and together they stop the hull's sway and yaw rather than
    /// reverse them:
    /// the implicit Coulomb problem of `crate::coulomb` on the vehicle's mass and yaw
    /// inertia (added ones included), from the sway and yaw `free` the step would leave
    /// under every other force.
    fn bulldoze(&mut self, free: [f64; 2]) -> [f64; 2] {
        let d = &self.d;
        let (x, bound, force) = &mut self.dozing_scratch;
        x.clear();
        bound.clear();
        for track in &self.tracks {
            x.extend_from_slice(&track.x);
            bound.extend_from_slice(&track.bulldoze);
        }
        force.resize(x.len(), 0.0);
        crate::coulomb::bulldozing_forces(
            x,
            bound,
            free,
            [1.0 / (d.inv_mass * d.dt), 1.0 / (d.inv_inertia * d.dt)],
            force,
        );
        let mut sum = [0.0; 2];
        for (track, f) in self.tracks.iter_mut().zip(force.chunks(d.n)) {
            for ((station, &fk), &x) in track.force.iter_mut().zip(f).zip(&track.x) {
                station[1] -= fk;
                sum[0] -= fk;
                sum[1] -= x * fk;
            }
        }
        sum
    }

    /// Advances one step `dt` under `command` and returns the track drive forces \[N\]
    /// applied in it: the commanded forces, or under [`TrackCommand::BeltSpeeds`] the
    /// forces the speed servos applied.
    ///
    /// The scheme is a leapfrog (rapier's symplectic Euler read with velocities at half
    /// steps): forces from the positions and shear displacements at the step's start time
    /// `time()` update the hull and belt velocities, rapier moves the bodies, and the shear
    /// displacements then advance with the new velocities. The command is taken as acting
    /// at `time()`, so callers sampling a drive profile should evaluate it there.
    ///
    /// Belt speeds \[m/s\] are held by the tracks' speed servos, an ideal velocity
    /// constraint with a force limit (a RecurDyn velocity motion on the sprocket joint,
    /// behind a motor of finite torque): each step a servo applies the sprocket force that
    /// brings its belt exactly to the commanded speed at the step's end through the belt
    /// equation m_b dV/dt = F − R_int(V) − F_traction, clipped to the motor's capacity at
    /// the belt speed V of the step's start: the torque limit
    /// ±`drive.servo_max_torque_nm` / `tracks.sprocket_radius_m` and the power limit
    /// ±`motor.efficiency` · `motor.rated_power_w` / |V|. While no limit is reached the belt
    /// runs at the commanded speed; at a limit it accelerates as the force-driven belt does.
    /// Force commands are applied as given.
    ///
    /// Errors: [`SimError::NonFiniteDrive`] for NaN or infinite forces or speeds;
    /// [`SimError::Diverged`] when the state leaves the finite, physical range.
    pub fn step(&mut self, command: TrackCommand) -> Result<DriveForces, SimError> {
        if !command.is_finite() {
            let [left, right] = command.values();
            return Err(SimError::NonFiniteDrive {
                t_s: self.time().0,
                left,
                right,
            });
        }
        let f = self.advance(command)?;
        Ok(DriveForces {
            left: Newtons(f[0]),
            right: Newtons(f[1]),
        })
    }

    /// The drive forces \[N\] the next step would apply under `command` (what
    /// [`Simulator::step`] would return now).
    pub fn forces_for(&self, command: TrackCommand) -> DriveForces {
        let targets = match command {
            TrackCommand::Forces(f) => return f,
            TrackCommand::BeltSpeeds(v) => [v.left.0, v.right.0],
        };
        let kin = self.start_kinematics();
        let mut f = [0.0; 2];
        for (ti, (track, target)) in self.tracks.iter().zip(targets).enumerate() {
            // Summed in the order `advance` sums it, so the force is the same to the bit.
            let mut traction = 0.0;
            for k in 0..self.d.n {
                traction += self.d.soil_force(track, k, &kin)[0];
            }
            f[ti] = self.d.servo_force(track.belt_speed, target, traction);
        }
        DriveForces {
            left: Newtons(f[0]),
            right: Newtons(f[1]),
        }
    }

    /// Hull kinematics at the step's start time, as the force field uses them.
    fn start_kinematics(&self) -> Kinematics {
        let (pos, vel, omega) = self.hull_kinematics();
        let angle = self.last_angle;
        let (s, c) = angle.sin_cos();
        // Velocity-dependent forces use the velocity extrapolated to the step's start time
        // (rapier's velocities live at half steps): v_n ≈ v_{n−½} + (v_{n−½} − v_{n−3/2})/2.
        let vel_n = [
            1.5 * vel[0] - 0.5 * self.prev_vel[0],
            1.5 * vel[1] - 0.5 * self.prev_vel[1],
        ];
        let omega_n = 1.5 * omega - 0.5 * self.prev_omega;
        let u = c * vel_n[0] + s * vel_n[1];
        let v = -s * vel_n[0] + c * vel_n[1];
        let v_half = -s * vel[0] + c * vel[1];
        Kinematics {
            pos,
            vel,
            omega,
            angle,
            s,
            c,
            vel_n,
            omega_n,
            u,
            v,
            v_half,
        }
    }

    /// One step under a force or a speed command; returns the drive forces applied.
    fn advance(&mut self, command: TrackCommand) -> Result<[f64; 2], SimError> {
        let values = command.values();
        let dt = self.d.dt;
        let kin = self.start_kinematics();
        let Kinematics {
            pos: _,
            vel,
            omega,
            angle,
            s,
            c,
            vel_n,
            omega_n,
            u: _,
            v: _,
            v_half: _,
        } = kin;

        // On a slope the normal load W cos α shifts towards the downhill shoes: the
        // along-slope pull acts at the centre of mass, `cg_height` above the contact plane,
        // so the pressure's centroid moves by e = h·g/N along and across the hull (a linear
        // distribution along each track; stations that would lift carry nothing). Over a
        // height field the slope is the plane under the stations this step, and level
        // ground brings back the flat's even load.
        let slope = self.d.slope(&kin);
        if let Some(Slope {
            body: g, normal, ..
        }) = slope
        {
            let d = &self.d;
            let e = [d.cg_height * g[0] / normal, d.cg_height * g[1] / normal];
            let l = 2.0 * d.half_length;
            for track in &mut self.tracks {
                let side = if track.y > 0.0 { 1.0 } else { -1.0 };
                let load = normal * (0.5 + side * e[1] / d.centre_distance);
                for k in 0..d.n {
                    let share = (1.0 + 12.0 * e[0] * track.x[k] / (l * l)).max(0.0);
                    track.pressure[k] = (load * share / d.n as f64).max(0.0) / d.station_area;
                    if d.bulldozing {
                        let z = d.soil.sinkage(track.pressure[k], d.shoe_width);
                        track.bulldoze[k] = d.station_bulldozing(z);
                    }
                }
            }
        } else if self.d.height_field.is_some() {
            let d = &self.d;
            for track in &mut self.tracks {
                track.pressure.fill(d.pressure);
                if d.bulldozing {
                    track.bulldoze.fill(d.station_bulldozing(d.sinkage));
                }
            }
        }

        // Terrain memory: each station's compaction resistance and sinkage from the cell under
        // it (virgin, or loaded by an earlier pass).
        if let Some(mem) = &self.memory {
            let d = &self.d;
            for track in &mut self.tracks {
                let mut sinkage = 0.0;
                for k in 0..d.n {
                    let w = to_world(c, s, [track.x[k], track.y]);
                    let p_u = mem.pressure([kin.pos[0] + w[0], kin.pos[1] + w[1]]);
                    let (work, z) = d.compaction_work(track.pressure[k], p_u);
                    track.compaction[k] = d.shoe_width * work / d.n as f64;
                    if d.bulldozing {
                        track.bulldoze[k] = d.station_bulldozing(z);
                    }
                    sinkage += z;
                }
                track.sinkage = sinkage / d.n as f64;
            }
        }

        // rapier keeps user forces and torques across steps: clear them first.
        {
            let b = &mut self.world.bodies[self.hull];
            b.reset_forces(false);
            b.reset_torques(false);
        }

        let d = &self.d;
        let n = d.n;
        let mut belt_mid = [0.0; 2];
        // The soil forces on the shoes, summed (body frame) with their moment about the
        // centre of mass: the shoes are part of the one rigid vehicle body.
        let mut soil_sum = [0.0; 2];
        let mut soil_moment = 0.0;
        for (ti, track) in self.tracks.iter_mut().enumerate() {
            // Janosi–Hanamoto shear from the belt-carried j, plus compaction resistance.
            let mut traction = 0.0;
            let mut lateral = 0.0;
            let mut moment = 0.0;
            for k in 0..n {
                let f = d.soil_force(track, k, &kin);
                track.force[k] = f;
                traction += f[0];
                lateral += f[1];
                moment += track.x[k] * f[1];
            }
            soil_sum[0] += traction;
            soil_sum[1] += lateral;
            soil_moment += moment - track.y * traction;
            track.drive = match command {
                TrackCommand::Forces(_) => values[ti],
                TrackCommand::BeltSpeeds(_) => {
                    d.servo_force(track.belt_speed, values[ti], traction)
                }
            };
            track.traction = traction;
            // Belt circulation: m_b dV/dt = F_drive − R_int(V) − traction, with the viscous
            // part implicit.
            let v_old = track.belt_speed;
            let coulomb = d.internal_coulomb * smooth_sign(v_old);
            let v_new = match track.mode {
                BeltMode::Driven => {
                    let h = 0.5 * dt * d.internal_viscous / d.belt_mass;
                    (v_old * (1.0 - h) + dt / d.belt_mass * (track.drive - coulomb - traction))
                        / (1.0 + h)
                }
                BeltMode::Held(vh) => vh,
            };
            let v_mid = 0.5 * (v_old + v_new);
            match track.mode {
                BeltMode::Driven => {
                    let internal = coulomb + d.internal_viscous * v_mid;
                    self.energy.drive += track.drive * v_mid * dt;
                    self.energy.internal += internal * v_mid * dt;
                }
                BeltMode::Held(_) => {
                    self.energy.rig += (traction * v_mid
                        + 0.5 * d.belt_mass * (v_new * v_new - v_old * v_old) / dt)
                        * dt;
                }
            }
            belt_mid[ti] = v_mid;
            track.belt_speed = v_new;
            track.sprocket_angle += v_new * dt / d.sprocket_radius;
        }

        // Hydrodynamic drag against the motion through the water, and the current force.
        let rel = [
            vel_n[0] - d.water_velocity[0],
            vel_n[1] - d.water_velocity[1],
        ];
        let rel_m = (rel[0] * rel[0] + rel[1] * rel[1]).sqrt();
        let drag = [
            -d.drag_constant * rel_m * rel[0],
            -d.drag_constant * rel_m * rel[1],
        ];
        let current = [
            self.current_scale * d.current_force[0],
            self.current_scale * d.current_force[1],
        ];
        let yaw_drag = -d.yaw_drag_constant * omega_n.abs() * omega_n;
        let gravity = slope.map_or([0.0; 2], |sl| sl.ground);
        if d.bulldozing {
            // The hull's sway and yaw at the step's end under every other force, against
            // which the side faces resist (the implicit problem of `crate::coulomb`).
            let other = [
                drag[0] + current[0] + gravity[0],
                drag[1] + current[1] + gravity[1],
            ];
            let lateral = soil_sum[1] - s * other[0] + c * other[1];
            let free = [
                kin.v_half + dt * d.inv_mass * lateral,
                omega + dt * d.inv_inertia * (soil_moment + yaw_drag),
            ];
            let [dy, dm] = self.bulldoze(free);
            soil_sum[1] += dy;
            soil_moment += dm;
        }
        let hull = &mut self.world.bodies[self.hull];
        let soil_world = to_world(c, s, soil_sum);
        hull.add_force(v2(soil_world[0], soil_world[1]), false);
        hull.add_torque(soil_moment, false);
        hull.add_force(v2(drag[0] + current[0], drag[1] + current[1]), false);
        if gravity != [0.0, 0.0] {
            hull.add_force(v2(gravity[0], gravity[1]), false);
        }
        hull.add_torque(yaw_drag, false);

        self.world.step();
        self.steps += 1;
        #[cfg(test)]
        if let Some([u, v, w]) = self.rig_velocity {
            self.set_body_velocity(u, v, w);
        }

        let (_, vel_new, omega_new) = self.hull_kinematics();
        let new_angle = self.world.bodies[self.hull].rotation().angle();
        let mut dtheta = new_angle - self.last_angle;
        if dtheta > std::f64::consts::PI {
            dtheta -= 2.0 * std::f64::consts::PI;
        } else if dtheta < -std::f64::consts::PI {
            dtheta += 2.0 * std::f64::consts::PI;
        }
        self.theta += dtheta;
        self.last_angle = new_angle;
        self.prev_vel = vel;
        self.prev_omega = omega;

        // The soil's shear state advances with the new (half-step) velocities: first carried
        // with the belts, then loaded by each element's slip over the step.
        let (s2, c2) = (angle + 0.5 * dtheta).sin_cos();
        let u_new = c2 * vel_new[0] + s2 * vel_new[1];
        let v_new = -s2 * vel_new[0] + c2 * vel_new[1];
        // The stresses are fixed in the ground: in the body frame they turn back by dθ.
        let (sr, cr) = (-dtheta).sin_cos();
        let pos_new = self.hull_kinematics().0;
        let (sn, cn) = new_angle.sin_cos();
        let d = &self.d;
        if d.moving {
            for (ti, track) in self.tracks.iter_mut().enumerate() {
                let vt = belt_mid[ti];
                // Each shoe carries its own contact history: its shear state is loaded by its
                // own slip over the step, at its mid-step position.
                let moved = -vt * dt;
                for k in 0..n {
                    let x = track.x[k] + 0.5 * moved;
                    let slip = [
                        (u_new - omega_new * track.y - vt) * dt,
                        (v_new + omega_new * x) * dt,
                    ];
                    match d.model {
                        ShearModel::Displacement => {
                            track.j[k][0] += slip[0];
                            track.j[k][1] += slip[1];
                        }
                        ShearModel::SlidingVelocity => {
                            let here = track.shear[k].rotated(sr, cr);
                            let tau_max =
                                d.strength(x, track.y, track.pressure[k], pos_new, sn, cn);
                            let along = d.grouser_ratio(track.pressure[k]);
                            track.shear[k] = d.shear_response(here, slip, tau_max, along);
                        }
                    }
                }
                track.offset += moved;
                let ground = u_new - omega_new * track.y;
                track.slip = if vt.abs() > 1e-9 {
                    1.0 - ground / vt
                } else {
                    0.0
                };
            }
            self.recycle_shoes();
        } else if d.model == ShearModel::Displacement {
            for track in &mut self.tracks {
                let vt = track.belt_speed;
                // Advection with the belt, dj/dt = slip − V ∂j/∂x, with the upwind
                // difference in space and the trapezoidal rule in time (second order in dt),
                // solved station by station from the entry edge, which lies half a spacing
                // ahead of the first station and carries j = 0.
                std::mem::swap(&mut track.j, &mut track.j_prev);
                let slip_x = u_new - omega_new * track.y - vt;
                let a = vt.abs() * dt / d.spacing;
                let forward = vt >= 0.0;
                let mut up_old = [0.0, 0.0];
                let mut up_new = [0.0, 0.0];
                for i in 0..n {
                    let k = if forward { i } else { n - 1 - i };
                    let ak = if i == 0 { 2.0 * a } else { a };
                    let here = track.j_prev[k];
                    let slip_y = v_new + omega_new * d.station_x[k];
                    let src = [slip_x, slip_y];
                    let mut j = [0.0; 2];
                    for c in 0..2 {
                        j[c] = (here[c] * (1.0 - 0.5 * ak)
                            + 0.5 * ak * (up_old[c] + up_new[c])
                            + src[c] * dt)
                            / (1.0 + 0.5 * ak);
                    }
                    track.j[k] = j;
                    up_old = here;
                    up_new = j;
                }
                let ground = u_new - omega_new * track.y;
                track.slip = if vt.abs() > 1e-9 {
                    1.0 - ground / vt
                } else {
                    0.0
                };
            }
        } else {
            for (ti, track) in self.tracks.iter_mut().enumerate() {
                let vt = belt_mid[ti];
                // Advection with the belt, ∂q/∂t + V ∂q/∂x = 0, with the upwind difference in
                // space and the trapezoidal rule in time, solved station by station from the
                // entry edge, which lies half a spacing ahead of the first station and brings
                // elements with no shear history.
                std::mem::swap(&mut track.shear, &mut track.shear_prev);
                let a = vt.abs() * dt / d.spacing;
                let forward = vt >= 0.0;
                let mut up_old = Shear::default();
                let mut up_new = Shear::default();
                for i in 0..n {
                    let k = if forward { i } else { n - 1 - i };
                    let ak = if i == 0 { 2.0 * a } else { a };
                    let here = track.shear_prev[k].rotated(sr, cr);
                    let carried = here.blend(0.5 * ak, up_old, up_new);
                    up_old = here;
                    up_new = carried;
                    // The element's slip over the ground, (u − Ωy − V, v + Ωx)·dt.
                    let x = d.station_x[k];
                    let delta = [
                        (u_new - omega_new * track.y - vt) * dt,
                        (v_new + omega_new * x) * dt,
                    ];
                    let tau_max = d.strength(x, track.y, track.pressure[k], pos_new, sn, cn);
                    let along = d.grouser_ratio(track.pressure[k]);
                    track.shear[k] = d.shear_response(carried, delta, tau_max, along);
                }
                let ground = u_new - omega_new * track.y;
                track.slip = if vt.abs() > 1e-9 {
                    1.0 - ground / vt
                } else {
                    0.0
                };
            }
        }

        // Terrain memory: the trailing station (the rear one while the track moves forwards
        // over the ground) leaves its pressure on the cells across its width, a cell and a
        // half behind the contact's trailing edge so that no station of this pass reads it.
        if let Some(mem) = &mut self.memory {
            let d = &self.d;
            let across = (d.shoe_width / mem.cell).ceil().max(1.0) as usize + 1;
            let behind = d.half_length + MEMORY_CLEARANCE_CELLS * mem.cell;
            for track in &self.tracks {
                let ground = u_new - omega_new * track.y;
                let (k, x) = if ground >= 0.0 {
                    (n - 1, -behind)
                } else {
                    (0, behind)
                };
                for m in 0..across {
                    let dy = d.shoe_width * (m as f64 / (across - 1) as f64 - 0.5);
                    let w = to_world(cn, sn, [x, track.y + dy]);
                    mem.load([pos_new[0] + w[0], pos_new[1] + w[1]], track.pressure[k]);
                }
            }
        }

        // Work over the step with mid-step velocities (exact for the leapfrog kinetic energy).
        let vm = [0.5 * (vel[0] + vel_new[0]), 0.5 * (vel[1] + vel_new[1])];
        let om = 0.5 * (omega + omega_new);
        let um = c * vm[0] + s * vm[1];
        let vbm = -s * vm[0] + c * vm[1];
        let mut soil_vehicle = 0.0;
        let mut soil_belt = 0.0;
        for (ti, track) in self.tracks.iter().enumerate() {
            for k in 0..n {
                let f = track.force[k];
                soil_vehicle += f[0] * (um - om * track.y) + f[1] * (vbm + om * track.x[k]);
            }
            soil_belt -= track.traction * belt_mid[ti];
        }
        self.energy.soil -= (soil_vehicle + soil_belt) * dt;
        self.energy.drag += (drag[0] * vm[0] + drag[1] * vm[1] + yaw_drag * om) * dt;
        self.energy.current += (current[0] * vm[0] + current[1] * vm[1]) * dt;
        self.energy.gravity += (gravity[0] * vm[0] + gravity[1] * vm[1]) * dt;
        self.place_shoe_bodies();

        let st = self.state();
        let speed = (st.vx.0 * st.vx.0 + st.vy.0 * st.vy.0).sqrt();
        if !st.is_finite() || speed > DIVERGED_SPEED_MPS || st.omega.0.abs() > DIVERGED_SPEED_MPS {
            return Err(SimError::Diverged {
                t_s: self.time().0,
                what: format!("state {st:?}"),
            });
        }
        Ok([self.tracks[0].drive, self.tracks[1].drive])
    }

    /// Recycles the shoes of moving tracks: when the belt has carried its shoes half a
    /// spacing past their stations, the shoe leaving the contact at one end re-enters at the
    /// other with no shear history. The shoes are identical and evenly spaced, so this is the
    /// belt body moved back by one spacing and the shoes' states shifted by one place.
    fn recycle_shoes(&mut self) {
        let d = &self.d;
        let half = 0.5 * d.spacing;
        for track in &mut self.tracks {
            let mut shift = 0.0;
            while track.offset + shift < -half {
                shift += d.spacing;
                track.shear.rotate_right(1);
                track.shear[0] = Shear::default();
                track.j.rotate_right(1);
                track.j[0] = [0.0; 2];
            }
            while track.offset + shift >= half {
                shift -= d.spacing;
                track.shear.rotate_left(1);
                track.shear[d.n - 1] = Shear::default();
                track.j.rotate_left(1);
                track.j[d.n - 1] = [0.0; 2];
            }
            track.offset += shift;
            for (x, x0) in track.x.iter_mut().zip(&d.station_x) {
                *x = x0 + track.offset;
            }
        }
    }

    /// The belt offsets of moving tracks and the belt bodies' body-frame x as rapier places
    /// them \[m\], for tests: (offset, coordinate) per track.
    #[cfg(test)]
    pub(crate) fn belt_offsets(&self) -> Vec<(f64, f64)> {
        let hull = self.world.bodies[self.hull].position();
        self.belts
            .iter()
            .zip(&self.tracks)
            .map(|(&belt, track)| {
                let p = hull.inverse_transform_point(self.world.bodies[belt].translation());
                (track.offset, p.x)
            })
            .collect()
    }

    /// Body-frame x of every shoe body \[m\], as rapier places it, and as the force field
    /// takes it, for tests.
    #[cfg(test)]
    pub(crate) fn shoe_positions(&self) -> Vec<(f64, f64)> {
        let hull = self.world.bodies[self.hull].position();
        let n = self.d.n;
        self.shoes
            .iter()
            .enumerate()
            .map(|(i, h)| {
                let p = hull.inverse_transform_point(self.world.bodies[*h].translation());
                (p.x, self.tracks[i / n].x[i % n])
            })
            .collect()
    }

    /// Per shoe of both tracks (left first, front to rear): its body-frame x \[m\], the
    /// displacement model's j \[m\] and the sliding-velocity model's slip path \[m\], for
    /// tests.
    #[cfg(test)]
    pub(crate) fn shoe_histories(&self) -> Vec<(f64, [f64; 2], f64)> {
        self.tracks
            .iter()
            .flat_map(|t| (0..self.d.n).map(move |k| (t.x[k], t.j[k], t.shear[k].path)))
            .collect()
    }

    /// Sum of the lateral (body y) soil forces of each track in the last step \[N\].
    #[cfg(test)]
    pub(crate) fn lateral_forces(&self) -> [f64; 2] {
        self.tracks
            .each_ref()
            .map(|t| t.force.iter().map(|f| f[1]).sum())
    }

    /// Compaction resistance of each track in the last step \[N\] (terrain memory).
    #[cfg(test)]
    pub(crate) fn compactions(&self) -> [f64; 2] {
        self.tracks
            .each_ref()
            .map(|t| (0..self.d.n).map(|k| self.d.station_compaction(t, k)).sum())
    }

    /// The strength variation field's factor at ground point (x, y) \[m\], for tests.
    #[cfg(test)]
    pub(crate) fn strength_factor_at(&self, x: f64, y: f64) -> f64 {
        self.d.strength_factor(x, y)
    }

    /// Holds the belt speeds (None = driven), for test rigs.
    #[cfg(test)]
    pub(crate) fn set_belt_modes(&mut self, left: BeltMode, right: BeltMode) {
        self.tracks[0].mode = left;
        self.tracks[1].mode = right;
        for t in &mut self.tracks {
            if let BeltMode::Held(v) = t.mode {
                t.belt_speed = v;
            }
        }
    }

    /// Holds the body-frame velocity (u, v, ω) through every following step, for test rigs.
    #[cfg(test)]
    pub(crate) fn hold_body_velocity(&mut self, u: f64, v: f64, omega: f64) {
        self.rig_velocity = Some([u, v, omega]);
        self.set_body_velocity(u, v, omega);
    }

    /// Sets the vehicle's velocity, for test rigs: body-frame u, v and yaw rate.
    #[cfg(test)]
    pub(crate) fn set_body_velocity(&mut self, u: f64, v: f64, omega: f64) {
        let (s, c) = self.last_angle.sin_cos();
        let vel = [c * u - s * v, s * u + c * v];
        self.world.bodies[self.hull].set_linvel(v2(vel[0], vel[1]), false);
        self.world.bodies[self.hull].set_angvel(omega, false);
        self.prev_vel = vel;
        self.prev_omega = omega;
    }

    /// Scales the current force, for test rigs that ramp a pull.
    #[cfg(test)]
    pub(crate) fn set_pull_fraction(&mut self, f: f64) {
        self.current_scale = f;
    }

    /// Sum of the longitudinal soil forces of each track in the last step \[N\].
    #[cfg(test)]
    pub(crate) fn tractions(&self) -> [f64; 2] {
        [self.tracks[0].traction, self.tracks[1].traction]
    }

    /// Normal load on every station \[N\] (even on the flat; shifted downhill on a slope).
    #[cfg(test)]
    pub(crate) fn normal_loads(&self) -> Vec<f64> {
        self.tracks
            .iter()
            .flat_map(|t| t.pressure.iter().map(|p| p * self.d.station_area))
            .collect()
    }

    /// The work ledger so far.
    #[cfg(test)]
    pub(crate) fn energy(&self) -> EnergyLedger {
        self.energy
    }

    /// Kinetic energy of the vehicle (one rigid body, its shoes included) plus the belts'
    /// circulation \[J\].
    #[cfg(test)]
    pub(crate) fn kinetic_energy(&self) -> f64 {
        let (_, v, w) = self.hull_kinematics();
        let b = &self.world.bodies[self.hull];
        let bodies = 0.5 * b.mass() * (v[0] * v[0] + v[1] * v[1])
            + 0.5 * b.mass_properties().effective_angular_inertia() * w * w;
        let belts: f64 = self
            .tracks
            .iter()
            .map(|t| 0.5 * self.d.belt_mass * t.belt_speed * t.belt_speed)
            .sum();
        bodies + belts
    }
}
