//! Every ICP default, in one place (DESIGN §4, the labelling `LabelSpec` values).

use super::kernel::RobustKernel;

/// Parameters of one point-to-plane registration. `Default` gives DESIGN §4's labelling values.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct IcpConfig {
    /// Source points farther than this from their nearest target point are outliers (m). 2.0.
    pub max_correspondence_distance: f64,
    /// Gauss-Newton updates at most. 50.
    pub max_iterations: usize,
    /// Converged when the update's ‖Δρ‖ is below this (m)… 1e-4.
    pub translation_tolerance: f64,
    /// …and its ‖Δφ‖ below this (rad). 1e-5.
    pub rotation_tolerance: f64,
    /// Weights of the residuals. None (plain least squares, as in the paper).
    pub kernel: RobustKernel,
    /// Fewer inlier correspondences than this fails the registration. 30.
    pub min_correspondences: usize,
    /// The result is flagged degenerate when λ_min/λ_max of the range-scaled Hessian is below
    /// this (see [`super::registration::hessian_covariance`]). 1e-2.
    pub degeneracy_ratio: f64,
    /// Ignore target points whose normal is flagged non-planar. true.
    pub skip_nonplanar_targets: bool,
    /// Find correspondences on the current rayon pool (results are identical either way). true.
    /// An execution choice, not a parameter of the result: never stored.
    #[serde(skip, default = "parallel_default")]
    pub parallel: bool,
}

impl Default for IcpConfig {
    fn default() -> Self {
        Self {
            max_correspondence_distance: 2.0,
            max_iterations: 50,
            translation_tolerance: 1e-4,
            rotation_tolerance: 1e-5,
            kernel: RobustKernel::None,
            min_correspondences: 30,
            degeneracy_ratio: 1e-2,
            skip_nonplanar_targets: true,
            parallel: true,
        }
    }
}

fn parallel_default() -> bool {
    true
}

impl IcpConfig {
    /// Rejects values no registration can run with.
    pub fn validate(&self) -> Result<(), String> {
        let positive = |name: &str, v: f64| {
            if v.is_finite() && v > 0.0 {
                Ok(())
            } else {
                Err(format!("{name} must be finite and > 0, got {v}"))
            }
        };
        positive(
            "max_correspondence_distance",
            self.max_correspondence_distance,
        )?;
        positive("translation_tolerance", self.translation_tolerance)?;
        positive("rotation_tolerance", self.rotation_tolerance)?;
        positive("degeneracy_ratio", self.degeneracy_ratio)?;
        if self.degeneracy_ratio >= 1.0 {
            return Err(format!(
                "degeneracy_ratio must be < 1, got {}",
                self.degeneracy_ratio
            ));
        }
        if self.max_iterations == 0 {
            return Err("max_iterations must be ≥ 1".into());
        }
        if self.min_correspondences < 6 {
            return Err(format!(
                "min_correspondences must be ≥ 6 (six unknowns), got {}",
                self.min_correspondences
            ));
        }
        self.kernel.validate()
    }
}
