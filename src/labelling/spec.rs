//! Every parameter of Algorithm 1 in one value, stored with each label (DESIGN §4).

use std::fmt;
use std::str::FromStr;

use serde::{Deserialize, Serialize};

use crate::cloud::normals::NormalConfig;
use crate::icp::{IcpConfig, IcpPreset};

fn default_map_surface_variation() -> f64 {
    NormalConfig::default().max_surface_variation
}

/// Which scans build the map of frame k (paper §III-B).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize, utoipa::ToSchema)]
#[serde(rename_all = "lowercase")]
pub enum Scenario {
    /// A prior map exists: scans k−10 … k+20 (excluding k).
    Localization,
    /// Only the past is mapped: scans k−10 … k−1.
    Slam,
}

impl Scenario {
    /// `(previous, next)` scans of the map window: (10, 20) or (10, 0).
    pub fn window(self) -> (usize, usize) {
        match self {
            Scenario::Localization => (10, 20),
            Scenario::Slam => (10, 0),
        }
    }

    pub fn as_str(self) -> &'static str {
        match self {
            Scenario::Localization => "localization",
            Scenario::Slam => "slam",
        }
    }
}

impl fmt::Display for Scenario {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

impl FromStr for Scenario {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "localization" => Ok(Scenario::Localization),
            "slam" => Ok(Scenario::Slam),
            _ => Err(format!(
                "unknown scenario `{s}` (expected `localization` or `slam`)"
            )),
        }
    }
}

/// Where the runs start and which poses place the map.
#[derive(
    Debug, Clone, Copy, Default, PartialEq, Eq, Hash, Serialize, Deserialize, utoipa::ToSchema,
)]
#[serde(rename_all = "lowercase")]
pub enum Start {
    /// Algorithm 1 as in the paper: the map placed with the reference poses, each run started at
    /// the reference pose perturbed by ξ_o. The label is the error of a scan-to-map ICP whose
    /// start is off by about σ.
    #[default]
    Reference,
    /// The odometry's own registration problem (`slam` only; [`crate::odometry`] run over the
    /// sequence from its first scan with this spec's map and ICP parameters): the map placed
    /// with the odometry's *estimated* poses, each run started at its constant-velocity guess
    /// perturbed by ξ_o, and ξ_i the error of the registered increment k−1 → k against the
    /// reference increment, Log((T̄_{k−1}⁻¹T̄_k)⁻¹·(T̂_{k−1}⁻¹T̂_k)): at ξ_o = 0, the per-registration
    /// error whose covariance an increment filter fuses (DESIGN §4's measurement NEES e_k).
    /// A departure from DESIGN §4, which labels only from the reference: a filter fuses the
    /// odometry's error, and in a tunnel that is its lost velocity, not a σ-sized start error.
    Odometry,
}

impl Start {
    pub fn as_str(self) -> &'static str {
        match self {
            Start::Reference => "reference",
            Start::Odometry => "odometry",
        }
    }
}

impl fmt::Display for Start {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

impl FromStr for Start {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "reference" => Ok(Start::Reference),
            "odometry" => Ok(Start::Odometry),
            _ => Err(format!(
                "unknown start `{s}` (expected `reference` or `odometry`)"
            )),
        }
    }
}

/// Default start spread σ of ξ_o = (ρ; φ): 1 m, 1 m, 0.2 m, 5°, 5°, 10° (paper Table I).
pub const DEFAULT_SIGMA: [f64; 6] = [
    1.0,
    1.0,
    0.2,
    5.0 * std::f64::consts::PI / 180.0,
    5.0 * std::f64::consts::PI / 180.0,
    10.0 * std::f64::consts::PI / 180.0,
];

/// Most runs per frame any spec may ask for (the paper: 100); a server's `max_samples` (default
/// 10 000, [`crate::service::limits::Limits`]) is what its clients get.
pub const MAX_SAMPLES: usize = 1_000_000;

