//! Transforms over time: a [`Track`] of stamped poses of one frame in another, interpolated at
//! any stamp, and a [`TfTree`] of static and dynamic edges (as `/tf_static` and `/tf` carry them)
//! composed from any frame to any other.
//!
//! Between two bracketing samples `(t0, T0)` and `(t1, T1)`, with `s = (t − t0)/(t1 − t0)`:
//! translation `t0 + s·(t1 − t0)` (linear), rotation `R0·Exp(s·Log(R0ᵀR1))` (slerp). Outside the
//! samples the same formula extrapolates from the two end samples (a track of one sample holds
//! it), by at most [`MAX_EXTRAPOLATION_NS`]; further is an error.

use std::collections::HashMap;

use crate::geometry::Se3;
use crate::geometry::so3;

/// The most a stamp may lie before the first or after the last sample of a track (50 ms).
pub const MAX_EXTRAPOLATION_NS: i64 = 50_000_000;

/// A stamp lies too far outside a track's samples.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error(
    "stamp {} s is {:.3} s outside the samples ({} s … {} s); at most {:.3} s of \
     extrapolation is allowed",
    seconds(*stamp_ns), (*by_ns as f64) * 1e-9, seconds(*first_ns), seconds(*last_ns),
    MAX_EXTRAPOLATION_NS as f64 * 1e-9
)]
pub struct Extrapolation {
    pub stamp_ns: i64,
    pub first_ns: i64,
    pub last_ns: i64,
    /// How far outside (ns).
    pub by_ns: i64,
}

/// A stamp in nanoseconds as seconds with nine decimals.
pub fn seconds(ns: i64) -> String {
    let sign = if ns < 0 { "-" } else { "" };
    let ns = ns.unsigned_abs();
    format!("{sign}{}.{:09}", ns / 1_000_000_000, ns % 1_000_000_000)
}

/// Stamped poses `parent_from_child` of one frame in another.
#[derive(Debug, Clone, Default)]
pub struct Track {
    samples: Vec<(i64, Se3)>,
    sorted: bool,
}

impl Track {
    pub fn push(&mut self, stamp_ns: i64, parent_from_child: Se3) {
        self.sorted = false;
        self.samples.push((stamp_ns, parent_from_child));
    }

    pub fn len(&self) -> usize {
        self.samples.len()
    }

    pub fn is_empty(&self) -> bool {
        self.samples.is_empty()
    }

    /// First and last stamp.
    pub fn span(&self) -> Option<(i64, i64)> {
        Some((self.samples.first()?.0, self.samples.last()?.0))
    }

    /// Orders the samples by stamp (of equal stamps the last pushed wins); call once after the
    /// last [`Track::push`].
    pub fn finish(&mut self) {
        self.samples.sort_by_key(|&(t, _)| t);
        self.sorted = true;
        self.samples.dedup_by(|later, earlier| {
            if later.0 == earlier.0 {
                earlier.1 = later.1;
                true
            } else {
                false
            }
        });
    }

    /// `parent_from_child` at `stamp_ns` (see the module header). Panics on an empty track.
    pub fn at(&self, stamp_ns: i64) -> Result<Se3, Extrapolation> {
        debug_assert!(self.sorted, "Track::at before Track::finish");
        let (first, last) = self.span().expect("a track has a sample");
        let by_ns = (first - stamp_ns).max(stamp_ns - last).max(0);
        if by_ns > MAX_EXTRAPOLATION_NS {
            return Err(Extrapolation {
                stamp_ns,
                first_ns: first,
                last_ns: last,
                by_ns,
            });
        }
        let n = self.samples.len();
        if n == 1 {
            return Ok(self.samples[0].1);
        }
        // The bracketing pair, or the two end samples when extrapolating.
        let i = self
            .samples
            .partition_point(|&(t, _)| t <= stamp_ns)
            .clamp(1, n - 1);
        let (t0, a) = self.samples[i - 1];
        let (t1, b) = self.samples[i];
        let s = (stamp_ns - t0) as f64 / (t1 - t0) as f64;
        Ok(interpolate(&a, &b, s))
    }
}

/// `a` at `s = 0`, `b` at `s = 1`: linear translation, rotation along the geodesic (slerp).
pub fn interpolate(a: &Se3, b: &Se3, s: f64) -> Se3 {
    let delta = so3::log(&(a.rotation.inverse() * b.rotation));
    let rotation = a.rotation * so3::exp(&(delta * s));
    Se3::new(
        rotation,
        a.translation + (b.translation - a.translation) * s,
    )
}

/// Why a transform cannot be looked up.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum TfError {
    #[error("frame `{child}` has two parents, `{first}` and `{second}`")]
    TwoParents {
        child: String,
        first: String,
        second: String,
    },
    #[error("frame `{child}` is in both /tf_static and /tf")]
    StaticAndDynamic { child: String },
    #[error(
        "no chain of transforms connects `{target}` and `{frame}` (frames in the tree: {known})"
    )]
    NotConnected {
        target: String,
        frame: String,
        known: String,
    },
    #[error("the transforms form a cycle through `{0}`")]
    Cycle(String),
    #[error("transform `{parent}` → `{child}`: {error}")]
    Extrapolation {
        parent: String,
        child: String,
        error: Extrapolation,
    },
}

