"""Tests of the v2 recipe (DESIGN §4 "Loss — decided after measuring v1", §5): dataset format 3,
the one floored Σ, the likelihood losses, the head start, calibration, the two-part ONNX export,
the per-frame metrics and a tiny end-to-end run per loss.

References are computed independently (torch.distributions, numpy loops, closed forms); data are
tiny and seeded.
"""

from __future__ import annotations

import json
import math

import numpy as np
import onnx
import onnxruntime as ort
import pytest
import torch

import synthetic
from scancov_train import calibrate as cal
from scancov_train import covariance as cv
from scancov_train import dataset as ds
from scancov_train import export
from scancov_train import likelihood as lk
from scancov_train import losses
from scancov_train import metrics
from scancov_train import models
from scancov_train import train as tr
from test_training import make_dataset, random_points, random_spd

torch.set_num_threads(1)

MVN = torch.distributions.MultivariateNormal


def mvn_logpdf(xi, sigma):
    """log N(ξ; 0, Σ) by torch.distributions, [B, S]."""
    xi = torch.tensor(np.array(xi), dtype=torch.float64)
    sigma = torch.tensor(np.array(sigma), dtype=torch.float64)
    return MVN(torch.zeros(6, dtype=torch.float64), covariance_matrix=sigma.unsqueeze(1)).log_prob(xi)


# ------------------------------------------------------------------------------- the floor


def test_floor_is_one_definition_in_si_and_scaled_units():
    """regularize adds diag(1e-6 ×3, 1e-8 ×3) in SI and the same Λ converted in scaled units
    ((180/π)² on rotation); sigma_from_cholesky = L Lᵀ + Λ in float64, and the scaled Σ of the
    scaled L equals the SI Σ of the SI L."""
    d = 180 / math.pi
    np.testing.assert_array_equal(cv.floor_diagonal(), [1e-6] * 3 + [1e-8] * 3)
    np.testing.assert_allclose(cv.floor_diagonal(scaled=True), [1e-6] * 3 + [1e-8 * d * d] * 3)
    rng = np.random.default_rng(0)
    l_si = np.linalg.cholesky(random_spd(rng, 3, 1e-5, 1e-1))
    l_scaled = l_si * cv.SCALE[:, None]
    sig_si = cv.sigma_from_cholesky(torch.as_tensor(l_si, dtype=torch.float32))
    assert sig_si.dtype == torch.float64
    sig_scaled = cv.sigma_from_cholesky(torch.as_tensor(l_scaled), scaled=True)
    np.testing.assert_allclose(cv.to_si(sig_scaled).numpy(), cv.sigma_from_cholesky(l_si), rtol=1e-12)
    np.testing.assert_allclose(cv.sigma_from_cholesky(l_si) - l_si @ np.swapaxes(l_si, 1, 2),
                               np.broadcast_to(np.diag(cv.FLOOR_SI), (3, 6, 6)), atol=1e-18)
    # Σ_out = 4·O + Λ from the LabelSpec σ
    out = cv.outlier_covariance(synthetic.LABEL_SPEC)
    np.testing.assert_allclose(np.diag(out), 4 * np.square(synthetic.SIGMA) + cv.FLOOR_SI, rtol=1e-14)
    assert cv.OUTLIER_FACTOR == 4.0


# ------------------------------------------------------------------------------- likelihoods


def test_gaussian_and_mixture_logpdf_match_independent_references():
    """gaussian_logpdf equals torch.distributions' MVN; mixture_logpdf equals
    log((1−p)·N_in + p·N_out) computed directly; masked (NaN) samples are ignored by the frame mean."""
    rng = np.random.default_rng(1)
    sigma = random_spd(rng, 3, 1e-4, 1.0)
    out = random_spd(rng, 1, 1.0, 4.0)[0]
    xi = rng.standard_normal((3, 5, 6)) * 0.3
    np.testing.assert_allclose(lk.gaussian_logpdf(xi, sigma).numpy(), mvn_logpdf(xi, sigma).numpy(),
                               rtol=1e-10)
    logit = np.array([-2.0, 0.5, 3.0])
    p = 1 / (1 + np.exp(-logit))
    want = np.log((1 - p)[:, None] * np.exp(mvn_logpdf(xi, sigma).numpy())
                  + p[:, None] * np.exp(mvn_logpdf(xi, np.broadcast_to(out, (3, 6, 6))).numpy()))
    np.testing.assert_allclose(lk.mixture_logpdf(xi, sigma, logit, out).numpy(), want, rtol=1e-10)
    padded = np.concatenate([xi, np.full((3, 2, 6), np.nan)], axis=1)
    mask = np.zeros((3, 7), dtype=bool)
    mask[:, :5] = True
    mask[2, 3:] = False
    got = lk.gaussian_nll(padded, mask, sigma).numpy()
    ref = -mvn_logpdf(xi, sigma).numpy()
    np.testing.assert_allclose(got, [ref[0].mean(), ref[1].mean(), ref[2, :3].mean()], rtol=1e-10)
    assert np.isnan(lk.gaussian_nll(padded, np.zeros((3, 7), bool), sigma).numpy()).all()