/// Largest translation σ of the start perturbation (m) any spec may ask for (a server's
/// `max_sigma_translation`, default 100 m, is what its clients get); rotation σ's are at most π.
pub const MAX_SIGMA_TRANSLATION: f64 = 10_000.0;

/// Largest map window on either side (scans): 500 scans of 120k points are ~700 MB of map.
pub const MAX_WINDOW_SCANS: usize = 500;

/// Most neighbours of a map normal (the PCA is O(k) per point).
pub const MAX_NORMAL_NEIGHBOURS: usize = 500;

/// Parameters of Monte Carlo labelling. [`LabelSpec::new`] gives DESIGN §4's defaults for a
/// scenario; the stored JSON always holds every field, so a label can be recomputed from it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
#[serde(deny_unknown_fields)]
pub struct LabelSpec {
    pub scenario: Scenario,
    /// x: scans before k in the map.
    pub previous_scans: usize,
    /// y: scans after k in the map.
    pub next_scans: usize,
    /// Map voxel (m). 1.0.
    pub map_voxel: f64,
    /// Scan voxel (m). 0.1.
    pub scan_voxel: f64,
    /// Neighbours for the map normals (PCA). 20.
    pub normal_neighbours: usize,
    /// n: perturbed ICP runs per frame. 100.
    pub samples: usize,
    /// σ of the start perturbation ξ_o, translation first (m, m, m, rad, rad, rad). Applied on
    /// the right, in the sensor frame: T_init = T̄·Exp(ξ_o) (DESIGN §3; the paper writes
    /// Exp(ξ_o)·T̄, which about a distant world origin would turn a 10° yaw into metres).
    pub sigma: [f64; 6],
    /// Point-to-plane ICP of each run (DESIGN §4 labelling defaults).
    #[schema(value_type = Object)]
    pub icp: IcpConfig,
    /// Map points whose normal fit has a surface variation λ₀/(λ₀+λ₁+λ₂) above this are not
    /// planar and are not matched. 0.1 (the `accurate` ICP preset: 0.03); specs stored before
    /// the field existed read as 0.1.
    #[serde(default = "default_map_surface_variation")]
    pub map_surface_variation: f64,
    /// A run counts as converged when it ends within this ‖ρ‖ of the reference (m). 0.5.
    pub converged_translation: f64,
    /// … and within this ‖φ‖ (rad). 2°.
    pub converged_rotation: f64,
    /// Seed of the RNG streams: one per (seed, frame, sample).
    pub seed: u64,
    /// Where the runs start ([`Start`]). `reference` (the paper's); specs stored before the
    /// field existed read as `reference`.
    #[serde(default)]
    pub start: Start,
}

impl LabelSpec {
    pub fn new(scenario: Scenario) -> Self {
        let (previous_scans, next_scans) = scenario.window();
        Self {
            scenario,
            previous_scans,
            next_scans,
            map_voxel: 1.0,
            scan_voxel: 0.1,
            normal_neighbours: 20,
            samples: 100,
            sigma: DEFAULT_SIGMA,
            icp: IcpConfig::default(),
            map_surface_variation: default_map_surface_variation(),
            converged_translation: 0.5,
            converged_rotation: 2.0_f64.to_radians(),
            seed: 0,
            start: Start::Reference,
        }
    }

    /// The ICP settings of `preset` ([`IcpPreset::icp`] and its target planarity for the map);
    /// the map and scan voxels and the normals' neighbours stay the spec's.
    pub fn with_icp_preset(mut self, preset: IcpPreset) -> Self {
        self.icp = preset.icp();
        self.map_surface_variation = preset.prepare().normals.max_surface_variation;
        self
    }

    /// The map normals' settings.
    pub fn map_normals(&self) -> NormalConfig {
        NormalConfig {
            neighbours: self.normal_neighbours,
            max_surface_variation: self.map_surface_variation,
            ..NormalConfig::default()
        }
    }

