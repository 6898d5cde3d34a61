"""Checks of the untrained ONNX test fixtures with ONNX Runtime 1.31.1.

Run from the repository root:
    .venv/bin/pip install -e 'training[test]'
    .venv/bin/python -m pytest training/tests -q
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import onnx
import onnxruntime as ort
import pytest

from scancov_train import fixtures as fx

REPO_ROOT = Path(__file__).resolve().parents[2]
COMMITTED_DIR = REPO_ROOT / "tests" / "fixtures" / "models"
N = fx.LINEAR_NUM_POINTS
BATCH = 3

META_KEYS = {
    "scancov.num_points",
    "scancov.voxel_size",
    "scancov.sampling",
    "scancov.max_range",
    "scancov.scenario",
    "scancov.arch",
    "scancov.trained_on",
    "scancov.label_spec",
    "scancov.sensor",
}


@pytest.fixture(scope="module")
def fixture_dir(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("fixtures")
    fx.write_fixtures(out)
    return out


def session(path: Path) -> ort.InferenceSession:
    opts = ort.SessionOptions()
    opts.intra_op_num_threads = 1
    opts.inter_op_num_threads = 1
    return ort.InferenceSession(str(path), sess_options=opts, providers=["CPUExecutionProvider"])


def run(path: Path, points: np.ndarray) -> np.ndarray:
    (out,) = session(path).run(["cholesky"], {"points": points.astype(np.float32)})
    return out


def random_points(rng: np.random.Generator, batch: int, n: int, radius: float | None = None) -> np.ndarray:
    """Gaussian points with scale ~10 m, or points exactly at `radius` (random directions)."""
    if radius is None:
        return (rng.standard_normal((batch, n, 3)) * 10.0).astype(np.float32)
    d = rng.standard_normal((batch, n, 3))
    d /= np.linalg.norm(d, axis=2, keepdims=True)
    return (d * radius).astype(np.float32)


def meta(path: Path) -> dict[str, str]:
    model = onnx.load(str(path))
    return {p.key: p.value for p in model.metadata_props}


def assert_contract_shape(out: np.ndarray, batch: int) -> None:
    assert out.dtype == np.float32
    assert out.shape == (batch, 6, 6)


def assert_lower_triangular(out: np.ndarray) -> None:
    upper = np.triu(np.ones((6, 6), dtype=bool), k=1)
    assert np.all(out[:, upper] == 0.0)


def linear_reference(points: np.ndarray, spec: dict) -> np.ndarray:
    """Independent f64 recomputation of linear.onnx from linear.json."""
    w = np.asarray(spec["W"], dtype=np.float64)
    b = np.asarray(spec["b"], dtype=np.float64)
    p = points.astype(np.float64)
    h = np.mean(p * p, axis=1)  # [B,3]
    z = h @ w + b  # [B,21]
    out = np.zeros((p.shape[0], 6, 6))
    k = 0
    for i in range(6):
        for j in range(i + 1):
            if i == j:
                out[:, i, j] = spec["dscale"][i] * np.logaddexp(0.0, z[:, k])
            else:
                out[:, i, j] = spec["offdiag_scale"] * z[:, k]
            k += 1
    return out


def assert_close_relative(actual: np.ndarray, expected: np.ndarray, rtol: float = 1e-5) -> None:
    # relative per element, with an absolute floor of rtol * max|expected| per matrix for
    # off-diagonal entries whose z is close to 0
    floor = rtol * np.max(np.abs(expected), axis=(1, 2), keepdims=True)
    err = np.abs(actual.astype(np.float64) - expected)
    assert np.all(err <= rtol * np.abs(expected) + floor), float(np.max(err))


# --------------------------------------------------------------------------- file-level


def test_files_small_and_deterministic(fixture_dir: Path, tmp_path: Path) -> None:
    fx.write_fixtures(tmp_path)
    names = sorted(p.name for p in fixture_dir.iterdir())
    assert names == sorted(fx.fixture_files())
    for name in names:
        a = (fixture_dir / name).read_bytes()
        assert a == (tmp_path / name).read_bytes(), name
        assert len(a) < 8 * 1024, (name, len(a))


def test_committed_fixtures_match_generator() -> None:
    if not COMMITTED_DIR.is_dir():
        pytest.skip("tests/fixtures/models not generated yet")
    for name, data in fx.fixture_files().items():
        path = COMMITTED_DIR / name
        assert path.is_file(), f"missing {path}; regenerate with `python -m scancov_train.fixtures fixtures`"
        assert path.read_bytes() == data, f"{path} is stale; regenerate it"


@pytest.mark.parametrize(
    "name", ["linear", "negative_diagonal", "nan_output", "wrong_metadata", "missing_metadata"]
)
def test_model_header_and_io(fixture_dir: Path, name: str) -> None:
    model = onnx.load(str(fixture_dir / f"{name}.onnx"))
    onnx.checker.check_model(model, full_check=True)
    assert model.ir_version == 8
    assert [(o.domain, o.version) for o in model.opset_import] == [("", 17)]
    assert model.producer_name == "scancov_train.fixtures"
    (inp,) = model.graph.input
    (out,) = model.graph.output
    assert inp.name == "points" and out.name == "cholesky"
    assert inp.type.tensor_type.elem_type == onnx.TensorProto.FLOAT
    assert out.type.tensor_type.elem_type == onnx.TensorProto.FLOAT
    in_dims = [d.dim_param or d.dim_value for d in inp.type.tensor_type.shape.dim]
    out_dims = [d.dim_param or d.dim_value for d in out.type.tensor_type.shape.dim]
    assert in_dims == ["batch", N, 3]
    assert out_dims == ["batch", 6, 6]


def test_metadata(fixture_dir: Path) -> None:
    for name, arch in [
        ("linear", "fixture-linear"),
        ("negative_diagonal", "fixture-negative-diagonal"),
        ("nan_output", "fixture-nan"),
    ]:
        m = meta(fixture_dir / f"{name}.onnx")
        assert set(m) == META_KEYS, name
        assert m["scancov.num_points"] == "256"
        assert m["scancov.voxel_size"] == "0.5"
        assert m["scancov.sampling"] == "fps"
        assert m["scancov.max_range"] == "80"
        assert m["scancov.scenario"] == "localization"
        assert m["scancov.arch"] == arch
        assert m["scancov.trained_on"] == "nothing: untrained test fixture"
        assert json.loads(m["scancov.label_spec"]) == {}
        assert m["scancov.sensor"] == "none"

    wrong = meta(fixture_dir / "wrong_metadata.onnx")
    assert set(wrong) == META_KEYS
    assert wrong["scancov.num_points"] == "128"
    assert wrong["scancov.sampling"] == "fps"
    assert not any(k.startswith("scancov.") for k in meta(fixture_dir / "missing_metadata.onnx"))


def test_corrupt_does_not_load(fixture_dir: Path) -> None:
    data = (fixture_dir / "corrupt.onnx").read_bytes()
    linear = (fixture_dir / "linear.onnx").read_bytes()
    cut = int(len(linear) * 0.4)
    assert data[:cut] == linear[:cut] and data[cut:] == b"\xff" * 64
    with pytest.raises(Exception):
        session(fixture_dir / "corrupt.onnx")


# --------------------------------------------------------------------------- outputs


def test_linear_matches_json(fixture_dir: Path) -> None:
    spec = json.loads((fixture_dir / "linear.json").read_text())
    assert spec["num_points"] == N and spec["offdiag_scale"] == 0.001
    assert spec["dscale"] == [0.1, 0.1, 0.1, 0.01, 0.01, 0.01]
    w = np.asarray(spec["W"])
    assert w.shape == (3, 21) and len(spec["b"]) == 21
    a, k = np.meshgrid(np.arange(3), np.arange(21), indexing="ij")
    np.testing.assert_allclose(w, 0.001 * (a + 1) * (1 + 0.1 * k), rtol=1e-6)
    np.testing.assert_allclose(spec["b"], -1.0 + 0.05 * np.arange(21), rtol=1e-6)

    rng = np.random.default_rng(1)
    for points in [random_points(rng, BATCH, N), random_points(rng, BATCH, N, radius=30.0)]:
        out = run(fixture_dir / "linear.onnx", points)
        assert_contract_shape(out, BATCH)
        assert_lower_triangular(out)
        assert np.all(np.isfinite(out))
        assert np.all(np.diagonal(out, axis1=1, axis2=2) > 0)
        assert_close_relative(out, linear_reference(points, spec))


@pytest.mark.parametrize("name", ["linear", "wrong_metadata", "missing_metadata"])
def test_linear_graph_variants_agree(fixture_dir: Path, name: str) -> None:
    points = random_points(np.random.default_rng(2), BATCH, N)
    np.testing.assert_array_equal(run(fixture_dir / f"{name}.onnx", points), run(fixture_dir / "linear.onnx", points))


def test_batch_dimension_is_symbolic(fixture_dir: Path) -> None:
    rng = np.random.default_rng(3)
    for batch in [1, 8]:
        out = run(fixture_dir / "linear.onnx", random_points(rng, batch, N))
        assert_contract_shape(out, batch)
    with pytest.raises(Exception):
        run(fixture_dir / "linear.onnx", random_points(rng, 1, N // 2))


def test_negative_diagonal(fixture_dir: Path) -> None:
    spec = json.loads((fixture_dir / "negative_diagonal.json").read_text())
    assert spec["threshold_mean_sq_range"] == 2000
    lin_spec = json.loads((fixture_dir / "linear.json").read_text())
    rng = np.random.default_rng(4)
    path = fixture_dir / "negative_diagonal.onnx"

    near = random_points(rng, BATCH, N, radius=10.0)  # s = 100 -> diag = 0.19
    far = random_points(rng, BATCH, N, radius=60.0)  # s = 3600 -> diag = -0.16
    mixed = np.concatenate([near[:1], far[:1], random_points(rng, 1, N)], axis=0)
    for points, sign in [(near, 1.0), (far, -1.0), (mixed, None)]:
        out = run(path, points)
        assert_contract_shape(out, BATCH)
        assert_lower_triangular(out)
        assert np.all(np.isfinite(out))
        diag = np.diagonal(out, axis1=1, axis2=2).astype(np.float64)
        s = np.mean(np.sum(points.astype(np.float64) ** 2, axis=2), axis=1)
        expected = 0.1 * (2.0 - s / 1000.0)
        np.testing.assert_allclose(diag, np.repeat(expected[:, None], 6, axis=1), rtol=1e-5, atol=1e-6)
        if sign is not None:
            assert np.all(np.sign(diag) == sign)
        # off-diagonals equal linear's
        ref = linear_reference(points, lin_spec)
        lower = np.tril(np.ones((6, 6), dtype=bool), k=-1)
        assert_close_relative(out * lower, ref * lower)
    assert np.all(np.diagonal(run(path, mixed), axis1=1, axis2=2)[0] > 0)
    assert np.all(np.diagonal(run(path, mixed), axis1=1, axis2=2)[1] < 0)


def test_nan_output(fixture_dir: Path) -> None:
    points = random_points(np.random.default_rng(5), BATCH, N)
    out = run(fixture_dir / "nan_output.onnx", points)
    lin = run(fixture_dir / "linear.onnx", points)
    assert_contract_shape(out, BATCH)
    assert np.all(np.isnan(out[:, 0, 0]))
    assert np.sum(np.isnan(out)) == BATCH
    rest = ~np.isnan(out)
    np.testing.assert_array_equal(out[rest], lin[rest])
    assert_lower_triangular(out)


# --------------------------------------------------------------------------- pointnet


def test_pointnet_small(tmp_path: Path) -> None:
    path = tmp_path / "pn.onnx"
    assert fx.main(["pointnet", "--out", str(path), "--num-points", "64", "--sampling", "random",
                    "--voxel-size", "0.25", "--max-range", "50", "--scenario", "odometry"]) == 0
    again = tmp_path / "pn2.onnx"
    fx.main(["pointnet", "--out", str(again), "--num-points", "64", "--sampling", "random",
             "--voxel-size", "0.25", "--max-range", "50", "--scenario", "odometry"])
    assert path.read_bytes() == again.read_bytes()
    other_seed = tmp_path / "pn3.onnx"
    fx.main(["pointnet", "--out", str(other_seed), "--num-points", "64", "--seed", "1"])
    assert other_seed.read_bytes() != path.read_bytes()

    m = meta(path)
    assert set(m) == META_KEYS
    assert m["scancov.num_points"] == "64"
    assert m["scancov.sampling"] == "random"
    assert m["scancov.voxel_size"] == "0.25"
    assert m["scancov.max_range"] == "50"
    assert m["scancov.scenario"] == "odometry"
    assert m["scancov.arch"] == "fixture-pointnet-random"
    assert meta(other_seed)["scancov.voxel_size"] == "0.0"
    assert meta(other_seed)["scancov.scenario"] == "localization"

    out = run(path, random_points(np.random.default_rng(6), BATCH, 64))
    assert_contract_shape(out, BATCH)
    assert_lower_triangular(out)
    assert np.all(np.isfinite(out))
    assert np.all(np.diagonal(out, axis1=1, axis2=2) > 0)


# --------------------------------------------------------------------------- two-part fixtures


def run_two(path: Path, points: np.ndarray):
    return session(path).run(["cholesky", "outlier_probability"], {"points": points.astype(np.float32)})


def test_two_part_outputs_metadata_and_json(fixture_dir: Path) -> None:
    """two_part.onnx: outputs [cholesky [batch,6,6], outlier_probability [batch]]; cholesky equals
    linear.onnx's; p equals the JSON's formula (recomputed here from its numbers), lies in (0, 1)
    and depends on the input; metadata = linear's keys + floor, loss, calibration; the JSON's
    worked example matches the model on N copies of its point."""
    model = onnx.load(str(fixture_dir / "two_part.onnx"))
    onnx.checker.check_model(model, full_check=True)
    assert model.ir_version == 8
    outs = [(o.name, [d.dim_param or d.dim_value for d in o.type.tensor_type.shape.dim])
            for o in model.graph.output]
    assert outs == [("cholesky", ["batch", 6, 6]), ("outlier_probability", ["batch"])]
    m = meta(fixture_dir / "two_part.onnx")
    assert set(m) == META_KEYS | {"scancov.floor", "scancov.loss", "scancov.calibration"}
    assert m["scancov.floor"] == "[1e-06, 1e-06, 1e-06, 1e-08, 1e-08, 1e-08]"
    assert m["scancov.loss"] == "mixture" and m["scancov.arch"] == "fixture-two-part"
    c = json.loads(m["scancov.calibration"])
    assert c["floor"] == json.loads(m["scancov.floor"]) and len(c["outlier_covariance"]) == 36

    spec = json.loads((fixture_dir / "two_part.json").read_text())
    rng = np.random.default_rng(7)
    pts = np.concatenate([random_points(rng, 2, N), random_points(rng, 1, N, radius=30.0)])
    chol, p = run_two(fixture_dir / "two_part.onnx", pts)
    np.testing.assert_array_equal(chol, run(fixture_dir / "linear.onnx", pts))
    assert_close_relative(chol, linear_reference(pts, spec))
    h = np.mean(pts.astype(np.float64) ** 2, axis=1)
    want = 1 / (1 + np.exp(-(h @ np.array(spec["p_weights"]) + spec["p_bias"])))
    np.testing.assert_allclose(p, want, rtol=1e-5)
    assert p.dtype == np.float32 and p.shape == (3,)
    assert np.all((p > 0) & (p < 1)) and np.ptp(p) > 0.05

    ex = spec["example"]
    point = np.array(json.loads(ex["input"].split("point ")[1].split(" (")[0]), dtype=np.float32)
    copies = np.broadcast_to(point, (1, N, 3)).copy()
    chol1, p1 = run_two(fixture_dir / "two_part.onnx", copies)
    np.testing.assert_allclose(ex["h"], np.square(point.astype(np.float64)), rtol=1e-12)
    np.testing.assert_allclose(chol1[0].reshape(36), ex["cholesky"], rtol=1e-5, atol=1e-8)
    l = chol1[0].astype(np.float64)
    np.testing.assert_allclose((l @ l.T + np.diag(spec["floor"])).reshape(36), ex["sigma"],
                               rtol=1e-4, atol=1e-9)
    assert p1[0] == pytest.approx(ex["outlier_probability"], rel=1e-5)


def test_bad_probability_is_outside_unit_interval(fixture_dir: Path) -> None:
    """bad_probability.onnx: valid cholesky (linear's) but outlier_probability = two_part's + 1,
    i.e. > 1 for every input."""
    rng = np.random.default_rng(8)
    pts = random_points(rng, BATCH, N)
    chol, p = run_two(fixture_dir / "bad_probability.onnx", pts)
    _, good = run_two(fixture_dir / "two_part.onnx", pts)
    np.testing.assert_array_equal(chol, run(fixture_dir / "linear.onnx", pts))
    assert np.all(np.diagonal(chol, axis1=1, axis2=2) > 0)
    assert np.all(p > 1.0)
    np.testing.assert_allclose(p, good + 1.0, rtol=1e-6)
    assert meta(fixture_dir / "bad_probability.onnx")["scancov.arch"] == "fixture-bad-probability"


# --------------------------------------------------------------------------- scan-prior fixture


def test_prior_scaled_inputs_metadata_output_and_json(fixture_dir: Path) -> None:
    """prior_scaled.onnx: inputs [points [batch,256,3], scan_prior_cholesky [batch,6,6]] in that
    order, output cholesky [batch,6,6] = exactly 2·scan_prior_cholesky whatever the points (so
    the server's Σ = 4·P + floor); metadata = linear's keys + floor, loss, calibration and
    scancov.prior = scan_self_hessian_v1; the JSON's worked example matches the model."""
    path = fixture_dir / "prior_scaled.onnx"
    model = onnx.load(str(path))
    onnx.checker.check_model(model, full_check=True)
    assert model.ir_version == 8
    dims = lambda vs: [(v.name, [d.dim_param or d.dim_value for d in v.type.tensor_type.shape.dim])  # noqa: E731
                       for v in vs]
    assert dims(model.graph.input) == [("points", ["batch", N, 3]),
                                       ("scan_prior_cholesky", ["batch", 6, 6])]
    assert dims(model.graph.output) == [("cholesky", ["batch", 6, 6])]
    m = meta(path)
    assert set(m) == META_KEYS | {"scancov.floor", "scancov.loss", "scancov.calibration",
                                  "scancov.prior"}
    assert m["scancov.prior"] == "scan_self_hessian_v1" and m["scancov.arch"] == "fixture-prior-scaled"
    assert m["scancov.floor"] == "[1e-06, 1e-06, 1e-06, 1e-08, 1e-08, 1e-08]"
    c = json.loads(m["scancov.calibration"])
    assert c["p_logit_offset"] is None and c["outlier_covariance"] is None
    assert "scancov.prior" not in meta(fixture_dir / "two_part.onnx")

    rng = np.random.default_rng(9)
    lp = np.tril(rng.standard_normal((BATCH, 6, 6))).astype(np.float32)
    lp[:, np.arange(6), np.arange(6)] = np.abs(lp[:, np.arange(6), np.arange(6)]) + 0.01
    s = session(path)
    a = s.run(["cholesky"], {"points": random_points(rng, BATCH, N), "scan_prior_cholesky": lp})[0]
    b = s.run(["cholesky"], {"points": random_points(rng, BATCH, N, radius=50.0),
                             "scan_prior_cholesky": lp})[0]
    assert_contract_shape(a, BATCH)
    np.testing.assert_array_equal(a, 2.0 * lp)
    np.testing.assert_array_equal(b, a)
    assert_lower_triangular(a)

    spec = json.loads((fixture_dir / "prior_scaled.json").read_text())
    assert spec["factor"] == 2.0 and spec["inputs"] == ["points", "scan_prior_cholesky"]
    assert spec["prior"] == "scan_self_hessian_v1" and spec["num_points"] == N
    ex = spec["example"]
    l_in = np.array(ex["scan_prior_cholesky"], dtype=np.float32).reshape(1, 6, 6)
    out = s.run(["cholesky"], {"points": np.zeros((1, N, 3), np.float32), "scan_prior_cholesky": l_in})[0]
    np.testing.assert_allclose(out[0].reshape(36), ex["cholesky"], rtol=1e-6)
    p = l_in[0].astype(np.float64) @ l_in[0].astype(np.float64).T
    np.testing.assert_allclose(np.reshape(ex["sigma"], (6, 6)), 4.0 * p + np.diag(spec["floor"]),
                               rtol=1e-6, atol=1e-15)
