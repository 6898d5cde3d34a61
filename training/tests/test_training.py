"""Unit tests of the training recipe: covariance arithmetic, dataset sampling and augmentation,
the two networks, ONNX export and the metrics.

Every reference value is computed independently of the code under test (numpy float64 closed
forms, torch.distributions, an SE(3) exponential built here, hand-written loops), so each test
fails if the implementation were wrong. All tensors are tiny and every random draw is seeded.

Run from the repository root:
    .venv/bin/python -m pytest training/tests/test_training.py -q
"""

from __future__ import annotations

import hashlib
import json
import math
from pathlib import Path

import numpy as np
import onnx
import onnxruntime as ort
import pytest
import torch

from scancov_train import calibrate as cal
from scancov_train import covariance as cv
from scancov_train import likelihood as lk
from scancov_train import losses
from scancov_train import dataset as ds
from scancov_train import export
from scancov_train import metrics
from scancov_train import models
from scancov_train import train as tr

import synthetic

torch.set_num_threads(1)

N = 256  # the smallest N pointnet2 accepts
PREPROCESS = {"num_points": N, "voxel_size": 0.3, "sampling": "fps", "max_range": 60.0, "seed": 0}
LABEL_SPEC = {"k": 1}


# --------------------------------------------------------------------------------------------
# helpers (independent references)
# --------------------------------------------------------------------------------------------


def random_spd(rng, batch, low=1e-6, high=10.0, d=6):
    """SPD [batch, d, d] with log-uniform eigenvalues in [low, high] and a random eigenbasis."""
    q, _ = np.linalg.qr(rng.standard_normal((batch, d, d)))
    eig = np.exp(rng.uniform(np.log(low), np.log(high), size=(batch, d)))
    c = q @ (eig[..., :, None] * np.swapaxes(q, -1, -2))
    return 0.5 * (c + np.swapaxes(c, -1, -2))


def kl_reference(p, q):
    """0.5 (tr(Q⁻¹P) − d + ln det Q − ln det P) with np.linalg.inv / slogdet, float64."""
    p, q = np.asarray(p, dtype=np.float64), np.asarray(q, dtype=np.float64)
    d = p.shape[-1]
    trace = np.trace(np.linalg.inv(q) @ p, axis1=-2, axis2=-1)
    sq, lq = np.linalg.slogdet(q)
    sp, lp = np.linalg.slogdet(p)
    assert np.all(sq > 0) and np.all(sp > 0)
    return 0.5 * (trace - d + lq - lp)


def huber_reference(pred, target, delta):
    """Σ_{i ≤ j} Huber_δ(pred_ij − target_ij) per batch row, as explicit loops."""
    pred, target = np.asarray(pred, dtype=np.float64), np.asarray(target, dtype=np.float64)
    out = np.zeros(len(pred))
    for b in range(len(pred)):
        for i in range(6):
            for j in range(i, 6):
                r = pred[b, i, j] - target[b, i, j]
                out[b] += 0.5 * r * r if abs(r) <= delta else delta * (abs(r) - 0.5 * delta)
    return out


def lam_diag():
    return np.diag([1e-6] * 3 + [1e-8] * 3)


def rz3(yaw):
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def skew(v):
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def se3_exp(xi):
    """Exp of ξ = [ρ; φ] via the matrix exponential of the 4×4 twist [[φ^, ρ], [0, 0]]."""
    twist = np.zeros((4, 4))
    twist[:3, :3] = skew(xi[3:])
    twist[:3, 3] = xi[:3]
    return torch.linalg.matrix_exp(torch.as_tensor(twist, dtype=torch.float64)).numpy()


def make_dataset(cov, points=None, hess=None, samples=None, counts=None, split="train",
                 inliers=None, self_hess=None):
    """An in-memory dataset.Dataset (format 3) with the given SI labels (all other fields filled
    in; by default every stored sample is an inlier)."""
    cov = np.asarray(cov, dtype=np.float64)
    m = len(cov)
    if points is None:
        points = np.zeros((m, 4, 3), dtype=np.float32)
    if hess is None:
        hess = cov.copy()
    if self_hess is None:
        self_hess = hess
    if samples is None:
        samples = np.full((m, 1, 6), np.nan)
        counts = [0] * m
    if counts is None:
        counts = [samples.shape[1]] * m
    valid = np.arange(samples.shape[1])[None, :] < np.asarray(counts)[:, None]
    inliers = valid.copy() if inliers is None else (np.asarray(inliers, dtype=bool) & valid)
    index = [
        {"job_id": f"job{i}", "sequence": "seq", "frame": i, "split": split, "scenario": "slam",
         "sample_count": int(counts[i]),
         "outlier_fraction": float(1 - inliers[i].sum() / counts[i]) if counts[i] else 0.0}
        for i in range(m)
    ]
    manifest = {"format": ds.FORMAT, "format_version": 3, "rows": m, "preprocess": PREPROCESS,
                "label_specs": [{"spec": synthetic.LABEL_SPEC}],
                "label_definitions": synthetic.LABEL_DEFINITIONS}
    return ds.Dataset(points=np.asarray(points, dtype=np.float32), covariance=cov,
                      hessian_covariance=np.asarray(hess, dtype=np.float64),
                      samples=np.asarray(samples, dtype=np.float64), inliers=inliers,
                      self_hessian_covariance=np.asarray(self_hess, dtype=np.float64), index=index,
                      manifest=manifest, root=Path("/nonexistent/in-memory"))


def random_points(seed, batch, n=N, scale=10.0):
    return (np.random.default_rng(seed).standard_normal((batch, n, 3)) * scale).astype(np.float32)


def build_net(arch, seed=0, n=N):
    torch.manual_seed(seed)
    return models.build(arch, 80.0, n).eval()


# --------------------------------------------------------------------------------------------
# 1. KL term
# --------------------------------------------------------------------------------------------