def test_mixture_loss_reduces_to_gaussian_when_p_goes_to_zero():
    """With logit → −∞ (p → 0) the mixture loss equals the Gaussian loss; at p = 0.5 it differs."""
    rng = np.random.default_rng(2)
    chol = torch.as_tensor(np.linalg.cholesky(random_spd(rng, 4, 1e-3, 1.0)))
    xi = torch.as_tensor(rng.standard_normal((4, 6, 6)) * 0.1)
    mask = torch.ones(4, 6, dtype=torch.bool)
    out = torch.as_tensor(cv.outlier_covariance(synthetic.LABEL_SPEC, scaled=True))
    g = losses.gaussian_loss(chol, xi, mask)
    m = losses.mixture_loss(chol, torch.full((4,), -60.0, dtype=torch.float64), xi, mask, out)
    np.testing.assert_allclose(m.numpy(), g.numpy(), rtol=1e-12, atol=1e-12)
    half = losses.mixture_loss(chol, torch.zeros(4, dtype=torch.float64), xi, mask, out)
    assert np.all(np.abs(half.numpy() - g.numpy()) > 0.1)


def test_mixture_nll_lower_when_outlier_component_explains_far_samples():
    """A frame of tight samples plus one sample metres away: the Gaussian loss (and the mixture
    with p ≈ 0) pays tens of nats for it, the mixture with p = 0.2 far less; without the far
    sample p only costs ln(1/(1−p))."""
    rng = np.random.default_rng(3)
    xi = rng.standard_normal((1, 10, 6)) * 0.01
    xi[0, 0] = [3.0, -2.0, 0.3, 5.0, -4.0, 8.0]  # scaled units (m, deg)
    xi = torch.as_tensor(xi)
    chol = torch.as_tensor(np.eye(6) * 0.01)[None]
    mask = torch.ones(1, 10, dtype=torch.bool)
    out = torch.as_tensor(cv.outlier_covariance(synthetic.LABEL_SPEC, scaled=True))
    g = losses.gaussian_loss(chol, xi, mask).item()
    mix_small = losses.mixture_loss(chol, torch.tensor([-12.0], dtype=torch.float64), xi, mask, out).item()
    mix = losses.mixture_loss(chol, torch.tensor([math.log(0.2 / 0.8)], dtype=torch.float64), xi, mask,
                              out).item()
    assert g - mix > 1000  # the far sample alone costs ~ (3/0.01)² / 2 / 10 nats under Σ
    assert mix < mix_small
    # inliers only: the mixture costs ≈ −ln(1 − p) more than the Gaussian
    inl = torch.ones(1, 10, dtype=torch.bool)
    inl[0, 0] = False
    gi = losses.gaussian_loss(chol, xi, inl).item()
    mi = losses.mixture_loss(chol, torch.tensor([math.log(0.2 / 0.8)], dtype=torch.float64), xi, inl,
                             out).item()
    assert mi - gi == pytest.approx(-math.log(0.8), rel=1e-3)


def test_losses_pass_gradients_to_network_outputs():
    """Both likelihood losses give finite, non-zero gradients to L (float32 network output) and,
    for the mixture, to the logit; a frame without samples is left out of the batch mean."""
    rng = np.random.default_rng(4)
    base = np.linalg.cholesky(random_spd(rng, 3, 1e-3, 1.0)).astype(np.float32)
    chol = torch.tensor(base, requires_grad=True)
    logit = torch.tensor([-1.0, 0.0, 2.0], requires_grad=True)
    xi = torch.as_tensor(rng.standard_normal((3, 4, 6)))
    mask = torch.ones(3, 4, dtype=torch.bool)
    mask[2] = False
    out = torch.as_tensor(cv.outlier_covariance(synthetic.LABEL_SPEC, scaled=True))
    loss = losses.batch_mean(losses.mixture_loss(chol, logit, xi, mask, out), mask)
    loss.backward()
    assert torch.isfinite(chol.grad).all() and chol.grad[:2].abs().sum() > 0
    assert chol.grad[2].abs().sum() == 0 and logit.grad[2] == 0  # the empty frame
    assert logit.grad[:2].abs().min() > 0
    chol.grad = None
    losses.batch_mean(losses.gaussian_loss(chol, xi, mask), mask).backward()
    assert torch.isfinite(chol.grad).all() and chol.grad.abs().sum() > 0
    assert losses.batch_mean(losses.gaussian_loss(chol, xi, mask), torch.zeros(3, 4, dtype=bool)) is None


# ------------------------------------------------------------------------------- dataset format 3