#[derive(Debug, Clone)]
enum Motion {
    Static(Se3),
    Dynamic(Track),
}

#[derive(Debug, Clone)]
struct Edge {
    parent: String,
    motion: Motion,
}

/// A tree of frames: each child has one parent, through a static or a dynamic transform.
#[derive(Debug, Clone, Default)]
pub struct TfTree {
    /// Keyed by child frame.
    edges: HashMap<String, Edge>,
}

impl TfTree {
    fn edge(&mut self, parent: &str, child: &str, dynamic: bool) -> Result<&mut Edge, TfError> {
        let motion = if dynamic {
            Motion::Dynamic(Track::default())
        } else {
            Motion::Static(Se3::identity())
        };
        let edge = self.edges.entry(child.to_owned()).or_insert_with(|| Edge {
            parent: parent.to_owned(),
            motion,
        });
        if edge.parent != parent {
            return Err(TfError::TwoParents {
                child: child.to_owned(),
                first: edge.parent.clone(),
                second: parent.to_owned(),
            });
        }
        if matches!(edge.motion, Motion::Dynamic(_)) != dynamic {
            return Err(TfError::StaticAndDynamic {
                child: child.to_owned(),
            });
        }
        Ok(edge)
    }

    /// A `/tf_static` transform (a later one for the same edge replaces it).
    pub fn insert_static(
        &mut self,
        parent: &str,
        child: &str,
        parent_from_child: Se3,
    ) -> Result<(), TfError> {
        self.edge(parent, child, false)?.motion = Motion::Static(parent_from_child);
        Ok(())
    }

    /// A `/tf` sample.
    pub fn insert_dynamic(
        &mut self,
        parent: &str,
        child: &str,
        stamp_ns: i64,
        parent_from_child: Se3,
    ) -> Result<(), TfError> {
        if let Motion::Dynamic(track) = &mut self.edge(parent, child, true)?.motion {
            track.push(stamp_ns, parent_from_child);
        }
        Ok(())
    }

    /// Sorts the dynamic tracks; call once after the last insert.
    pub fn finish(&mut self) {
        for edge in self.edges.values_mut() {
            if let Motion::Dynamic(track) = &mut edge.motion {
                track.finish();
            }
        }
    }

    /// Whether any edge is dynamic.
    pub fn has_dynamic(&self) -> bool {
        self.edges
            .values()
            .any(|e| matches!(e.motion, Motion::Dynamic(_)))
    }

    /// `frame` and its ancestors up to the root.
    fn chain<'a>(&'a self, frame: &'a str) -> Result<Vec<&'a str>, TfError> {
        let mut chain = vec![frame];
        let mut at = frame;
        while let Some(edge) = self.edges.get(at) {
            at = &edge.parent;
            if chain.len() > self.edges.len() {
                return Err(TfError::Cycle(at.to_owned()));
            }
            chain.push(at);
        }
        Ok(chain)
    }

    /// `ancestor_from_frame` along `chain[..=k]` at `stamp_ns`.
    fn compose(&self, chain: &[&str], stamp_ns: i64) -> Result<Se3, TfError> {
        let mut ancestor_from_frame = Se3::identity();
        for child in chain.iter().rev().skip(1).rev() {
            let edge = &self.edges[*child];
            let parent_from_child = match &edge.motion {
                Motion::Static(t) => *t,
                Motion::Dynamic(track) => {
                    track.at(stamp_ns).map_err(|error| TfError::Extrapolation {
                        parent: edge.parent.clone(),
                        child: (*child).to_owned(),
                        error,
                    })?
                }
            };
            ancestor_from_frame = parent_from_child * ancestor_from_frame;
        }
        Ok(ancestor_from_frame)
    }

    /// `target_from_source` at `stamp_ns`, through their lowest common ancestor.
    pub fn lookup(&self, target: &str, source: &str, stamp_ns: i64) -> Result<Se3, TfError> {
        let up_source = self.chain(source)?;
        let up_target = self.chain(target)?;
        let Some((i, j)) = up_source
            .iter()
            .enumerate()
            .find_map(|(i, f)| up_target.iter().position(|g| g == f).map(|j| (i, j)))
        else {
            let mut known: Vec<&str> = self
                .edges
                .iter()
                .flat_map(|(c, e)| [c.as_str(), e.parent.as_str()])
                .collect();
            known.sort_unstable();
            known.dedup();
            return Err(TfError::NotConnected {
                target: target.to_owned(),
                frame: source.to_owned(),
                known: if known.is_empty() {
                    "none".into()
                } else {
                    known.join(", ")
                },
            });
        };
        let common_from_source = self.compose(&up_source[..=i], stamp_ns)?;
        let common_from_target = self.compose(&up_target[..=j], stamp_ns)?;
        Ok(common_from_target.inverse() * common_from_source)
    }
}

#[cfg(test)]
mod tests {
    use nalgebra::{Rotation3, Vector3};

    use super::*;

    const MS: i64 = 1_000_000;