def test_kl_gaussian_matches_closed_form_and_torch_distributions():
    """kl_gaussian(P, Q) equals the closed form (numpy inv/slogdet, float64) and
    torch.distributions' MVN KL on SPD batches whose eigenvalues span 1e-6 … 10; KL(P, P) = 0 and
    KL(P, Q) > 0 for P ≠ Q; it is not symmetric."""
    rng = np.random.default_rng(1)
    p = random_spd(rng, 16)
    q = random_spd(rng, 16)
    got = cv.kl_gaussian(torch.as_tensor(p), torch.as_tensor(q)).numpy()
    want = kl_reference(p, q)
    assert got.shape == (16,)
    # the batch really spans the scales (trace term reaches far beyond 1)
    assert want.max() > 1e3
    np.testing.assert_allclose(got, want, rtol=1e-7, atol=1e-9)

    mvn = torch.distributions.MultivariateNormal
    zero = torch.zeros(16, 6, dtype=torch.float64)
    want_t = torch.distributions.kl_divergence(
        mvn(zero, covariance_matrix=torch.as_tensor(p)), mvn(zero, covariance_matrix=torch.as_tensor(q))
    ).numpy()
    np.testing.assert_allclose(got, want_t, rtol=1e-7, atol=1e-9)

    self_kl = cv.kl_gaussian(torch.as_tensor(p), torch.as_tensor(p)).numpy()
    np.testing.assert_allclose(self_kl, 0.0, atol=1e-9)
    assert np.all(got > 0)
    near = cv.kl_gaussian(torch.as_tensor(p), torch.as_tensor(p * 1.01)).numpy()
    assert np.all(near > 0)
    np.testing.assert_allclose(near, kl_reference(p, p * 1.01), rtol=1e-6)
    rev = cv.kl_gaussian(torch.as_tensor(q), torch.as_tensor(p)).numpy()
    np.testing.assert_allclose(rev, kl_reference(q, p), rtol=1e-7, atol=1e-9)
    assert not np.allclose(rev, got)


# --------------------------------------------------------------------------------------------
# 2. Huber on the upper triangle
# --------------------------------------------------------------------------------------------


def test_huber_upper_uses_only_upper_triangle_and_both_branches():
    """huber_upper sums Huber_δ over the 21 entries i ≤ j only: a strictly-lower residual alone
    leaves it unchanged, an upper one changes it; the value equals a hand loop with the quadratic
    (|r| ≤ δ) and the linear (|r| > δ) branch, both of which the data exercises."""
    rng = np.random.default_rng(2)
    target = rng.standard_normal((3, 6, 6))
    resid = rng.uniform(-3.0, 3.0, size=(3, 6, 6))
    pred = target + resid
    for delta in (0.5, 1.0, 2.0):
        upper = np.abs(resid[:, cv.UPPER[0], cv.UPPER[1]])
        assert (upper <= delta).any() and (upper > delta).any(), "both branches must be exercised"
        got = cv.huber_upper(torch.as_tensor(pred), torch.as_tensor(target), delta).numpy()
        np.testing.assert_allclose(got, huber_reference(pred, target, delta), rtol=1e-12)
    # the default threshold is HUBER_DELTA = 1
    assert cv.HUBER_DELTA == 1.0
    np.testing.assert_allclose(
        cv.huber_upper(torch.as_tensor(pred), torch.as_tensor(target)).numpy(),
        huber_reference(pred, target, 1.0), rtol=1e-12,
    )

    base = cv.huber_upper(torch.as_tensor(pred), torch.as_tensor(target), 1.0).numpy()
    for i in range(6):
        for j in range(6):
            changed = pred.copy()
            changed[:, i, j] += 5.0
            v = cv.huber_upper(torch.as_tensor(changed), torch.as_tensor(target), 1.0).numpy()
            if i > j:
                np.testing.assert_array_equal(v, base, err_msg=f"lower entry ({i},{j}) counted")
            else:
                assert np.all(v != base), f"upper entry ({i},{j}) ignored"

    # exact branch values on single entries: r = 0.3 (quadratic), r = −2.5 (linear), δ = 1
    z = np.zeros((1, 6, 6))
    one = z.copy()
    one[0, 1, 4] = 0.3
    assert cv.huber_upper(torch.as_tensor(one), torch.as_tensor(z), 1.0).item() == pytest.approx(0.045)
    one[0, 1, 4] = -2.5
    assert cv.huber_upper(torch.as_tensor(one), torch.as_tensor(z), 1.0).item() == pytest.approx(2.0)


# --------------------------------------------------------------------------------------------
# 3. loss_terms
# --------------------------------------------------------------------------------------------


def test_loss_terms_combines_kl_and_huber_with_paper_weights():
    """loss_terms returns (α·KL + β·Huber, KL, Huber) with α = 0.01, β = 1, where the KL is
    KL(N(0, L Lᵀ + εI) ‖ N(0, Ȳ_reg)) with ε = TRAIN_EPSILON (pinned by a row whose L is nearly
    singular, where ε changes ln det by ~7) and the Huber term is on Ŷ − Ȳ."""
    assert cv.ALPHA == 0.01 and cv.BETA == 1.0 and cv.TRAIN_EPSILON == 1e-9
    rng = np.random.default_rng(3)
    b = 4
    chol = np.tril(rng.standard_normal((b, 6, 6)) * 0.3)
    idx = np.arange(6)
    chol[:, idx, idx] = np.abs(chol[:, idx, idx]) + 0.05
    chol[0, 5, 5] = 1e-6  # L Lᵀ has an eigenvalue ~1e-12 ≪ ε
    label_si = random_spd(rng, b, low=1e-5, high=1e-1)
    label = cv.to_scaled(label_si)
    label_reg = cv.to_scaled(cv.regularize(label_si))

    loss, kl, hub = cv.loss_terms(torch.as_tensor(chol), torch.as_tensor(label), torch.as_tensor(label_reg))
    pred = chol @ np.swapaxes(chol, -1, -2) + 1e-9 * np.eye(6)
    want_kl = kl_reference(pred, label_reg)
    want_hub = huber_reference(pred, label, 1.0)
    np.testing.assert_allclose(kl.numpy(), want_kl, rtol=1e-6)
    np.testing.assert_allclose(hub.numpy(), want_hub, rtol=1e-10)
    np.testing.assert_allclose(loss.numpy(), 0.01 * want_kl + 1.0 * want_hub, rtol=1e-6)
    # ε matters on row 0: without it the KL would be several nats different
    no_eps = kl_reference(chol[0] @ chol[0].T + 1e-15 * np.eye(6), label_reg[0])
    assert abs(no_eps - want_kl[0]) > 1.0
    np.testing.assert_allclose(
        kl.numpy(), cv.kl_gaussian(torch.as_tensor(pred), torch.as_tensor(label_reg)).numpy(), rtol=1e-9
    )

    # float32 network output: KL is computed in float64, returned in float32, same values
    loss32, kl32, hub32 = cv.loss_terms(
        torch.as_tensor(chol[1:], dtype=torch.float32), torch.as_tensor(label[1:], dtype=torch.float32),
        torch.as_tensor(label_reg[1:]),
    )
    assert loss32.dtype == kl32.dtype == hub32.dtype == torch.float32
    np.testing.assert_allclose(kl32.numpy(), want_kl[1:], rtol=1e-3)
    # ill-conditioned labels (Ȳ_reg spanning ~9 orders in scaled units): the KL is still
    # accurate for float32 network output, because it is evaluated in float64
    wide = np.zeros((3, 6, 6))
    for k in range(3):
        for o, eig in ((0, [1e-2, 1e-4, 1e-12]), (3, [1e-2, 1e-6, 1e-13])):
            basis, _ = np.linalg.qr(rng.standard_normal((3, 3)))
            wide[k, o : o + 3, o : o + 3] = basis @ np.diag(eig) @ basis.T
    wide_reg = cv.to_scaled(cv.regularize(wide))
    assert np.linalg.cond(wide_reg).min() > 1e6
    _, kl_wide, _ = cv.loss_terms(torch.as_tensor(chol[1:], dtype=torch.float32),
                                  torch.as_tensor(wide_reg, dtype=torch.float32), torch.as_tensor(wide_reg))
    ref_pred = chol[1:].astype(np.float32).astype(np.float64)
    ref_pred = ref_pred @ np.swapaxes(ref_pred, -1, -2) + 1e-9 * np.eye(6)
    np.testing.assert_allclose(kl_wide.numpy(), kl_reference(ref_pred, wide_reg), rtol=1e-5)
    # custom weights are honoured
    loss_w, kl_w, hub_w = cv.loss_terms(torch.as_tensor(chol), torch.as_tensor(label),
                                        torch.as_tensor(label_reg), alpha=0.5, beta=2.0)
    np.testing.assert_allclose(loss_w.numpy(), 0.5 * want_kl + 2.0 * want_hub, rtol=1e-6)


