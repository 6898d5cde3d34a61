//! Monte Carlo labelling on the real riverside02 sequence (MulRan, Ouster OS1-64, FAST-LIO2
//! keyframes, ~13k points each, ~3.5 m apart), `slam` scenario, a few frames with a small n.
//!
//! Frames are taken before keyframe ~165: after it, consecutive keyframes placed with
//! `poses.txt` no longer overlap (median nearest-neighbour distance 1–3 m against 0.22 m before,
//! steps of 20–60 m in 0.5 s), so the reference poses there are not a usable ground truth.
//!
//! Needs `$SCANCOV_REAL_DATA` (see README); without it the test says so and passes.

use std::path::PathBuf;
use std::sync::atomic::AtomicBool;
use std::time::Instant;

use scancov::cloud::io::sequence::Sequence;
use scancov::geometry::covariance::{is_spd, regularise_label};
use scancov::labelling::{LabelSpec, Labeller, Scenario};

fn riverside() -> Option<Sequence> {
    let Some(root) = std::env::var_os("SCANCOV_REAL_DATA").map(PathBuf::from) else {
        eprintln!("SCANCOV_REAL_DATA not set; skipping the riverside02 labelling test");
        return None;
    };
    Some(Sequence::open(&root.join("riverside02")).expect("riverside02 opens"))
}

#[test]
fn riverside02_slam_labels_are_psd_and_plausible() {
    let Some(sequence) = riverside() else {
        return;
    };
    assert_eq!(sequence.len(), 281);
    let spec = LabelSpec {
        samples: 10,
        ..LabelSpec::new(Scenario::Slam)
    };
    let labeller = Labeller::new(sequence);
    let cancel = AtomicBool::new(false);
    for frame in [20, 100, 150] {
        let started = Instant::now();
        let label = labeller.label(frame, &spec, &cancel).unwrap();
        let seconds = started.elapsed().as_secs_f64();
        let sd: Vec<f64> = (0..6).map(|i| label.covariance[(i, i)].sqrt()).collect();
        eprintln!(
            "frame {frame}: σ {:.3} {:.3} {:.3} m, {:.3} {:.3} {:.3}°; converged {:.2}; \
             map {} / scan {} points; reference rmse {:.3} m; {seconds:.2} s ({:?})",
            sd[0],
            sd[1],
            sd[2],
            sd[3].to_degrees(),
            sd[4].to_degrees(),
            sd[5].to_degrees(),
            label.converged_fraction,
            label.map_points,
            label.scan_points,
            label.reference.rmse,
            label.timings,
        );
        let w = label.window;
        assert_eq!(
            (w.first, w.last, w.scans, w.complete),
            (frame - 10, frame - 1, 10, true)
        );
        assert_eq!((label.samples.len(), label.runs.len()), (10, 10));
        // Runs from different starts end on the same one or two ICP fixed points (identical to
        // µm), so Y ≈ ξ*ξ*ᵀ has rank 1–3: positive semi-definite, not definite. What consumers
        // invert is Ȳ_reg (DESIGN §4), which is SPD.
        let y = label.covariance;
        assert_eq!(y, y.transpose());
        let eig = y.symmetric_eigen().eigenvalues;
        let top = eig.max();
        assert!(top > 0.0 && eig.min() > -1e-12 * top, "Y not PSD: {eig}");
        assert!(is_spd(&regularise_label(&y)), "Ȳ_reg not SPD: {y}");
        for (i, s) in sd.iter().enumerate() {
            assert!(*s > 0.0, "σ_{i} = 0");
            // ICP removes most of the start spread (σ 1 m, 1 m, 0.2 m, 5°, 5°, 10°).
            assert!(
                *s < 0.5 * spec.sigma[i],
                "σ_{i} = {s} vs start σ {}",
                spec.sigma[i]
            );
        }
        assert!(
            label.converged_fraction > 0.5,
            "converged {}",
            label.converged_fraction
        );
        assert!(label.runs.iter().all(|r| r.error.is_none()));
        let h = label.hessian_covariance;
        assert!(h.iter().all(|v| v.is_finite()) && is_spd(&h), "{h}");
        assert!(label.reference.inliers > 1000 && label.reference.rmse < 0.5);
        assert!(label.map_points > 1000 && label.scan_points > 5000);
        let t = label.timings;
        assert!(t.map_build >= 0.0 && t.normals > 0.0 && t.icp > 0.0);
    }
}
