"""Tests of the scan-prior input (`--prior scan`): the optional dataset file, the refusal without
it, the start at the scaled baseline s₀·P + Λ, the yaw augmentation of the prior, the two-input
ONNX export and a tiny end-to-end run (training.json, card rows).

Data are tiny and seeded (tests/synthetic.py writes scan_prior_cholesky.npy = chol(3·H_self⁻¹)).
"""

from __future__ import annotations

import json

import numpy as np
import onnx
import onnxruntime as ort
import pytest
import torch

import synthetic
from scancov_train import calibrate as cal
from scancov_train import card
from scancov_train import covariance as cv
from scancov_train import dataset as ds
from scancov_train import export
from scancov_train import metrics
from scancov_train import models
from scancov_train import train as tr
from test_training import random_points

torch.set_num_threads(1)

SPLITS = ["train"] * 10 + ["test"] * 2 + ["val"] * 4


def random_lower(rng, batch, low=1e-3, high=1.0):
    """Lower-triangular float32 factors with a positive diagonal spanning [low, high]."""
    l = np.tril(rng.standard_normal((batch, 6, 6))) * 0.3
    d = np.exp(rng.uniform(np.log(low), np.log(high), size=(batch, 6)))
    l[:, np.arange(6), np.arange(6)] = d
    return (l * np.sqrt(d)[:, :, None]).astype(np.float32)


def relative_gap(a, b):
    """max |a − b| / √(b_ii b_jj): entrywise error relative to the matrix's own scale."""
    d = np.sqrt(np.abs(np.diagonal(b, axis1=-2, axis2=-1)))
    return float((np.abs(a - b) / (d[..., :, None] * d[..., None, :])).max())


# ------------------------------------------------------------------------------- dataset


def test_dataset_reads_optional_scan_prior_and_checks_it(tmp_path):
    """scan_prior_cholesky.npy loads as float32 [M, 6, 6] and follows `rows`; P = L_p L_pᵀ; an
    export without it still loads (has_scan_prior False) but require_scan_prior names the file
    and says to re-export; a listed-but-missing file, a full (not triangular) matrix and a
    non-positive diagonal are refused."""
    root = tmp_path / "good"
    synthetic.write_dataset(root, rows=6)
    d = ds.load(root)
    assert d.has_scan_prior and d.scan_prior_cholesky.dtype == np.float32
    assert d.scan_prior_cholesky.shape == (6, 6, 6)
    raw = np.load(root / "scan_prior_cholesky.npy")
    np.testing.assert_array_equal(d.rows([4, 1]).scan_prior_cholesky, raw[[4, 1]])
    lp = raw.astype(np.float64)
    np.testing.assert_allclose(d.scan_prior_covariance, lp @ np.swapaxes(lp, 1, 2), rtol=1e-15)
    assert ds.scan_prior_rule(d) == synthetic.LABEL_DEFINITIONS["scan_prior_rule"]

    old = tmp_path / "old"
    synthetic.write_dataset(old, rows=6, drop=("scan_prior_cholesky",))
    o = ds.load(old)
    assert not o.has_scan_prior and o.rows([0]).scan_prior_cholesky is None
    with pytest.raises(ds.DatasetError) as e:
        ds.require_scan_prior(o)
    assert "scan_prior_cholesky.npy" in str(e.value) and "re-export" in str(e.value)
    assert "current `scancov export`" in str(e.value)

    gone = tmp_path / "gone"
    synthetic.write_dataset(gone, rows=6)
    (gone / "scan_prior_cholesky.npy").unlink()
    with pytest.raises(ds.DatasetError, match=r"scan_prior_cholesky.npy: missing"):
        ds.load(gone)
    for name, edit, words in (
        ("full", lambda a: a @ np.swapaxes(a, 1, 2), "not lower-triangular"),
        ("zero-diagonal", lambda a: a * np.where(np.eye(6, dtype=bool) & (np.arange(6) == 3), 0, 1),
         "diagonal entry ≤ 0"),
    ):
        root = tmp_path / name
        synthetic.write_dataset(root, rows=6)
        a = np.load(root / "scan_prior_cholesky.npy")
        np.save(root / "scan_prior_cholesky.npy", edit(a).astype(np.float32))
        with pytest.raises(ds.DatasetError, match=words):
            ds.load(root)