# --------------------------------------------------------------------------------------------
# 4. units and regulariser
# --------------------------------------------------------------------------------------------


def test_units_scaling_regularizer_and_kl_invariance():
    """to_scaled multiplies rot-rot entries by (180/π)², cross entries by 180/π and leaves
    trans-trans entries; to_si inverts it (numpy and torch); regularize adds 1e-6 to the first
    three and 1e-8 to the last three diagonal entries (numpy/torch, batched or not); the KL is
    the same in scaled and SI units."""
    d = 180.0 / math.pi
    rng = np.random.default_rng(4)
    c = random_spd(rng, 3, low=1e-6, high=1e-1)
    s = cv.to_scaled(c)
    np.testing.assert_array_equal(s[:, :3, :3], c[:, :3, :3])
    np.testing.assert_allclose(s[:, 3:, 3:], c[:, 3:, 3:] * d * d, rtol=1e-14)
    np.testing.assert_allclose(s[:, :3, 3:], c[:, :3, 3:] * d, rtol=1e-14)
    np.testing.assert_allclose(s[:, 3:, :3], c[:, 3:, :3] * d, rtol=1e-14)
    np.testing.assert_allclose(cv.to_si(s), c, rtol=1e-14)
    st = cv.to_scaled(torch.as_tensor(c))
    assert torch.is_tensor(st)
    np.testing.assert_allclose(st.numpy(), s, rtol=1e-14)
    np.testing.assert_allclose(cv.to_si(st).numpy(), c, rtol=1e-14)
    s32 = cv.to_scaled(torch.as_tensor(c, dtype=torch.float32))
    assert s32.dtype == torch.float32
    np.testing.assert_allclose(s32.numpy(), s, rtol=1e-5)

    lam = np.diag([1e-6, 1e-6, 1e-6, 1e-8, 1e-8, 1e-8])
    np.testing.assert_allclose(cv.regularize(c) - c, np.broadcast_to(lam, c.shape), atol=1e-20)
    np.testing.assert_allclose(cv.regularize(c[0]) - c[0], lam, atol=1e-20)
    for x in (torch.as_tensor(c), torch.as_tensor(c[0])):
        r = cv.regularize(x)
        assert torch.is_tensor(r) and r.shape == x.shape
        np.testing.assert_allclose((r - x).numpy(), np.broadcast_to(lam, x.shape), atol=1e-20)

    p, q = random_spd(rng, 5, 1e-6, 1e-1), random_spd(rng, 5, 1e-6, 1e-1)
    kl_si = cv.kl_gaussian(torch.as_tensor(p), torch.as_tensor(q)).numpy()
    kl_sc = cv.kl_gaussian(cv.to_scaled(torch.as_tensor(p)), cv.to_scaled(torch.as_tensor(q))).numpy()
    np.testing.assert_allclose(kl_sc, kl_si, rtol=1e-7)


# --------------------------------------------------------------------------------------------
# 5. weighted sampling and epoch batches
# --------------------------------------------------------------------------------------------


def test_sampling_weights_max_entry_and_zero_row_floor():
    """sampling_weights is max_ij |to_scaled(Ȳ)_ij| per row, normalised to 1; an all-zero row
    gets the smallest positive weight; np.random choice with these p reproduces them."""
    rng = np.random.default_rng(5)
    cov = random_spd(rng, 6, low=1e-6, high=1e-2)
    cov[2] = 0.0
    d = 180.0 / math.pi
    s = np.array([1, 1, 1, d, d, d])
    raw = np.array([np.abs(cov[i] * np.outer(s, s)).max() for i in range(len(cov))])
    raw[2] = raw[raw > 0].min()
    want = raw / raw.sum()
    w = ds.sampling_weights(cov)
    np.testing.assert_allclose(w, want, rtol=1e-12)
    assert w.sum() == pytest.approx(1.0)
    assert w[2] == pytest.approx(np.delete(w, 2).min()) and w[2] > 0
    # a rotation-dominated row is weighted in scaled units, not SI
    rot = np.zeros((2, 6, 6))
    rot[0, 0, 0] = 1e-2  # 1e-2 m²
    rot[1, 5, 5] = 1e-4  # 1e-4 rad² = 0.33 deg² > 1e-2
    assert ds.sampling_weights(rot)[1] > ds.sampling_weights(rot)[0]

    freq = np.bincount(np.random.default_rng(0).choice(len(w), size=200000, p=w), minlength=len(w))
    np.testing.assert_allclose(freq / 200000, w, atol=4e-3)

    # power tempers the weights: raw ** power, normalised; 0 is uniform
    np.testing.assert_allclose(ds.sampling_weights(cov, 0.5), np.sqrt(raw) / np.sqrt(raw).sum(),
                               rtol=1e-12)
    np.testing.assert_allclose(ds.sampling_weights(cov, 0.0), np.full(len(cov), 1 / len(cov)),
                               rtol=1e-12)


