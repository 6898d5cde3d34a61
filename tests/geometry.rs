//! The shared Lie-group suite (sophus/manif style): identities, adjoint, Jacobians against
//! finite differences, and the near-0 / near-π regimes.

use nalgebra::{Matrix3, Matrix6, Point3, Rotation3, Vector3};
use proptest::prelude::*;
use scancov::geometry::covariance::{
    CovarianceError, body_to_world_axes, body_to_world_origin, check_spd, floored_inverse,
    kl_divergence, regularise_label, world_axes_to_body, world_origin_to_body,
};
use scancov::geometry::{Se3, Tangent, se3, so3};

fn vec3(max: f64) -> impl Strategy<Value = Vector3<f64>> {
    prop::array::uniform3(-max..max).prop_map(Vector3::from)
}

/// Rotation vectors with angle < π − 1e-6 (Log's range), from tiny to near π.
fn rotation_vector() -> impl Strategy<Value = Vector3<f64>> {
    (
        vec3(1.0),
        prop_oneof![
            0.0..1e-9,
            1e-9..1e-3,
            1e-3..3.0,
            3.0..(std::f64::consts::PI - 1e-6)
        ],
    )
        .prop_filter("axis", |(a, _)| a.norm() > 1e-3)
        .prop_map(|(a, angle)| a.normalize() * angle)
}

fn tangent() -> impl Strategy<Value = Tangent> {
    (vec3(20.0), rotation_vector())
        .prop_map(|(rho, phi)| Tangent::new(rho.x, rho.y, rho.z, phi.x, phi.y, phi.z))
}

fn pose() -> impl Strategy<Value = Se3> {
    tangent().prop_map(|xi| Se3::exp(&xi))
}

fn close6(a: &Tangent, b: &Tangent, tol: f64) -> bool {
    (a - b).amax() <= tol * (1.0 + a.amax().max(b.amax()))
}

fn se3_distance(a: &Se3, b: &Se3) -> f64 {
    (a.to_matrix() - b.to_matrix()).amax()
}

/// ad(ξ) for the [ρ; φ] ordering: [[φ×, ρ×], [0, φ×]].
fn ad(xi: &Tangent) -> Matrix6<f64> {
    let mut m = Matrix6::zeros();
    let rho = Vector3::new(xi[0], xi[1], xi[2]);
    let phi = Vector3::new(xi[3], xi[4], xi[5]);
    m.fixed_view_mut::<3, 3>(0, 0).copy_from(&so3::hat(&phi));
    m.fixed_view_mut::<3, 3>(0, 3).copy_from(&so3::hat(&rho));
    m.fixed_view_mut::<3, 3>(3, 3).copy_from(&so3::hat(&phi));
    m
}

