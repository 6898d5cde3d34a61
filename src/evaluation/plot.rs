//! The evaluation plots, drawn from a stored series as standalone SVG.

use serde::{Deserialize, Serialize};

use super::result::EvaluationSeries;

/// The plots of an evaluation, named as in `GET /v1/evaluations/{id}/plots/{name}.svg`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize, utoipa::ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum Plot {
    /// The filtered path coloured by the predicted log tr(Σxy), over the map outline.
    Trajectory,
    /// Histograms of the predicted σ²x and σ²y.
    Variances,
    /// Histogram of the predicted σ²yaw, in deg².
    VarianceYaw,
    /// Fixed vs per-frame APE per window.
    ApeWindows,
    /// Fixed vs per-frame RPE per window.
    RpeWindows,
}

impl Plot {
    pub const ALL: [Plot; 5] = [
        Plot::Trajectory,
        Plot::Variances,
        Plot::VarianceYaw,
        Plot::ApeWindows,
        Plot::RpeWindows,
    ];

    pub fn as_str(self) -> &'static str {
        match self {
            Plot::Trajectory => "trajectory",
            Plot::Variances => "variances",
            Plot::VarianceYaw => "variance_yaw",
            Plot::ApeWindows => "ape_windows",
            Plot::RpeWindows => "rpe_windows",
        }
    }
}

impl std::str::FromStr for Plot {
    type Err = String;

    fn from_str(name: &str) -> Result<Self, String> {
        Plot::ALL
            .into_iter()
            .find(|p| p.as_str() == name)
            .ok_or_else(|| {
                let names: Vec<&str> = Plot::ALL.iter().map(|p| p.as_str()).collect();
                format!("no plot `{name}`: evaluations have {}", names.join(", "))
            })
    }
}

/// Draws `plot` of an evaluation's series as SVG.
pub fn plot(plot: Plot, sequence: &str, series: &EvaluationSeries) -> String {
    use crate::plot::{
        BarPlot, HistogramPlot, TrajectoryPlot, grouped_bars, histogram, trajectory,
    };
    let run = |wanted: &str| {
        series
            .runs_xy
            .iter()
            .find(|(n, _)| n == wanted)
            .map(|(_, xy)| xy.as_slice())
    };
    let categories: Vec<String> = series
        .windows
        .iter()
        .map(|&(start, len)| format!("{start}–{}", start + len - 1))
        .collect();
    let bars = |title: &str, groups: &[(String, Vec<f64>)]| {
        let groups: Vec<(&str, &[f64])> = groups
            .iter()
            .filter(|(n, _)| n != "odometry")
            .map(|(n, v)| (n.as_str(), v.as_slice()))
            .collect();
        grouped_bars(&BarPlot {
            title,
            y_label: "translation RMSE (m)",
            categories: &categories,
            groups: &groups,
        })
    };
    match plot {
        Plot::Trajectory => {
            let trace: Vec<f64> = series
                .variance_x
                .iter()
                .zip(&series.variance_y)
                .map(|(x, y)| x + y)
                .collect();
            let path = run("per_frame")
                .or_else(|| run("fixed"))
                .unwrap_or(&series.reference_xy);
            trajectory(&TrajectoryPlot {
                title: &format!("{sequence}: filtered trajectory coloured by predicted tr(Σxy)"),
                path,
                values: &trace,
                value_label: "tr(Σxy) (m²)",
                log_colour: true,
                reference: Some(&series.reference_xy),
                outline: &series.outline_xy,
            })
        }
        Plot::Variances => histogram(&HistogramPlot {
            title: &format!("{sequence}: predicted translation variances"),
            x_label: "variance (m²)",
            series: &[
                ("σ²x", series.variance_x.as_slice()),
                ("σ²y", series.variance_y.as_slice()),
            ],
            bins: 0,
            log_x: true,
        }),
        Plot::VarianceYaw => {
            // deg²: a yaw variance of 3e-10 rad² says little to a reader; 1e-6 deg² does.
            let deg2 = (180.0 / std::f64::consts::PI).powi(2);
            let yaw: Vec<f64> = series.variance_yaw.iter().map(|v| v * deg2).collect();
            histogram(&HistogramPlot {
                title: &format!("{sequence}: predicted yaw variance"),
                x_label: "σ²yaw (deg²)",
                series: &[("σ²yaw", yaw.as_slice())],
                bins: 0,
                log_x: true,
            })
        }
        Plot::ApeWindows => bars(
            &format!("{sequence}: APE per window (aligned at each window's origin)"),
            &series.window_ape,
        ),
        Plot::RpeWindows => bars(
            &format!("{sequence}: RPE per window (delta 1 frame)"),
            &series.window_rpe,
        ),
    }
}
