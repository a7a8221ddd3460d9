//! The simulator's configuration: vehicle, tracks, soil, water, drive reading and
//! integration, loadable from TOML (every section optional, unknown keys rejected).

use std::path::Path;

use serde::{Deserialize, Serialize};

use dslv_types::{DriveExpr, DriveProgram, DriveReading, Metres};

use crate::error::SimError;

/// Standard gravity \[m/s²\].
pub(crate) const G: f64 = 9.80665;

/// The rigid hull: mass, yaw inertia, submerged weight and hydrodynamic added mass.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct VehicleParameters {
    /// Free-text name of the vehicle.
    pub name: String,
    /// Total mass in air, tracks included \[kg\]. Default 1600 (seed paper, section 2.1).
    pub mass_kg: f64,
    /// Yaw moment of inertia about the centre of mass \[kg·m²\]. Default 986.7, a uniform
    /// 2.2 m × 1.6 m slab: m(L² + W²)/12.
    pub yaw_inertia_kgm2: f64,
    /// Weight minus buoyancy \[N\]: the normal load the tracks carry. Default 490.5
    /// (about 50 kg negative buoyancy, seed section 2.1).
    pub submerged_weight_n: f64,
    /// Hydrodynamic added mass \[kg\], applied isotropically in surge and sway (the 2-D rigid
    /// body has one mass). Default 0, as in the seed's virtual prototype.
    pub added_mass_kg: f64,
    /// Hydrodynamic added yaw inertia \[kg·m²\]. Default 0.
    pub added_yaw_inertia_kgm2: f64,
    /// Height of the centre of mass above the track contact plane \[m\]: the lever of the
    /// front/rear and side-to-side load transfer on a slope. Default 0.65, half the 1.3 m
    /// hull height (the seed gives none).
    pub cg_height_m: f64,
}

impl Default for VehicleParameters {
    fn default() -> Self {
        Self {
            name: "DSLV full scale (seed paper, section 2)".into(),
            mass_kg: 1600.0,
            yaw_inertia_kgm2: 1600.0 * (2.2 * 2.2 + 1.6 * 1.6) / 12.0,
            submerged_weight_n: 490.5,
            added_mass_kg: 0.0,
            added_yaw_inertia_kgm2: 0.0,
            cg_height_m: 0.65,
        }
    }
}

/// The two crawler tracks: geometry, shoe bodies, belt and internal resistance.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TrackParameters {
    /// Ground-contact length of each track \[m\]. Default 2.0 (fits the 2.2 m hull; the
    /// seed does not give it).
    pub contact_length_m: f64,
    /// Shoe (track) width \[m\]; the smaller plate dimension b of Bekker's equation. Default 0.3.
    pub shoe_width_m: f64,
    /// Distance between the two track centre lines B \[m\]. Default 1.3.
    pub centre_distance_m: f64,
    /// Ground-contact shoe bodies per track (2..=256). Default 24.
    pub shoes_per_track: usize,
    /// Mass of each shoe body \[kg\], taken out of the vehicle mass (the total stays
    /// `vehicle.mass_kg`). Default 2.
    pub shoe_mass_kg: f64,
    /// Effective circulating mass of each belt \[kg\], the inertia of the belt equation,
    /// when set: the whole of it (belt, sprocket, idler, rollers and motor reflected to the
    /// belt). Default unset: the inertia comes from the bodies
    /// ([`SimConfig::belt_inertia_kg`]), the closed loop's shoes plus
    /// `tracks.rotating_mass_kg` plus the motor rotor `motor.rotor_inertia_kgm2` reflected
    /// through the reducer. Trajectory files written before commit 1789cb6 record 40 (5 for the
    /// prototypes), so they re-simulate as they were.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub belt_mass_kg: Option<f64>,
    /// The sprocket, idler and road rollers of each track reflected to the belt, Σ I/r²
    /// \[kg\] (a solid disc of mass m rolling at its own radius adds m/2). Default 0: the seed
    /// gives none. Part of the belt's inertia when `belt_mass_kg` is unset.
    #[serde(skip_serializing_if = "is_zero")]
    pub rotating_mass_kg: f64,
    /// Sprocket pitch radius \[m\]: converts belt travel into the encoder's sprocket angle
    /// and torque drive values into belt forces. Default 0.15.
    pub sprocket_radius_m: f64,
    /// Coulomb part of the internal resistance of each track (bearing friction, track
    /// winding) \[N\], against the belt's motion. Default 5.
    pub internal_resistance_n: f64,
    /// Viscous part of the internal resistance of each track \[N per m/s of belt speed\].
    /// Default 10.
    pub internal_damping_n_per_mps: f64,
    /// Calibration factor on the lateral (sideways) component of the soil's shear force on
    /// the shoes, like RecurDyn's track "lateral friction factor": 1 is the soil's own
    /// isotropic Mohr–Coulomb strength; smaller values model shoes that skid sideways more
    /// easily than the soil's strength allows, a calibration, not soil physics. Default 1
    /// (no calibration). The displacement model's Figure 10a calibration was 0.025
    /// (`configs/vehicle/displacement.toml`, docs/simulator.md).
    pub lateral_shear_factor: f64,
    /// How the shoes of the ground run move (see [`ShoeMotion`]). Default `moving`.
    pub shoes: ShoeMotion,
    /// Height h of the grousers (the cleats across each shoe) \[m\], below
    /// `shoe_width_m`. Along the track the soil between the grousers shears on its base
    /// and on its two side faces, so the longitudinal strength of each station rises to
    /// c (1 + 2h/b) + p tan φ (1 + 0.64 (h/b) arccot(h/b)) (Bekker's grouser formula for
    /// the maximum thrust of a track, applied to every station; the lateral strength keeps
    /// the soil's c + p tan φ); with `soil.bulldozing` the side faces push soil as deep as
    /// the sinkage plus h. Default 0: no grousers, as before (and left out of the TOML
    /// that trajectory files record, so theirs stay byte-identical).
    #[serde(skip_serializing_if = "is_zero")]
    pub grouser_height_m: f64,
}

impl Default for TrackParameters {
    fn default() -> Self {
        Self {
            contact_length_m: 2.0,
            shoe_width_m: 0.3,
            centre_distance_m: 1.3,
            shoes_per_track: 24,
            shoe_mass_kg: 2.0,
            belt_mass_kg: None,
            rotating_mass_kg: 0.0,
            sprocket_radius_m: 0.15,
            internal_resistance_n: 5.0,
            internal_damping_n_per_mps: 10.0,
            lateral_shear_factor: 1.0,
            shoes: ShoeMotion::Moving,
            grouser_height_m: 0.0,
        }
    }
}

/// How the shoe bodies of a track's ground run move relative to the hull.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ShoeMotion {
    /// The shoes are fixed to the hull at evenly spaced stations; the belt's shear history
    /// is carried past them by an upwind advection of a per-station state. The default
    /// until commit 1789cb6 (`configs/vehicle/welded_shoes.toml`).
    Welded,
    /// The shoes ride on their belt: each track's shoe bodies move along the hull's x axis
    /// at the belt speed; a shoe that leaves the contact at one end re-enters at the other
    /// with no shear history, so each shoe's shear state is its own contact history
    /// (j = i·x on a straight run). The default.
    #[default]
    Moving,
}

/// How the soil's shear acts on a belt element in contact.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ShearModel {
    /// Janosi–Hanamoto on the belt-carried shear-displacement vector j, directed against j,
    /// with no unloading (the default before issue 14; kept selectable, with
    /// `tracks.lateral_shear_factor` 0.025 for its Figure 10 calibration:
    /// `configs/vehicle/displacement.toml`).
    Displacement,
    /// Against each contact point's sliding velocity (Wong's skid-steering theory, Chrono
    /// SCM), magnitude from Janosi–Hanamoto on the element's accumulated slip path, with
    /// Wong's unloading–reloading rule (`soil.shear_unloading_ratio`) when the slip reverses.
    /// The default.
    #[default]
    SlidingVelocity,
}

