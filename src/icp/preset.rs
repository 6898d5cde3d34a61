//! Named settings for one registration: the ICP and the preparation of its clouds together, so
//! that a user picks a purpose instead of six numbers (`scancov icp --preset accurate`).

use std::fmt;
use std::str::FromStr;

use super::config::IcpConfig;
use super::kernel::RobustKernel;
use super::prepare::PrepareConfig;
use crate::cloud::normals::NormalConfig;

/// What a registration is for.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum IcpPreset {
    /// DESIGN §4's labelling values ([`IcpConfig::default`], [`PrepareConfig::default`]): plain
    /// least squares as in the paper, correspondences within 2 m, every planar target point.
    /// The labels' statistics are defined with these.
    #[default]
    Labelling,
    /// One pair registered as accurately as the scene allows: correspondences within 1 m, a
    /// Huber kernel (δ = 0.1 m), and only flat target patches (surface variation ≤ 0.03, not
    /// 0.1), so that corners and vegetation do not pull the estimate. Voxels and neighbours as
    /// [`PrepareConfig::default`]. On the real small_gicp pair: under 1 cm and 0.1° from its
    /// reference, where the labelling values end 2.9 cm / 0.35° away (README "Benchmarks").
    Accurate,
}

impl IcpPreset {
    pub const ALL: [IcpPreset; 2] = [IcpPreset::Labelling, IcpPreset::Accurate];

    pub fn icp(self) -> IcpConfig {
        match self {
            IcpPreset::Labelling => IcpConfig::default(),
            IcpPreset::Accurate => IcpConfig {
                max_correspondence_distance: 1.0,
                kernel: RobustKernel::Huber { delta: 0.1 },
                ..IcpConfig::default()
            },
        }
    }

    pub fn prepare(self) -> PrepareConfig {
        match self {
            IcpPreset::Labelling => PrepareConfig::default(),
            IcpPreset::Accurate => PrepareConfig {
                normals: NormalConfig {
                    max_surface_variation: 0.03,
                    ..NormalConfig::default()
                },
                ..PrepareConfig::default()
            },
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            IcpPreset::Labelling => "labelling",
            IcpPreset::Accurate => "accurate",
        }
    }
}

impl fmt::Display for IcpPreset {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for IcpPreset {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        IcpPreset::ALL
            .into_iter()
            .find(|p| p.name() == s)
            .ok_or_else(|| format!("unknown ICP preset `{s}` (labelling, accurate)"))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_round_trip_and_the_labelling_preset_is_design_s_defaults() {
        for p in IcpPreset::ALL {
            assert_eq!(p.name().parse::<IcpPreset>(), Ok(p));
            p.icp().validate().unwrap();
        }
        assert!(
            "fast"
                .parse::<IcpPreset>()
                .unwrap_err()
                .contains("accurate")
        );
        assert_eq!(IcpPreset::default().icp(), IcpConfig::default());
        assert_eq!(IcpPreset::Labelling.prepare(), PrepareConfig::default());
        let accurate = IcpPreset::Accurate;
        assert_eq!(accurate.icp().kernel, RobustKernel::Huber { delta: 0.1 });
        assert_eq!(accurate.prepare().normals.max_surface_variation, 0.03);
    }
}