def test_dataset_v3_loads_flags_and_v2_is_refused_naming_what_it_lacks(tmp_path):
    """A format-3 export loads (inliers as bool, padding False, outlier_fraction, self-Hessian);
    a format-2 one is refused naming inliers.npy and saying to re-export; a format-3 directory
    missing each new part names that part."""
    good = tmp_path / "good"
    synthetic.write_dataset(good, rows=6, samples=3, pad=2)
    d = ds.load(good)
    assert d.inliers.dtype == bool and d.inliers.shape == (6, 5)
    assert not d.inliers[:, 3:].any() and not d.sample_mask[:, 3:].any()
    assert d.inlier_mask.sum() == 6 * 3 - 2  # frames 0 and 3 have one outlier each
    np.testing.assert_allclose(d.outlier_fraction, [1 / 3, 0, 0, 1 / 3, 0, 0])
    assert d.outlier_rate() == pytest.approx(2 / 18)
    assert d.self_hessian_covariance.shape == (6, 6, 6)
    assert d.label_definitions["degeneracy_ratio"] == 0.01
    sub = d.rows([3, 0])
    assert sub.index[0]["frame"] == 3 and sub.inliers[0, 0] == 0

    v2 = tmp_path / "v2"
    synthetic.write_dataset(v2, format_version=2)
    with pytest.raises(ds.DatasetError) as e:
        ds.load(v2)
    msg = str(e.value)
    assert "version 2" in msg and "inliers.npy (per-sample inlier flags, dataset format 3)" in msg
    assert "re-export" in msg and "self_hessian_covariance.npy" in msg

    cases = {
        "inliers": "inliers.npy (per-sample inlier flags, dataset format 3)",
        "self_hessian_covariance": "self_hessian_covariance.npy",
        "outlier_fraction": "outlier_fraction",
        "label_definitions": "label_definitions",
    }
    for part, words in cases.items():
        root = tmp_path / f"no-{part}"
        synthetic.write_dataset(root, drop=(part,))
        with pytest.raises(ds.DatasetError) as e:
            ds.load(root)
        assert words in str(e.value) and "re-export" in str(e.value), (part, str(e.value))
    # a file listed in the manifest but absent names the file
    root = tmp_path / "gone"
    synthetic.write_dataset(root)
    (root / "inliers.npy").unlink()
    with pytest.raises(ds.DatasetError, match=r"inliers.npy: missing \(inliers.npy \(per-sample"):
        ds.load(root)
    # inconsistent flags are refused
    root = tmp_path / "inconsistent"
    synthetic.write_dataset(root)
    flags = np.load(root / "inliers.npy")
    flags[1, 0] = 0
    np.save(root / "inliers.npy", flags)
    with pytest.raises(ds.DatasetError, match="row 1 outlier_fraction"):
        ds.load(root)


def test_augment_yaw_rotates_samples_like_the_label():
    """augment_yaw with samples rotates each ξ by Ad (padding stays NaN), consistent with the
    label transform."""
    rng = np.random.default_rng(5)
    xi = rng.standard_normal((2, 4, 6))
    xi[1, 3] = np.nan
    yaws = np.array([0.3, 2.0])
    pts = random_points(5, 2, n=8)
    cov = random_spd(rng, 2)
    _, lab, rot = ds.augment_yaw(pts, cov, yaws, samples=xi)
    ad = cv.yaw_adjoint(yaws)
    np.testing.assert_allclose(rot[0], xi[0] @ ad[0].T, rtol=1e-12)
    np.testing.assert_allclose(rot[1, :3], xi[1, :3] @ ad[1].T, rtol=1e-12)
    assert np.isnan(rot[1, 3]).all()
    np.testing.assert_allclose(lab, cv.rotate_covariance(cov, ad), rtol=1e-13)


# ------------------------------------------------------------------------------- head start


@pytest.mark.parametrize("arch", ["pointnet", "pointnet2"])
def test_head_init_starts_at_start_spread_and_p0(arch):
    """init_from(O, p0 = 0.05) gives Σ ≈ O (within 5 % per entry, relative to √(O_ii O_jj)) and
    p ≈ 0.05 (within 0.005) before training, in scaled units; a one-part net has no logit."""
    o = cv.to_scaled(cv.regularize(cv.start_covariance(synthetic.LABEL_SPEC)))
    torch.manual_seed(0)
    net = models.build(arch, 80.0, 256, two_part=True).eval()
    net.head.init_from(o, p0=tr.P0)
    x = torch.as_tensor(random_points(6, 4, n=256))
    with torch.no_grad():
        chol, logit = net.outputs(x)
    sigma = cv.sigma_from_cholesky(chol, scaled=True).numpy()
    norm = np.sqrt(np.outer(np.diag(o), np.diag(o)))
    assert (np.abs(sigma - o) / norm).max() < 0.05
    np.testing.assert_allclose(torch.sigmoid(logit).numpy(), 0.05, atol=0.005)
    assert tr.P0 == 0.05
    one = models.build(arch, 80.0, 256).eval()
    with torch.no_grad():
        _, none = one.outputs(x)
    assert none is None and one.head.logit_out is None


