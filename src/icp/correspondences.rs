//! Nearest-neighbour correspondences, with a per-point memory that lets later iterations skip
//! the tree search when the answer provably cannot have changed.
//!
//! When source point i was last searched at position a, its nearest target point m₁ was at
//! distance d₁ and the second nearest at d₂. Now it sits at q, ε = ‖q − a‖ away. Every other
//! target point m satisfies ‖q − m‖ ≥ ‖a − m‖ − ε ≥ d₂ − ε (triangle inequality), so
//!
//! - if ‖q − m₁‖ < d₂ − ε, m₁ is still the nearest: no search;
//! - if d₁ − ε > max distance, nothing is within reach: still an outlier, no search;
//! - otherwise search again (two nearest, to refresh d₁ and d₂).
//!
//! The two-nearest search costs ~1.8× a nearest-one search (criterion `nearest/50k_map`, with
//! [`crate::cloud::nearest`] as with kiddo's tree before it), which pays off only once points
//! have slowed down: a point that moved more than [`SETTLED`] since its last search (early
//! iterations) gets a nearest-one search and a memory that can only prove it an outlier.
//!
//! The answer is the one a fresh search would give (exact up to distance ties), and each point's
//! memory depends only on its own history, so results stay independent of the thread count.
//! ICP's last iterations move points by millimetres, so most of their searches are skipped.

use nalgebra::Vector3;

use super::Target;

/// Slack on the proof above for float rounding (m): a point closer than this to the boundary
/// is searched again.
const MARGIN: f64 = 1e-5;

/// Below this motion since its last search (m), a point is searched for its two nearest
/// neighbours so that the next iterations can skip it.
pub const SETTLED: f64 = 0.05;

/// What one source point remembers of its last search.
#[derive(Debug, Clone, Copy)]
pub struct Memory {
    at: [f32; 3],
    nearest: u32,
    first: f32,
    second: f32,
}

impl Memory {
    const EMPTY: Memory = Memory {
        at: [f32::NAN; 3],
        nearest: 0,
        first: f32::INFINITY,
        second: f32::INFINITY,
    };
}

/// One memory per source point of a registration.
#[derive(Debug, Clone)]
pub struct CorrespondenceCache {
    pub(crate) memory: Vec<Memory>,
}

impl CorrespondenceCache {
    pub fn new(source_points: usize) -> Self {
        Self {
            memory: vec![Memory::EMPTY; source_points],
        }
    }
}

/// The nearest target point to `q` (f64, target frame) as (index, squared distance), or `None`
/// when provably none is within `max_distance`. Updates `memory` when it has to search.
#[inline]
pub fn nearest_cached(
    target: &Target,
    q: &Vector3<f64>,
    max_distance: f64,
    memory: &mut Memory,
) -> Option<(usize, f64)> {
    let a = Vector3::new(
        memory.at[0] as f64,
        memory.at[1] as f64,
        memory.at[2] as f64,
    );
    let eps = (q - a).norm(); // NaN for an empty memory: every test below fails
    if memory.first as f64 - eps > max_distance + MARGIN {
        return None;
    }
    let m1 = target.points[memory.nearest as usize].coords.cast::<f64>();
    let d1 = (q - m1).norm();
    if d1 < memory.second as f64 - eps - MARGIN {
        return Some((memory.nearest as usize, d1 * d1));
    }
    let query = [q.x as f32, q.y as f32, q.z as f32];
    let (nearest, first, second) = if eps < SETTLED {
        let two = target.index.nearest_two(&query);
        let second = two.second.map_or(f32::INFINITY, |n| n.distance_squared);
        (two.first.index, two.first.distance_squared, second)
    } else {
        let n = target.index.nearest(&query);
        (n.index, n.distance_squared, 0.0)
    };
    *memory = Memory {
        at: query,
        nearest: nearest as u32,
        first: first.sqrt(),
        second: second.sqrt(),
    };
    let m1 = target.points[nearest].coords.cast::<f64>();
    Some((nearest, (q - m1).norm_squared()))
}