/// Soil parameters of the Bekker pressure–sinkage and Janosi–Hanamoto shear models, in SI.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SoilParameters {
    /// Free-text name of the soil.
    pub name: String,
    /// Where the values come from.
    pub source: String,
    /// Cohesive modulus of deformation k_c \[N/m^(n+1)\].
    pub k_c: f64,
    /// Frictional modulus of deformation k_φ \[N/m^(n+2)\].
    pub k_phi: f64,
    /// Sinkage exponent n (dimensionless).
    pub n: f64,
    /// Cohesion c \[Pa\].
    pub cohesion_pa: f64,
    /// Angle of shearing resistance φ \[degrees\].
    pub friction_angle_deg: f64,
    /// Shear deformation modulus K of Janosi–Hanamoto \[m\].
    pub shear_modulus_m: f64,
    /// RecurDyn's sinkage ratio r_s (unloading slope k_u = p_u/(z_u r_s)). Kept for the
    /// record; the planar model has no normal unloading cycles, so it does not enter the
    /// forces.
    pub sinkage_ratio: f64,
    /// Ratio r_u of the shear unloading–reloading rule (Wong): when an element's slip
    /// reverses, its shear stress falls (and on reloading rises again) linearly along the
    /// slope k_u = (c + p tan φ)/(K r_u), 1/r_u times as stiff as the initial
    /// Janosi–Hanamoto tangent, back to the loading curve where the unloading began: a
    /// reversal of r_u·K (1.25 mm on the seed soil) unloads a saturated element fully.
    /// Default 0.05, by analogy with RecurDyn's sinkage ratio for the
    /// normal direction (the seed gives no shear value).
    pub shear_unloading_ratio: f64,
    /// How the shear acts on a belt element (see [`ShearModel`]). Default `sliding_velocity`.
    pub shear_model: ShearModel,
    /// Relative standard deviation of the soil strength (c and tan φ) at the nodes of a grid
    /// of `variation_cell_m` cells (node values from rand_distr's `Uniform` on \[−√3, √3\],
    /// seeded by `--seed`, interpolated bilinearly: two thirds of it between the nodes on
    /// average); 0 = homogeneous.
    pub strength_variation: f64,
    /// Cell size of the strength variation field \[m\]. Default 0.5.
    pub variation_cell_m: f64,
    /// Whether a shoe sliding sideways also pushes a soil wedge with its side face:
    /// Wong's bulldozing resistance from the sinkage (see
    /// [`SoilParameters::bulldozing_resistance`]) on each shoe's share l/N of the track's
    /// side, against its sideways sliding and added to the shear; a Coulomb force found
    /// implicitly each step for all shoes together, so it can stop the sliding but never
    /// reverse it and does not depend on the step. Default false (the datasets made before
    /// it are unchanged).
    pub bulldozing: bool,
    /// Unit weight γ_s of the soil in place \[N/m³\] (submerged, γ_sat − γ_water, under
    /// water), for the bulldozing resistance. Defaults: 8000 for the seed soil and 4000
    /// for the deep-sea clay (submerged), 15000 for the sandy loam (in air): typical
    /// values, not from the seed.
    pub unit_weight_n_m3: f64,
}

impl Default for SoilParameters {
    fn default() -> Self {
        Self::seed()
    }
}

impl SoilParameters {
    /// The seed paper's Table 1, read in RecurDyn's N-mm-s units and converted to SI
    /// (k_c 0.4171 N/mm^(n+1), k_φ 0.012 N/mm^(n+2), n 0.7, c 0.00172 N/mm², φ 29°,
    /// K 25 mm, sinkage ratio 0.05).
    pub fn seed() -> Self {
        Self {
            name: "seed Table 1 (RecurDyn, N-mm-s units read into SI)".into(),
            source: "seed paper Table 1; k_c = 0.4171 N/mm^1.7 = 52.51 kN/m^1.7, \
                     k_phi = 0.012 N/mm^2.7 = 1510.7 kN/m^2.7"
                .into(),
            k_c: 0.4171 * 1000f64.powf(1.7),
            k_phi: 0.012 * 1000f64.powf(2.7),
            n: 0.7,
            cohesion_pa: 1720.0,
            friction_angle_deg: 29.0,
            shear_modulus_m: 0.025,
            sinkage_ratio: 0.05,
            shear_unloading_ratio: 0.05,
            shear_model: ShearModel::SlidingVelocity,
            strength_variation: 0.0,
            variation_cell_m: 0.5,
            bulldozing: false,
            unit_weight_n_m3: 8000.0,
        }
    }

    /// A soft deep-sea clay: low friction angle, a few kPa of undrained strength, soft in
    /// compression. Representative values inside published ranges, not a measurement (see
    /// `configs/soil/deep_sea.toml` and docs/modelling.md for the sources).
    pub fn deep_sea() -> Self {
        Self {
            name: "soft deep-sea clay (representative)".into(),
            source: "ranges from Grupe et al. 2001 (Deep-Sea Res. II 48, Peru Basin: undrained \
                     strength of the top layer a few kPa), Choi et al. 2011 (Ocean Eng. 38, KR5 \
                     area shear strength) and Wong, Theory of Ground Vehicles (Bekker values of \
                     saturated clays)"
                .into(),
            k_c: 2.0e3,
            k_phi: 60.0e3,
            n: 0.5,
            cohesion_pa: 3000.0,
            friction_angle_deg: 4.0,
            shear_modulus_m: 0.02,
            sinkage_ratio: 0.05,
            shear_unloading_ratio: 0.05,
            shear_model: ShearModel::SlidingVelocity,
            strength_variation: 0.0,
            variation_cell_m: 0.5,
            bulldozing: false,
            unit_weight_n_m3: 4000.0,
        }
    }

    /// A land soil: Wong's sandy loam (Land Locomotion Laboratory, 15 % moisture: k_c
    /// 5.27 kN/m^(n+1), k_φ 1515.04 kN/m^(n+2), n 0.7, c 1.72 kPa, φ 29°; J. Y. Wong, Theory
    /// of Ground Vehicles, table of Bekker values), the row whose n, k_φ, c and φ the seed's
    /// Table 1 uses with a k_c ten times larger; K = 25 mm as in the seed. The 2:1
    /// prototype's in-air default.
    pub fn sandy_loam() -> Self {
        Self {
            name: "sandy loam, 15 % moisture (Wong, Bekker values of the LLL)".into(),
            source: "J. Y. Wong, Theory of Ground Vehicles, ch. 2 (Bekker's values, Land \
                     Locomotion Laboratory); K = 25 mm from the seed's Table 1"
                .into(),
            k_c: 5.27e3,
            k_phi: 1515.04e3,
            unit_weight_n_m3: 15000.0,
            ..Self::seed()
        }
    }

    /// Bekker's pressure–sinkage modulus k_c/b + k_φ \[N/m^(n+2)\] for a plate of width `b` \[m\].
    pub fn bekker_modulus(&self, b: f64) -> f64 {
        self.k_c / b + self.k_phi
    }

    /// Bekker pressure p = (k_c/b + k_φ)zⁿ \[Pa\] at sinkage `z` \[m\] under a plate of width `b`.
    pub fn pressure(&self, z: f64, b: f64) -> f64 {
        self.bekker_modulus(b) * z.max(0.0).powf(self.n)
    }

    /// Static sinkage z0 = (p/(k_c/b + k_φ))^(1/n) \[m\] under pressure `p` \[Pa\].
    pub fn sinkage(&self, p: f64, b: f64) -> f64 {
        (p.max(0.0) / self.bekker_modulus(b)).powf(1.0 / self.n)
    }