# ------------------------------------------------------------------------------- calibration


def test_calibration_recovers_known_scales_and_logit_offset():
    """Samples drawn from D·C·D (D = blockdiag(√k_t, √k_r)) make fit_scales return s ≈ (k_t, k_r);
    outlier samples (inlier flag 0) do not move it; tied fitting of a common k recovers it; the
    logit offset recovers the known outlier rate when the model's logits are a constant shifted."""
    rng = np.random.default_rng(7)
    m, n, k_t, k_r = 150, 12, 4.0, 0.25
    c = random_spd(rng, m, 1e-3, 1e-1)
    d = np.sqrt([k_t] * 3 + [k_r] * 3)
    true = c * d[:, None] * d[None, :]
    xi = np.stack([rng.multivariate_normal(np.zeros(6), true[i], size=n) for i in range(m)])
    inl = np.ones((m, n), bool)
    inl[::2, 0] = False
    xi[::2, 0] = 50.0  # far outliers: flagged, so ignored by the inlier NLL
    data = make_dataset(c, samples=xi, inliers=inl)
    fit = cal.fit_scales(c, data)
    assert fit["fitted"] and fit["frames"] == m
    assert fit["s_t"] == pytest.approx(k_t, rel=0.06) and fit["s_r"] == pytest.approx(k_r, rel=0.06)
    # it is a minimum of the inlier NLL
    f = lambda a, b: cal.inlier_nll(cal.scaled_sigma(c, a, b), data)  # noqa: E731
    assert f(fit["s_t"], fit["s_r"]) < min(f(fit["s_t"] * 1.1, fit["s_r"]), f(fit["s_t"], fit["s_r"] / 1.1))
    same = make_dataset(c, samples=np.stack([rng.multivariate_normal(np.zeros(6), 9 * c[i], size=n)
                                             for i in range(m)]))
    assert cal.fit_scale(c, same) == pytest.approx(9.0, rel=0.06)

    # logit offset: true rate 1/12 per frame (one outlier in every frame), model says logit 2
    flags = np.ones((m, n), bool)
    flags[:, 0] = False
    rate_data = make_dataset(c, samples=xi, inliers=flags)
    b = cal.fit_logit_offset(np.full(m, 2.0), rate_data)
    assert 1 / (1 + math.exp(-(2.0 + b))) == pytest.approx(1 / 12, rel=1e-6)
    # nothing to fit: no inliers → s = 1
    none = make_dataset(c[:3], samples=xi[:3], inliers=np.zeros((3, n), bool))
    assert cal.fit_scales(c[:3], none)["fitted"] is False


# ------------------------------------------------------------------------------- export


@pytest.fixture(scope="module")
def two_part_export():
    torch.manual_seed(3)
    net = models.build("pointnet", 60.0, 32, two_part=True).eval()
    net.head.init_from(cv.to_scaled(cv.regularize(cv.start_covariance(synthetic.LABEL_SPEC))), p0=0.05)
    with torch.no_grad():  # move p away from the constant start so the check has teeth
        net.head.logit_out.weight.normal_(0.0, 0.5)
    cal_rec = export.calibration_record(4.0, 0.25, 0.7, cv.outlier_covariance(synthetic.LABEL_SPEC),
                                        "rule", "test")
    preprocess = dict(num_points=32, voxel_size=0.3, sampling="fps", max_range=60.0, seed=0)
    meta = export.metadata(preprocess, "slam", "pointnet", "test", "s", synthetic.LABEL_SPEC,
                           loss="mixture", calibration=cal_rec)
    served = models.SiCholesky(net, 4.0, 0.25, 0.7)
    return net, served, export.to_onnx(served, 32, meta)