    /// Rejects a spec no labelling can run with, naming the field.
    pub fn validate(&self) -> Result<(), String> {
        if self.samples < 2 {
            return Err(format!(
                "samples must be ≥ 2 (Y divides by n − 1), got {}",
                self.samples
            ));
        }
        if self.samples > MAX_SAMPLES {
            return Err(format!(
                "samples must be ≤ {MAX_SAMPLES} (each is one ICP run and 48 stored bytes), got {}",
                self.samples
            ));
        }
        for (name, v) in [
            ("previous_scans", self.previous_scans),
            ("next_scans", self.next_scans),
        ] {
            if v > MAX_WINDOW_SCANS {
                return Err(format!("{name} must be ≤ {MAX_WINDOW_SCANS}, got {v}"));
            }
        }
        if self.previous_scans + self.next_scans == 0 {
            return Err("the map window is empty: previous_scans + next_scans must be ≥ 1".into());
        }
        for (name, v) in [
            ("map_voxel", self.map_voxel),
            ("scan_voxel", self.scan_voxel),
            ("converged_translation", self.converged_translation),
            ("converged_rotation", self.converged_rotation),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return Err(format!("{name} must be finite and > 0, got {v}"));
            }
        }
        const AXES: [&str; 6] = ["x", "y", "z", "roll", "pitch", "yaw"];
        for (j, (axis, s)) in AXES.iter().zip(self.sigma).enumerate() {
            if !(s.is_finite() && s >= 0.0) {
                return Err(format!(
                    "sigma.{axis} must be finite and ≥ 0, got {s} (units: m, rad)"
                ));
            }
            let (max, unit) = if j < 3 {
                (MAX_SIGMA_TRANSLATION, "m")
            } else {
                (std::f64::consts::PI, "rad (π)")
            };
            if s > max {
                return Err(format!("sigma.{axis} must be ≤ {max} {unit}, got {s}"));
            }
        }
        if self.start == Start::Odometry && self.next_scans != 0 {
            return Err(format!(
                "start odometry needs the slam window (an odometry maps only past scans), got \
                 next_scans = {} (scenario {})",
                self.next_scans, self.scenario
            ));
        }
        if !(3..=MAX_NORMAL_NEIGHBOURS).contains(&self.normal_neighbours) {
            return Err(format!(
                "normal_neighbours must be in 3..={MAX_NORMAL_NEIGHBOURS}, got {}",
                self.normal_neighbours
            ));
        }
        if !(self.map_surface_variation > 0.0 && self.map_surface_variation <= 1.0 / 3.0) {
            return Err(format!(
                "map_surface_variation must be in (0, 1/3] (1/3: any neighbourhood is planar), \
                 got {}",
                self.map_surface_variation
            ));
        }
        self.icp.validate().map_err(|e| format!("icp: {e}"))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_accurate_icp_preset_sets_the_icp_and_the_map_planarity_only() {
        let plain = LabelSpec::new(Scenario::Slam);
        assert_eq!(plain.clone().with_icp_preset(IcpPreset::Labelling), plain);
        let accurate = plain.clone().with_icp_preset(IcpPreset::Accurate);
        assert_eq!(accurate.icp, IcpPreset::Accurate.icp());
        assert_eq!(accurate.map_normals().max_surface_variation, 0.03);
        assert_eq!(accurate.map_normals().neighbours, plain.normal_neighbours);
        assert_eq!(
            (accurate.map_voxel, accurate.scan_voxel),
            (plain.map_voxel, plain.scan_voxel)
        );
        accurate.validate().unwrap();
        // A spec stored before the field existed reads as the default.
        let mut old = serde_json::to_value(&plain).unwrap();
        old.as_object_mut().unwrap().remove("map_surface_variation");
        assert_eq!(serde_json::from_value::<LabelSpec>(old).unwrap(), plain);
        let mut bad = plain;
        bad.map_surface_variation = 0.5;
        assert!(
            bad.validate()
                .unwrap_err()
                .contains("map_surface_variation")
        );
    }