    /// Mohr–Coulomb shear strength c + p tan φ \[Pa\] at normal pressure `p` \[Pa\].
    pub fn shear_strength(&self, p: f64) -> f64 {
        self.cohesion_pa + p.max(0.0) * self.friction_angle_deg.to_radians().tan()
    }

    /// Janosi–Hanamoto shear stress τ = (c + p tan φ)(1 − e^(−j/K)) \[Pa\] at shear
    /// displacement magnitude `j` \[m\].
    pub fn shear_stress(&self, p: f64, j: f64) -> f64 {
        self.shear_strength(p) * (1.0 - (-j.abs() / self.shear_modulus_m).exp())
    }

    /// Compaction resistance of one track, R_c = b(k_c/b + k_φ)z0^(n+1)/(n+1) \[N\], under
    /// pressure `p` \[Pa\] with shoe width `b` \[m\].
    pub fn compaction_resistance(&self, p: f64, b: f64) -> f64 {
        let z0 = self.sinkage(p, b);
        b * self.bekker_modulus(b) * z0.powf(self.n + 1.0) / (self.n + 1.0)
    }

    /// Terzaghi's bearing capacity factors (N_c, N_q, N_γ) at the friction angle: N_q =
    /// e^(π tan φ) tan²(45° + φ/2) (Prandtl–Reissner), N_c = (N_q − 1) cot φ (π + 2 at
    /// φ = 0), N_γ = 2(N_q + 1) tan φ (Vesić).
    pub fn bearing_capacity_factors(&self) -> (f64, f64, f64) {
        let phi = self.friction_angle_deg.to_radians();
        let t = phi.tan();
        let n_q = (std::f64::consts::PI * t).exp()
            * (std::f64::consts::FRAC_PI_4 + 0.5 * phi).tan().powi(2);
        let n_c = if t > 1e-9 {
            (n_q - 1.0) / t
        } else {
            std::f64::consts::PI + 2.0
        };
        (n_c, n_q, 2.0 * (n_q + 1.0) * t)
    }

    /// Wong's bulldozing resistance per unit length of a face pushing soil at sinkage `z`
    /// \[m\]: 0.67 c z K_pc + 0.5 z² γ_s K_pγ \[N/m\], with K_pc = (N_c − tan φ) cos² φ and
    /// K_pγ = (2N_γ/tan φ + 1) cos² φ (J. Y. Wong, Theory of Ground Vehicles, ch. 2;
    /// with Vesić's N_γ the ratio N_γ/tan φ is 2(N_q + 1), finite at φ = 0).
    pub fn bulldozing_resistance(&self, z: f64) -> f64 {
        let (k_pc, k_pg) = self.bulldozing_pressure_coefficients();
        self.bulldozing_resistance_with(z, k_pc, k_pg)
    }

    /// The passive earth pressure coefficients (K_pc, K_pγ) of
    /// [`SoilParameters::bulldozing_resistance`]: (N_c − tan φ) cos² φ and
    /// (2 N_γ / tan φ + 1) cos² φ = (4(N_q + 1) + 1) cos² φ.
    pub fn bulldozing_pressure_coefficients(&self) -> (f64, f64) {
        let phi = self.friction_angle_deg.to_radians();
        let (n_c, n_q, _) = self.bearing_capacity_factors();
        let t = phi.tan();
        let cos2 = phi.cos().powi(2);
        ((n_c - t) * cos2, (4.0 * (n_q + 1.0) + 1.0) * cos2)
    }

    /// [`SoilParameters::bulldozing_resistance`] at sinkage `z` \[m\] with the coefficients
    /// `k_pc`, `k_pg` computed once by [`SoilParameters::bulldozing_pressure_coefficients`].
    pub(crate) fn bulldozing_resistance_with(&self, z: f64, k_pc: f64, k_pg: f64) -> f64 {
        let z = z.max(0.0);
        0.67 * self.cohesion_pa * z * k_pc + 0.5 * z * z * self.unit_weight_n_m3 * k_pg
    }

    /// Wong's thrust of a uniformly loaded track at slip `i` (0..=1]:
    /// F = (A c + W tan φ)\[1 − (K/(i l))(1 − e^(−i l/K))\] \[N\], with contact area
    /// `area` \[m²\], normal load `load` \[N\] and contact length `length` \[m\].
    pub fn wong_thrust(&self, area: f64, load: f64, length: f64, slip: f64) -> f64 {
        let fmax = area * self.cohesion_pa + load * self.friction_angle_deg.to_radians().tan();
        if slip <= 0.0 {
            return 0.0;
        }
        let x = slip * length / self.shear_modulus_m;
        fmax * (1.0 - (1.0 - (-x).exp()) / x)
    }
}

/// The water: density, hull drag and the current.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct WaterParameters {
    /// Water density ρ \[kg/m³\]. Default 1047 (seawater at 4500 m, seed section 4.1).
    pub density_kg_m3: f64,
    /// Drag coefficient C_d of F_d = ½ρC_dSv². Default 0.981 (fitted to CFD, seed Fig. 8).
    pub drag_coefficient: f64,
    /// Wetted area S \[m²\]. Default 1.77.
    pub wetted_area_m2: f64,
    /// Constant current interference force F_c on the hull \[N\]. Default 25 (seed section 4.1).
    pub current_force_n: f64,
    /// Direction the current force pushes towards, in the ground frame, counter-clockwise
    /// from the X axis \[degrees\]. Default 90: across the vehicle's initial heading (the
    /// seed calls it a lateral interference).
    pub current_direction_deg: f64,
    /// Water velocity over the ground \[m/s\] along `current_direction_deg`; the drag acts on
    /// the velocity relative to it. Default 0: the seed models the current only as the
    /// constant force.
    pub current_speed_mps: f64,
    /// Hydrodynamic yaw damping constant k_ψ of M = −k_ψ|ω|ω \[N·m·s²\]. Default 498: strip
    /// theory for a 2.2 m long, 1.3 m high hull rotating about its middle,
    /// ½ρC_d h L⁴/32 with C_d = 1 (not in the seed, which gives no yaw drag).
    pub yaw_drag_nms2: f64,
}

impl Default for WaterParameters {
    fn default() -> Self {
        Self {
            density_kg_m3: 1047.0,
            drag_coefficient: 0.981,
            wetted_area_m2: 1.77,
            current_force_n: 25.0,
            current_direction_deg: 90.0,
            current_speed_mps: 0.0,
            yaw_drag_nms2: 0.5 * 1047.0 * 1.0 * 1.3 * 2.2f64.powi(4) / 32.0,
        }
    }
}

impl WaterParameters {
    /// The quadratic drag constant k_d = ½ρC_dS \[N·s²/m²\] (≈ 909 for the defaults).
    pub fn drag_constant(&self) -> f64 {
        0.5 * self.density_kg_m3 * self.drag_coefficient * self.wetted_area_m2
    }
}

/// Reading of the drive values.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DriveParameters {
    /// How the drive expressions' values are read (`sprocket_speed_degps`, the default:
    /// sprocket speeds in deg/s held by the speed servo, the only reading under which the
    /// seed's Figure 10 shapes appear; `sprocket_force_n`, `sprocket_torque_nm`,
    /// `sprocket_torque_nmm`: forces on the belt). See docs/modelling.md.
    pub unit: DriveReading,
    /// Largest sprocket torque the speed servo of `sprocket_speed_degps` can apply (the
    /// motor and reducer's capacity) \[N·m\]; the belt force limit is this over
    /// `tracks.sprocket_radius_m`. Default 170, the reducer's maximum torque of the seed's
    /// test prototype (section 4.3): 1133 N at the full-scale 0.15 m sprocket. Unused by
    /// the force and torque readings.
    pub servo_max_torque_nm: f64,
}

