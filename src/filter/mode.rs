//! Where a filter run's measurement noise comes from: the two rows of the paper's Table III.
//! One enum for the filter service, evaluations and the CLI.

use std::fmt;
use std::str::FromStr;

use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize, utoipa::ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum RunMode {
    /// The 5-frame average of the per-frame (predicted) covariances.
    PerFrame,
    /// One covariance for every frame (by default the mean of the per-frame ones).
    Fixed,
}

impl RunMode {
    /// Both, in the order results list them.
    pub const BOTH: [RunMode; 2] = [RunMode::PerFrame, RunMode::Fixed];

    pub fn as_str(self) -> &'static str {
        match self {
            RunMode::PerFrame => "per_frame",
            RunMode::Fixed => "fixed",
        }
    }

    /// The runs a request's `mode` text asks for: `per_frame` (or `per-frame`; the default when
    /// empty), `fixed`, or `both`.
    pub fn parse_selection(text: &str) -> Result<Vec<RunMode>, String> {
        match text {
            "" => Ok(vec![RunMode::PerFrame]),
            "both" => Ok(RunMode::BOTH.to_vec()),
            one => one
                .parse()
                .map(|m| vec![m])
                .map_err(|_| format!("unknown mode `{one}`: expected per_frame, fixed or both")),
        }
    }
}

impl FromStr for RunMode {
    type Err = String;

    fn from_str(text: &str) -> Result<Self, String> {
        match text {
            "per_frame" | "per-frame" => Ok(RunMode::PerFrame),
            "fixed" => Ok(RunMode::Fixed),
            other => Err(format!(
                "unknown mode `{other}`: expected per_frame or fixed"
            )),
        }
    }
}

impl fmt::Display for RunMode {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

/// What a measurement's pose measures, and so what its covariance is over.
///
/// `Increment` departs from DESIGN §4 ("measurement = ICP pose"): an odometry's absolute poses
/// carry its accumulated drift, which no per-frame covariance describes, so a `slam` covariance
/// (one registration's error) is only honest for the increment it belongs to.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, Hash, Default, Serialize, Deserialize, utoipa::ToSchema,
)]
#[serde(rename_all = "snake_case", try_from = "String")]
pub enum MeasurementKind {
    /// Each pose is an absolute measurement of the sensor pose (paper §IV-D: scan-to-map
    /// localization), Σ over its body-frame error. The default of the filter API.
    #[default]
    Pose,
    /// The poses are an odometry: frame k contributes the increment T_{k−1}⁻¹T_k, Σ over that
    /// increment's body-frame error (the per-registration error a `slam` model predicts, the
    /// error of DESIGN §4's measurement NEES). Fused by stochastic cloning
    /// ([`super::Ekf::update_increment`]).
    Increment,
}

impl MeasurementKind {
    pub fn as_str(self) -> &'static str {
        match self {
            MeasurementKind::Pose => "pose",
            MeasurementKind::Increment => "increment",
        }
    }
}

impl FromStr for MeasurementKind {
    type Err = String;

    fn from_str(text: &str) -> Result<Self, String> {
        match text {
            "pose" => Ok(MeasurementKind::Pose),
            "increment" => Ok(MeasurementKind::Increment),
            other => Err(format!(
                "unknown measurement `{other}`: expected pose or increment"
            )),
        }
    }
}

/// Deserialised through [`FromStr`], so JSON clients get its message.
impl TryFrom<String> for MeasurementKind {
    type Error = String;

    fn try_from(text: String) -> Result<Self, String> {
        text.parse()
    }
}

impl fmt::Display for MeasurementKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_round_trip_and_selections_parse() {
        for m in RunMode::BOTH {
            assert_eq!(m.as_str().parse::<RunMode>().unwrap(), m);
            assert_eq!(serde_json::to_value(m).unwrap(), m.as_str());
        }
        assert_eq!(RunMode::parse_selection("").unwrap(), [RunMode::PerFrame]);
        assert_eq!(RunMode::parse_selection("both").unwrap(), RunMode::BOTH);
        assert_eq!(RunMode::parse_selection("fixed").unwrap(), [RunMode::Fixed]);
        let e = RunMode::parse_selection("smooth").unwrap_err();
        assert!(e.contains("smooth") && e.contains("both"), "{e}");
        for m in [MeasurementKind::Pose, MeasurementKind::Increment] {
            assert_eq!(m.as_str().parse::<MeasurementKind>().unwrap(), m);
            assert_eq!(serde_json::to_value(m).unwrap(), m.as_str());
        }
        let e = "delta".parse::<MeasurementKind>().unwrap_err();
        assert!(e.contains("delta") && e.contains("increment"), "{e}");
        let e = serde_json::from_str::<MeasurementKind>("\"delta\"").unwrap_err();
        assert!(e.to_string().contains("unknown measurement `delta`"), "{e}");
        let m: MeasurementKind = serde_json::from_str("\"increment\"").unwrap();
        assert_eq!(m, MeasurementKind::Increment);
    }
}
