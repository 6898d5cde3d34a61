//! Fixture models (tests/fixtures/models, made by `python -m scancov_train.fixtures fixtures`),
//! a model repository on disk, and scans as clients send them.

use std::path::{Path, PathBuf};

use nalgebra::Matrix6;

use scancov::cloud::PointCloud;
use scancov::model::Preprocess;
use scancov::model::repository::probe_scan;

pub fn fixture(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fixtures/models")
        .join(name)
}

/// Publishes fixture `fixture_name` as `root/name/version/model.onnx` (temporary name, then a
/// rename, as the README recommends).
pub fn put_model(root: &Path, name: &str, version: u64, fixture_name: &str) {
    let dir = root.join(name).join(version.to_string());
    std::fs::create_dir_all(&dir).unwrap();
    let tmp = dir.join("model.onnx.tmp");
    std::fs::copy(fixture(fixture_name), &tmp).unwrap();
    std::fs::rename(&tmp, dir.join("model.onnx")).unwrap();
}

/// The preprocessing `linear.onnx` declares in its metadata (read back through ONNX Runtime).
pub fn linear_preprocess() -> Preprocess {
    let env = scancov::model::runtime::environment(None).expect("run `make onnxruntime`");
    let path = fixture("linear.onnx");
    let bytes = std::fs::read(&path).unwrap();
    let model = scancov::model::onnx::load(env, "linear", 1, &path, &bytes, Default::default());
    model.unwrap().info.preprocess
}

/// `linear.onnx` recomputed in f64 from linear.json, on the model's input points: h = mean(p²)
/// per axis, z = hW + b, L[i][i] = dscale[i]·softplus(z_k), L[i][j<i] = 0.001·z_k, Σ = L Lᵀ.
pub fn linear_reference(points: &[[f32; 3]]) -> Matrix6<f64> {
    factor_reference("linear.json", points)
}

/// `two_part.onnx` recomputed in f64 from two_part.json: the same L as `linear.onnx` (its own W,
/// b), Σ = L Lᵀ + diag(floor), p = sigmoid(h · p_weights + p_bias).
pub fn two_part_reference(points: &[[f32; 3]]) -> (Matrix6<f64>, f64) {
    let spec = fixture_spec("two_part.json");
    let floor: Vec<f64> = serde_json::from_value(spec["floor"].clone()).unwrap();
    let w: Vec<f64> = serde_json::from_value(spec["p_weights"].clone()).unwrap();
    let b = spec["p_bias"].as_f64().unwrap();
    let h = mean_squares(points);
    let z: f64 = b + (0..3).map(|a| h[a] * w[a]).sum::<f64>();
    let floor = nalgebra::Vector6::from_column_slice(&floor);
    let sigma = factor_reference("two_part.json", points) + Matrix6::from_diagonal(&floor);
    (sigma, 1.0 / (1.0 + (-z).exp()))
}

fn fixture_spec(name: &str) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(fixture(name)).unwrap()).unwrap()
}

/// Per axis, the mean of the squared coordinates.
fn mean_squares(points: &[[f32; 3]]) -> [f64; 3] {
    let mut h = [0.0f64; 3];
    for p in points {
        for a in 0..3 {
            h[a] += (p[a] as f64).powi(2);
        }
    }
    h.map(|v| v / points.len() as f64)
}

/// L Lᵀ of the linear-factor fixtures described by `json`.
fn factor_reference(json: &str, points: &[[f32; 3]]) -> Matrix6<f64> {
    let spec = fixture_spec(json);
    let w: Vec<Vec<f64>> = serde_json::from_value(spec["W"].clone()).unwrap();
    let b: Vec<f64> = serde_json::from_value(spec["b"].clone()).unwrap();
    let dscale: Vec<f64> = serde_json::from_value(spec["dscale"].clone()).unwrap();
    let off = spec["offdiag_scale"].as_f64().unwrap();
    let h = mean_squares(points);
    let mut l = Matrix6::zeros();
    let mut k = 0;
    for i in 0..6 {
        for j in 0..=i {
            let z: f64 = b[k] + (0..3).map(|a| h[a] * w[a][k]).sum::<f64>();
            l[(i, j)] = if i == j {
                dscale[i] * (1.0 + z.exp()).ln()
            } else {
                off * z
            };
            k += 1;
        }
    }
    l * l.transpose()
}

/// Points on the walls of a box around the sensor, scaled by `scale` (1 → 16 × 10 × 3 m).
pub fn box_scan(scale: f32, count: usize) -> PointCloud {
    let base = probe_scan(80.0, count);
    PointCloud::new(base.points().iter().map(|p| p * scale).collect())
}

/// Packed little-endian float32 x, y, z (and intensity when the cloud has it and `xyzi`).
pub fn pack(cloud: &PointCloud, xyzi: bool) -> Vec<u8> {
    let mut out = Vec::with_capacity(cloud.len() * 16);
    for (i, p) in cloud.points().iter().enumerate() {
        for v in [p.x, p.y, p.z] {
            out.extend_from_slice(&v.to_le_bytes());
        }
        if xyzi {
            let v = cloud.intensities().map_or(0.0, |s| s[i]);
            out.extend_from_slice(&v.to_le_bytes());
        }
    }
    out
}

pub fn assert_close(a: &Matrix6<f64>, b: &Matrix6<f64>, rel: f64) {
    let scale = b.abs().max();
    let diff = (a - b).abs().max();
    assert!(
        diff <= rel * scale,
        "differ by {diff} (scale {scale}):\n{a}\n{b}"
    );
}