impl Default for DriveParameters {
    fn default() -> Self {
        Self {
            unit: DriveReading::default(),
            servo_max_torque_nm: 170.0,
        }
    }
}

/// Each track's drive motor and reducer (seed paper, section 2): the limits of the speed
/// controller that holds the sprocket speed under the `sprocket_speed_degps` reading. Its
/// force on the belt is limited by the sprocket torque (`drive.servo_max_torque_nm`) and by
/// the power the motor delivers at the sprocket: |F| ≤ η P / |V| at belt speed V.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MotorParameters {
    /// Rated shaft power of each track's motor \[W\]. Default 450 (seed: 450 W brushless
    /// motors, full scale; the seed gives none for the prototype, which keeps this value).
    pub rated_power_w: f64,
    /// Supply voltage \[V\]. Default 110 (seed). Recorded only: the seed gives no motor
    /// constants (torque per ampere, winding resistance), so it sets no limit here.
    pub voltage_v: f64,
    /// Reduction ratio of the spur-gear reducer, motor turns per sprocket turn. Default 160
    /// (seed: 1:160). Sets the motor speed the sensors' encoder sees.
    pub reduction_ratio: f64,
    /// Efficiency from the motor shaft to the sprocket (reducer, seals, oil in the
    /// housing), in (0, 1]. Default 0.6, the middle of the seed's 50–70 %.
    pub efficiency: f64,
    /// Moment of inertia of the motor's rotor (and the reducer's input gear) \[kg·m²\]: it
    /// turns `reduction_ratio` times faster than the sprocket, so the belt feels it as a
    /// mass J N²/r² (`tracks.sprocket_radius_m` = r), part of the belt's inertia when
    /// `tracks.belt_mass_kg` is unset. Default 0: the seed gives no motor data. (A 4e-5
    /// kg·m² rotor through 1:160 at r = 0.15 m would add 45.5 kg.)
    #[serde(skip_serializing_if = "is_zero")]
    pub rotor_inertia_kgm2: f64,
}

impl Default for MotorParameters {
    fn default() -> Self {
        Self {
            rated_power_w: 450.0,
            voltage_v: 110.0,
            reduction_ratio: 160.0,
            efficiency: 0.6,
            rotor_inertia_kgm2: 0.0,
        }
    }
}

impl MotorParameters {
    /// The power the motor delivers at the sprocket, η P \[W\] (270 W by default).
    pub fn sprocket_power_w(&self) -> f64 {
        self.efficiency * self.rated_power_w
    }
}

/// What the vehicle's sensors add to the recorded trajectory: Gaussian noise (drawn from the
/// run's `seed`) on the pose and velocities, and the sprocket encoders' quantisation. All
/// zero by default (the trajectory is the truth). The noise is added to the samples
/// `simulate` records, not to the physics or to [`crate::Simulator::state`].
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SensorParameters {
    /// Standard deviation of the position fix, each ground axis \[m\]. Default 0.
    pub position_sigma_m: f64,
    /// Standard deviation of the heading \[rad\]. Default 0.
    pub heading_sigma_rad: f64,
    /// Standard deviation of the body-frame speeds vx and vy \[m/s\]. Default 0.
    pub speed_sigma_mps: f64,
    /// Standard deviation of the yaw rate \[rad/s\]. Default 0.
    pub yaw_rate_sigma_radps: f64,
    /// Counts per motor revolution of each motor's encoder (0: the exact sprocket angle).
    /// The recorded sprocket angle is the whole counts times 2π/(counts ×
    /// `motor.reduction_ratio`). Default 0.
    pub encoder_counts_per_rev: u32,
}

impl SensorParameters {
    /// True when every sigma is 0 and the encoder is exact.
    pub fn is_exact(&self) -> bool {
        self == &Self::default()
    }
}

/// Time integration and output sampling.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct IntegrationParameters {
    /// Integration step \[ms\]. Default 5.
    pub dt_ms: f64,
    /// Output sampling interval \[s\]; must be a whole number of steps. Default 0.1.
    pub sample_interval_s: f64,
    /// rapier solver iterations per step (1..=16). Default 1: the vehicle is one rigid
    /// body (the shoes are kinematic bodies placed with it), so there are no joints or
    /// contacts to correct iteratively.
    pub solver_iterations: usize,
}

impl Default for IntegrationParameters {
    fn default() -> Self {
        Self {
            dt_ms: 5.0,
            sample_interval_s: 0.1,
            solver_iterations: 1,
        }
    }
}

impl IntegrationParameters {
    /// The step in seconds.
    pub fn dt_s(&self) -> f64 {
        self.dt_ms * 1e-3
    }
}

/// The ground the vehicle drives on: a plane, flat by default (the seed's assumption), or
/// a height field.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TerrainParameters {
    /// Inclination of the plane seafloor \[degrees\], 0..45. Default 0 (flat). The
    /// along-slope component W sin α of the submerged weight pulls the hull downhill and the
    /// normal load W cos α shifts towards the downhill shoes by the centre of mass's lever
    /// `vehicle.cg_height_m`.
    pub slope_deg: f64,
    /// Direction of steepest ascent in the ground frame, counter-clockwise from +X
    /// \[degrees\]. Default 0.
    pub slope_azimuth_deg: f64,
    /// Cell size of the terrain memory \[m\]: a ground-fixed grid whose cells keep the
    /// largest pressure a track has left on them (its plastic sinkage), so a later pass,
    /// a loop crossing its own track, reloads disturbed soil along RecurDyn's
    /// unloading–reloading line (`soil.sinkage_ratio`). 0 = no memory (every shoe on
    /// virgin soil). Default 0.
    pub memory_cell_m: f64,
    /// A height-field file for real bathymetry (format in docs/simulator.md, "Height
    /// fields"; [`crate::HeightField`]), read when the simulator is built: the plane the
    /// tracks rest on over it (fitted to the heights under the shoe stations every step)
    /// replaces the plane slope, so `slope_deg` must stay 0. A relative path in a config
    /// file read by [`SimConfig::load`] or [`SimConfig::merged_with_file`] is resolved
    /// against that file's folder (and recorded so); elsewhere against the working
    /// directory. Default none (the plane).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub height_field: Option<std::path::PathBuf>,
}

/// Everything the simulator needs. `Default` is the seed paper's full-scale vehicle on the
/// seed soil; every TOML section and key is optional and falls back to it.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SimConfig {
    /// The hull.
    pub vehicle: VehicleParameters,
    /// The tracks.
    pub tracks: TrackParameters,
    /// The soil.
    pub soil: SoilParameters,
    /// Water and current.
    pub water: WaterParameters,
    /// Reading of the drive values.
    pub drive: DriveParameters,
    /// The drive motors and reducers.
    pub motor: MotorParameters,
    /// Sensor noise and quantisation of the recorded trajectory.
    pub sensors: SensorParameters,
    /// Step and sampling.
    pub integration: IntegrationParameters,
    /// The ground's slope.
    pub terrain: TerrainParameters,
    /// Seed of the soil strength variation field (unused while it is 0).
    pub seed: u64,
}

/// Whether a value is exactly zero (serde: a field left out of the TOML at its default).
fn is_zero(v: &f64) -> bool {
    *v == 0.0
}

fn check(field: &'static str, v: f64, ok: bool, expected: &'static str) -> Result<(), SimError> {
    if v.is_finite() && ok {
        Ok(())
    } else {
        Err(SimError::InvalidConfig {
            field,
            value: v.to_string(),
            expected,
            location: None,
        })
    }
}

fn positive(field: &'static str, v: f64) -> Result<(), SimError> {
    check(field, v, v > 0.0, "a finite number > 0")
}

fn non_negative(field: &'static str, v: f64) -> Result<(), SimError> {
    check(field, v, v >= 0.0, "a finite number >= 0")
}

