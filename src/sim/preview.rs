//! A top-down PNG of a world around one scan: object footprints coloured by kind (the ground is
//! not drawn), the route (its waypoints' polyline) in red, the scan's points as black dots and
//! a 10 m scale bar. North (+y) is up; the view is the scan's bounding box plus 20 m on every
//! side, fitted into a square.

use std::fs;
use std::io::BufWriter;
use std::path::Path;

use nalgebra::Vector3;

use super::error::SimError;
use super::raster::{Image, Rgb, convex_hull};
use super::world::{Object, ObjectKind, Primitive, World};
use crate::cloud::PointCloud;

/// Margin around the scan's bounding box (m).
pub const MARGIN_M: f64 = 20.0;
/// Length of the scale bar (m).
pub const SCALE_BAR_M: f64 = 10.0;
/// Accepted image sizes (px).
pub const SIZE_RANGE: std::ops::RangeInclusive<u32> = 16..=8192;

const BACKGROUND: Rgb = [246, 244, 238];
const ROUTE: Rgb = [220, 30, 30];
const POINT: Rgb = [0, 0, 0];
const WHITE: Rgb = [255, 255, 255];

/// Fill colour of a kind; `None` for the ground (not drawn).
pub fn kind_color(kind: ObjectKind) -> Option<Rgb> {
    Some(match kind {
        ObjectKind::Ground => return None,
        ObjectKind::Building => [150, 150, 150],
        ObjectKind::Wall | ObjectKind::Tunnel => [85, 85, 85],
        ObjectKind::Tree => [60, 150, 60],
        ObjectKind::Car => [40, 90, 210],
        ObjectKind::Pole => [110, 80, 50],
        ObjectKind::GuardRail => [120, 120, 130],
        ObjectKind::Sign => [230, 170, 0],
        ObjectKind::Bridge => [140, 120, 100],
        ObjectKind::Other => [190, 160, 200],
    })
}

/// Drawing order: large enclosing structures first, small things on top.
fn layer(kind: ObjectKind) -> u8 {
    match kind {
        ObjectKind::Ground => 0,
        ObjectKind::Tunnel | ObjectKind::Bridge => 1,
        ObjectKind::Building | ObjectKind::Wall | ObjectKind::Other => 2,
        ObjectKind::GuardRail => 3,
        ObjectKind::Tree => 4,
        ObjectKind::Pole | ObjectKind::Sign => 5,
        ObjectKind::Car => 6,
    }
}

/// World (x, y) in metres → pixel (column, row), row 0 at the top (north).
#[derive(Debug, Clone, Copy)]
struct View {
    x_min: f64,
    y_max: f64,
    /// Pixels per metre.
    scale: f64,
}

impl View {
    fn fit(min: [f64; 2], max: [f64; 2], size: u32) -> View {
        let (w, h) = ((max[0] - min[0]).max(1.0), (max[1] - min[1]).max(1.0));
        let extent = w.max(h);
        let scale = size as f64 / extent;
        let (cx, cy) = (0.5 * (min[0] + max[0]), 0.5 * (min[1] + max[1]));
        View {
            x_min: cx - 0.5 * extent,
            y_max: cy + 0.5 * extent,
            scale,
        }
    }

    fn px(&self, x: f64, y: f64) -> [f64; 2] {
        [(x - self.x_min) * self.scale, (self.y_max - y) * self.scale]
    }
}

/// The footprint of one primitive, drawn in `color`.
fn draw_footprint(image: &mut Image, view: &View, primitive: &Primitive, color: Rgb) {
    match *primitive {
        Primitive::Cuboid {
            center,
            half_extents,
            yaw,
        } => {
            let (s, c) = yaw.sin_cos();
            let corners: Vec<[f64; 2]> = [(1.0, 1.0), (-1.0, 1.0), (-1.0, -1.0), (1.0, -1.0)]
                .iter()
                .map(|&(u, v)| {
                    let (dx, dy) = (u * half_extents[0], v * half_extents[1]);
                    view.px(center[0] + c * dx - s * dy, center[1] + s * dx + c * dy)
                })
                .collect();
            image.fill_convex(&corners, color);
        }
        Primitive::Cylinder { base, radius, .. } => {
            image.fill_circle(view.px(base[0], base[1]), radius * view.scale, color);
        }
        Primitive::TiltedCuboid {
            center,
            half_extents,
            rpy,
        } => {
            let r = nalgebra::Rotation3::from_euler_angles(rpy[0], rpy[1], rpy[2]);
            let mut corners = Vec::with_capacity(8);
            for u in [-1.0, 1.0] {
                for v in [-1.0, 1.0] {
                    for w in [-1.0, 1.0] {
                        let d = r * Vector3::new(
                            u * half_extents[0],
                            v * half_extents[1],
                            w * half_extents[2],
                        );
                        corners.push(view.px(center[0] + d.x, center[1] + d.y));
                    }
                }
            }
            image.fill_convex(&convex_hull(corners), color);
        }
    }
}