    fn yaw(angle: f64, x: f64) -> Se3 {
        Se3::new(
            Rotation3::from_axis_angle(&Vector3::z_axis(), angle),
            Vector3::new(x, 0.0, 0.0),
        )
    }

    fn close(a: &Se3, b: &Se3) -> bool {
        (a.inverse() * *b).log().norm() < 1e-12
    }

    #[test]
    fn interpolates_linearly_and_slerps_between_brackets() {
        let mut t = Track::default();
        t.push(200 * MS, yaw(0.4, 2.0));
        t.push(100 * MS, yaw(0.2, 1.0)); // out of order on purpose
        t.finish();
        assert!(close(&t.at(150 * MS).unwrap(), &yaw(0.3, 1.5)));
        assert!(close(&t.at(100 * MS).unwrap(), &yaw(0.2, 1.0)));
        assert!(close(&t.at(200 * MS).unwrap(), &yaw(0.4, 2.0)));
        // Within 50 ms outside, extrapolated from the end pair.
        assert!(close(&t.at(250 * MS).unwrap(), &yaw(0.5, 2.5)));
        assert!(close(&t.at(50 * MS).unwrap(), &yaw(0.1, 0.5)));
    }

    #[test]
    fn refuses_more_than_50_ms_of_extrapolation() {
        let mut t = Track::default();
        t.push(100 * MS, yaw(0.0, 0.0));
        t.push(200 * MS, yaw(0.0, 1.0));
        t.finish();
        assert!(t.at(250 * MS).is_ok());
        let e = t.at(251 * MS).unwrap_err();
        assert_eq!(e.by_ns, 51 * MS);
        let text = e.to_string();
        assert!(
            text.contains("0.051 s outside") && text.contains("at most 0.050 s"),
            "{text}"
        );
        assert!(t.at(49 * MS).is_err());
        // One sample: held within the limit.
        let mut one = Track::default();
        one.push(0, yaw(0.1, 1.0));
        one.finish();
        assert!(close(&one.at(40 * MS).unwrap(), &yaw(0.1, 1.0)));
        assert!(one.at(-60 * MS).is_err());
    }

    #[test]
    fn equal_stamps_keep_the_last_sample() {
        let mut t = Track::default();
        t.push(0, yaw(0.0, 0.0));
        t.push(10, yaw(0.0, 1.0));
        t.push(10, yaw(0.0, 2.0));
        t.finish();
        assert_eq!(t.len(), 2);
        assert!(close(&t.at(10).unwrap(), &yaw(0.0, 2.0)));
    }

    #[test]
    fn composes_static_and_dynamic_edges_through_the_common_ancestor() {
        // odom → base_link (dynamic), base_link → lidar and base_link → imu (static).
        let mut tree = TfTree::default();
        let base_from_lidar = yaw(0.5, 0.3);
        let base_from_imu = yaw(-0.2, -0.1);
        tree.insert_static("base_link", "lidar", base_from_lidar)
            .unwrap();
        tree.insert_static("base_link", "imu", base_from_imu)
            .unwrap();
        tree.insert_dynamic("odom", "base_link", 0, yaw(0.0, 0.0))
            .unwrap();
        tree.insert_dynamic("odom", "base_link", 100 * MS, yaw(1.0, 10.0))
            .unwrap();
        tree.finish();
        let odom_from_lidar = tree.lookup("odom", "lidar", 50 * MS).unwrap();
        assert!(close(&odom_from_lidar, &(yaw(0.5, 5.0) * base_from_lidar)));
        let imu_from_lidar = tree.lookup("imu", "lidar", 0).unwrap();
        assert!(close(
            &imu_from_lidar,
            &(base_from_imu.inverse() * base_from_lidar)
        ));
        assert!(close(
            &tree.lookup("lidar", "lidar", 0).unwrap(),
            &Se3::identity()
        ));
        let lidar_from_odom = tree.lookup("lidar", "odom", 50 * MS).unwrap();
        assert!(close(&lidar_from_odom, &odom_from_lidar.inverse()));

        let e = tree.lookup("odom", "lidar", 200 * MS).unwrap_err();
        assert!(
            matches!(&e, TfError::Extrapolation { parent, child, .. }
                if parent == "odom" && child == "base_link"),
            "{e}"
        );
        let e = tree.lookup("map", "lidar", 0).unwrap_err().to_string();
        assert!(
            e.contains("`map`") && e.contains("base_link, imu, lidar, odom"),
            "{e}"
        );
    }

    #[test]
    fn refuses_inconsistent_trees() {
        let mut tree = TfTree::default();
        tree.insert_static("a", "b", Se3::identity()).unwrap();
        assert!(matches!(
            tree.insert_static("c", "b", Se3::identity()),
            Err(TfError::TwoParents { .. })
        ));
        assert!(matches!(
            tree.insert_dynamic("a", "b", 0, Se3::identity()),
            Err(TfError::StaticAndDynamic { .. })
        ));
        tree.insert_static("b", "a", Se3::identity()).unwrap();
        assert!(matches!(tree.lookup("x", "a", 0), Err(TfError::Cycle(_))));
    }
}