def test_epoch_batches_deterministic_weighted_and_shaped():
    """train._epoch_batches is a function of (seed, epoch): equal for the same pair, different for
    another epoch or seed; batches have batch_size rows (last one the remainder), yaws are in
    [0, 2π); over many epochs rows are drawn ∝ sampling_weights; unweighted is a permutation and
    no augmentation gives zero yaws."""
    rng = np.random.default_rng(6)
    m = 10
    cov = random_spd(rng, m, low=1e-6, high=1e-2)
    cov[3] *= 30.0  # one heavy row
    data = make_dataset(cov)
    cfg = tr.TrainConfig(data="x", arch="pointnet", out="y", batch_size=4, weight_power=1.0)

    def draw(cfg, epoch):
        return [(r.copy(), y.copy()) for r, y in tr._epoch_batches(data, cfg, epoch)]

    a, b, c = draw(cfg, 0), draw(cfg, 0), draw(cfg, 1)
    assert [len(r) for r, _ in a] == [4, 4, 2]
    for (ra, ya), (rb, yb) in zip(a, b):
        np.testing.assert_array_equal(ra, rb)
        np.testing.assert_array_equal(ya, yb)
    flat = lambda bs: (np.concatenate([r for r, _ in bs]), np.concatenate([y for _, y in bs]))  # noqa: E731
    assert not np.array_equal(flat(a)[1], flat(c)[1])
    other_seed = tr.TrainConfig(data="x", arch="pointnet", out="y", batch_size=4, seed=1,
                                weight_power=1.0)
    assert not np.array_equal(flat(a)[1], flat(draw(other_seed, 0))[1])
    rows, yaws = flat(a)
    assert rows.min() >= 0 and rows.max() < m
    assert np.all((yaws >= 0) & (yaws < 2 * math.pi)) and np.unique(yaws).size == m

    counts = np.zeros(m)
    epochs = 400
    for e in range(epochs):
        counts += np.bincount(flat(draw(cfg, e))[0], minlength=m)
    np.testing.assert_allclose(counts / (m * epochs), ds.sampling_weights(cov), atol=0.03)

    plain = tr.TrainConfig(data="x", arch="pointnet", out="y", batch_size=4, weighted=False, augment=False)
    rows_p, yaws_p = flat(draw(plain, 0))
    np.testing.assert_array_equal(np.sort(rows_p), np.arange(m))
    np.testing.assert_array_equal(yaws_p, 0.0)


# --------------------------------------------------------------------------------------------
# 6. yaw augmentation
# --------------------------------------------------------------------------------------------


def test_yaw_adjoint_transforms_sample_covariance_exactly():
    """Rotating every tangent sample by Ad = yaw_adjoint(yaw) maps the (zero-mean) sample
    covariance Ŷ to rotate_covariance(Ŷ, Ad) = Ad Ŷ Adᵀ, to float error."""
    rng = np.random.default_rng(7)
    y = random_spd(rng, 1, low=1e-6, high=1e-1)[0]
    xi = rng.multivariate_normal(np.zeros(6), y, size=20000)
    est = lambda x: x.T @ x / (len(x) - 1)  # noqa: E731
    for yaw in (0.3, -2.1, 4.0):
        ad = cv.yaw_adjoint(yaw)
        rotated = xi @ ad.T
        got = cv.rotate_covariance(est(xi), ad)
        want = est(rotated)
        np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12 * np.abs(want).max())
    # the label really changes (non-isotropic Y)
    assert not np.allclose(cv.rotate_covariance(y, cv.yaw_adjoint(0.7)), y, rtol=1e-3)
    # batched adjoint
    yaws = np.array([0.1, 1.0, 2.5])
    ad = cv.yaw_adjoint(yaws)
    assert ad.shape == (3, 6, 6)
    for k, yaw in enumerate(yaws):
        np.testing.assert_allclose(ad[k], cv.yaw_adjoint(yaw), atol=0)


def test_yaw_adjoint_is_se3_adjoint_of_pure_yaw():
    """Ad = yaw_adjoint(yaw) is the SE(3) adjoint of the pure rotation Rz(yaw) for ξ = [ρ; φ]:
    Exp(Ad ξ) = Rz Exp(ξ) Rzᵀ, with Exp from the 4×4 twist matrix exponential."""
    rng = np.random.default_rng(8)
    for yaw in (0.4, -1.3, 3.0):
        rz = np.eye(4)
        rz[:3, :3] = rz3(yaw)
        ad = cv.yaw_adjoint(yaw)
        for _ in range(5):
            xi = rng.standard_normal(6) * np.array([0.5, 0.5, 0.5, 0.3, 0.3, 0.3])
            np.testing.assert_allclose(se3_exp(ad @ xi), rz @ se3_exp(xi) @ rz.T, atol=1e-12)
        # sanity: the opposite yaw is not the adjoint (so the check has teeth)
        xi = np.array([1.0, 0.2, 0.1, 0.05, 0.1, 0.2])
        assert not np.allclose(se3_exp(cv.yaw_adjoint(-yaw) @ xi), rz @ se3_exp(xi) @ rz.T, atol=1e-6)


