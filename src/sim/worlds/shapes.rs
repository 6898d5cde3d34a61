//! The furniture of the worlds, built from primitives: boxes standing on the ground, poles,
//! trees, cars, signs, low mounds — and rows of building façades along a kerb.

use std::f64::consts::{FRAC_PI_2, FRAC_PI_4};

use rand::RngExt;
use rand::rngs::Xoshiro256PlusPlus;

use super::path::{P2, along, left, norm, sub, unit};
use crate::sim::world::{Object, ObjectKind, Primitive};

/// Reflectivities (LiDAR intensity ∝ reflectivity · cos θ).
pub(super) const ASPHALT: f32 = 0.15;
pub(super) const PAVEMENT: f32 = 0.3;
pub(super) const CONCRETE: f32 = 0.4;
pub(super) const EARTH: f32 = 0.25;
pub(super) const VEGETATION: f32 = 0.3;
pub(super) const BARK: f32 = 0.25;
pub(super) const METAL: f32 = 0.45;
pub(super) const CAR_PAINT: f32 = 0.6;
pub(super) const SIGN_FACE: f32 = 0.9;

/// A vertical box: centre `c`, half extents `half` = [along `dir`, across], from z = `z[0]` to
/// `z[1]`. The yaw is folded into (−π/4, π/4] (swapping the extents), so axis-aligned boxes get
/// yaw 0 exactly.
pub(super) fn ground_box(
    c: P2,
    dir: P2,
    mut half: [f64; 2],
    z: [f64; 2],
    reflectivity: f32,
    kind: ObjectKind,
) -> Object {
    let mut yaw = dir[1].atan2(dir[0]);
    while yaw > FRAC_PI_4 {
        yaw -= FRAC_PI_2;
        half = [half[1], half[0]];
    }
    while yaw <= -FRAC_PI_4 {
        yaw += FRAC_PI_2;
        half = [half[1], half[0]];
    }
    Object {
        primitive: Primitive::Cuboid {
            center: [c[0], c[1], 0.5 * (z[0] + z[1])],
            half_extents: [half[0], half[1], 0.5 * (z[1] - z[0])],
            yaw,
        },
        reflectivity,
        kind,
    }
}

/// A box from `a` to `b` (a wall, a rail), `half_across` thick on each side of the line.
pub(super) fn segment_box(
    a: P2,
    b: P2,
    half_across: f64,
    z: [f64; 2],
    reflectivity: f32,
    kind: ObjectKind,
) -> Object {
    let mid = [0.5 * (a[0] + b[0]), 0.5 * (a[1] + b[1])];
    let d = sub(b, a);
    ground_box(
        mid,
        unit(d),
        [0.5 * norm(d), half_across],
        z,
        reflectivity,
        kind,
    )
}

pub(super) fn cylinder(
    at: P2,
    z0: f64,
    radius: f64,
    height: f64,
    reflectivity: f32,
    kind: ObjectKind,
) -> Object {
    Object {
        primitive: Primitive::Cylinder {
            base: [at[0], at[1], z0],
            radius,
            height,
        },
        reflectivity,
        kind,
    }
}

/// A street light or utility pole, 6–9 m.
pub(super) fn pole(rng: &mut Xoshiro256PlusPlus, at: P2) -> Object {
    let radius = rng.random_range(0.1..0.15);
    cylinder(
        at,
        0.0,
        radius,
        rng.random_range(6.0..9.0),
        METAL,
        ObjectKind::Pole,
    )
}

/// A trunk and a crown (a cylinder or a box) no wider than `max_crown` in radius; the crown
/// starts ≥ 2.5 m above the ground.
pub(super) fn tree(rng: &mut Xoshiro256PlusPlus, at: P2, max_crown: f64) -> [Object; 2] {
    let trunk_height = rng.random_range(2.8..4.5);
    let trunk = cylinder(
        at,
        0.0,
        rng.random_range(0.15..0.3),
        trunk_height,
        BARK,
        ObjectKind::Tree,
    );
    let radius = rng.random_range(0.6 * max_crown..max_crown);
    let (z0, height) = (trunk_height - 0.3, rng.random_range(2.5..5.0));
    let crown = if rng.random_bool(0.5) {
        cylinder(at, z0, radius, height, VEGETATION, ObjectKind::Tree)
    } else {
        let half = radius / std::f64::consts::SQRT_2;
        let yaw = rng.random_range(0.0..FRAC_PI_2);
        ground_box(
            at,
            [yaw.cos(), yaw.sin()],
            [half, half],
            [z0, z0 + height],
            VEGETATION,
            ObjectKind::Tree,
        )
    };
    [trunk, crown]
}