/// J_l = Σ ad(ξ)ⁿ/(n+1)!, summed to convergence: a reference independent of the closed form.
fn left_jacobian_series(xi: &Tangent) -> Matrix6<f64> {
    let a = ad(xi);
    let mut term = Matrix6::identity();
    let mut sum = Matrix6::identity();
    for n in 1..60 {
        term = term * a / (n as f64 + 1.0);
        sum += term;
    }
    sum
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(512))]

    #[test]
    fn so3_log_exp_is_identity(phi in rotation_vector()) {
        let back = so3::log(&so3::exp(&phi));
        prop_assert!((back - phi).amax() < 1e-9 * (1.0 + phi.norm()), "{phi} → {back}");
    }

    #[test]
    fn se3_log_exp_is_identity(xi in tangent()) {
        let back = Se3::exp(&xi).log();
        prop_assert!(close6(&back, &xi, 1e-8), "{xi} → {back}");
    }

    #[test]
    fn se3_exp_log_is_identity(t in pose()) {
        prop_assert!(se3_distance(&Se3::exp(&t.log()), &t) < 1e-9);
    }

    #[test]
    fn exp_of_adjoint_is_conjugation(t in pose(), xi in tangent()) {
        let lhs = t * Se3::exp(&xi) * t.inverse();
        let rhs = Se3::exp(&(t.adjoint() * xi));
        prop_assert!(se3_distance(&lhs, &rhs) < 1e-8 * (1.0 + t.translation.norm()).powi(2));
    }

    #[test]
    fn inverse_and_composition(a in pose(), b in pose(), p in vec3(50.0)) {
        prop_assert!(se3_distance(&(a * a.inverse()), &Se3::identity()) < 1e-9);
        let p = Point3::from(p);
        let composed = (a * b).transform_point(&p);
        let chained = a.transform_point(&b.transform_point(&p));
        prop_assert!((composed - chained).amax() < 1e-9 * (1.0 + chained.coords.amax()));
    }

    #[test]
    fn so3_jacobians_match_finite_differences(phi in rotation_vector()) {
        prop_assume!(phi.norm() < 3.0);
        let h = 1e-6;
        let jr = so3::right_jacobian(&phi);
        let jl = so3::left_jacobian(&phi);
        for k in 0..3 {
            let mut d = Vector3::zeros();
            d[k] = h;
            let r = so3::exp(&phi);
            // Exp(φ + δ) = Exp(φ) Exp(J_r δ) = Exp(J_l δ) Exp(φ)
            let right = so3::log(&(r.inverse() * so3::exp(&(phi + d)))) / h;
            let left = so3::log(&(so3::exp(&(phi + d)) * r.inverse())) / h;
            prop_assert!((right - jr.column(k)).amax() < 1e-5, "J_r col {k}");
            prop_assert!((left - jl.column(k)).amax() < 1e-5, "J_l col {k}");
        }
        prop_assert!((so3::left_jacobian_inverse(&phi) * jl - Matrix3::identity()).amax() < 1e-8);
        prop_assert!((so3::right_jacobian_inverse(&phi) * jr - Matrix3::identity()).amax() < 1e-8);
    }

    #[test]
    fn se3_jacobians_match_series_and_finite_differences(xi in tangent()) {
        prop_assume!(xi.fixed_rows::<3>(3).norm() < 3.0);
        let jl = se3::left_jacobian(&xi);
        let series = left_jacobian_series(&xi);
        prop_assert!((jl - series).amax() < 1e-7 * (1.0 + series.amax()), "closed form vs series");
        let jr = se3::right_jacobian(&xi);
        let t = Se3::exp(&xi);
        let h = 1e-6;
        for k in 0..6 {
            let mut d = Tangent::zeros();
            d[k] = h;
            let right = (t.inverse() * Se3::exp(&(xi + d))).log() / h;
            let left = (Se3::exp(&(xi + d)) * t.inverse()).log() / h;
            let scale = 1.0 + xi.amax();
            prop_assert!((right - jr.column(k)).amax() < 1e-4 * scale, "J_r col {k}");
            prop_assert!((left - jl.column(k)).amax() < 1e-4 * scale, "J_l col {k}");
        }
    }

    #[test]
    fn transports_round_trip(t in pose(), a in prop::collection::vec(-1.0f64..1.0, 36)) {
        let mut m = Matrix6::zeros();
        for (i, v) in a.iter().enumerate() { m[(i / 6, i % 6)] = *v; }
        let sigma = m * m.transpose() + Matrix6::identity() * 1e-3;
        let w = body_to_world_origin(&t, &sigma);
        prop_assert!((world_origin_to_body(&t, &w) - sigma).amax() < 1e-8 * (1.0 + w.amax()));
        let wa = body_to_world_axes(&t, &sigma);
        prop_assert!((world_axes_to_body(&t, &wa) - sigma).amax() < 1e-10);
        prop_assert!(check_spd(&wa).is_ok());
    }
}