def test_prior_scan_refused_without_the_file_and_nothing_written(tmp_path, capsys):
    """--prior scan on an export without scan_prior_cholesky.npy: train raises a DatasetError
    naming the file and saying to re-export, before creating the run directory; the CLI prints one
    line and returns 2. An unknown prior is a ValueError."""
    from scancov_train.__main__ import main

    data = tmp_path / "ds"
    synthetic.write_dataset(data, rows=8, splits=["train"] * 6 + ["val"] * 2,
                            drop=("scan_prior_cholesky",))
    out = tmp_path / "run"
    cfg = tr.TrainConfig(data=str(data), arch="pointnet", out=str(out), epochs=1, prior="scan",
                         threads=1)
    with pytest.raises(ds.DatasetError) as e:
        tr.train(cfg, log=lambda _m: None)
    assert "scan_prior_cholesky.npy" in str(e.value) and "re-export" in str(e.value)
    assert not out.exists()
    assert main(["train", "--data", str(data), "--arch", "pointnet", "--out", str(out),
                 "--epochs", "1", "--prior", "scan", "--threads", "1"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "scan_prior_cholesky.npy" in err[0] and "re-export" in err[0]
    assert not out.exists()
    with pytest.raises(ValueError, match="unknown prior"):
        tr.train(tr.TrainConfig(data=str(data), arch="pointnet", out=str(out), prior="map"),
                 log=lambda _m: None)


# ------------------------------------------------------------------------------- start


@pytest.mark.parametrize("arch,loss", [("pointnet", "mixture"), ("pointnet2", "gaussian")])
def test_untrained_prior_model_is_the_scaled_baseline(tmp_path, arch, loss):
    """make_net with --prior scan: s₀ is the train fit of s·P + Λ by inlier NLL (the baseline's
    scale), and before any training the net outputs Σ = s₀·P + Λ (scaled units S·(s₀P)·S) to
    float32 precision, in eval and train mode; the exported-style SiCholesky gives L Lᵀ = s₀·P
    in SI; a two-part net starts at p₀ = 0.05."""
    n = 256 if arch == "pointnet2" else 16
    data_dir = tmp_path / "ds"
    synthetic.write_dataset(data_dir, rows=16, n=n, samples=4, splits=SPLITS)
    data = ds.load(data_dir)
    train_set = data.subset("train")
    cfg = tr.TrainConfig(data=str(data_dir), arch=arch, out=str(tmp_path / "run"), loss=loss,
                         prior="scan")
    net, record = tr.make_net(cfg, data, train_set)
    s0 = record["s0"]
    assert s0 == pytest.approx(cal.fit_scale(train_set.scan_prior_covariance, train_set), rel=1e-12)
    assert s0 == pytest.approx(metrics.baselines(train_set, train_set)[metrics.PRIOR_BASELINE]["scale"],
                               rel=1e-12)
    assert s0 != pytest.approx(1.0, rel=0.05)  # the synthetic prior is 3× too wide: s₀ matters
    assert net.prior.s0.item() == pytest.approx(s0, rel=1e-7)
    pts = torch.as_tensor(data.points)
    lp = torch.as_tensor(data.scan_prior_cholesky)
    want_si = s0 * data.scan_prior_covariance
    for mode in ("eval", "train"):
        getattr(net, mode)()
        with torch.no_grad():
            chol, logit = net.outputs(pts, lp)
        l = chol.double().numpy()
        assert np.all(np.triu(np.abs(l), 1) == 0) and np.all(np.diagonal(l, axis1=1, axis2=2) > 0)
        sigma = cv.sigma_from_cholesky(chol, scaled=True).numpy()
        want = cv.regularize(cv.to_scaled(want_si), scaled=True)
        assert relative_gap(sigma, want) < 1e-5, mode
        assert (logit is None) == (loss == "gaussian")
        if logit is not None:
            np.testing.assert_allclose(torch.sigmoid(logit).numpy(), tr.P0, atol=1e-3)
    net.eval()
    with torch.no_grad():
        served = models.SiCholesky(net)(pts, lp)
        l_si = (served[0] if isinstance(served, tuple) else served).double().numpy()
    assert relative_gap(l_si @ np.swapaxes(l_si, 1, 2), want_si) < 1e-5
    with pytest.raises(ValueError, match="scan prior"):
        net(pts)


# ------------------------------------------------------------------------------- augmentation


def test_rotate_prior_cholesky_is_the_adjoint_transform():
    """rotate_prior_cholesky(L_p, yaw) is lower-triangular with a positive diagonal and
    L'L'ᵀ = A P Aᵀ, A = blockdiag(R_z, R_z) (the label's transform in augment_yaw); yaw 0 gives
    L_p back; a numerically singular P (whose plain float64 Cholesky fails) goes through the
    jitter fallback and still gives a valid factor of A P Aᵀ."""
    rng = np.random.default_rng(21)
    lp = random_lower(rng, 5)
    yaws = np.array([0.0, 0.4, 1.7, -2.5, np.pi])
    got = ds.rotate_prior_cholesky(lp, yaws)
    assert got.dtype == np.float32 and got.shape == (5, 6, 6)
    assert np.all(np.triu(got, 1) == 0) and np.all(np.diagonal(got, axis1=1, axis2=2) > 0)
    p = lp.astype(np.float64) @ np.swapaxes(lp.astype(np.float64), 1, 2)
    ad = cv.yaw_adjoint(yaws)
    want = cv.rotate_covariance(p, ad)
    g = got.astype(np.float64)
    assert relative_gap(g @ np.swapaxes(g, 1, 2), want) < 1e-5
    # the same transform as the label's (augment_yaw)
    _, label_rot = ds.augment_yaw(np.zeros((5, 4, 3), np.float32), p, yaws)
    np.testing.assert_allclose(label_rot, want, rtol=1e-12)
    np.testing.assert_allclose(got[0], lp[0], rtol=1e-5, atol=1e-5 * np.abs(lp[0]).max())
    # not simply A·L_p (which is not lower-triangular)
    assert np.abs(np.triu(ad[1] @ lp[1], 1)).max() > 1e-3

    # numerically singular: rows 0 and 1 equal up to 1e-20 → P singular in float64; whether the
    # plain Cholesky of A P Aᵀ fails depends on rounding, so over a grid of yaws some must.
    sing = np.eye(6, dtype=np.float32) * 0.1
    sing[1, 0], sing[1, 1] = 0.1, 1e-20
    grid = np.linspace(0.05, 3.0, 40)
    many = np.broadcast_to(sing, (len(grid), 6, 6)).copy()
    s64 = many.astype(np.float64)
    raw = cv.rotate_covariance(s64 @ np.swapaxes(s64, 1, 2), cv.yaw_adjoint(grid))
    failing = torch.linalg.cholesky_ex(torch.as_tensor(raw))[1].numpy() != 0
    assert failing.any()  # the fallback is exercised
    fixed = ds.rotate_prior_cholesky(many, grid).astype(np.float64)
    assert np.isfinite(fixed).all() and np.all(np.diagonal(fixed, axis1=1, axis2=2) > 0)
    assert np.all(np.triu(fixed, 1) == 0)
    assert np.abs(fixed @ np.swapaxes(fixed, 1, 2) - raw).max() < 1e-8


def test_training_batches_rotate_the_prior_with_the_scan(tmp_path):
    """The training pipeline (train.batch_arrays) rotates each row's prior with the same yaw as
    its points, label and samples: L'L'ᵀ = A P Aᵀ with A the label's Ad; without augmentation
    (or for a net without the prior) the prior is the dataset's (or None)."""
    root = tmp_path / "ds"
    synthetic.write_dataset(root, rows=6, n=8)
    d = ds.load(root)
    rows, yaws = np.array([4, 0, 2]), np.array([0.9, -2.0, 2.8])
    pts, cov, xi, lp = tr.batch_arrays(d, rows, yaws, augment=True, prior=True)
    ad = cv.yaw_adjoint(yaws)
    np.testing.assert_allclose(cov, cv.rotate_covariance(d.covariance[rows], ad), rtol=1e-12)
    np.testing.assert_allclose(pts, np.einsum("bij,bnj->bni", ad[:, :3, :3], d.points[rows]),
                               rtol=1e-5, atol=1e-5)
    l = lp.astype(np.float64)
    want = cv.rotate_covariance(d.scan_prior_covariance[rows], ad)
    assert np.all(np.triu(lp, 1) == 0)
    assert relative_gap(l @ np.swapaxes(l, 1, 2), want) < 1e-5
    assert relative_gap(l @ np.swapaxes(l, 1, 2), d.scan_prior_covariance[rows]) > 1e-2
    _, _, _, same = tr.batch_arrays(d, rows, yaws, augment=False, prior=True)
    np.testing.assert_array_equal(same, d.scan_prior_cholesky[rows])
    assert tr.batch_arrays(d, rows, yaws, augment=True, prior=False)[3] is None


# ------------------------------------------------------------------------------- export


@pytest.mark.parametrize("arch", ["pointnet", "pointnet2"])
def test_prior_export_has_two_inputs_and_matches_torch(arch):
    """A prior net exports with inputs [points [batch, N, 3], scan_prior_cholesky [batch, 6, 6]]
    (one symbolic batch), the usual outputs, IR ≤ 10 and scancov.prior = scan_self_hessian_v1;
    onnxruntime equals SiCholesky(net)(points, prior) at batch 1 and 3 (T ≠ I, calibration folded
    in); the prior input is used (another prior → another output); a net without the prior gets
    no scancov.prior and metadata that disagrees with the net is refused."""
    n = 256 if arch == "pointnet2" else 32
    torch.manual_seed(4)
    rng = np.random.default_rng(4)
    net = models.build(arch, 60.0, n, two_part=True, feature_norm=True, prior=True)
    net.head.init_from(np.eye(6), p0=0.05, weight_scale=0.0)
    net.prior.set_statistics(2.5, random_lower(rng, 20))
    with torch.no_grad():  # move T and p away from the start so the check has teeth
        net.head.out.weight.normal_(0.0, 0.05)
        net.head.logit_out.weight.normal_(0.0, 0.5)
    net.eval()
    preprocess = dict(num_points=n, voxel_size=0.3, sampling="fps", max_range=60.0, seed=0)
    meta = export.metadata(preprocess, "slam", arch, "test", "s", synthetic.LABEL_SPEC,
                           calibration=export.calibration_record(4.0, 0.25, 0.7, None, "r", "t"),
                           prior="scan")
    assert meta["scancov.prior"] == "scan_self_hessian_v1"
    served = models.SiCholesky(net, 4.0, 0.25, 0.7)
    proto = export.to_onnx(served, n, meta)
    assert proto.ir_version <= 10
    ins = [(i.name, [d.dim_param or d.dim_value for d in i.type.tensor_type.shape.dim])
           for i in proto.graph.input]
    assert [i[0] for i in ins] == ["points", "scan_prior_cholesky"]
    assert ins[0][1][1:] == [n, 3] and ins[1][1][1:] == [6, 6]
    assert isinstance(ins[0][1][0], str) and ins[0][1][0] == ins[1][1][0]
    assert [o.name for o in proto.graph.output] == ["cholesky", "outlier_probability"]
    props = {e.key: e.value for e in proto.metadata_props}
    assert props["scancov.prior"] == "scan_self_hessian_v1"
    session = ort.InferenceSession(proto.SerializeToString(), providers=["CPUExecutionProvider"])
    for batch in (1, 3):
        pts = random_points(40 + batch, batch, n=n)
        lp = random_lower(rng, batch)
        chol, p = session.run(None, {"points": pts, "scan_prior_cholesky": lp})
        with torch.no_grad():
            want_l, want_p = served(torch.as_tensor(pts), torch.as_tensor(lp))
        np.testing.assert_allclose(chol, want_l.numpy(), rtol=1e-4, atol=1e-7)
        np.testing.assert_allclose(p, want_p.numpy(), rtol=1e-5)
        assert np.all(np.triu(chol, 1) == 0) and np.all(np.diagonal(chol, axis1=1, axis2=2) > 0)
        other, _ = session.run(None, {"points": pts, "scan_prior_cholesky": 3.0 * lp})
        assert np.abs(other - chol).max() > 1e-3 * np.abs(chol).max()
    assert export.validate(proto, served, pts, lp) <= 1e-4
    with pytest.raises(export.ExportError):
        export.validate(proto, served, pts)  # no prior rows to feed
    with pytest.raises(export.ExportError):
        export.validate(proto, models.SiCholesky(net, 1.0, 0.25, 0.7), pts, lp)
    plain = models.build(arch, 60.0, n)
    assert "scancov.prior" not in export.metadata(preprocess, "slam", arch, "t", "s", {})
    with pytest.raises(export.ExportError, match="scancov.prior"):
        export.to_onnx(plain, n, meta)


# ------------------------------------------------------------------------------- end to end


def test_train_with_prior_end_to_end_and_card(tmp_path):
    """A 2-epoch --prior scan run (mixture, yaw augmentation on) writes model.onnx with inputs
    [points, scan_prior_cholesky] and scancov.prior; training.json records prior = scan and s₀
    (= the train fit of s·P); the graph fed the val rows' priors gives the val metrics recorded;
    the card's table has the learned row and the "scan-only s·P (serving estimate)" baseline with
    scale s₀, and the card says the models take the prior; a dataset without the file cannot be
    scored by this model; --resume with another --prior is refused."""
    data = tmp_path / "ds"
    synthetic.write_dataset(data, rows=16, n=16, samples=4, splits=SPLITS)
    out = tmp_path / "runs" / "slam-pointnet"
    cfg = tr.TrainConfig(data=str(data), arch="pointnet", out=str(out), epochs=2, batch_size=4,
                         loss="mixture", prior="scan", threads=1)
    record = tr.train(cfg, log=lambda _m: None)
    stored = json.loads((out / "training.json").read_text(),
                        parse_constant=lambda c: pytest.fail(f"non-strict JSON {c}"))
    loaded = ds.load(data)
    train_set, val = loaded.subset("train"), loaded.subset("val")
    assert stored["config"]["prior"] == "scan"
    assert stored["prior"]["kind"] == "scan" and stored["prior"]["input"] == "scan_prior_cholesky"
    s0 = stored["prior"]["s0"]
    assert s0 == pytest.approx(metrics.fit_prior_scale(train_set), rel=1e-12) and s0 > 0
    assert stored["prior"]["rule"] == synthetic.LABEL_DEFINITIONS["scan_prior_rule"]
    assert stored["export"]["inputs"] == ["points", "scan_prior_cholesky"]
    assert record["history"][-1]["steps"] == 6  # 10 train rows at batch 4: 3 steps an epoch
    proto = onnx.load(str(out / "model.onnx"))
    assert [i.name for i in proto.graph.input] == ["points", "scan_prior_cholesky"]
    assert [o.name for o in proto.graph.output] == ["cholesky", "outlier_probability"]
    props = {e.key: e.value for e in proto.metadata_props}
    assert props["scancov.prior"] == "scan_self_hessian_v1"
    c, p = card.onnx_outputs(out / "model.onnx", val.points, prior_cholesky=val.scan_prior_cholesky)
    scored = metrics.frame_metrics(c, val, p=p, constant_p=stored["train_outlier_rate"],
                                   outlier_cov=cv.outlier_covariance(synthetic.LABEL_SPEC))
    assert scored["inlier_nll"] == pytest.approx(stored["val_calibrated"]["inlier_nll"], rel=1e-4)
    with pytest.raises(ds.DatasetError, match="scan_prior_cholesky.npy"):
        card.onnx_outputs(out / "model.onnx", val.points)

    table = card.scenario_table(data, {"pointnet": out})
    assert "PointNet" in table["rows"] and "scan-only s·P (serving estimate)" in table["rows"]
    assert table["baseline_scales"]["scan-only s·P (serving estimate)"] == pytest.approx(s0, rel=1e-12)
    times = tmp_path / "times"
    times.mkdir()
    (times / "train").write_text("5")
    recipe = {"worlds": "w", "seeds": "1", "frames": 10, "stride": 1, "samples": 4,
              "num_points": 16, "voxel": 0.0, "max_range": 50, "sampling": "fps", "epochs": 2,
              "weight_power": 0, "loss": "mixture", "archs": "pointnet", "device": "cpu",
              "prior": "scan"}
    summary = card.card(tmp_path / "runs", {"slam": data}, "best", tmp_path / "models", times, recipe)
    assert summary["scenarios"]["slam"]["training"]["pointnet"]["s0"] == pytest.approx(s0)
    text = (tmp_path / "models" / "README.md").read_text()
    assert "scan_prior_cholesky" in text and "server computes" in text
    assert "scan-only s·P (serving estimate)" in text and f"scan ({s0:.3g})" in text
    # the two-part model's mean p per world, against the rows' own observed outlier fractions
    by_world = summary["scenarios"]["slam"]["table"]["by_world"]
    assert by_world and all("PointNet" in w["mean_p"] for w in by_world.values())
    assert "Mean predicted p per world" in text

    with pytest.raises(SystemExit, match="prior"):
        tr.train(tr.TrainConfig(data=str(data), arch="pointnet", out=str(out), epochs=3,
                                batch_size=4, loss="mixture", prior="none", threads=1),
                 resume=True, log=lambda _m: None)