def test_two_part_export_outputs_match_torch_with_calibration_folded(two_part_export):
    """The two-part graph has outputs [cholesky, outlier_probability] ([B, 6, 6] and [B], dynamic
    batch), IR ≤ 10; onnxruntime equals PyTorch; cholesky = D·S⁻¹·L (√4 on translation rows,
    √0.25 on rotation rows) and p = sigmoid(logit + 0.7); metadata carries floor, loss and the
    calibration JSON."""
    net, served, proto = two_part_export
    assert proto.ir_version <= 10
    assert [o.name for o in proto.graph.output] == ["cholesky", "outlier_probability"]
    dims = [d.dim_param or d.dim_value for d in proto.graph.output[1].type.tensor_type.shape.dim]
    assert len(dims) == 1 and isinstance(dims[0], str)
    session = ort.InferenceSession(proto.SerializeToString(), providers=["CPUExecutionProvider"])
    pts = random_points(8, 3, n=32)
    chol, p = session.run(["cholesky", "outlier_probability"], {"points": pts})
    assert chol.shape == (3, 6, 6) and p.shape == (3,) and p.dtype == np.float32
    with torch.no_grad():
        l, logit = net.outputs(torch.as_tensor(pts))
    want_l = l.numpy() / cv.SCALE[:, None] * np.array([2.0] * 3 + [0.5] * 3)[:, None]
    np.testing.assert_allclose(chol, want_l, rtol=1e-4, atol=1e-7)
    np.testing.assert_allclose(p, torch.sigmoid(logit + 0.7).numpy(), rtol=1e-5)
    assert np.all((p > 0) & (p < 1)) and np.ptp(p) > 1e-4  # input-dependent
    assert export.validate(proto, served, pts) <= 1e-4
    props = {e.key: e.value for e in proto.metadata_props}
    assert props["scancov.floor"] == "[1e-06, 1e-06, 1e-06, 1e-08, 1e-08, 1e-08]"
    assert props["scancov.loss"] == "mixture"
    c = json.loads(props["scancov.calibration"])
    assert set(c) == {"s_t", "s_r", "p_logit_offset", "floor", "outlier_covariance", "inlier_rule",
                      "fitted_on"}
    assert (c["s_t"], c["s_r"], c["p_logit_offset"]) == (4.0, 0.25, 0.7)
    assert len(c["outlier_covariance"]) == 36
    np.testing.assert_allclose(np.reshape(c["outlier_covariance"], (6, 6)),
                               cv.outlier_covariance(synthetic.LABEL_SPEC))
    # a different calibration in torch is caught by validate
    with pytest.raises(export.ExportError):
        export.validate(proto, models.SiCholesky(net, 1.0, 1.0, 0.7), pts)


# ------------------------------------------------------------------------------- metrics


def test_frame_metrics_against_independent_computation():
    """inlier NLL: per-frame mean over inlier samples only (outliers excluded), frames averaged;
    coverage at 68/95/99 % per frame; mixture NLL of all samples with the given p; Brier against
    the outlier fraction; a Σ equal to the sampling covariance is calibrated (≈ the levels)."""
    rng = np.random.default_rng(9)
    m, n = 40, 50
    c = random_spd(rng, m, 1e-3, 1e-1)
    xi = np.stack([rng.multivariate_normal(np.zeros(6), c[i], size=n) for i in range(m)])
    inl = np.ones((m, n), bool)
    inl[:10, :5] = False
    xi[:10, :5] = 30.0
    data = make_dataset(c, samples=xi, inliers=inl)
    p = np.linspace(0.01, 0.5, m)
    out = cv.outlier_covariance(synthetic.LABEL_SPEC)
    got = metrics.frame_metrics(c, data, p=p, constant_p=0.1, outlier_cov=out)
    sigma = c + np.diag(cv.FLOOR_SI)
    per_frame, cover = [], {lvl: [] for lvl in (0.68, 0.95, 0.99)}
    mix = []
    for i in range(m):
        lp = mvn_logpdf(xi[i][None], sigma[i][None]).numpy()[0]
        lo = mvn_logpdf(xi[i][None], out[None]).numpy()[0]
        per_frame.append(-lp[inl[i]].mean())
        maha = np.einsum("ni,ij,nj->n", xi[i], np.linalg.inv(sigma[i]), xi[i])[inl[i]]
        for lvl in cover:
            cover[lvl].append(np.mean(maha <= metrics.CHI2_6[lvl]))
        mix.append(-np.logaddexp(np.log(1 - p[i]) + lp, np.log(p[i]) + lo).mean())
    assert got["inlier_nll"] == pytest.approx(np.mean(per_frame), rel=1e-9)
    for lvl, key in ((0.68, "coverage68"), (0.95, "coverage95"), (0.99, "coverage99")):
        assert got[key] == pytest.approx(np.mean(cover[lvl]), rel=1e-12)
        assert abs(got[key] - lvl) < 0.04, (key, got[key])
    assert got["mixture_nll"] == pytest.approx(np.mean(mix), rel=1e-9)
    frac = np.array([0.1] * 10 + [0.0] * 30)
    assert got["brier"] == pytest.approx(np.mean((p - frac) ** 2), rel=1e-12)
    assert got["brier_constant"] == pytest.approx(np.mean((0.1 - frac) ** 2), rel=1e-12)
    assert got["inlier_frames"] == m and sum(b["frames"] for b in got["reliability"]) == m
    assert metrics.CHI2_6[0.95] == pytest.approx(12.591587, rel=1e-6)
    assert metrics.CHI2_6[0.99] == pytest.approx(16.811894, rel=1e-6)
    # an overconfident Σ covers less; constant p is used without the model's
    narrow = metrics.frame_metrics(0.1 * c, data, constant_p=0.1, outlier_cov=out)
    assert narrow["coverage95"] < 0.6 and narrow["brier"] == narrow["brier_constant"]


# ------------------------------------------------------------------------------- end to end