impl SimConfig {
    /// The 2:1 scaled test prototype of the seed's section 4.3 (lengths halved, mass
    /// divided by 8, areas by 4) as the seed tested it: in air (positions from GPS), so no
    /// buoyancy (the tracks carry the full weight, 200 kg × g = 1961 N), no hydrodynamic
    /// drag, yaw drag or current, on a land soil ([`SoilParameters::sandy_loam`]). The
    /// underwater variant is [`SimConfig::prototype_underwater`].
    pub fn prototype() -> Self {
        let wet = Self::prototype_underwater();
        Self {
            vehicle: VehicleParameters {
                name: "DSLV 2:1 scaled test prototype in air (seed paper, section 4.3)".into(),
                submerged_weight_n: wet.vehicle.mass_kg * G,
                ..wet.vehicle
            },
            water: WaterParameters {
                density_kg_m3: 0.0,
                current_force_n: 0.0,
                yaw_drag_nms2: 0.0,
                ..wet.water
            },
            soil: SoilParameters::sandy_loam(),
            ..wet
        }
    }

    /// The 2:1 prototype under water (shallow seawater, 1025 kg/m³, on the seed soil):
    /// submerged weight, wetted area and current force scaled from the full-scale vehicle
    /// (÷8, ÷4, ÷4), yaw drag by strip theory (docs/simulator.md).
    pub fn prototype_underwater() -> Self {
        let full = Self::default();
        Self {
            vehicle: VehicleParameters {
                name: "DSLV 2:1 scaled test prototype under water (seed paper, section 4.3)".into(),
                mass_kg: 200.0,
                yaw_inertia_kgm2: 200.0 * (1.1 * 1.1 + 0.8 * 0.8) / 12.0,
                submerged_weight_n: 490.5 / 8.0,
                cg_height_m: 0.325,
                ..full.vehicle
            },
            tracks: TrackParameters {
                contact_length_m: 1.0,
                shoe_width_m: 0.15,
                centre_distance_m: 0.65,
                shoes_per_track: 24,
                shoe_mass_kg: 0.25,
                sprocket_radius_m: 0.075,
                ..full.tracks
            },
            water: WaterParameters {
                density_kg_m3: 1025.0,
                wetted_area_m2: 1.77 / 4.0,
                current_force_n: 25.0 / 4.0,
                yaw_drag_nms2: 0.5 * 1025.0 * 1.0 * 0.65 * 1.1f64.powi(4) / 32.0,
                ..full.water
            },
            ..full
        }
    }

    /// Parses a complete or partial TOML configuration over the defaults.
    ///
    /// Errors: [`SimError::Toml`] (syntax, unknown keys, wrong types: the message shows the
    /// line with a caret) or [`SimError::InvalidConfig`] (a value out of range: the field,
    /// the value, the allowed range and the line it was set on).
    pub fn from_toml(text: &str) -> Result<Self, SimError> {
        Self::default().merged_with_toml(text, "config text")
    }

    /// Reads a TOML file over the defaults (see [`SimConfig::from_toml`] for the errors,
    /// plus [`SimError::Io`]).
    pub fn load(path: &Path) -> Result<Self, SimError> {
        Self::default().merged_with_file(path)
    }