def test_augment_yaw_rotates_points_and_labels():
    """augment_yaw rotates each batch row's points by Rz(yaw_b) about the sensor origin (z kept,
    norms kept, azimuth advanced by yaw_b, counter-clockwise) and returns Ad Ȳ Adᵀ with
    Ad = blockdiag(Rz, Rz) built independently here."""
    rng = np.random.default_rng(9)
    pts = (rng.standard_normal((3, 50, 3)) * 10).astype(np.float32)
    cov = random_spd(rng, 3, low=1e-6, high=1e-1)
    yaws = np.array([0.5, -2.0, 3.5])
    pts_in, cov_in = pts.copy(), cov.copy()
    rot, lab = ds.augment_yaw(pts, cov, yaws)
    np.testing.assert_array_equal(pts, pts_in)  # inputs not modified in place
    np.testing.assert_array_equal(cov, cov_in)
    assert rot.dtype == np.float32 and rot.shape == pts.shape and lab.shape == cov.shape
    p64 = pts.astype(np.float64)
    np.testing.assert_array_equal(rot[..., 2], pts[..., 2])
    np.testing.assert_allclose(np.linalg.norm(rot, axis=-1), np.linalg.norm(p64, axis=-1), rtol=1e-5)
    for b, yaw in enumerate(yaws):
        np.testing.assert_allclose(rot[b], p64[b] @ rz3(yaw).T, rtol=1e-5, atol=1e-5)
        dang = np.arctan2(rot[b, :, 1], rot[b, :, 0]) - np.arctan2(p64[b, :, 1], p64[b, :, 0])
        wrapped = (dang - yaw + math.pi) % (2 * math.pi) - math.pi
        np.testing.assert_allclose(wrapped, 0.0, atol=1e-4)
        ad = np.zeros((6, 6))
        ad[:3, :3] = ad[3:, 3:] = rz3(yaw)
        np.testing.assert_allclose(lab[b], ad @ cov[b] @ ad.T, rtol=1e-12, atol=1e-18)
    np.testing.assert_allclose(lab, cv.rotate_covariance(cov, cv.yaw_adjoint(yaws)), rtol=1e-13)
    assert not np.allclose(lab, cov)  # the labels really changed


# --------------------------------------------------------------------------------------------
# 7. models
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize("arch", ["pointnet", "pointnet2"])
def test_model_output_is_lower_cholesky_with_positive_diagonal(arch):
    """build(arch) maps [B, N, 3] to [B, 6, 6] lower-triangular L: strict upper part exactly 0,
    diagonal ≥ MIN_DIAGONAL, finite."""
    net = build_net(arch)
    with torch.no_grad():
        out = net(torch.as_tensor(random_points(10, 3)))
    assert out.shape == (3, 6, 6) and out.dtype == torch.float32
    assert torch.isfinite(out).all()
    iu = np.triu_indices(6, 1)
    assert (out[:, iu[0], iu[1]] == 0).all()
    diag = torch.diagonal(out, dim1=-2, dim2=-1)
    assert (diag >= np.float32(models.MIN_DIAGONAL)).all()
    # the strictly lower part is actually populated
    il = np.tril_indices(6, -1)
    assert (out[:, il[0], il[1]] != 0).any()
    # a head driven far negative on the diagonal bottoms out at exactly MIN_DIAGONAL
    rows, cols = cv.LOWER
    with torch.no_grad():
        net.head.out.weight.zero_()
        net.head.out.bias.copy_(torch.as_tensor(np.where(rows == cols, -200.0, 0.3)))
        floor = torch.diagonal(net(torch.as_tensor(random_points(10, 2))), dim1=-2, dim2=-1)
    assert (floor == np.float32(models.MIN_DIAGONAL)).all(), floor


@pytest.mark.parametrize("arch", ["pointnet", "pointnet2"])
def test_cholesky_head_init_from_starts_at_given_covariance(arch):
    """CholeskyHead.init_from(C) makes the initial L Lᵀ close to C (within 5% of √(C_ii C_jj) per
    entry) for points of ordinary scale, whereas before init it is not."""
    c = np.diag([0.05, 0.04, 0.01, 0.3, 0.2, 0.5])
    c[0, 1] = c[1, 0] = 0.01
    c[3, 5] = c[5, 3] = -0.05
    c[0, 4] = c[4, 0] = 0.02
    assert np.all(np.linalg.eigvalsh(c) > 0)
    net = build_net(arch)
    x = torch.as_tensor(random_points(11, 4))
    norm = np.sqrt(np.outer(np.diag(c), np.diag(c)))
    with torch.no_grad():
        l0 = net(x).double().numpy()
    before = np.abs(l0 @ np.swapaxes(l0, -1, -2) - c) / norm
    net.head.init_from(c)
    with torch.no_grad():
        l = net(x).double().numpy()
    after = np.abs(l @ np.swapaxes(l, -1, -2) - c) / norm
    assert after.max() < 0.05, after.max()
    assert before.max() > 0.1


def test_pointnet2_rejects_too_few_points_and_unknown_arch():
    """pointnet2 needs N ≥ 256 (ValueError otherwise); build rejects an unknown arch."""
    with pytest.raises(ValueError):
        models.build("pointnet2", 80.0, 255)
    models.build("pointnet2", 80.0, 256)
    models.build("pointnet", 80.0, 16)
    with pytest.raises(ValueError):
        models.build("dgcnn", 80.0, 256)


def test_si_cholesky_divides_rows_by_scale():
    """SiCholesky(net)(x) is net(x) with row i divided by SCALE[i], so L_SI L_SIᵀ = to_si(L Lᵀ)."""
    net = build_net("pointnet")
    x = torch.as_tensor(random_points(12, 2, n=32))
    with torch.no_grad():
        l = net(x).double().numpy()
        l_si = models.SiCholesky(net)(x).double().numpy()
    np.testing.assert_allclose(l_si, l / cv.SCALE[:, None], rtol=1e-6, atol=1e-12)
    # rotation rows really shrink by 180/π, translation rows untouched
    np.testing.assert_allclose(l_si[:, :3], l[:, :3], rtol=1e-7)
    np.testing.assert_allclose(l_si[:, 3:] * (180 / math.pi), l[:, 3:], rtol=1e-6)
    y_si = l_si @ np.swapaxes(l_si, -1, -2)
    np.testing.assert_allclose(y_si, cv.to_si(l @ np.swapaxes(l, -1, -2)), rtol=1e-5, atol=1e-14)