@pytest.mark.parametrize("loss", ["mixture", "mixture-latent", "gaussian", "paper"])
def test_train_end_to_end_per_loss(tmp_path, loss):
    """A 2-epoch run per loss on a tiny format-3 dataset writes model.onnx (two outputs only for
    mixture), strict-JSON training.json with the calibration, the selection rule and the
    metadata; the exported model's output equals the calibrated torch network."""
    data = tmp_path / "ds"
    synthetic.write_dataset(data, rows=16, n=16, samples=4, splits=["train"] * 10 + ["test"] * 2 + ["val"] * 4)
    out = tmp_path / "run"
    record = tr.train(tr.TrainConfig(data=str(data), arch="pointnet", out=str(out), epochs=2,
                                     batch_size=8, loss=loss, threads=1), log=lambda _m: None)
    text = (out / "training.json").read_text()
    stored = json.loads(text, parse_constant=lambda c: pytest.fail(f"non-strict JSON {c}"))
    assert stored["config"]["loss"] == loss
    assert stored["selected_by"] == ("val KL" if loss == "paper" else "val inlier NLL")
    key = "val_kl" if loss == "paper" else "val_inlier_nll"
    scores = [h[key] for h in stored["history"]]
    assert stored["best_epoch"] == int(np.argmin(scores)) + 1
    proto = onnx.load(str(out / "model.onnx"))
    names = [o.name for o in proto.graph.output]
    assert names == (["cholesky", "outlier_probability"] if loss in losses.TWO_PART else ["cholesky"])
    props = {e.key: e.value for e in proto.metadata_props}
    assert props["scancov.loss"] == loss
    c = json.loads(props["scancov.calibration"])
    assert c == stored["calibration"] and c["s_t"] > 0 and c["s_r"] > 0 and c["s_t"] != 1.0
    assert (c["p_logit_offset"] is None) == (loss not in losses.TWO_PART)
    assert c["inlier_rule"] == synthetic.LABEL_DEFINITIONS["inlier_rule"]
    assert "val split" in c["fitted_on"]
    # the graph's cholesky is the calibrated network's, and its Σ is what the record scored
    session = ort.InferenceSession(str(out / "model.onnx"), providers=["CPUExecutionProvider"])
    pts = np.load(data / "points.npy")[12:]
    l = session.run(["cholesky"], {"points": pts})[0].astype(np.float64)
    val = ds.load(data).subset("val")
    scored = metrics.frame_metrics(l @ np.swapaxes(l, 1, 2), val, constant_p=stored["train_outlier_rate"],
                                   outlier_cov=cv.outlier_covariance(synthetic.LABEL_SPEC))
    assert scored["inlier_nll"] == pytest.approx(stored["val_calibrated"]["inlier_nll"], rel=1e-4)
    # calibration never makes the val inlier NLL worse than D = I
    assert record["val_calibrated"]["inlier_nll"] <= stored["history"][stored["best_epoch"] - 1][
        "val_inlier_nll"] + 1e-9


def test_train_no_calibrate_keeps_identity(tmp_path):
    """--no-calibrate: s_t = s_r = 1, logit offset 0, and the CLI accepts --loss."""
    from scancov_train.__main__ import main

    data = tmp_path / "ds"
    synthetic.write_dataset(data, rows=8, n=8, samples=3, splits=["train"] * 6 + ["val"] * 2)
    out = tmp_path / "run"
    assert main(["train", "--data", str(data), "--arch", "pointnet", "--out", str(out),
                 "--epochs", "1", "--loss", "mixture", "--inlier-weighting", "frame", "--no-calibrate",
                 "--threads", "1"]) is None
    c = json.loads((out / "training.json").read_text())["calibration"]
    assert (c["s_t"], c["s_r"], c["p_logit_offset"]) == (1.0, 1.0, 0.0)
    assert "not calibrated" in c["fitted_on"]


def test_resume_equals_uninterrupted_run(tmp_path):
    """1 epoch, then --resume to 2, gives the same history and model bytes as 2 epochs at once
    (mixture loss: the checkpoint carries the best score and the loss)."""
    data = tmp_path / "ds"
    synthetic.write_dataset(data, rows=10, n=8, samples=3, splits=["train"] * 7 + ["val"] * 3)
    cfg = lambda out, epochs: tr.TrainConfig(data=str(data), arch="pointnet", out=str(out),  # noqa: E731
                                             epochs=epochs, batch_size=4, threads=1)
    quiet = lambda _m: None  # noqa: E731
    tr.train(cfg(tmp_path / "a", 2), log=quiet)
    first = cfg(tmp_path / "b", 2)
    first.max_steps = 2  # one epoch of 7 rows at batch 4
    tr.train(first, log=quiet)
    resumed = tr.train(cfg(tmp_path / "b", 2), resume=True, log=quiet)
    whole = json.loads((tmp_path / "a" / "training.json").read_text())
    assert len(resumed["history"]) == 2
    assert [h["val_inlier_nll"] for h in whole["history"]] == pytest.approx(
        [h["val_inlier_nll"] for h in resumed["history"]], rel=1e-12)
    assert (tmp_path / "a" / "model.onnx").read_bytes() == (tmp_path / "b" / "model.onnx").read_bytes()
    with pytest.raises(SystemExit, match="loss"):
        other = cfg(tmp_path / "b", 3)
        other.loss = "gaussian"
        tr.train(other, resume=True, log=quiet)


