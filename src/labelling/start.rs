//! Where a frame's runs start ([`Start`]): how its map scans are placed and the nominal start
//! pose, both in the frame in which scan k's reference pose is the identity ([`super::map`]).
//!
//! - `reference`: scan j at `T̄_k⁻¹·T̄_j`, start the identity (Algorithm 1).
//! - `odometry`: the odometry ([`crate::odometry::run`], this spec's map and ICP) is run over the
//!   sequence from its first scan; with P its estimated poses, G_k its constant-velocity guess
//!   `prev_from_k` and Δ̄_k = T̄_{k−1}⁻¹·T̄_k the reference increment, scan j sits at
//!   `Δ̄_k⁻¹·P_{k−1}⁻¹·P_j` and the start is `Δ̄_k⁻¹·G_k`. A run ending at T̂ in that frame
//!   registered the increment `Δ̄_k·T̂`, so ξ = Log(T̂) = Log(Δ̄_k⁻¹·(Δ̄_k·T̂)) is the increment's
//!   error — at ξ_o = 0 the odometry's own, up to the map's voxel grid (anchored in frame k here,
//!   in frame k−1 in the odometry).
//!
//! The odometry of a sequence is computed once per process and kept (a few poses per scan, for
//! the last [`KEPT_RUNS`] sequences): the first frame of a job pays ≈ one odometry run of the
//! whole sequence, later frames nothing.

use std::collections::HashMap;
use std::path::PathBuf;
use std::sync::atomic::AtomicBool;
use std::sync::{Arc, Mutex, OnceLock};

use super::{LabelError, LabelSpec, Start};
use crate::cloud::io::sequence::Sequence;
use crate::geometry::Se3;
use crate::odometry::{self, OdometryConfig, OdometryError};

/// Scan k's map placement and its nominal start.
#[derive(Debug, Clone)]
pub struct Placement {
    /// `k_from_j` of each of `scans`, in that order.
    pub k_from_j: Vec<Se3>,
    /// The pose each run's perturbation is applied to: T_init = start·Exp(ξ_o).
    pub start: Se3,
}

/// The placement of the map scans `scans` of frame `frame` under `spec.start`.
pub fn placement(
    sequence: &Sequence,
    frame: usize,
    scans: &[usize],
    spec: &LabelSpec,
    cancel: &AtomicBool,
) -> Result<Placement, LabelError> {
    match spec.start {
        Start::Reference => {
            let k_from_world = sequence.poses[frame].inverse();
            Ok(Placement {
                k_from_j: scans
                    .iter()
                    .map(|&j| k_from_world * sequence.poses[j])
                    .collect(),
                start: Se3::identity(),
            })
        }
        Start::Odometry => {
            if frame == 0 {
                return Err(LabelError::EmptyWindow { frame });
            }
            if let Some(&j) = scans.iter().find(|&&j| j >= frame) {
                return Err(LabelError::InvalidSpec(format!(
                    "start odometry maps only past scans; frame {frame}'s window holds scan {j}"
                )));
            }
            let odometry = trajectory(sequence, spec, cancel)?;
            let reference_increment = sequence.poses[frame - 1].inverse() * sequence.poses[frame];
            let k_from_previous = reference_increment.inverse();
            let previous_from_world = odometry.poses[frame - 1].inverse();
            Ok(Placement {
                k_from_j: scans
                    .iter()
                    .map(|&j| k_from_previous * previous_from_world * odometry.poses[j])
                    .collect(),
                start: k_from_previous * odometry.guesses[frame],
            })
        }
    }
}

/// An odometry run: estimated `world_from_sensor` and the guess `prev_from_k` of every scan.
#[derive(Debug)]
pub struct Trajectory {
    pub poses: Vec<Se3>,
    pub guesses: Vec<Se3>,
}

/// What identifies a run: the directory, its scan count, the first reference pose (the
/// odometry starts there) and the configuration.
#[derive(Debug, Clone, PartialEq, Eq, Hash)]
struct RunKey {
    root: PathBuf,
    scans: usize,
    first_pose: String,
    config: String,
}

type Slot = Arc<Mutex<Option<Arc<Trajectory>>>>;

/// Sequences whose odometry is kept at once (each a few hundred bytes a scan).
const KEPT_RUNS: usize = 16;

/// The odometry of `sequence` under `spec`'s parameters, computed on first use in this process.
/// Concurrent callers for the same sequence wait for one run; a cancelled or failed run is not
/// kept.
pub fn trajectory(
    sequence: &Sequence,
    spec: &LabelSpec,
    cancel: &AtomicBool,
) -> Result<Arc<Trajectory>, LabelError> {
    static RUNS: OnceLock<Mutex<HashMap<RunKey, Slot>>> = OnceLock::new();
    let config = OdometryConfig::of_spec(spec);
    let key = RunKey {
        root: sequence.root.clone(),
        scans: sequence.len(),
        first_pose: format!("{:?}", sequence.poses.first()),
        config: format!("{config:?}"),
    };
    let slot: Slot = {
        let mut runs = RUNS
            .get_or_init(Default::default)
            .lock()
            .unwrap_or_else(|e| e.into_inner());
        if !runs.contains_key(&key) && runs.len() >= KEPT_RUNS {
            // A long-running server labels many sequences: forget the others (a job in flight
            // keeps its own slot alive through its Arc).
            runs.clear();
        }
        Arc::clone(runs.entry(key).or_default())
    };
    let mut slot = slot.lock().unwrap_or_else(|e| e.into_inner());
    if let Some(run) = slot.as_ref() {
        return Ok(Arc::clone(run));
    }
    let frames = odometry::run(sequence, &config, cancel, |_| ()).map_err(|e| match e {
        OdometryError::Cancelled => LabelError::Cancelled,
        OdometryError::Format(e) => LabelError::Format(e),
        e @ (OdometryError::InvalidConfig(_) | OdometryError::TooShort(_)) => {
            LabelError::InvalidSpec(format!("start odometry: {e}"))
        }
    })?;
    let run = Arc::new(Trajectory {
        poses: frames.iter().map(|f| f.pose).collect(),
        guesses: frames.iter().map(|f| f.guess).collect(),
    });
    *slot = Some(Arc::clone(&run));
    Ok(run)
}