/// A car body (about 4.5 × 1.8 × 1.5 m) centred on `at`, pointing along `dir`.
pub(super) fn car(rng: &mut Xoshiro256PlusPlus, at: P2, dir: P2) -> Object {
    let (length, width, height) = (
        rng.random_range(4.1..4.9),
        rng.random_range(1.7..1.9),
        rng.random_range(1.4..1.6),
    );
    ground_box(
        at,
        dir,
        [0.5 * length, 0.5 * width],
        [0.0, height],
        CAR_PAINT,
        ObjectKind::Car,
    )
}

/// A road sign beside the road at `at`: a pole and a 3 × 2 m board facing traffic that travels
/// along `travel` (the board is across the road, 0.2 m in front of its pole).
pub(super) fn sign(at: P2, travel: P2) -> [Object; 2] {
    [
        cylinder(at, 0.0, 0.1, 5.5, METAL, ObjectKind::Pole),
        ground_box(
            along(at, travel, -0.2),
            left(travel),
            [1.5, 0.05],
            [3.5, 5.5],
            SIGN_FACE,
            ObjectKind::Sign,
        ),
    ]
}

/// A low ridge-shaped mound of earth: two tilted boxes meeting at a ridge of `height` m,
/// `length` m long along `dir` (the slopes) and `width` m wide. Its foot is at z = 0.
pub(super) fn mound(at: P2, dir: P2, length: f64, width: f64, height: f64) -> [Object; 2] {
    let yaw = dir[1].atan2(dir[0]);
    let theta = (height / (0.5 * length)).atan();
    let thickness = 2.0;
    let half_slope = 0.5 * (0.5 * length).hypot(height);
    let half = |side: f64| {
        // Top-face centre at (side·L/4, H/2) in the mound frame, normal (side·sin θ, cos θ).
        let x = side * (0.25 * length - 0.5 * thickness * theta.sin());
        let z = 0.5 * height - 0.5 * thickness * theta.cos();
        let c = along(at, dir, x);
        Object {
            primitive: Primitive::TiltedCuboid {
                center: [c[0], c[1], z],
                half_extents: [half_slope, 0.5 * width, 0.5 * thickness],
                rpy: [0.0, side * theta, yaw],
            },
            reflectivity: EARTH,
            kind: ObjectKind::Ground,
        }
    };
    [half(1.0), half(-1.0)]
}

/// Spacing and sizes of a row of façades along a kerb.
pub(super) struct FacadeStyle {
    /// Distance of the façade from the road edge (m).
    pub setback: (f64, f64),
    pub depth: (f64, f64),
    pub height: (f64, f64),
    pub lot_width: (f64, f64),
    /// Probability that a lot stays empty (a gap in the façade).
    pub empty: f64,
    /// Probability of a 2–6 m alley after a lot.
    pub alley: f64,
}

/// Buildings along the kerb from `a` along `dir` for `length` m, on the `left(dir)` side (the
/// kerb is the road edge), pushed onto `out`.
pub(super) fn facade_row(
    rng: &mut Xoshiro256PlusPlus,
    a: P2,
    dir: P2,
    length: f64,
    style: &FacadeStyle,
    out: &mut Vec<Object>,
) {
    let inward = left(dir);
    let mut u = 0.0;
    while length - u > 8.0 {
        let w = rng
            .random_range(style.lot_width.0..style.lot_width.1)
            .min(length - u);
        let setback = rng.random_range(style.setback.0..style.setback.1);
        if rng.random::<f64>() >= style.empty {
            let depth = rng.random_range(style.depth.0..style.depth.1);
            let height = rng.random_range(style.height.0..style.height.1);
            let c = along(along(a, dir, u + 0.5 * w), inward, setback + 0.5 * depth);
            let reflectivity = rng.random_range(0.3..0.5);
            out.push(ground_box(
                c,
                dir,
                [0.5 * w, 0.5 * depth],
                [0.0, height],
                reflectivity,
                ObjectKind::Building,
            ));
        }
        u += w;
        if rng.random::<f64>() < style.alley {
            u += rng.random_range(2.0..6.0);
        }
    }
}

/// Horizontal distance from `p` to the footprint of a box (`f64::INFINITY` for other shapes).
pub(super) fn footprint_distance(o: &Object, p: P2) -> f64 {
    let Primitive::Cuboid {
        center,
        half_extents: h,
        yaw,
    } = o.primitive
    else {
        return f64::INFINITY;
    };
    let q = sub(p, [center[0], center[1]]);
    let (cos, sin) = (yaw.cos(), yaw.sin());
    let (x, y) = (q[0] * cos + q[1] * sin, q[1] * cos - q[0] * sin);
    ((x.abs() - h[0]).max(0.0)).hypot((y.abs() - h[1]).max(0.0))
}