/// The preview as an RGB8 image of `size_px`×`size_px`.
fn render(world: &World, scan_world: &PointCloud, size_px: u32) -> Image {
    let finite: Vec<[f64; 2]> = scan_world
        .points()
        .iter()
        .filter(|p| p.iter().all(|c| c.is_finite()))
        .map(|p| [p.x as f64, p.y as f64])
        .collect();
    // The waypoints' polyline: the route's curve passes through them (and sampling the curve
    // itself by arc length costs a table per sample).
    let route_samples: Vec<[f64; 2]> = world.route.waypoints.iter().map(|w| [w[0], w[1]]).collect();
    let basis = if !finite.is_empty() {
        &finite
    } else {
        &route_samples
    };
    let (mut min, mut max) = ([f64::MAX; 2], [f64::MIN; 2]);
    for p in basis {
        for a in 0..2 {
            min[a] = min[a].min(p[a]);
            max[a] = max[a].max(p[a]);
        }
    }
    if basis.is_empty() {
        (min, max) = ([-30.0; 2], [30.0; 2]);
    }
    let view = View::fit(
        [min[0] - MARGIN_M, min[1] - MARGIN_M],
        [max[0] + MARGIN_M, max[1] + MARGIN_M],
        size_px,
    );

    let mut image = Image::new(size_px, size_px, BACKGROUND);
    let mut objects: Vec<&Object> = world
        .objects
        .iter()
        .chain(world.movers.iter().map(|m| &m.object))
        .filter(|o| kind_color(o.kind).is_some())
        .collect();
    objects.sort_by_key(|o| layer(o.kind));
    for o in objects {
        let color = kind_color(o.kind).expect("filtered");
        draw_footprint(&mut image, &view, &o.primitive, color);
    }
    let route_width = (size_px as i64 / 400).max(2);
    for pair in route_samples.windows(2) {
        let (a, b) = (
            view.px(pair[0][0], pair[0][1]),
            view.px(pair[1][0], pair[1][1]),
        );
        image.line(a, b, route_width, ROUTE);
    }
    let dot = (size_px as i64 / 1000).max(1);
    for p in &finite {
        let q = view.px(p[0], p[1]);
        image.square(q[0].floor() as i64, q[1].floor() as i64, dot, POINT);
    }
    draw_scale_bar(&mut image, &view);
    image
}

/// A 10 m bar with end ticks and a "10 m" label on a white card, bottom left.
fn draw_scale_bar(image: &mut Image, view: &View) {
    let size = image.width.min(image.height) as i64;
    let k = (size / 256).max(1);
    let bar = (SCALE_BAR_M * view.scale).round().max(1.0) as i64;
    let margin = 4 * k;
    let (left, bottom) = (margin, image.height as i64 - margin);
    let card_w = bar.max(16 * k) + 4 * k;
    let card_h = 5 * k + 8 * k;
    for row in bottom - card_h..bottom {
        for col in left..left + card_w {
            image.set(col, row, WHITE);
        }
    }
    let x0 = left + 2 * k;
    let y = bottom - 2 * k - k;
    for col in x0..x0 + bar {
        for dy in 0..k {
            image.set(col, y + dy, POINT);
        }
    }
    for x in [x0, x0 + bar - 1] {
        for dy in -2 * k..k {
            for dx in 0..k.min(bar) {
                let dx = if x == x0 { dx } else { -dx };
                image.set(x + dx, y + dy, POINT);
            }
        }
    }
    image.text(x0, bottom - card_h + k, k, "10 m", POINT);
}