    #[test]
    fn defaults_are_design_values() {
        let s = LabelSpec::new(Scenario::Localization);
        assert_eq!((s.previous_scans, s.next_scans), (10, 20));
        assert_eq!(LabelSpec::new(Scenario::Slam).next_scans, 0);
        assert_eq!((s.map_voxel, s.scan_voxel, s.samples), (1.0, 0.1, 100));
        assert!((s.sigma[5].to_degrees() - 10.0).abs() < 1e-12);
        assert_eq!(s.icp.max_correspondence_distance, 2.0);
        assert_eq!(s.icp.max_iterations, 50);
        s.validate().unwrap();
    }

    #[test]
    fn json_round_trip_keeps_every_field() {
        let mut s = LabelSpec::new(Scenario::Slam);
        s.icp.kernel = "huber:0.1".parse().unwrap();
        s.seed = 7;
        let text = serde_json::to_string(&s).unwrap();
        assert!(text.contains("\"kernel\":\"huber:0.1\""), "{text}");
        let back: LabelSpec = serde_json::from_str(&text).unwrap();
        assert_eq!(back, s);
        let missing = text.replace("\"seed\":7,", "").replace(",\"seed\":7", "");
        assert!(serde_json::from_str::<LabelSpec>(&missing).is_err());
    }

    #[test]
    fn bad_values_are_named() {
        let mut s = LabelSpec::new(Scenario::Slam);
        s.samples = 1;
        assert!(s.validate().unwrap_err().contains("samples"));
        let mut s = LabelSpec::new(Scenario::Slam);
        s.sigma[3] = -0.1;
        assert!(s.validate().unwrap_err().contains("sigma.roll"));
        assert!("tunnel".parse::<Scenario>().unwrap_err().contains("tunnel"));
        let mut s = LabelSpec::new(Scenario::Localization);
        s.start = Start::Odometry;
        assert!(s.validate().unwrap_err().contains("next_scans = 20"));
        assert!("truth".parse::<Start>().unwrap_err().contains("`truth`"));
        let mut s = LabelSpec::new(Scenario::Slam);
        s.samples = 100_000_000;
        assert!(
            s.validate()
                .unwrap_err()
                .contains("samples must be ≤ 1000000")
        );
        s.samples = MAX_SAMPLES;
        s.validate().unwrap();
        s.sigma[0] = 1e300;
        assert!(
            s.validate()
                .unwrap_err()
                .contains("sigma.x must be ≤ 10000 m")
        );
        s.sigma[0] = 1.0;
        s.sigma[5] = 4.0;
        assert!(s.validate().unwrap_err().contains("sigma.yaw must be ≤"));
        let mut s = LabelSpec::new(Scenario::Localization);
        s.next_scans = MAX_WINDOW_SCANS + 1;
        assert!(
            s.validate()
                .unwrap_err()
                .contains("next_scans must be ≤ 500")
        );
        let mut s = LabelSpec::new(Scenario::Localization);
        s.normal_neighbours = 10_000;
        assert!(
            s.validate()
                .unwrap_err()
                .contains("normal_neighbours must be in 3..=500")
        );
    }

    #[test]
    fn the_start_reads_as_reference_in_specs_stored_before_it() {
        let mut s = LabelSpec::new(Scenario::Slam);
        s.start = Start::Odometry;
        s.validate().unwrap();
        let text = serde_json::to_string(&s).unwrap();
        assert!(text.contains("\"start\":\"odometry\""), "{text}");
        assert_eq!(serde_json::from_str::<LabelSpec>(&text).unwrap(), s);
        let old = text.replace(",\"start\":\"odometry\"", "");
        assert_eq!(
            serde_json::from_str::<LabelSpec>(&old).unwrap().start,
            Start::Reference
        );
    }
}