# ------------------------------------------------------------------------------- labelled mixture


def _out_scaled():
    return torch.as_tensor(cv.outlier_covariance(synthetic.LABEL_SPEC, scaled=True))


def test_labelled_mixture_all_inliers_is_gaussian_plus_log_one_minus_p():
    """With every flag inlier the complete-data loss is the Gaussian NLL − ln(1 − p), for both
    weightings, and Σ_out plays no part."""
    rng = np.random.default_rng(11)
    chol = torch.as_tensor(np.linalg.cholesky(random_spd(rng, 3, 1e-3, 1.0)))
    xi = torch.as_tensor(rng.standard_normal((3, 5, 6)) * 0.3)
    mask = torch.ones(3, 5, dtype=torch.bool)
    mask[2, 3:] = False
    logit = torch.tensor([-3.0, 0.0, 1.5], dtype=torch.float64)
    g = losses.gaussian_loss(chol, xi, mask)
    for w in losses.INLIER_WEIGHTINGS:
        m = losses.labelled_mixture_loss(chol, logit, xi, mask, mask, _out_scaled(), w)
        np.testing.assert_allclose(m.numpy(), (g - torch.nn.functional.logsigmoid(-logit)).numpy(),
                                   rtol=1e-12)
        m2 = losses.labelled_mixture_loss(chol, logit, xi, mask, mask, 7.0 * _out_scaled(), w)
        np.testing.assert_allclose(m2.numpy(), m.numpy(), rtol=1e-12)


def test_labelled_mixture_matches_a_per_sample_loop():
    """The per-sample definition f·[ln(1−p) + ln N(ξ;0,Σ)] + (1−f)·[ln p + ln N(ξ;0,Σ_out)], by
    torch.distributions in a loop; `frame` weighting averages the Σ term over inliers only."""
    rng = np.random.default_rng(12)
    sigma_np = random_spd(rng, 2, 1e-2, 1.0)
    chol = torch.as_tensor(np.linalg.cholesky(sigma_np))
    xi = rng.standard_normal((2, 6, 6)) * 0.2
    xi[0, 1] = [4.0, -3.0, 0.5, 6.0, 2.0, -9.0]
    flags = np.ones((2, 6), bool)
    flags[0, 1] = flags[1, 4] = flags[1, 5] = False
    mask = np.ones((2, 6), bool)
    mask[1, 5] = False
    padded = xi.copy()
    padded[~mask] = np.nan
    logit = np.array([-1.0, 0.7])
    out = _out_scaled().numpy()
    sig = sigma_np + np.diag(cv.floor_diagonal(scaled=True))
    lin = mvn_logpdf(xi, sig).numpy()
    lout = mvn_logpdf(xi, np.broadcast_to(out, (2, 6, 6))).numpy()
    lp, l1p = -np.log1p(np.exp(-logit)), -np.log1p(np.exp(logit))
    per = np.where(flags, l1p[:, None] + lin, lp[:, None] + lout)
    ref_sample = [-per[b][mask[b]].mean() for b in range(2)]
    ref_frame = [-lin[b][flags[b] & mask[b]].mean()
                 - np.where(flags, l1p[:, None], lp[:, None] + lout)[b][mask[b]].mean() for b in range(2)]
    args = (chol, torch.as_tensor(logit), torch.as_tensor(padded), torch.as_tensor(mask),
            torch.as_tensor(flags), torch.as_tensor(out))
    np.testing.assert_allclose(losses.labelled_mixture_loss(*args, "sample").numpy(), ref_sample, rtol=1e-10)
    np.testing.assert_allclose(losses.labelled_mixture_loss(*args, "frame").numpy(), ref_frame, rtol=1e-10)