def test_pointnet2_invariant_to_permuting_points_after_centroid_prefix():
    """PointNet2's centroids are the first 256 points (SA2's the first 64 of those) and every kNN
    neighbourhood is a set, so permuting points beyond index 256, or within [64, 256), leaves the
    output unchanged (to float error); swapping a point of the 64-centroid prefix with a later
    prefix point changes it (the check has teeth); points after the prefix far from every
    centroid never enter a neighbourhood, so moving them changes nothing."""
    n = 320
    net = build_net("pointnet2", n=n)
    pts = random_points(13, 2, n=n)
    rng = np.random.default_rng(13)
    perm = np.concatenate([np.arange(256), 256 + rng.permutation(n - 256)])
    assert not np.array_equal(perm, np.arange(n))
    with torch.no_grad():
        a = net(torch.as_tensor(pts)).numpy()
        b = net(torch.as_tensor(pts[:, perm])).numpy()
        swap = np.arange(n)
        swap[[3, 200]] = [200, 3]
        c = net(torch.as_tensor(pts[:, swap])).numpy()
        mid = np.concatenate([np.arange(64), 64 + rng.permutation(192), np.arange(256, n)])
        d = net(torch.as_tensor(pts[:, mid])).numpy()
    np.testing.assert_allclose(b, a, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(d, a, rtol=1e-5, atol=1e-6)
    assert np.abs(c - a).max() > 1e-5

    # points after the prefix that are far from every centroid are never kNN neighbours, so
    # moving them around does not matter at all (they are not centroids either)
    far_a, far_b = pts.copy(), pts.copy()
    far_a[:, 256:] = 1000.0 + rng.standard_normal((2, n - 256, 3))
    far_b[:, 256:] = -900.0 + 50.0 * rng.standard_normal((2, n - 256, 3))
    with torch.no_grad():
        fa = net(torch.as_tensor(far_a)).numpy()
        fb = net(torch.as_tensor(far_b)).numpy()
    np.testing.assert_allclose(fb, fa, rtol=1e-5, atol=1e-6)


def test_pointnet_invariant_to_any_point_permutation():
    """PointNet max-pools a per-point MLP, so any permutation of all points leaves L unchanged."""
    net = build_net("pointnet")
    pts = random_points(14, 2, n=64)
    perm = np.random.default_rng(14).permutation(64)
    with torch.no_grad():
        a = net(torch.as_tensor(pts)).numpy()
        b = net(torch.as_tensor(pts[:, perm])).numpy()
        moved = pts.copy()
        moved[:, :, 0] += 5.0
        c = net(torch.as_tensor(moved)).numpy()
    np.testing.assert_allclose(b, a, rtol=1e-6, atol=1e-7)
    assert np.abs(c - a).max() > 1e-5


# --------------------------------------------------------------------------------------------
# 8. ONNX export
# --------------------------------------------------------------------------------------------


def _meta(arch):
    return export.metadata(PREPROCESS, "slam", arch, "test", "test sensor", LABEL_SPEC)


@pytest.fixture(scope="module")
def exported():
    """{arch: (net, proto)}, each exported once for the module."""
    out = {}
    for arch in ("pointnet", "pointnet2"):
        net = build_net(arch)
        out[arch] = (net, export.to_onnx(net, N, _meta(arch)))
    return out


def _ort_session(proto):
    opts = ort.SessionOptions()
    opts.intra_op_num_threads = 1
    opts.inter_op_num_threads = 1
    return ort.InferenceSession(proto.SerializeToString(), sess_options=opts,
                                providers=["CPUExecutionProvider"])


@pytest.mark.parametrize("arch", ["pointnet", "pointnet2"])
def test_onnx_export_contract_and_equality(exported, arch):
    """to_onnx writes IR ≤ 10, input `points` [dynamic, 256, 3], output `cholesky`, every
    scancov.* metadata key with its value; onnxruntime equals SiCholesky(net) at batch 1, 3, 5
    within 1e-4 relative + 1e-7."""
    net, proto = exported[arch]
    assert proto.ir_version <= 10
    (inp,) = proto.graph.input
    assert inp.name == "points"
    dims = inp.type.tensor_type.shape.dim
    assert len(dims) == 3
    assert dims[0].dim_param and not dims[0].HasField("dim_value")
    assert [dims[1].dim_value, dims[2].dim_value] == [256, 3]
    assert [o.name for o in proto.graph.output] == ["cholesky"]

    props = {p.key: p.value for p in proto.metadata_props}
    want = {
        "scancov.num_points": "256",
        "scancov.voxel_size": "0.3",
        "scancov.sampling": "fps",
        "scancov.max_range": "60.0",
        "scancov.seed": "0",
        "scancov.scenario": "slam",
        "scancov.arch": arch,
        "scancov.trained_on": "test",
        "scancov.sensor": "test sensor",
        "scancov.floor": "[1e-06, 1e-06, 1e-06, 1e-08, 1e-08, 1e-08]",
        "scancov.loss": "mixture",
    }
    for key, value in want.items():
        assert props.get(key) == value, key
    assert json.loads(props["scancov.label_spec"]) == LABEL_SPEC
    calibration = json.loads(props["scancov.calibration"])
    assert calibration["s_t"] == calibration["s_r"] == 1.0
    assert calibration["floor"] == [1e-6] * 3 + [1e-8] * 3
    assert set(props) == set(want) | {"scancov.label_spec", "scancov.calibration"}
    assert float(props["scancov.max_range"]) == 60.0

    session = _ort_session(proto)
    for batch in (1, 3, 5):
        pts = random_points(20 + batch, batch)
        (got,) = session.run(["cholesky"], {"points": pts})
        with torch.no_grad():
            ref = models.SiCholesky(net).eval()(torch.as_tensor(pts)).numpy()
        assert got.shape == (batch, 6, 6)
        assert np.all(np.abs(got - ref) <= 1e-4 * np.abs(ref) + 1e-7), np.abs(got - ref).max()
        assert np.all(got[:, np.triu_indices(6, 1)[0], np.triu_indices(6, 1)[1]] == 0)


def test_to_onnx_lowers_ir_version_to_10(monkeypatch):
    """An exporter that writes IR 11 (onnx ≥ 1.23's default) still yields IR 10, which ONNX
    Runtime 1.31 loads."""
    real = torch.onnx.export

    def export_ir11(*args, **kwargs):
        program = real(*args, **kwargs)
        program.model.ir_version = 11
        return program

    monkeypatch.setattr(export.torch.onnx, "export", export_ir11)
    net = build_net("pointnet")
    proto = export.to_onnx(net, N, _meta("pointnet"))
    assert proto.ir_version == 10
    _ort_session(proto)  # loads


def test_export_validate_accepts_right_net_and_rejects_other(exported):
    """validate returns a small relative deviation for the exported net and raises ExportError
    for a different net (another seed)."""
    pts = random_points(30, 3)
    for arch, (net, proto) in exported.items():
        dev = export.validate(proto, net, pts)
        assert 0.0 <= dev <= 1e-4, (arch, dev)
        with pytest.raises(export.ExportError):
            export.validate(proto, build_net(arch, seed=1), pts)


def test_export_write_is_atomic_and_returns_sha256(exported, tmp_path, monkeypatch):
    """write puts the serialised model at `path` (creating folders), returns sha256 of the file
    bytes, leaves no temp file, and never touches the target before the final rename: if the
    rename fails, an existing file at `path` keeps its old bytes."""
    _, proto = exported["pointnet"]
    path = tmp_path / "sub" / "model.onnx"
    sha = export.write(proto, path)
    data = path.read_bytes()
    assert sha == hashlib.sha256(data).hexdigest()
    assert data == proto.SerializeToString()
    assert onnx.load_from_string(data).graph.output[0].name == "cholesky"
    assert sorted(p.name for p in path.parent.iterdir()) == ["model.onnx"]

    _, proto2 = exported["pointnet2"]
    sha2 = export.write(proto2, path)
    assert sha2 != sha and sha2 == hashlib.sha256(path.read_bytes()).hexdigest()
    assert sorted(p.name for p in path.parent.iterdir()) == ["model.onnx"]

    def fail(*_args, **_kwargs):
        raise OSError("simulated crash before rename")

    monkeypatch.setattr(export.os, "replace", fail)
    with pytest.raises(OSError):
        export.write(proto, path)
    assert hashlib.sha256(path.read_bytes()).hexdigest() == sha2


# --------------------------------------------------------------------------------------------
# 9. metrics
# --------------------------------------------------------------------------------------------


def chi2_6_quantile(p):
    """χ²₆ quantile by bisection on the closed-form CDF 1 − e^{−x/2}(1 + x/2 + x²/8)."""
    lo, hi = 0.0, 100.0
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        cdf = 1.0 - math.exp(-mid / 2) * (1 + mid / 2 + mid * mid / 8)
        lo, hi = (mid, hi) if cdf < p else (lo, mid)
    return 0.5 * (lo + hi)


def _metrics_dataset(seed=40, m=4, counts=(3000, 2500, 2000, 3000)):
    """Labels with eigenvalues ≫ the regulariser and NaN-padded N(0, Y) samples per row."""
    rng = np.random.default_rng(seed)
    cov = random_spd(rng, m, low=1e-3, high=1e-1)
    s = max(counts)
    samples = np.full((m, s + 7, 6), np.nan)
    for i in range(m):
        samples[i, : counts[i]] = rng.multivariate_normal(np.zeros(6), cov[i], size=counts[i])
    return make_dataset(cov, samples=samples, counts=counts)


def test_covariance_metrics_against_independent_computation():
    """covariance_metrics: pred = labels gives KL 0 and MAE 0; pred = 4·labels gives the KL of
    the regularised matrices (numpy inv/slogdet), per-block KLs likewise, MAE 3·|Ȳ_ii| on x, y,
    yaw (index 5); coverage95 of N(0, Y) samples under Y is ≈ 0.95 and NLL equals the mean over
    rows of the per-row mean −ln N(ξ; 0, Ŷ_reg) (only the first sample_count samples count)."""
    data = _metrics_dataset()
    y = data.covariance
    lam = lam_diag()
    same = metrics.covariance_metrics(y.copy(), data)
    assert abs(same["kl"]) < 1e-9 and abs(same["kl_t"]) < 1e-9 and abs(same["kl_r"]) < 1e-9
    assert same["mae_xx"] == same["mae_yy"] == same["mae_yawyaw"] == 0.0
    assert same["rows"] == 4
    assert abs(same["coverage95"] - 0.95) < 0.012, same["coverage95"]

    nll_rows, inside, total = [], 0, 0
    q95 = chi2_6_quantile(0.95)
    for i in range(4):
        xi = data.samples[i, : data.index[i]["sample_count"]]
        yr = y[i] + lam
        maha = np.einsum("ni,ij,nj->n", xi, np.linalg.inv(yr), xi)
        nll_rows.append(np.mean(0.5 * (maha + np.linalg.slogdet(yr)[1] + 6 * np.log(2 * np.pi))))
        inside += int((maha <= q95).sum())
        total += len(maha)
    # rows weighted equally, not samples (the counts differ, so pooling would not match)
    assert same["nll"] == pytest.approx(np.mean(nll_rows), rel=1e-9)
    assert same["coverage95"] == inside / total  # pooled over samples, exact count

    four = metrics.covariance_metrics(4.0 * y, data)
    p, q = 4.0 * y + lam, y + lam
    assert four["kl"] == pytest.approx(kl_reference(p, q).mean(), rel=1e-8)
    assert four["kl_t"] == pytest.approx(kl_reference(p[:, :3, :3], q[:, :3, :3]).mean(), rel=1e-8)
    assert four["kl_r"] == pytest.approx(kl_reference(p[:, 3:, 3:], q[:, 3:, 3:]).mean(), rel=1e-8)
    # close to, but not exactly, the unregularised closed form ½(6·4 − 6 − 6 ln 4)
    assert four["kl"] == pytest.approx(0.5 * (24 - 6 - 6 * math.log(4)), rel=0.05)
    assert four["mae_xx"] == pytest.approx(np.mean(3 * y[:, 0, 0]), rel=1e-12)
    assert four["mae_yy"] == pytest.approx(np.mean(3 * y[:, 1, 1]), rel=1e-12)
    assert four["mae_yawyaw"] == pytest.approx(np.mean(3 * y[:, 5, 5]), rel=1e-12)
    # an over-wide prediction covers more, an over-narrow one less
    assert four["coverage95"] > 0.99
    assert metrics.covariance_metrics(0.25 * y, data)["coverage95"] < 0.6


def test_baselines_scale_fitted_on_train_by_inlier_nll():
    """metrics.baselines: each baseline's one scale minimises the train inlier NLL of s·C + Λ
    (recovers s when the train samples are drawn from s·C); the constant mean is the train mean
    label; the scan-only baseline uses self_hessian_covariance, not hessian_covariance."""
    rng = np.random.default_rng(41)
    m, n = 60, 20
    c = random_spd(rng, m, low=1e-3, high=1e-1)
    samples = np.stack([rng.multivariate_normal(np.zeros(6), 3.0 * c[i], size=n) for i in range(m)])
    y = random_spd(rng, m, low=1e-3, high=1e-1)
    train = make_dataset(y, hess=c / 2.0, self_hess=c, samples=samples)
    base = metrics.baselines(train, train)
    assert set(base) == set(metrics.BASELINES)
    assert base["scaled self-hessian"]["scale"] == pytest.approx(3.0, rel=0.06)
    assert base["scaled hessian"]["scale"] == pytest.approx(6.0, rel=0.06)
    np.testing.assert_allclose(base["scaled self-hessian"]["covariance"],
                               base["scaled self-hessian"]["scale"] * c, rtol=1e-12)
    s = base["constant mean"]["scale"]
    np.testing.assert_allclose(base["constant mean"]["covariance"],
                               np.broadcast_to(s * y.mean(0), y.shape), rtol=1e-12)
    # the fitted scale is a minimum of the train inlier NLL
    f = lambda t: cal.inlier_nll(cv.regularize(t * c), train)  # noqa: E731
    got = base["scaled self-hessian"]["scale"]
    assert f(got) < f(got * 1.05) and f(got) < f(got / 1.05)


def test_log_euclidean_mean_is_the_geometric_mean():
    """log_euclidean_mean: exp(mean log Y); for commuting (diagonal) inputs that is the entrywise
    geometric mean, it is invariant under a common rotation, and the mean of one matrix is itself."""
    from scancov_train.covariance import log_euclidean_mean

    a = np.diag([1e-6, 1e-2, 1.0, 4.0, 9.0, 1e2])
    b = np.diag([1e-2, 1e-4, 1e2, 1.0, 1.0, 1e-2])
    np.testing.assert_allclose(log_euclidean_mean(np.stack([a, b])), np.sqrt(a * b), rtol=1e-10,
                               atol=1e-300)
    rng = np.random.default_rng(3)
    q, _ = np.linalg.qr(rng.normal(size=(6, 6)))
    rotated = np.stack([q @ a @ q.T, q @ b @ q.T])
    np.testing.assert_allclose(log_euclidean_mean(rotated), q @ np.sqrt(a * b) @ q.T, rtol=1e-8,
                               atol=1e-12)
    np.testing.assert_allclose(log_euclidean_mean(rotated[:1]), rotated[0], rtol=1e-9, atol=1e-14)


def test_kl_agreement_fixture_is_current():
    """tests/fixtures/kl_agreement.json (which tests/geometry.rs checks the Rust KL against) holds
    what covariance.kl_gaussian + regularize give now: one KL definition for both. Not bit for bit:
    NumPy's QR and matrix products differ by ~1e-14 relative between CPUs (AVX2 vs AVX-512), and
    the labels are conditioned up to 1e12, so the KL is compared at 1e-6 relative like the Rust
    side; a changed definition moves it by far more."""
    import json
    from pathlib import Path

    from scancov_train.covariance import kl_agreement_cases

    path = Path(__file__).resolve().parents[2] / "tests/fixtures/kl_agreement.json"
    stored = json.loads(path.read_text())
    fresh = kl_agreement_cases()
    assert len(stored) == len(fresh)
    for s, f in zip(stored, fresh):
        np.testing.assert_allclose(np.array(s["prediction"]), np.array(f["prediction"]), rtol=1e-9, atol=1e-18)
        np.testing.assert_allclose(np.array(s["label"]), np.array(f["label"]), rtol=1e-9, atol=1e-18)
        assert s["kl"] == pytest.approx(f["kl"], rel=1e-6, abs=1e-6), "regenerate: python -m scancov_train kl-fixture"


def _write_dataset(root, rows=6, n=8):
    """A minimal valid export directory (format 3) with `rows` train rows."""
    return synthetic.write_dataset(root, rows=rows, n=n, samples=3, pad=1)


def test_dataset_load_refuses_what_is_not_an_export(tmp_path):
    """dataset.load names the problem: no manifest, another format version, a shape that
    disagrees with the manifest, non-finite labels or points, an index of the wrong length."""
    import json

    with pytest.raises(ds.DatasetError, match="no manifest.json"):
        ds.load(tmp_path / "nothing")
    good = tmp_path / "good"
    _write_dataset(good)
    assert len(ds.load(good)) == 6

    def broken(name, change):
        d = tmp_path / name
        manifest = _write_dataset(d)
        change(d, manifest)
        (d / "manifest.json").write_text(json.dumps(manifest))
        return d

    old = broken("old", lambda d, m: m.update(format_version=1))
    with pytest.raises(ds.DatasetError, match="version 1"):
        ds.load(old)
    newer = broken("newer", lambda d, m: m.update(format_version=4))
    with pytest.raises(ds.DatasetError, match="version 4"):
        ds.load(newer)
    shape = broken("shape", lambda d, m: np.save(d / "points.npy", np.zeros((6, 9, 3), np.float32)))
    with pytest.raises(ds.DatasetError, match="shape"):
        ds.load(shape)
    nan = broken("nan", lambda d, m: np.save(d / "covariance.npy", np.full((6, 6, 6), np.nan)))
    with pytest.raises(ds.DatasetError, match="covariance.npy has non-finite"):
        ds.load(nan)
    short = broken("short", lambda d, m: m.update(rows=7))
    with pytest.raises(ds.DatasetError, match="index.json has 6 rows"):
        ds.load(short)
    missing = broken("missing", lambda d, m: (d / "samples.npy").unlink())
    with pytest.raises(ds.DatasetError, match="samples.npy: missing"):
        ds.load(missing)


def test_train_cli_bad_input_is_one_line_and_writes_nothing(tmp_path, capsys):
    """`python -m scancov_train train` on a non-dataset, or with pointnet2 on N < 256, exits 2
    with one `error:` line and leaves no model.onnx."""
    from scancov_train.__main__ import main

    out = tmp_path / "run"
    assert main(["train", "--data", str(tmp_path / "nope"), "--arch", "pointnet",
                 "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error:") and "no manifest.json" in err, err
    data = tmp_path / "small"
    _write_dataset(data, n=8)
    assert main(["train", "--data", str(data), "--arch", "pointnet2", "--out", str(out)]) == 2
    assert "pointnet2 needs at least 256 input points" in capsys.readouterr().err
    assert not (out / "model.onnx").exists()
