//! The point cloud type: xyz (f32, metres, in the frame of whoever owns it — a scan's is the
//! sensor frame), optional intensity, optional normals.

use nalgebra::{Point3, Vector3};

use crate::geometry::Se3;

/// A surface normal estimated from a point's neighbourhood (see [`crate::cloud::normals`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Normal {
    /// Unit vector, oriented toward the viewpoint the normals were estimated for.
    pub direction: Vector3<f32>,
    /// False when the neighbourhood is not a good plane (too few neighbours, collinear, or
    /// surface variation above the threshold). ICP skips correspondences to such points.
    pub planar: bool,
}

/// Attribute arrays do not match the number of points.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{attribute} has {got} values for {points} points")]
pub struct LengthMismatch {
    pub attribute: &'static str,
    pub got: usize,
    pub points: usize,
}

/// Points with optional per-point intensity and normals; the attribute arrays, when present,
/// always have one entry per point.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct PointCloud {
    points: Vec<Point3<f32>>,
    intensities: Option<Vec<f32>>,
    normals: Option<Vec<Normal>>,
}

impl PointCloud {
    pub fn new(points: Vec<Point3<f32>>) -> Self {
        Self {
            points,
            intensities: None,
            normals: None,
        }
    }

    pub fn with_intensities(mut self, intensities: Vec<f32>) -> Result<Self, LengthMismatch> {
        check_len("intensities", intensities.len(), self.points.len())?;
        self.intensities = Some(intensities);
        Ok(self)
    }

    pub fn with_normals(mut self, normals: Vec<Normal>) -> Result<Self, LengthMismatch> {
        check_len("normals", normals.len(), self.points.len())?;
        self.normals = Some(normals);
        Ok(self)
    }

    pub fn len(&self) -> usize {
        self.points.len()
    }

    pub fn is_empty(&self) -> bool {
        self.points.is_empty()
    }

    pub fn points(&self) -> &[Point3<f32>] {
        &self.points
    }

    pub fn intensities(&self) -> Option<&[f32]> {
        self.intensities.as_deref()
    }

    pub fn normals(&self) -> Option<&[Normal]> {
        self.normals.as_deref()
    }

    /// Drops the normals (e.g. after a transform that would invalidate their orientation rule).
    pub fn without_normals(mut self) -> Self {
        self.normals = None;
        self
    }

    /// Keeps the points (and their attributes) for which `keep(i)` is true, in order.
    pub fn filter_indices(&self, mut keep: impl FnMut(usize) -> bool) -> Self {
        let idx: Vec<usize> = (0..self.len()).filter(|&i| keep(i)).collect();
        self.select(&idx)
    }

    /// The points at `indices` (in that order, repeats allowed) with their attributes.
    pub fn select(&self, indices: &[usize]) -> Self {
        Self {
            points: indices.iter().map(|&i| self.points[i]).collect(),
            intensities: self
                .intensities
                .as_ref()
                .map(|v| indices.iter().map(|&i| v[i]).collect()),
            normals: self
                .normals
                .as_ref()
                .map(|v| indices.iter().map(|&i| v[i]).collect()),
        }
    }

    /// Points that are finite in all three coordinates (attributes follow).
    pub fn finite_only(&self) -> Self {
        self.filter_indices(|i| self.points[i].iter().all(|c| c.is_finite()))
    }

    /// `b_from_a * cloud_in_a`: moves points (and rotates normals) into frame b.
    pub fn transformed(&self, b_from_a: &Se3) -> Self {
        let r = b_from_a.rotation.matrix().cast::<f32>();
        let t = b_from_a.translation.cast::<f32>();
        Self {
            points: self
                .points
                .iter()
                .map(|p| Point3::from(r * p.coords + t))
                .collect(),
            intensities: self.intensities.clone(),
            normals: self.normals.as_ref().map(|v| {
                v.iter()
                    .map(|n| Normal {
                        direction: r * n.direction,
                        planar: n.planar,
                    })
                    .collect()
            }),
        }
    }

    /// Appends `other`; an attribute survives only if both clouds have it.
    pub fn extend(&mut self, other: &PointCloud) {
        if self.points.is_empty() {
            *self = other.clone();
            return;
        }
        let keep_i = self.intensities.is_some() && other.intensities.is_some();
        let keep_n = self.normals.is_some() && other.normals.is_some();
        if keep_i {
            self.intensities
                .as_mut()
                .unwrap()
                .extend_from_slice(other.intensities.as_ref().unwrap());
        } else {
            self.intensities = None;
        }
        if keep_n {
            self.normals
                .as_mut()
                .unwrap()
                .extend_from_slice(other.normals.as_ref().unwrap());
        } else {
            self.normals = None;
        }
        self.points.extend_from_slice(&other.points);
    }
}

fn check_len(attribute: &'static str, got: usize, points: usize) -> Result<(), LengthMismatch> {
    if got == points {
        Ok(())
    } else {
        Err(LengthMismatch {
            attribute,
            got,
            points,
        })
    }
}
