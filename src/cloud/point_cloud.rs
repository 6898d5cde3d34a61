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

    /// Appends `other`; an attribute survives only if both clouds have it (appending an empty
    /// cloud changes nothing; appending to an empty cloud adopts `other`'s attributes).
    pub fn extend(&mut self, other: &PointCloud) {
        if other.points.is_empty() {
            return;
        }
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

#[cfg(test)]
mod tests {
    use nalgebra::{Point3, Vector3};

    use super::{LengthMismatch, Normal, PointCloud};
    use crate::geometry::{Se3, Tangent};

    fn points(n: usize) -> Vec<Point3<f32>> {
        (0..n)
            .map(|i| Point3::new(i as f32, 2.0 * i as f32 - 3.0, 0.5 - i as f32))
            .collect()
    }

    fn normals(n: usize) -> Vec<Normal> {
        (0..n)
            .map(|i| {
                let a = i as f32 * 0.7;
                Normal {
                    direction: Vector3::new(a.cos(), a.sin(), 0.3).normalize(),
                    planar: i % 3 != 0,
                }
            })
            .collect()
    }

    /// Five points with intensity 10·i and normals.
    fn full() -> PointCloud {
        PointCloud::new(points(5))
            .with_intensities((0..5).map(|i| 10.0 * i as f32).collect())
            .unwrap()
            .with_normals(normals(5))
            .unwrap()
    }

    #[test]
    fn attribute_length_mismatch_names_the_attribute() {
        assert_eq!(
            PointCloud::new(points(3)).with_intensities(vec![1.0; 2]),
            Err(LengthMismatch {
                attribute: "intensities",
                got: 2,
                points: 3
            })
        );
        let err = PointCloud::new(points(3))
            .with_normals(normals(4))
            .unwrap_err();
        assert_eq!(
            err,
            LengthMismatch {
                attribute: "normals",
                got: 4,
                points: 3
            }
        );
        assert_eq!(err.to_string(), "normals has 4 values for 3 points");
        assert!(PointCloud::default().with_intensities(vec![1.0]).is_err());
        assert!(PointCloud::default().with_intensities(vec![]).is_ok());
        let ok = PointCloud::new(points(3)).with_normals(normals(3)).unwrap();
        assert_eq!(ok.normals().unwrap(), &normals(3)[..]);
        assert!(ok.intensities().is_none());
    }

    #[test]
    fn select_keeps_attributes_aligned_with_repeats() {
        let cloud = full();
        let idx = [4, 1, 1, 3];
        let out = cloud.select(&idx);
        assert_eq!(out.len(), 4);
        for (k, &i) in idx.iter().enumerate() {
            assert_eq!(out.points()[k], cloud.points()[i]);
            assert_eq!(
                out.intensities().unwrap()[k],
                cloud.intensities().unwrap()[i]
            );
            assert_eq!(out.normals().unwrap()[k], cloud.normals().unwrap()[i]);
        }
        let none = cloud.select(&[]);
        assert!(none.is_empty());
        assert_eq!(none.intensities(), Some(&[][..]));
        // Absent attributes stay absent.
        let bare = PointCloud::new(points(5)).select(&[0, 2]);
        assert!(bare.intensities().is_none() && bare.normals().is_none());
    }

    #[test]
    fn filter_indices_keeps_attributes_aligned_in_order() {
        let cloud = full();
        let out = cloud.filter_indices(|i| i % 2 == 0);
        assert_eq!(out, cloud.select(&[0, 2, 4]));
        assert_eq!(out.intensities().unwrap(), &[0.0, 20.0, 40.0]);
        // finite_only goes through the same path.
        let mut pts = points(5);
        pts[1].y = f32::NAN;
        pts[3].z = f32::INFINITY;
        let dirty = PointCloud::new(pts)
            .with_intensities((0..5).map(|i| i as f32).collect())
            .unwrap();
        let clean = dirty.finite_only();
        assert_eq!(clean.intensities().unwrap(), &[0.0, 2.0, 4.0]);
        assert_eq!(clean.points()[1], points(5)[2]);
    }

    #[test]
    fn transformed_moves_points_and_rotates_normals() {
        let t = Se3::exp(&Tangent::new(1.5, -2.0, 0.25, 0.3, -0.7, 1.1));
        let cloud = full();
        let out = cloud.transformed(&t);
        assert_eq!(out.len(), cloud.len());
        assert_eq!(out.intensities(), cloud.intensities());
        for i in 0..cloud.len() {
            let want = t.transform_point(&cloud.points()[i].cast::<f64>());
            assert!(
                (out.points()[i].cast::<f64>() - want).norm() < 1e-5,
                "point {i}: {:?} vs {want:?}",
                out.points()[i]
            );
            let n = &cloud.normals().unwrap()[i];
            let m = &out.normals().unwrap()[i];
            let want = t.transform_vector(&n.direction.cast::<f64>());
            assert!(
                (m.direction.cast::<f64>() - want).norm() < 1e-6,
                "normal {i}"
            );
            assert_eq!(m.planar, n.planar);
        }
        // The inverse brings everything back.
        let back = out.transformed(&t.inverse());
        for (a, b) in back.points().iter().zip(cloud.points()) {
            assert!((a - b).norm() < 1e-5);
        }
    }

    #[test]
    fn extend_onto_empty_adopts_attributes() {
        let mut empty = PointCloud::default();
        empty.extend(&full());
        assert_eq!(empty, full());
        // Also when the empty cloud itself had (empty) attributes of another kind.
        let mut empty_with = PointCloud::default().with_intensities(vec![]).unwrap();
        let other = PointCloud::new(points(2)).with_normals(normals(2)).unwrap();
        empty_with.extend(&other);
        assert_eq!(empty_with, other);
    }

    #[test]
    fn extend_keeps_only_shared_attributes() {
        let mut a = full();
        a.extend(&full().select(&[2, 0]));
        assert_eq!(a.len(), 7);
        assert_eq!(
            a.intensities().unwrap(),
            &[0.0, 10.0, 20.0, 30.0, 40.0, 20.0, 0.0]
        );
        assert_eq!(a.normals().unwrap().len(), 7);
        assert_eq!(a.normals().unwrap()[5], full().normals().unwrap()[2]);
        assert_eq!(a.points()[6], points(5)[0]);

        // Onto a cloud without intensities: the other's intensities are dropped.
        let mut bare = PointCloud::new(points(2)).with_normals(normals(2)).unwrap();
        bare.extend(&full());
        assert_eq!(bare.len(), 7);
        assert!(bare.intensities().is_none());
        assert_eq!(bare.normals().unwrap().len(), 7);

        // From a cloud without normals: ours are dropped.
        let mut with = full();
        with.extend(
            &PointCloud::new(points(1))
                .with_intensities(vec![99.0])
                .unwrap(),
        );
        assert!(with.normals().is_none());
        assert_eq!(with.intensities().unwrap().len(), 6);
        assert_eq!(with.intensities().unwrap()[5], 99.0);
    }
}