def test_labelled_mixture_logit_gradient_pushes_p_to_observed_outlier_fraction():
    """d loss / d logit = p − (observed outlier fraction) per frame (× 1/B in the batch mean), so
    gradient descent moves p toward the fraction: up when p is below it, down when above, zero
    at it; an outlier metres away gives Σ no gradient (unlike the latent mixture)."""
    rng = np.random.default_rng(13)
    chol = torch.tensor(np.eye(6)[None].repeat(3, 0) * 0.1, requires_grad=True)
    xi = torch.as_tensor(rng.standard_normal((3, 10, 6)) * 0.05)
    xi[:, 0] = 50.0  # one far outlier per frame
    flags = torch.ones(3, 10, dtype=torch.bool)
    flags[:, :3] = False  # observed outlier fraction 0.3
    mask = torch.ones(3, 10, dtype=torch.bool)
    p = np.array([0.05, 0.3, 0.8])
    logit = torch.tensor(np.log(p / (1 - p)), requires_grad=True)
    loss = losses.batch_mean(losses.labelled_mixture_loss(chol, logit, xi, mask, flags, _out_scaled()), mask)
    loss.backward()
    np.testing.assert_allclose(logit.grad.numpy(), (p - 0.3) / 3, atol=1e-12)
    assert logit.grad[0] < 0 < logit.grad[2]
    g_far = chol.grad.clone()
    # moving the flagged outliers anywhere changes nothing for Σ
    xi2 = xi.clone()
    xi2[:, :3] = -7.0
    chol.grad = None
    losses.batch_mean(losses.labelled_mixture_loss(chol, logit.detach(), xi2, mask, flags, _out_scaled()),
                      mask).backward()
    np.testing.assert_allclose(chol.grad.numpy(), g_far.numpy(), rtol=1e-12)


def test_labelled_mixture_does_not_reward_shrinking_sigma_below_inlier_spread():
    """Inlier samples spread ~N(0, S) (S anisotropic: metres along one axis, mm on the others) and
    a few outliers: over Σ = c·S the complete-data loss is lowest near c = 1, and a Σ shrunk 100×
    costs far more; and p's optimum is the observed outlier fraction."""
    rng = np.random.default_rng(14)
    s = np.diag([4.0, 1e-4, 1e-4, 1e-2, 1e-2, 1e-2])
    xi = rng.multivariate_normal(np.zeros(6), s, size=(1, 200))
    xi[0, :200:10, :] *= 1e-3  # a tight cluster of converged runs among the spread ones
    flags = torch.ones(1, 200, dtype=torch.bool)
    xi[0, 5:200:50] = [30.0, 20.0, 3.0, 20.0, 20.0, 20.0]  # 4 outliers
    flags[0, 5:200:50] = False
    mask = torch.ones(1, 200, dtype=torch.bool)
    xi = torch.as_tensor(xi)
    inl_cov = np.cov(xi[0][flags[0]].numpy().T, bias=True)
    cs = 10.0 ** np.linspace(-3, 2, 51)

    def loss(c, p, latent=False):
        chol = torch.as_tensor(np.linalg.cholesky(c * inl_cov))[None]
        z = torch.tensor([math.log(p / (1 - p))], dtype=torch.float64)
        if latent:
            return losses.mixture_loss(chol, z, xi, mask, _out_scaled()).item()
        return losses.labelled_mixture_loss(chol, z, xi, mask, flags, _out_scaled()).item()

    vals = [loss(c, 0.02) for c in cs]
    best = cs[int(np.argmin(vals))]
    assert 0.7 < best < 1.4
    assert loss(0.01, 0.02) > loss(1.0, 0.02) + 10
    # p's optimum is the observed fraction (0.02), whatever Σ is
    ps = np.linspace(0.005, 0.5, 100)
    assert abs(ps[int(np.argmin([loss(1.0, q) for q in ps]))] - 0.02) < 0.006


def test_feature_norm_run_exports_and_matches_torch(tmp_path):
    """--feature-norm (BatchNorm on the pooled feature): a 1-epoch mixture run with a last batch
    of one row (skipped: BatchNorm needs two) exports a graph whose Σ is the calibrated
    network's in eval mode (running statistics), and the head still starts near Σ₀ = O."""
    data = tmp_path / "ds"
    synthetic.write_dataset(data, rows=12, n=16, samples=4, splits=["train"] * 9 + ["val"] * 3)
    out = tmp_path / "run"
    record = tr.train(tr.TrainConfig(data=str(data), arch="pointnet", out=str(out), epochs=1,
                                     batch_size=4, loss="mixture", feature_norm=True, threads=1,
                                     lr=1e-6), log=lambda _m: None)
    assert record["history"][0]["steps"] == 2  # 9 rows: 4 + 4, the batch of 1 skipped
    assert record["export"]["max_relative_deviation"] <= 1e-4
    net = models.build("pointnet", 80.0, 16, two_part=True, feature_norm=True)
    net.head.init_from(np.diag([1.0, 1.0, 0.04, 25.0, 25.0, 100.0]), p0=0.05)
    net.eval()
    chol, logit = net.outputs(torch.as_tensor(np.load(data / "points.npy")[:3]))
    d = torch.diagonal(chol @ chol.transpose(-1, -2), dim1=-2, dim2=-1).detach().numpy()
    np.testing.assert_allclose(d, np.broadcast_to([1.0, 1.0, 0.04, 25.0, 25.0, 100.0], d.shape), rtol=0.3)
    np.testing.assert_allclose(torch.sigmoid(logit).detach().numpy(), 0.05, rtol=0.3)
