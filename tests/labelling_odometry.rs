//! Labelling with `start = odometry`: the samples are the odometry's own registration error.
//!
//! A simulated tunnel: the odometry starts at rest (its constant-velocity guess is the
//! identity), the tunnel does not constrain motion along its axis, so every registration keeps
//! the guess and loses the vehicle's motion. The label of a tunnel frame must then say so —
//! where a label from the reference pose (the paper's Algorithm 1, here with σ = 0) finds ICP
//! at the truth.

use std::sync::atomic::AtomicBool;

use scancov::cloud::io::sequence::Sequence;
use scancov::geometry::Tangent;
use scancov::labelling::{LabelError, LabelSpec, Labeller, Scenario, Start, label_frame};
use scancov::odometry::{self, OdometryConfig};
use scancov::sim::output::write_sequence;
use scancov::sim::sensor::SensorConfig;
use scancov::sim::worlds::{self, WorldKind, WorldOptions};

fn tunnel(dir: &std::path::Path, frames: usize) -> Sequence {
    let world = worlds::build(
        WorldKind::Tunnel,
        4,
        &WorldOptions {
            moving_objects: false,
            constant_speed: true,
        },
    );
    let sensor = SensorConfig {
        beams: 32,
        azimuth_steps: 900,
        ..SensorConfig::default()
    };
    write_sequence(&world, &sensor, frames, 4, dir, |_| {}).unwrap();
    Sequence::open(dir).unwrap()
}

fn spec(start: Start) -> LabelSpec {
    LabelSpec {
        samples: 2,
        sigma: [0.0; 6],
        start,
        ..LabelSpec::new(Scenario::Slam)
    }
}

#[test]
fn a_tunnel_label_from_the_odometry_is_the_motion_the_odometry_lost() {
    let dir = tempfile::tempdir().unwrap();
    let sequence = tunnel(&dir.path().join("tunnel"), 14);
    let cancel = AtomicBool::new(false);
    let frame = 12;

    // What the odometry itself does at frame 12: its increment's error against the reference.
    let config = OdometryConfig::of_spec(&spec(Start::Odometry));
    let run = odometry::run(&sequence, &config, &cancel, |_| ()).unwrap();
    let reference = sequence.poses[frame - 1].inverse() * sequence.poses[frame];
    let estimated = run[frame - 1].pose.inverse() * run[frame].pose;
    let error: Tangent = (reference.inverse() * estimated).log();
    let motion = reference.translation.norm();
    assert!(
        error.fixed_rows::<3>(0).norm() > 0.3 * motion && motion > 0.5,
        "the odometry should lose most of the {motion:.2} m step in the tunnel, its error is {:?}",
        error.as_slice()
    );

    let from_odometry = label_frame(&sequence, frame, &spec(Start::Odometry), &cancel).unwrap();
    // σ = 0: every run is the odometry's registration, up to the map's voxel grid.
    assert_eq!(from_odometry.samples[0], from_odometry.samples[1]);
    let sample = from_odometry.samples[0];
    // 1.4 cm of 1.2 m when written: the map's voxel grid is anchored in frame k here and in
    // frame k−1 in the odometry. A map placed with the reference poses, or a run started from
    // the reference, ends 0.1 m and more from the odometry's result here.
    let gap = (sample - error).fixed_rows::<3>(0).norm();
    assert!(
        gap < 0.03,
        "label sample {:?} vs the odometry's error {:?}",
        sample.as_slice(),
        error.as_slice()
    );
    assert!((sample - error).fixed_rows::<3>(3).norm() < 0.2f64.to_radians());
    // Y = 1/(n−1)·Σ ξξᵀ = 2·ξξᵀ for two equal samples: the lost motion, squared.
    let along = from_odometry
        .covariance
        .fixed_view::<3, 3>(0, 0)
        .trace()
        .sqrt();
    assert!(along > 0.3 * motion * 2f64.sqrt(), "σ {along}");

    // The odometry is run once per sequence and kept: a Labeller (and a second call) agree.
    let labeller = Labeller::new(Sequence::open(&sequence.root).unwrap());
    let again = labeller
        .label(frame, &spec(Start::Odometry), &cancel)
        .unwrap();
    assert_eq!(again.samples, from_odometry.samples);
    assert_eq!(again.covariance, from_odometry.covariance);
}

#[test]
fn start_odometry_is_refused_where_an_odometry_cannot_run() {
    let dir = tempfile::tempdir().unwrap();
    let sequence = tunnel(&dir.path().join("short"), 3);
    let cancel = AtomicBool::new(false);
    let localization = LabelSpec {
        start: Start::Odometry,
        ..LabelSpec::new(Scenario::Localization)
    };
    match label_frame(&sequence, 2, &localization, &cancel) {
        Err(LabelError::InvalidSpec(message)) => {
            assert!(message.contains("next_scans = 20"), "{message}")
        }
        other => panic!("expected an invalid spec, got {other:?}"),
    }
    assert!(matches!(
        label_frame(&sequence, 0, &spec(Start::Odometry), &cancel),
        Err(LabelError::EmptyWindow { frame: 0 })
    ));
    let cancelled = AtomicBool::new(true);
    assert!(matches!(
        label_frame(&sequence, 2, &spec(Start::Odometry), &cancelled),
        Err(LabelError::Cancelled)
    ));
}