#[test]
fn log_is_stable_at_and_near_pi() {
    let axis = Vector3::new(1.0, -2.0, 0.5).normalize();
    for eps in [0.0, 1e-12, 1e-9, 1e-6, 1e-3] {
        let phi = axis * (std::f64::consts::PI - eps);
        let r = so3::exp(&phi);
        let back = so3::log(&r);
        // At exactly π, ±axis·π are the same rotation.
        let err = (back - phi).amax().min((back + phi).amax());
        assert!(err < 1e-9, "eps {eps}: {back} vs {phi}");
        assert!(back.iter().all(|v| v.is_finite()));
        let xi = Tangent::new(1.0, 2.0, 3.0, phi.x, phi.y, phi.z);
        let t = Se3::exp(&xi);
        assert!(se3_distance(&Se3::exp(&t.log()), &t) < 1e-9, "eps {eps}");
    }
}

#[test]
fn log_of_rotation_matrix_read_from_text_near_pi() {
    // A 180° yaw written with KITTI-like rounding: still a finite Log of angle ≈ π.
    let m = Matrix3::new(-0.999999, 0.001, 0.0, -0.001, -0.999999, 0.0, 0.0, 0.0, 1.0);
    let t = Se3::from_rotation_translation(&m, &Vector3::zeros()).unwrap();
    let phi = so3::log(&t.rotation);
    assert!((phi.norm() - std::f64::consts::PI).abs() < 2e-3 && phi.z.abs() > 3.1);
}

/// Finite entries so large that RᵀR overflows to ∞ − ∞ = NaN: the rigidity check must refuse
/// them (it let them through as NaN rotations until the filter_request fuzz target found it).
#[test]
fn a_block_whose_check_overflows_is_not_a_rotation() {
    let m: Matrix3<f64> = Matrix3::new(1e200, 1e200, 0.0, 1e200, -1e200, 0.0, 0.0, 0.0, 1.0);
    assert!((m.transpose() * m - Matrix3::identity()).norm().is_nan());
    let e = Se3::from_rotation_translation(&m, &Vector3::zeros()).unwrap_err();
    assert!(
        matches!(e, scancov::geometry::se3::Se3Error::NotARotation { .. }),
        "{e:?}"
    );
}

#[test]
fn exp_at_zero_and_tiny_angles_is_exact_to_first_order() {
    assert_eq!(Se3::exp(&Tangent::zeros()), Se3::identity());
    let xi = Tangent::new(1.0, 0.0, 0.0, 0.0, 0.0, 1e-12);
    let t = Se3::exp(&xi);
    assert!((t.translation - Vector3::new(1.0, 0.5e-12, 0.0)).amax() < 1e-20);
}

#[test]
fn tangent_is_translation_first_and_right_perturbation() {
    // T̂ = T̄·Exp(ξ): a pure-translation ξ moves the sensor along its own (body) axes.
    let yaw90 = Se3::new(
        Rotation3::from_axis_angle(&Vector3::z_axis(), std::f64::consts::FRAC_PI_2),
        Vector3::new(10.0, 0.0, 0.0),
    );
    let xi = Tangent::new(1.0, 0.0, 0.0, 0.0, 0.0, 0.0);
    let moved = yaw90 * Se3::exp(&xi);
    assert!((moved.translation - Vector3::new(10.0, 1.0, 0.0)).amax() < 1e-12);
    let back = (yaw90.inverse() * moved).log();
    assert!((back - xi).amax() < 1e-12);
}

#[test]
fn adjoint_has_the_documented_blocks() {
    let t = Se3::new(
        so3::exp(&Vector3::new(0.1, 0.2, 0.3)),
        Vector3::new(1.0, 2.0, 3.0),
    );
    let ad = t.adjoint();
    let r = *t.rotation.matrix();
    assert_eq!(ad.fixed_view::<3, 3>(0, 0), r);
    assert!((ad.fixed_view::<3, 3>(0, 3) - so3::hat(&t.translation) * r).amax() < 1e-15);
    assert_eq!(ad.fixed_view::<3, 3>(3, 0), Matrix3::zeros());
}