/// Writes the preview PNG (RGB8, `size_px`×`size_px`). `scan_world` holds the scan's points in
/// the world frame; the view is their bounding box plus [`MARGIN_M`] (the route's, for an
/// empty scan).
pub fn write_preview(
    path: &Path,
    world: &World,
    scan_world: &PointCloud,
    size_px: u32,
) -> Result<(), SimError> {
    if !SIZE_RANGE.contains(&size_px) {
        return Err(SimError::InvalidPreview(format!(
            "size must be {}..={} px, got {size_px}",
            SIZE_RANGE.start(),
            SIZE_RANGE.end()
        )));
    }
    let image = render(world, scan_world, size_px);
    let file = fs::File::create(path).map_err(|e| SimError::io(path, e))?;
    let encode = |e: png::EncodingError| SimError::Encode {
        path: path.to_path_buf(),
        reason: e.to_string(),
    };
    let mut encoder = png::Encoder::new(BufWriter::new(file), image.width, image.height);
    encoder.set_color(png::ColorType::Rgb);
    encoder.set_depth(png::BitDepth::Eight);
    let mut writer = encoder.write_header().map_err(encode)?;
    writer.write_image_data(&image.data).map_err(encode)?;
    writer.finish().map_err(encode)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::route::Route;
    use nalgebra::Point3;

    fn world(objects: Vec<Object>) -> World {
        World {
            name: "t".into(),
            seed: 0,
            objects,
            movers: vec![],
            route: Route::new(vec![[0.0, 0.0, 0.0], [100.0, 0.0, 0.0]], 10.0, 1.73),
        }
    }

    fn object(primitive: Primitive, kind: ObjectKind) -> Object {
        Object {
            primitive,
            reflectivity: 0.5,
            kind,
        }
    }

    /// Scan points spanning x, y ∈ [0, 60]: the view is [−20, 80]², 1 px per 0.1 m at 1000 px.
    fn scan() -> PointCloud {
        PointCloud::new(vec![
            Point3::new(0.0, 0.0, 0.0),
            Point3::new(60.0, 60.0, 0.0),
        ])
    }

    fn pixel(image: &Image, x: f64, y: f64) -> Rgb {
        let view = View::fit([-20.0, -20.0], [80.0, 80.0], 1000);
        let p = view.px(x, y);
        image.get(p[0] as u32, p[1] as u32)
    }

    #[test]
    fn footprints_route_points_and_north_up() {
        let w = world(vec![
            // A 10 × 2 m building at (30, 40) turned 90°: 2 m wide in x, 10 m tall in y.
            object(
                Primitive::Cuboid {
                    center: [30.0, 40.0, 5.0],
                    half_extents: [5.0, 1.0, 5.0],
                    yaw: std::f64::consts::FRAC_PI_2,
                },
                ObjectKind::Building,
            ),
            object(
                Primitive::Cylinder {
                    base: [50.0, 20.0, 0.0],
                    radius: 2.0,
                    height: 8.0,
                },
                ObjectKind::Tree,
            ),
            object(
                Primitive::Cuboid {
                    center: [0.0, 0.0, -0.5],
                    half_extents: [500.0, 500.0, 0.5],
                    yaw: 0.0,
                },
                ObjectKind::Ground,
            ),
        ]);
        let image = render(&w, &scan(), 1000);
        let grey = kind_color(ObjectKind::Building).unwrap();
        assert_eq!(pixel(&image, 30.0, 44.0), grey);
        assert_eq!(pixel(&image, 30.0, 36.0), grey);
        assert_eq!(
            pixel(&image, 34.0, 40.0),
            BACKGROUND,
            "rotated: narrow in x"
        );
        assert_eq!(
            pixel(&image, 50.0, 21.5),
            kind_color(ObjectKind::Tree).unwrap()
        );
        assert_eq!(pixel(&image, 52.5, 22.5), BACKGROUND, "outside the circle");
        assert_eq!(pixel(&image, 20.0, 0.0), ROUTE);
        assert_eq!(pixel(&image, 60.05, 59.95), POINT);
        assert_eq!(pixel(&image, 10.0, 60.0), BACKGROUND, "ground is not drawn");
        // North up: a point at high y lands in a low row.
        let view = View::fit([-20.0, -20.0], [80.0, 80.0], 1000);
        assert!(view.px(0.0, 70.0)[1] < view.px(0.0, -10.0)[1]);
    }

    #[test]
    fn tilted_cuboids_fill_their_projected_hull_and_tiny_poles_still_show() {
        let w = world(vec![
            object(
                Primitive::TiltedCuboid {
                    center: [10.0, 50.0, 1.0],
                    half_extents: [4.0, 3.0, 0.2],
                    rpy: [0.0, 0.0, 0.3],
                },
                ObjectKind::Other,
            ),
            object(
                Primitive::Cylinder {
                    base: [40.03, 10.03, 0.0],
                    radius: 0.02,
                    height: 5.0,
                },
                ObjectKind::Pole,
            ),
        ]);
        let image = render(&w, &scan(), 1000);
        assert_eq!(
            pixel(&image, 10.0, 50.0),
            kind_color(ObjectKind::Other).unwrap()
        );
        assert_eq!(
            pixel(&image, 40.03, 10.03),
            kind_color(ObjectKind::Pole).unwrap()
        );
        let hull = convex_hull(vec![
            [0.0, 0.0],
            [1.0, 0.0],
            [0.5, 0.5],
            [1.0, 1.0],
            [0.0, 1.0],
        ]);
        assert_eq!(hull.len(), 4);
    }

    #[test]
    fn writes_a_png_of_the_requested_size_and_rejects_silly_sizes() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("p.png");
        write_preview(&path, &world(vec![]), &PointCloud::new(vec![]), 64).unwrap();
        let bytes = fs::read(&path).unwrap();
        assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n");
        let err = write_preview(&path, &world(vec![]), &scan(), 3).unwrap_err();
        assert!(err.to_string().contains("size"), "{err}");
    }
}