    /// A copy of `self` with the sections and keys present in the TOML file at `path`
    /// replaced (file overrides this config; absent keys keep their value).
    /// A relative `terrain.height_field` the file sets is resolved against the file's folder.
    pub fn merged_with_file(&self, path: &Path) -> Result<Self, SimError> {
        let text = std::fs::read_to_string(path).map_err(|source| SimError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        let mut merged = self.merged_with_toml(&text, &path.display().to_string())?;
        let sets_grid = toml::from_str::<toml::Table>(&text)
            .ok()
            .and_then(|t| t.get("terrain")?.get("height_field").cloned())
            .is_some();
        if sets_grid && let Some(grid) = &merged.terrain.height_field {
            merged.terrain.height_field = Some(crate::terrain::resolved(grid, path.parent()));
        }
        Ok(merged)
    }

    /// A copy of `self` with the keys present in `text` (TOML) replaced; `what` names the
    /// text in errors. The result is validated; an invalid value names the line of `text`
    /// that set it.
    pub fn merged_with_toml(&self, text: &str, what: &str) -> Result<Self, SimError> {
        self.merged(text, what)
            .map_err(|e| e.located(|field| dslv_types::locate_toml_key(text, what, field)))
    }

    /// [`SimConfig::merged_with_toml`] without locating invalid values (for text that is not
    /// the user's own, such as a scenario's re-serialised `[config]` table).
    pub(crate) fn merged(&self, text: &str, what: &str) -> Result<Self, SimError> {
        let toml_err = |message: String| SimError::Toml {
            what: what.to_string(),
            message,
        };
        // Parsing the text alone into the (all-default) typed config first reports unknown
        // keys and wrong types with the text's own line and a caret; after the merge below
        // the spans would be lost.
        toml::from_str::<SimConfig>(text).map_err(|e| toml_err(e.to_string()))?;
        let overlay: toml::Table = toml::from_str(text).map_err(|e| toml_err(e.to_string()))?;
        let mut base = toml::Table::try_from(self).map_err(|e| toml_err(e.to_string()))?;
        merge(&mut base, overlay);
        let merged: SimConfig = toml::Value::Table(base)
            .try_into()
            .map_err(|e: toml::de::Error| toml_err(e.to_string()))?;
        merged.validate()?;
        Ok(merged)
    }

    /// Length of each track's closed belt loop \[m\]: the ground and return runs plus the
    /// wrap round a sprocket and an idler of the sprocket's pitch radius at the ends of the
    /// contact, 2l + 2πr (4.942 m by default).
    pub fn belt_loop_length_m(&self) -> f64 {
        let t = &self.tracks;
        2.0 * t.contact_length_m + 2.0 * std::f64::consts::PI * t.sprocket_radius_m
    }

    /// The belt equation's inertia, the effective circulating mass of each track \[kg\]:
    /// `tracks.belt_mass_kg` when it is set, otherwise from the bodies: the closed loop's
    /// shoes (the ground run's `shoes_per_track` shoes at their pitch l/N, so the loop
    /// holds `belt_loop_length_m()`·N/l of them, 59.3 × 2 kg = 118.6 kg by default), plus
    /// `tracks.rotating_mass_kg`, plus the motor rotor reflected through the reducer,
    /// J N²/r². Every shoe of the loop moves at the belt speed, round the sprocket and
    /// idler as well, so the loop's kinetic energy is ½ m_loop V².
    pub fn belt_inertia_kg(&self) -> f64 {
        let t = &self.tracks;
        if let Some(m) = t.belt_mass_kg {
            return m;
        }
        let loop_shoes = self.belt_loop_length_m() * t.shoes_per_track as f64 / t.contact_length_m;
        let ratio = self.motor.reduction_ratio / t.sprocket_radius_m;
        loop_shoes * t.shoe_mass_kg
            + t.rotating_mass_kg
            + self.motor.rotor_inertia_kgm2 * ratio * ratio
    }

    /// The drive program of these two expressions under this config's reading
    /// (`drive.unit`) and sprocket radius: the command for every instant.
    pub fn program(&self, left: DriveExpr, right: DriveExpr) -> DriveProgram {
        DriveProgram {
            left,
            right,
            reading: self.drive.unit,
            sprocket_radius: Metres(self.tracks.sprocket_radius_m),
        }
    }

    /// The configuration as TOML text (what trajectory files record).
    pub fn to_toml(&self) -> String {
        toml::to_string(self).unwrap_or_default()
    }

    /// Rejects NaN, negative and out-of-range values with the field's name.
    pub fn validate(&self) -> Result<(), SimError> {
        let v = &self.vehicle;
        positive("vehicle.mass_kg", v.mass_kg)?;
        positive("vehicle.yaw_inertia_kgm2", v.yaw_inertia_kgm2)?;
        positive("vehicle.submerged_weight_n", v.submerged_weight_n)?;
        non_negative("vehicle.added_mass_kg", v.added_mass_kg)?;
        non_negative("vehicle.added_yaw_inertia_kgm2", v.added_yaw_inertia_kgm2)?;
        non_negative("vehicle.cg_height_m", v.cg_height_m)?;
        let g = &self.terrain;
        check(
            "terrain.slope_deg",
            g.slope_deg,
            (0.0..45.0).contains(&g.slope_deg),
            "an angle in [0, 45) degrees",
        )?;
        check(
            "terrain.slope_azimuth_deg",
            g.slope_azimuth_deg,
            true,
            "a finite angle",
        )?;
        if let Some(grid) = &g.height_field {
            if grid.as_os_str().is_empty() {
                return Err(SimError::InvalidConfig {
                    field: "terrain.height_field",
                    value: "\"\"".into(),
                    expected: "the path of a height-field file",
                    location: None,
                });
            }
            check(
                "terrain.slope_deg",
                g.slope_deg,
                g.slope_deg == 0.0,
                "0 with terrain.height_field (the height field's own gradient is the slope)",
            )?;
        }
        check(
            "terrain.memory_cell_m",
            g.memory_cell_m,
            g.memory_cell_m == 0.0 || (0.005..=10.0).contains(&g.memory_cell_m),
            "0 (no terrain memory) or a cell size in [0.005, 10] m",
        )?;
        let t = &self.tracks;
        positive("tracks.contact_length_m", t.contact_length_m)?;
        positive("tracks.shoe_width_m", t.shoe_width_m)?;
        positive("tracks.centre_distance_m", t.centre_distance_m)?;
        let n = t.shoes_per_track;
        if !(2..=256).contains(&n) {
            return Err(SimError::InvalidConfig {
                field: "tracks.shoes_per_track",
                value: n.to_string(),
                expected: "an integer in 2..=256",
                location: None,
            });
        }
        positive("tracks.shoe_mass_kg", t.shoe_mass_kg)?;
        check(
            "tracks.shoe_mass_kg",
            t.shoe_mass_kg,
            2.0 * n as f64 * t.shoe_mass_kg < 0.5 * v.mass_kg,
            "small enough that the shoes carry less than half the vehicle mass",
        )?;
        if let Some(m) = t.belt_mass_kg {
            positive("tracks.belt_mass_kg", m)?;
            check(
                "tracks.rotating_mass_kg",
                t.rotating_mass_kg,
                t.rotating_mass_kg == 0.0,
                "0 (unset) with tracks.belt_mass_kg, which is the whole circulating mass",
            )?;
            check(
                "motor.rotor_inertia_kgm2",
                self.motor.rotor_inertia_kgm2,
                self.motor.rotor_inertia_kgm2 == 0.0,
                "0 (unset) with tracks.belt_mass_kg, which is the whole circulating mass",
            )?;
        }
        non_negative("tracks.rotating_mass_kg", t.rotating_mass_kg)?;
        non_negative("motor.rotor_inertia_kgm2", self.motor.rotor_inertia_kgm2)?;
        positive("tracks.sprocket_radius_m", t.sprocket_radius_m)?;
        non_negative("tracks.internal_resistance_n", t.internal_resistance_n)?;
        non_negative(
            "tracks.internal_damping_n_per_mps",
            t.internal_damping_n_per_mps,
        )?;
        check(
            "tracks.lateral_shear_factor",
            t.lateral_shear_factor,
            (0.0..=1.0).contains(&t.lateral_shear_factor),
            "a number in 0..=1",
        )?;
        check(
            "tracks.grouser_height_m",
            t.grouser_height_m,
            t.grouser_height_m >= 0.0 && t.grouser_height_m < t.shoe_width_m,
            "a height in [0, tracks.shoe_width_m) m",
        )?;
        let s = &self.soil;
        non_negative("soil.k_c", s.k_c)?;
        non_negative("soil.k_phi", s.k_phi)?;
        check(
            "soil.k_c",
            s.k_c,
            s.k_c / t.shoe_width_m + s.k_phi > 0.0,
            "k_c and k_phi not both zero",
        )?;
        check("soil.n", s.n, s.n > 0.0 && s.n <= 3.0, "a number in (0, 3]")?;
        non_negative("soil.cohesion_pa", s.cohesion_pa)?;
        check(
            "soil.friction_angle_deg",
            s.friction_angle_deg,
            (0.0..90.0).contains(&s.friction_angle_deg),
            "an angle in [0, 90) degrees",
        )?;
        positive("soil.shear_modulus_m", s.shear_modulus_m)?;
        non_negative("soil.sinkage_ratio", s.sinkage_ratio)?;
        non_negative("soil.unit_weight_n_m3", s.unit_weight_n_m3)?;
        check(
            "soil.shear_unloading_ratio",
            s.shear_unloading_ratio,
            s.shear_unloading_ratio > 0.0 && s.shear_unloading_ratio <= 1.0,
            "a ratio in (0, 1]",
        )?;
        check(
            "soil.strength_variation",
            s.strength_variation,
            (0.0..=0.5).contains(&s.strength_variation),
            "a relative standard deviation in 0..=0.5",
        )?;
        positive("soil.variation_cell_m", s.variation_cell_m)?;
        let w = &self.water;
        non_negative("water.density_kg_m3", w.density_kg_m3)?;
        non_negative("water.drag_coefficient", w.drag_coefficient)?;
        non_negative("water.wetted_area_m2", w.wetted_area_m2)?;
        non_negative("water.current_force_n", w.current_force_n)?;
        check(
            "water.current_direction_deg",
            w.current_direction_deg,
            true,
            "a finite angle",
        )?;
        non_negative("water.current_speed_mps", w.current_speed_mps)?;
        non_negative("water.yaw_drag_nms2", w.yaw_drag_nms2)?;
        positive("drive.servo_max_torque_nm", self.drive.servo_max_torque_nm)?;
        let n = &self.sensors;
        non_negative("sensors.position_sigma_m", n.position_sigma_m)?;
        non_negative("sensors.heading_sigma_rad", n.heading_sigma_rad)?;
        non_negative("sensors.speed_sigma_mps", n.speed_sigma_mps)?;
        non_negative("sensors.yaw_rate_sigma_radps", n.yaw_rate_sigma_radps)?;
        let m = &self.motor;
        positive("motor.rated_power_w", m.rated_power_w)?;
        positive("motor.voltage_v", m.voltage_v)?;
        positive("motor.reduction_ratio", m.reduction_ratio)?;
        check(
            "motor.efficiency",
            m.efficiency,
            m.efficiency > 0.0 && m.efficiency <= 1.0,
            "a ratio in (0, 1]",
        )?;
        let i = &self.integration;
        check(
            "integration.dt_ms",
            i.dt_ms,
            i.dt_ms >= 0.01 && i.dt_ms <= 20.0,
            "a step in 0.01..=20 ms",
        )?;
        positive("integration.sample_interval_s", i.sample_interval_s)?;
        let ratio = i.sample_interval_s / i.dt_s();
        check(
            "integration.sample_interval_s",
            i.sample_interval_s,
            ratio >= 1.0 - 1e-9 && (ratio - ratio.round()).abs() < 1e-6,
            "a whole multiple of integration.dt_ms",
        )?;
        if !(1..=16).contains(&i.solver_iterations) {
            return Err(SimError::InvalidConfig {
                field: "integration.solver_iterations",
                value: i.solver_iterations.to_string(),
                expected: "an integer in 1..=16",
                location: None,
            });
        }
        Ok(())
    }
}

fn merge(base: &mut toml::Table, overlay: toml::Table) {
    for (k, v) in overlay {
        match (base.get_mut(&k), v) {
            (Some(toml::Value::Table(b)), toml::Value::Table(o)) => merge(b, o),
            (_, v) => {
                base.insert(k, v);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const REL_TOL: f64 = 1e-3;

    fn close(a: f64, b: f64, rel: f64) -> bool {
        (a - b).abs() <= rel * b.abs()
    }

    #[test]
    fn seed_soil_converts_to_the_reference_si_values() {
        let s = SoilParameters::seed();
        assert!(close(s.k_c, 52.51e3, REL_TOL), "{}", s.k_c);
        assert!(close(s.k_phi, 1510.7e3, REL_TOL), "{}", s.k_phi);
    }

    #[test]
    fn drag_constant_is_909() {
        assert!(close(
            WaterParameters::default().drag_constant(),
            909.0,
            REL_TOL
        ));
    }

    #[test]
    fn default_and_prototype_validate() {
        SimConfig::default().validate().expect("default");
        SimConfig::prototype().validate().expect("prototype");
        SimConfig::prototype_underwater()
            .validate()
            .expect("prototype under water");
    }

    #[test]
    fn partial_toml_overrides_only_its_keys() {
        let c = SimConfig::prototype()
            .merged_with_toml("[soil]\ncohesion_pa = 3000.0\n", "test")
            .expect("merge");
        assert_eq!(c.soil.cohesion_pa, 3000.0);
        assert_eq!(c.vehicle.mass_kg, 200.0);
    }

    #[test]
    fn unknown_keys_and_bad_values_are_named() {
        let e = SimConfig::from_toml("[tracks]\nshoes = 3\n").expect_err("unknown");
        assert!(e.to_string().contains("shoes"), "{e}");
        let e = SimConfig::from_toml("[vehicle]\nmass_kg = -1.0\n").expect_err("neg");
        assert!(e.to_string().contains("vehicle.mass_kg"), "{e}");
        let e = SimConfig::from_toml("[vehicle]\nmass_kg = nan\n").expect_err("nan");
        assert!(e.to_string().contains("vehicle.mass_kg"), "{e}");
        let e = SimConfig::from_toml("[integration]\nsample_interval_s = 0.0033\n")
            .expect_err("not a multiple");
        assert!(e.to_string().contains("sample_interval_s"), "{e}");
        let e = SimConfig::from_toml("[drive]\nunit = \"furlongs\"\n").expect_err("unit");
        assert!(e.to_string().contains("furlongs"), "{e}");
        for key in [
            "rated_power_w",
            "voltage_v",
            "reduction_ratio",
            "efficiency",
        ] {
            for bad in ["-1.0", "0.0", "nan", "inf"] {
                let e = SimConfig::from_toml(&format!("[motor]\n{key} = {bad}\n"))
                    .expect_err("bad motor value");
                assert!(
                    e.to_string().contains(&format!("motor.{key}")),
                    "{key} {bad}: {e}"
                );
            }
        }
        for key in [
            "position_sigma_m",
            "heading_sigma_rad",
            "speed_sigma_mps",
            "yaw_rate_sigma_radps",
        ] {
            for bad in ["-1.0", "nan", "inf"] {
                let e = SimConfig::from_toml(&format!("[sensors]\n{key} = {bad}\n"))
                    .expect_err("bad sigma");
                assert!(
                    e.to_string().contains(&format!("sensors.{key}")),
                    "{key} {bad}: {e}"
                );
            }
        }
        let e = SimConfig::from_toml("[motor]\nefficiency = 1.5\n").expect_err("η > 1");
        assert!(e.to_string().contains("(0, 1]"), "{e}");
        for bad in ["-1.0", "0.0", "nan", "inf"] {
            let text =
                format!("[drive]\nunit = \"sprocket_speed_degps\"\nservo_max_torque_nm = {bad}\n");
            let e = SimConfig::from_toml(&text).expect_err("servo limit");
            assert!(
                e.to_string().contains("drive.servo_max_torque_nm"),
                "{bad}: {e}"
            );
        }
    }

    #[test]
    fn toml_errors_show_the_line_with_a_caret_and_bad_values_their_range() {
        let text = "[vehicle]\nmass_kg = 1600.0\n\n[tracks]\nshoes = 3\n";
        let e = SimConfig::from_toml(text)
            .expect_err("unknown key")
            .to_string();
        assert!(e.contains("line 5"), "{e}");
        assert!(e.contains("shoes = 3") && e.contains('^'), "{e}");
        let e = SimConfig::from_toml("[soil]\nn = \"high\"\n")
            .expect_err("wrong type")
            .to_string();
        assert!(e.contains("line 2") && e.contains('^'), "{e}");
        let text = "seed = 3\n[water]\ndensity_kg_m3 = 1000.0\n  yaw_drag_nms2 = -4.0\n";
        let e = SimConfig::from_toml(text).expect_err("negative");
        match &e {
            SimError::InvalidConfig {
                field,
                value,
                expected,
                location: Some(at),
            } => {
                assert_eq!(*field, "water.yaw_drag_nms2");
                assert_eq!(value, "-4");
                assert_eq!(*expected, "a finite number >= 0");
                assert!(at.contains("line 4, column 3"), "{at}");
                assert!(at.contains("  yaw_drag_nms2 = -4.0"), "{at}");
                assert!(at.contains("|   ^^^^^^^^^^^^^"), "{at}");
            }
            other => panic!("not located: {other}"),
        }
        let shown = e.to_string();
        assert!(
            shown.contains("water.yaw_drag_nms2 = -4") && shown.contains("line 4"),
            "{shown}"
        );
        // A value that is wrong because of another key's value is reported without a line
        // when the text does not set it.
        let e = SimConfig::prototype()
            .merged_with_toml("[integration]\ndt_ms = 7.0\n", "t")
            .expect_err("not a multiple");
        assert!(
            matches!(&e, SimError::InvalidConfig { field, location: None, .. } if *field == "integration.sample_interval_s"),
            "{e}"
        );
    }

    #[test]
    fn preset_files_in_configs_match_the_built_in_presets() {
        let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../configs");
        let full = SimConfig::default();
        let file = SimConfig::load(&root.join("vehicle/dslv.toml")).expect("dslv.toml");
        assert_eq!(file, full);
        for (file, want) in [
            ("vehicle/prototype.toml", SimConfig::prototype()),
            (
                "vehicle/prototype_underwater.toml",
                SimConfig::prototype_underwater(),
            ),
        ] {
            let proto = SimConfig::load(&root.join(file)).expect(file);
            assert_eq!(proto.vehicle, want.vehicle, "{file}");
            assert_eq!(proto.tracks, want.tracks, "{file}");
            assert_eq!(proto.water, want.water, "{file}");
            assert_eq!(proto.drive, want.drive, "{file}");
            assert_eq!(proto.motor, want.motor, "{file}");
            assert_eq!(proto.soil, want.soil, "{file}");
        }
        let loam = SimConfig::load(&root.join("soil/sandy_loam.toml")).expect("sandy_loam.toml");
        assert_eq!(loam.soil, SoilParameters::sandy_loam());
        let seed = SimConfig::load(&root.join("soil/seed.toml")).expect("seed.toml");
        assert_eq!(seed.soil, SoilParameters::seed());
        let deep = SimConfig::load(&root.join("soil/deep_sea.toml")).expect("deep_sea.toml");
        assert_eq!(deep.soil, SoilParameters::deep_sea());
        let moving = SimConfig::load(&root.join("vehicle/moving_shoes.toml")).expect("moving");
        assert_eq!(moving.tracks.shoes, ShoeMotion::Moving);
        let welded = SimConfig::load(&root.join("vehicle/welded_shoes.toml")).expect("welded");
        assert_eq!(welded.tracks.shoes, ShoeMotion::Welded);
        let memory = SimConfig::load(&root.join("vehicle/terrain_memory.toml")).expect("memory");
        assert_eq!(memory.terrain.memory_cell_m, 0.1);
    }

    /// The belt's inertia from the bodies, worked by hand: the default loop is 2·2 + 2π·0.15
    /// = 4.9425 m, 24 shoes per 2 m gives 59.31 shoes of 2 kg; a set `belt_mass_kg` is the
    /// whole of it (old trajectory files), and is an error beside the parts it replaces.
    #[test]
    fn belt_inertia_comes_from_the_loops_shoes_and_the_reflected_parts() {
        let c = SimConfig::default();
        let loop_m = 4.0 + 0.3 * std::f64::consts::PI;
        assert!((c.belt_loop_length_m() - loop_m).abs() < 1e-12);
        assert!((c.belt_inertia_kg() - loop_m * 12.0 * 2.0).abs() < 1e-12);
        assert!((c.belt_inertia_kg() - 118.62).abs() < 0.01);
        let proto = SimConfig::prototype();
        let proto_loop = 2.0 + 0.15 * std::f64::consts::PI;
        assert!((proto.belt_inertia_kg() - proto_loop * 24.0 * 0.25).abs() < 1e-12);
        // A 4e-5 kg·m² rotor through 1:160 at r = 0.15 m: 4e-5 · 160² / 0.15² = 45.51 kg.
        let parts = SimConfig::from_toml(
            "[tracks]\nrotating_mass_kg = 3.0\n[motor]\nrotor_inertia_kgm2 = 4e-5\n",
        )
        .expect("parts");
        let rotor = 4e-5 * 160.0 * 160.0 / (0.15 * 0.15);
        assert!((parts.belt_inertia_kg() - (c.belt_inertia_kg() + 3.0 + rotor)).abs() < 1e-9);
        let set = SimConfig::from_toml("[tracks]\nbelt_mass_kg = 40.0\n").expect("set");
        assert_eq!(set.belt_inertia_kg(), 40.0);
        assert!(set.to_toml().contains("belt_mass_kg = 40.0"));
        assert!(!c.to_toml().contains("belt_mass_kg"));
        for text in [
            "[tracks]\nbelt_mass_kg = 40.0\nrotating_mass_kg = 1.0\n",
            "[tracks]\nbelt_mass_kg = 40.0\n[motor]\nrotor_inertia_kgm2 = 1e-4\n",
            "[tracks]\nbelt_mass_kg = 0.0\n",
            "[tracks]\nrotating_mass_kg = -1.0\n",
            "[motor]\nrotor_inertia_kgm2 = nan\n",
        ] {
            let e = SimConfig::from_toml(text).expect_err(text).to_string();
            assert!(
                e.contains("tracks.belt_mass_kg")
                    || e.contains("tracks.rotating_mass_kg")
                    || e.contains("motor.rotor_inertia_kgm2"),
                "{text}: {e}"
            );
            assert!(e.contains("line"), "{text}: {e}");
        }
    }

    #[test]
    fn terrain_memory_cell_out_of_range_is_a_typed_error() {
        for bad in [-0.1, 0.001, 11.0, f64::NAN] {
            let mut c = SimConfig::default();
            c.terrain.memory_cell_m = bad;
            assert!(
                matches!(c.validate(), Err(SimError::InvalidConfig { field, .. }) if field == "terrain.memory_cell_m"),
                "{bad}"
            );
        }
        let e = SimConfig::from_toml("[tracks]\nshoes = \"sliding\"\n").expect_err("unknown");
        assert!(matches!(e, SimError::Toml { .. }), "{e}");
    }

    #[test]
    fn grouser_height_out_of_range_is_a_typed_error() {
        for bad in [-0.01, 0.3, 0.5, f64::NAN, f64::INFINITY] {
            let mut c = SimConfig::default();
            c.tracks.grouser_height_m = bad;
            let e = c.validate().expect_err("bad grouser height");
            assert!(
                matches!(&e, SimError::InvalidConfig { field, expected, .. }
                    if *field == "tracks.grouser_height_m" && expected.contains("shoe_width_m")),
                "{bad}: {e}"
            );
        }
        let c = SimConfig::from_toml("[tracks]\ngrouser_height_m = 0.05\n").expect("parse");
        assert_eq!(c.tracks.grouser_height_m, 0.05);
        assert_eq!(SimConfig::from_toml(&c.to_toml()).expect("round trip"), c);
        let e = SimConfig::from_toml("[tracks]\ngrouser_height_m = -1.0\n").expect_err("neg");
        assert!(e.to_string().contains("line 2"), "{e}");
    }

    #[test]
    fn height_field_config_resolves_its_grid_against_the_config_folder() {
        let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../configs");
        let c = SimConfig::load(&root.join("vehicle/ridge.toml")).expect("ridge.toml");
        let grid = c.terrain.height_field.clone().expect("a height field");
        assert!(grid.starts_with(root.join("vehicle")), "{}", grid.display());
        let field = crate::HeightField::load(&grid).expect("the ridge grid");
        assert!((field.height(3.0, 0.0) - 0.3).abs() < 1e-9);
        crate::Simulator::new(&c).expect("simulator over the ridge");
        // Round trip of the recorded config keeps the (resolved) path.
        assert_eq!(SimConfig::from_toml(&c.to_toml()).expect("round trip"), c);
        // From text, a relative path stays as written (the working directory's).
        let t = SimConfig::from_toml("[terrain]\nheight_field = \"g.csv\"\n").expect("text");
        assert_eq!(t.terrain.height_field.as_deref(), Some(Path::new("g.csv")));
    }

    #[test]
    fn bulldozing_unit_weight_out_of_range_is_a_typed_error() {
        for bad in [-1.0, f64::NAN, f64::INFINITY] {
            let mut c = SimConfig::default();
            c.soil.unit_weight_n_m3 = bad;
            let e = c.validate().expect_err("bad unit weight");
            assert!(
                matches!(&e, SimError::InvalidConfig { field, expected, .. }
                    if *field == "soil.unit_weight_n_m3" && expected.contains(">= 0")),
                "{bad}: {e}"
            );
        }
        let c = SimConfig::from_toml("[soil]\nbulldozing = true\nunit_weight_n_m3 = 0.0\n")
            .expect("parse");
        assert!(c.soil.bulldozing && c.validate().is_ok());
        let e = SimConfig::from_toml("[soil]\nbulldozing = 1\n").expect_err("not a bool");
        assert!(matches!(e, SimError::Toml { .. }), "{e}");
    }

    #[test]
    fn toml_round_trip_is_lossless() {
        let c = SimConfig::prototype();
        assert_eq!(SimConfig::from_toml(&c.to_toml()).expect("parse"), c);
    }

    #[test]
    fn static_sinkage_matches_the_reference() {
        let s = SoilParameters::seed();
        let p = 490.5 / 1.2;
        assert!(close(p, 408.75, REL_TOL));
        assert!(
            close(s.sinkage(p, 0.3), 6.84e-6, 5e-3),
            "{}",
            s.sinkage(p, 0.3)
        );
        let p_air = 1600.0 * G / 1.2;
        assert!(close(s.sinkage(p_air, 0.3), 0.967e-3, 5e-3));
        assert!(close(2.0 * s.compaction_resistance(p_air, 0.3), 4.46, 5e-3));
    }

    #[test]
    fn wong_thrust_matches_the_reference_table() {
        let s = SoilParameters::seed();
        for (i, f) in [(0.001, 91.0), (0.01, 728.0), (0.1, 2044.0), (1.0, 2306.7)] {
            let got = s.wong_thrust(1.2, 490.5, 2.0, i);
            assert!(close(got, f, 2e-3), "i = {i}: {got} vs {f}");
        }
    }
}