#[test]
fn world_origin_transport_adds_the_lever_arm_world_axes_does_not() {
    // σ_φ = 1 mrad about z, 500 m from the world origin: the origin-adjoint view shows ~0.5 m.
    let mut sigma = Matrix6::zeros();
    sigma[(5, 5)] = 1e-6;
    for i in 0..5 {
        sigma[(i, i)] = 1e-8;
    }
    let t = Se3::from_translation(Vector3::new(500.0, 0.0, 0.0));
    let origin = body_to_world_origin(&t, &sigma);
    assert!((origin[(1, 1)].sqrt() - 0.5).abs() < 1e-3);
    let axes = body_to_world_axes(&t, &sigma);
    assert!(axes[(1, 1)] < 1e-7);
}

#[test]
fn kl_divergence_matches_closed_form_and_is_zero_on_equal() {
    let mut p = Matrix6::identity();
    p[(0, 0)] = 4.0;
    let q = Matrix6::identity();
    // KL = ½(tr(Q⁻¹P) − 6 + ln det Q − ln det P) = ½(9 − 6 − ln 4)
    let kl = kl_divergence(&p, &q).unwrap();
    assert!((kl - 0.5 * (3.0 - 4f64.ln())).abs() < 1e-12);
    assert!(kl_divergence(&q, &q).unwrap().abs() < 1e-15);
    let mut bad = Matrix6::identity();
    bad[(2, 2)] = -1.0;
    assert_eq!(
        kl_divergence(&bad, &q),
        Err(CovarianceError::NotPositiveDefinite)
    );
    bad[(2, 2)] = f64::NAN;
    assert_eq!(kl_divergence(&bad, &q), Err(CovarianceError::NonFinite));
    let mut asym = Matrix6::identity();
    asym[(0, 1)] = 0.5;
    assert!(matches!(
        check_spd(&asym),
        Err(CovarianceError::NotSymmetric { .. })
    ));
}

#[test]
fn floored_inverse_is_finite_on_a_singular_matrix() {
    let mut h = Matrix6::identity() * 100.0;
    h[(0, 0)] = 0.0;
    let f = floored_inverse(&h, 1e-6).unwrap();
    assert_eq!(f.floored, 1);
    assert!(f.inverse.iter().all(|v| v.is_finite()));
    assert!((f.inverse[(0, 0)] - 1.0 / (1e-6 * 100.0)).abs() < 1e-6);
    assert!((f.inverse[(1, 1)] - 0.01).abs() < 1e-12);
    assert!(check_spd(&f.inverse).is_ok());
    assert!(floored_inverse(&Matrix6::zeros(), 1e-6).is_none());
}

/// The KL of the Rust metrics equals the training loss's (`training/scancov_train/covariance.py`)
/// on the cases that module wrote to `tests/fixtures/kl_agreement.json` (pytest checks the file is
/// current): one definition of KL(N(0, Ŷ) ‖ N(0, Ȳ_reg)), regulariser included. 1e-6 relative:
/// the labels are conditioned up to 1e12, where two correct Cholesky solves differ by ~1e-8.
#[test]
fn kl_and_label_regulariser_agree_with_the_trainer() {
    let path = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/tests/fixtures/kl_agreement.json"
    );
    let cases: Vec<serde_json::Value> =
        serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap();
    assert_eq!(cases.len(), 8);
    let matrix = |v: &serde_json::Value| {
        let rows: Vec<Vec<f64>> = serde_json::from_value(v.clone()).unwrap();
        Matrix6::from_fn(|i, j| rows[i][j])
    };
    for (k, case) in cases.iter().enumerate() {
        let p = matrix(&case["prediction"]);
        let label = matrix(&case["label"]);
        let want = case["kl"].as_f64().unwrap();
        let got = kl_divergence(&p, &regularise_label(&label)).unwrap();
        assert!(
            (got - want).abs() <= 1e-6 * want.abs().max(1.0),
            "case {k}: Rust {got}, trainer {want}"
        );
    }
}
