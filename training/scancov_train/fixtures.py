"""Untrained ONNX test-fixture models for scancov (numpy + onnx only, no torch).

Every model follows the contract of DESIGN.md section 5:

* input  ``points``   float32 ``[batch, N, 3]`` (``batch`` symbolic, N fixed),
* output ``cholesky`` float32 ``[batch, 6, 6]`` (``batch`` symbolic), lower-triangular,
* ``scancov.*`` string metadata in ``metadata_props``,
* opset 17, IR version 8 (ONNX Runtime 1.31.1 loads IR <= 10).

Shared lower-triangular head
----------------------------
A vector ``z`` of 21 values per batch item; index ``k`` enumerates the lower
triangle row by row, ``k -> (i, j) = (0,0), (1,0), (1,1), (2,0), (2,1), (2,2),
(3,0), ...`` (``j <= i``), i.e. ``k = i*(i+1)/2 + j``.  Then::

    v    = Softplus(z) * D + z * F
    D[k] = dscale[i] if i == j else 0,   dscale = [0.1, 0.1, 0.1, 0.01, 0.01, 0.01]
    F[k] = 0.001     if i != j else 0
    flat = MatMul(v, P),  P [21, 36],  P[k, 6*i + j] = 1 (0 elsewhere)
    cholesky = Reshape(flat, [-1, 6, 6])

so ``L[i,i] = dscale[i] * softplus(z_k)`` (> 0), ``L[i,j] = 0.001 * z_k`` for
``j < i`` and ``L[i,j] = 0`` for ``j > i``.

Fixtures (command ``fixtures``, default out dir ``tests/fixtures/models/``)
----------------------------------------------------------------------------
``linear.onnx`` (arch ``fixture-linear``, N = 256, voxel 0.5, fps, max_range 80)::

    h = ReduceMean(points * points, axes=[1], keepdims=0)     # [B,3]: mean x^2, y^2, z^2
    z = MatMul(h, W) + b                                      # [B,21]
    W[a, k] = 0.001 * (a + 1) * (1 + 0.1 * k)                 # a = 0..2, k = 0..20
    b[k]    = -1.0 + 0.05 * k
    -> shared head.  ``linear.json`` holds W, b (the exact float32 values), dscale,
    offdiag_scale = 0.001 and num_points = 256.

``negative_diagonal.onnx`` (arch ``fixture-negative-diagonal``, metadata as linear)::

    z as in linear                                            # off-diagonals: L[i,j] = 0.001 * z_k
    s = ReduceMean(ReduceSum(points * points, axes=[2]), axes=[1], keepdims=1)   # [B,1] = mean |p|^2
    L[i,i] = 0.1 * (2.0 - s / 1000)                           # the same value for all six i
    i.e. v = z * F + (0.1 * (2.0 - 0.001 * s)) * M,  M[k] = 1 if i == j else 0.
    The diagonal is positive when the mean squared range s < 2000 m^2 (about 45 m),
    zero at 2000, negative above.  ``negative_diagonal.json`` records the constants.

``nan_output.onnx`` (arch ``fixture-nan``, metadata as linear): linear's L plus a
constant [6,6] tensor with NaN at (0,0) and 0 elsewhere, so every output has
``L[0,0] = NaN`` (the rest equals linear's output).

``wrong_metadata.onnx`` (arch ``fixture-wrong-metadata``): the linear graph
(input N = 256) but ``scancov.num_points`` = "128".

``missing_metadata.onnx``: the linear graph with no ``scancov.*`` metadata at all.

``corrupt.onnx``: the first floor(0.4 * len) bytes of linear.onnx followed by 64
bytes 0xFF; not a loadable model.

``two_part.onnx`` (arch ``fixture-two-part``, metadata as linear plus ``scancov.floor``,
``scancov.loss`` = ``mixture`` and ``scancov.calibration``): linear's graph for ``cholesky``
and a second output ``outlier_probability`` float32 ``[batch]``::

    p = Sigmoid(MatMul(h, p_W) + p_b),  p_W = [0.01, -0.005, 0.002],  p_b = -2.0

(h as in linear), in (0, 1) and input-dependent (about 0.21 for Gaussian points of 10 m
scale).  The server's Σ is ``L Lᵀ + diag(floor)``, floor =
``[1e-06, 1e-06, 1e-06, 1e-08, 1e-08, 1e-08]``.  ``two_part.json`` holds W, b, dscale,
offdiag_scale, p_weights, p_bias, floor, num_points and a worked example.

``bad_probability.onnx`` (arch ``fixture-bad-probability``, metadata as two_part): two_part's
graph with ``outlier_probability = Sigmoid(...) + 1.0``, i.e. in (1, 2) for every input —
outside [0, 1]; ``cholesky`` is valid (linear's).

``prior_scaled.onnx`` (arch ``fixture-prior-scaled``, metadata as linear plus ``scancov.floor``,
``scancov.loss`` = ``gaussian``, ``scancov.calibration`` (one-part: null p_logit_offset and
outlier_covariance) and ``scancov.prior`` = ``scan_self_hessian_v1``): a scan-prior model with two
inputs, ``points`` float32 ``[batch, 256, 3]`` and ``scan_prior_cholesky`` float32
``[batch, 6, 6]`` (in that order), and one output::

    cholesky = 2 * scan_prior_cholesky + 0 * ReduceMean(points * points, axes=[1, 2], keepdims=1)

(the zero term keeps ``points`` a used input), so the server's Σ = 4·L_p L_pᵀ + diag(floor) = 4·P +
Λ.  ``prior_scaled.json`` holds the factor, floor, num_points, input names and a worked example.
``prior_flat.onnx`` is the same graph with ``scan_prior_cholesky`` declared ``[batch, 36]`` (reshaped
to [B, 6, 6] inside): valid ONNX that breaks the contract, which the server must refuse to load.

Command ``pointnet``: a PointNet-size model with seeded random He-initialised
weights (arch ``fixture-pointnet-random``), for load tests; not committed.

All output is byte-for-byte deterministic (no timestamps; producer name
``scancov_train.fixtures``).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import Iterable

import numpy as np
import onnx
from onnx import TensorProto, helper, numpy_helper

OPSET = 17
IR_VERSION = 8
PRODUCER_NAME = "scancov_train.fixtures"
PRODUCER_VERSION = "0.1.0"

DSCALE = [0.1, 0.1, 0.1, 0.01, 0.01, 0.01]
OFFDIAG_SCALE = 0.001
NUM_TRIL = 21

LINEAR_NUM_POINTS = 256
TRAINED_ON = "nothing: untrained test fixture"

# negative_diagonal: L[i,i] = DIAG_SCALE * (DIAG_OFFSET - s / DIAG_DIVISOR), s = mean |p|^2
NEG_DIAG_SCALE = 0.1
NEG_DIAG_OFFSET = 2.0
NEG_DIAG_DIVISOR = 1000.0

DEFAULT_OUT_DIR = Path("tests/fixtures/models")

# two_part: p = sigmoid(h . P_WEIGHTS + P_BIAS)
P_WEIGHTS = [0.01, -0.005, 0.002]
P_BIAS = -2.0
BAD_P_OFFSET = 1.0
FLOOR = [1e-6, 1e-6, 1e-6, 1e-8, 1e-8, 1e-8]
#: The DESIGN §3 default LabelSpec σ (m, rad) and the trainer's Σ_out = 4·diag(σ²) + Λ, for the
#: fixture's informational `scancov.calibration`.
DEFAULT_SIGMA = [1.0, 1.0, 0.2, math.radians(5.0), math.radians(5.0), math.radians(10.0)]
OUTLIER_FACTOR = 4.0
#: The worked example of two_part.json: a model input of N copies of this point.
EXAMPLE_POINT = [3.0, 4.0, 12.0]
#: prior_scaled: cholesky = PRIOR_FACTOR · scan_prior_cholesky (so Σ = PRIOR_FACTOR² · P + Λ).
PRIOR_FACTOR = 2.0
PRIOR_INPUT = "scan_prior_cholesky"
PRIOR_METADATA = "scan_self_hessian_v1"
#: The worked example's L_p (lower-triangular, positive diagonal; SI: m, rad).
PRIOR_EXAMPLE = [
    [0.05, 0, 0, 0, 0, 0],
    [0.01, 0.04, 0, 0, 0, 0],
    [0.0, -0.005, 0.02, 0, 0, 0],
    [0.0, 0.0, 0.001, 0.002, 0, 0],
    [0.0, 0.0, 0.0, 0.0005, 0.003, 0],
    [0.002, 0.0, 0.0, 0.0, 0.0, 0.001],
]


# --------------------------------------------------------------------------- helpers


def tril_index() -> list[tuple[int, int]]:
    """(i, j) for k = 0..20, lower triangle row by row."""
    return [(i, j) for i in range(6) for j in range(i + 1)]


def head_constants() -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """D [21], F [21], M (diagonal mask) [21] and P [21, 36], float32."""
    d = np.zeros(NUM_TRIL, dtype=np.float32)
    f = np.zeros(NUM_TRIL, dtype=np.float32)
    m = np.zeros(NUM_TRIL, dtype=np.float32)
    p = np.zeros((NUM_TRIL, 36), dtype=np.float32)
    for k, (i, j) in enumerate(tril_index()):
        if i == j:
            d[k] = DSCALE[i]
            m[k] = 1.0
        else:
            f[k] = OFFDIAG_SCALE
        p[k, 6 * i + j] = 1.0
    return d, f, m, p


def linear_weights() -> tuple[np.ndarray, np.ndarray]:
    """W [3, 21] and b [21] of the linear fixture, float32."""
    a = np.arange(3, dtype=np.float64)[:, None]
    k = np.arange(NUM_TRIL, dtype=np.float64)[None, :]
    w = (0.001 * (a + 1.0) * (1.0 + 0.1 * k)).astype(np.float32)
    b = (-1.0 + 0.05 * np.arange(NUM_TRIL, dtype=np.float64)).astype(np.float32)
    return w, b


class GraphBuilder:
    """Collects nodes and initializers with unique, readable names."""

    def __init__(self) -> None:
        self.nodes: list[onnx.NodeProto] = []
        self.initializers: list[onnx.TensorProto] = []
        self._count = 0

    def const(self, name: str, value: np.ndarray) -> str:
        self.initializers.append(numpy_helper.from_array(value, name=name))
        return name

    def op(self, op_type: str, inputs: Iterable[str], output: str | None = None, **attrs) -> str:
        self._count += 1
        out = output if output is not None else f"{op_type.lower()}_{self._count}"
        self.nodes.append(
            helper.make_node(op_type, list(inputs), [out], name=f"{op_type}_{self._count}", **attrs)
        )
        return out


def add_v_head(g: GraphBuilder, z: str) -> str:
    """v = Softplus(z) * D + z * F."""
    d, f, _, _ = head_constants()
    g.const("head_D", d)
    g.const("head_F", f)
    sp = g.op("Softplus", [z], "z_softplus")
    diag = g.op("Mul", [sp, "head_D"], "v_diag")
    off = g.op("Mul", [z, "head_F"], "v_offdiag")
    return g.op("Add", [diag, off], "v")


def add_tril_to_matrix(g: GraphBuilder, v: str, output: str) -> str:
    """flat = MatMul(v, P); Reshape(flat, [-1, 6, 6])."""
    _, _, _, p = head_constants()
    g.const("head_P", p)
    g.const("head_shape", np.array([-1, 6, 6], dtype=np.int64))
    flat = g.op("MatMul", [v, "head_P"], "L_flat")
    return g.op("Reshape", [flat, "head_shape"], output)


def add_linear_z(g: GraphBuilder) -> tuple[str, str]:
    """sq = points*points; h = ReduceMean(sq, axes=[1]); z = h W + b.  Returns (sq, z)."""
    w, b = linear_weights()
    g.const("linear_W", w)
    g.const("linear_b", b)
    sq = g.op("Mul", ["points", "points"], "points_sq")
    h = g.op("ReduceMean", [sq], "h", axes=[1], keepdims=0)
    zw = g.op("MatMul", [h, "linear_W"], "hW")
    z = g.op("Add", [zw, "linear_b"], "z")
    return sq, z


def make_io(num_points: int) -> tuple[onnx.ValueInfoProto, onnx.ValueInfoProto]:
    inp = helper.make_tensor_value_info("points", TensorProto.FLOAT, ["batch", num_points, 3])
    out = helper.make_tensor_value_info("cholesky", TensorProto.FLOAT, ["batch", 6, 6])
    return inp, out


def finish_model(
    g: GraphBuilder,
    graph_name: str,
    num_points: int,
    metadata: dict[str, str] | None,
    doc: str,
    two_part: bool = False,
    prior: bool = False,
    prior_shape: tuple = ("batch", 6, 6),
) -> onnx.ModelProto:
    inp, out = make_io(num_points)
    inputs = [inp]
    if prior:
        inputs.append(helper.make_tensor_value_info(PRIOR_INPUT, TensorProto.FLOAT, list(prior_shape)))
    outs = [out]
    if two_part:
        outs.append(helper.make_tensor_value_info("outlier_probability", TensorProto.FLOAT, ["batch"]))
    graph = helper.make_graph(g.nodes, graph_name, inputs, outs, initializer=g.initializers, doc_string=doc)
    model = helper.make_model(
        graph,
        opset_imports=[helper.make_opsetid("", OPSET)],
        producer_name=PRODUCER_NAME,
        producer_version=PRODUCER_VERSION,
    )
    model.ir_version = IR_VERSION
    if metadata:
        for key, value in metadata.items():  # insertion order: deterministic
            entry = model.metadata_props.add()
            entry.key = key
            entry.value = str(value)
    onnx.checker.check_model(model, full_check=True)
    return model


def metadata(
    num_points: int,
    arch: str,
    voxel_size: str = "0.5",
    sampling: str = "fps",
    max_range: str = "80",
    scenario: str = "localization",
) -> dict[str, str]:
    return {
        "scancov.num_points": str(num_points),
        "scancov.voxel_size": voxel_size,
        "scancov.sampling": sampling,
        "scancov.max_range": max_range,
        "scancov.scenario": scenario,
        "scancov.arch": arch,
        "scancov.trained_on": TRAINED_ON,
        "scancov.label_spec": "{}",
        "scancov.sensor": "none",
    }


def serialize(model: onnx.ModelProto) -> bytes:
    return model.SerializeToString(deterministic=True)


# --------------------------------------------------------------------------- fixtures


def build_linear(meta: dict[str, str] | None, arch_doc: str = "fixture-linear") -> onnx.ModelProto:
    g = GraphBuilder()
    _, z = add_linear_z(g)
    v = add_v_head(g, z)
    add_tril_to_matrix(g, v, "cholesky")
    doc = (
        f"{arch_doc}: h = mean_n(points^2) [B,3]; z = h W + b, W[a,k] = 0.001(a+1)(1+0.1k), "
        "b[k] = -1 + 0.05k; L[i,i] = dscale[i] softplus(z_k), L[i,j<i] = 0.001 z_k. Untrained test fixture."
    )
    return finish_model(g, "scancov_fixture_linear", LINEAR_NUM_POINTS, meta, doc)


def build_negative_diagonal() -> onnx.ModelProto:
    g = GraphBuilder()
    _, f, m, _ = head_constants()
    sq, z = add_linear_z(g)
    g.const("head_F", f)
    g.const("diag_mask", m)
    g.const("neg_axes_2", np.array([2], dtype=np.int64))
    g.const("neg_inv_divisor", np.array(1.0 / NEG_DIAG_DIVISOR, dtype=np.float32))
    g.const("neg_offset", np.array(NEG_DIAG_OFFSET, dtype=np.float32))
    g.const("neg_scale", np.array(NEG_DIAG_SCALE, dtype=np.float32))
    r2 = g.op("ReduceSum", [sq, "neg_axes_2"], "range_sq", keepdims=0)  # [B,N]
    s = g.op("ReduceMean", [r2], "mean_range_sq", axes=[1], keepdims=1)  # [B,1]
    t = g.op("Mul", [s, "neg_inv_divisor"], "s_over_1000")
    u = g.op("Sub", ["neg_offset", t], "two_minus")
    dval = g.op("Mul", [u, "neg_scale"], "diag_value")  # [B,1]
    diag = g.op("Mul", [dval, "diag_mask"], "v_diag")  # [B,21]
    off = g.op("Mul", [z, "head_F"], "v_offdiag")
    v = g.op("Add", [diag, off], "v")
    add_tril_to_matrix(g, v, "cholesky")
    doc = (
        "fixture-negative-diagonal: s = mean_n |p_n|^2 [B,1]; L[i,i] = 0.1 (2.0 - s/1000) for all i "
        "(positive iff s < 2000 m^2); L[i,j<i] = 0.001 z_k with z as in fixture-linear. Untrained test fixture."
    )
    meta = metadata(LINEAR_NUM_POINTS, "fixture-negative-diagonal")
    return finish_model(g, "scancov_fixture_negative_diagonal", LINEAR_NUM_POINTS, meta, doc)


def build_nan_output() -> onnx.ModelProto:
    g = GraphBuilder()
    _, z = add_linear_z(g)
    v = add_v_head(g, z)
    lin = add_tril_to_matrix(g, v, "L_linear")
    nan = np.zeros((6, 6), dtype=np.float32)
    nan[0, 0] = np.nan
    g.const("nan_at_00", nan)
    g.op("Add", [lin, "nan_at_00"], "cholesky")
    doc = "fixture-nan: fixture-linear's L plus NaN at (0,0): every output has L[0,0] = NaN. Untrained test fixture."
    meta = metadata(LINEAR_NUM_POINTS, "fixture-nan")
    return finish_model(g, "scancov_fixture_nan", LINEAR_NUM_POINTS, meta, doc)


#: two_part's `baseline_scales.hessian` (read by the evaluation's per_frame_hessian row).
FIXTURE_HESSIAN_SCALE = 4.0


def two_part_metadata(arch: str) -> dict[str, str]:
    """linear's metadata plus the v2 keys: scancov.floor, scancov.loss, scancov.calibration."""
    meta = metadata(LINEAR_NUM_POINTS, arch)
    sigma_out = np.diag(OUTLIER_FACTOR * np.square(DEFAULT_SIGMA) + np.array(FLOOR))
    calibration = {
        "s_t": 1.0,
        "s_r": 1.0,
        "p_logit_offset": 0.0,
        "floor": FLOOR,
        "outlier_covariance": [float(x) for x in sigma_out.reshape(36)],
        "inlier_rule": "fixture: none (untrained)",
        "fitted_on": TRAINED_ON,
        # What a trained model carries for the evaluation's scaled-Hessian row (made up here).
        "baseline_scales": {"hessian": FIXTURE_HESSIAN_SCALE, "fitted_on": TRAINED_ON},
    }
    meta["scancov.floor"] = json.dumps(FLOOR)
    meta["scancov.loss"] = "mixture"
    meta["scancov.calibration"] = json.dumps(calibration, sort_keys=True)
    return meta


def build_two_part(bad: bool = False) -> onnx.ModelProto:
    """linear's cholesky + outlier_probability = Sigmoid(h p_W + p_b) (+ 1.0 when `bad`)."""
    g = GraphBuilder()
    _, z = add_linear_z(g)
    v = add_v_head(g, z)
    add_tril_to_matrix(g, v, "cholesky")
    g.const("p_W", np.array(P_WEIGHTS, dtype=np.float32))
    g.const("p_b", np.array(P_BIAS, dtype=np.float32))
    logit = g.op("Add", [g.op("MatMul", ["h", "p_W"], "h_pW"), "p_b"], "p_logit")
    if bad:
        g.const("bad_p_offset", np.array(BAD_P_OFFSET, dtype=np.float32))
        sig = g.op("Sigmoid", [logit], "p_sigmoid")
        g.op("Add", [sig, "bad_p_offset"], "outlier_probability")
        arch, name = "fixture-bad-probability", "scancov_fixture_bad_probability"
        doc = ("fixture-bad-probability: fixture-two-part's graph with outlier_probability = "
               "sigmoid(h p_W + p_b) + 1.0, in (1, 2): outside [0, 1]. Untrained test fixture.")
    else:
        g.op("Sigmoid", [logit], "outlier_probability")
        arch, name = "fixture-two-part", "scancov_fixture_two_part"
        doc = ("fixture-two-part: cholesky as fixture-linear; outlier_probability = sigmoid(h p_W + "
               "p_b), p_W = [0.01, -0.005, 0.002], p_b = -2. Untrained test fixture.")
    return finish_model(g, name, LINEAR_NUM_POINTS, two_part_metadata(arch), doc, two_part=True)


def prior_metadata(arch: str) -> dict[str, str]:
    """linear's metadata plus the v2 keys of a one-part model (floor, loss = gaussian,
    calibration with null p_logit_offset / outlier_covariance) and scancov.prior."""
    meta = metadata(LINEAR_NUM_POINTS, arch)
    calibration = {
        "s_t": 1.0,
        "s_r": 1.0,
        "p_logit_offset": None,
        "floor": FLOOR,
        "outlier_covariance": None,
        "inlier_rule": "fixture: none (untrained)",
        "fitted_on": TRAINED_ON,
    }
    meta["scancov.floor"] = json.dumps(FLOOR)
    meta["scancov.loss"] = "gaussian"
    meta["scancov.calibration"] = json.dumps(calibration, sort_keys=True)
    meta["scancov.prior"] = PRIOR_METADATA
    return meta


def build_prior_scaled(flat: bool = False) -> onnx.ModelProto:
    """cholesky = 2·scan_prior_cholesky + 0·mean(points²) (points stays a used input).

    ``flat``: the prior input declared [B, 36] and reshaped inside (``prior_flat.onnx``), a valid
    graph whose second input breaks the contract's [B, 6, 6]: the server must refuse to load it."""
    g = GraphBuilder()
    g.const("prior_factor", np.array(PRIOR_FACTOR, dtype=np.float32))
    g.const("zero", np.array(0.0, dtype=np.float32))
    sq = g.op("Mul", ["points", "points"], "points_sq")
    h = g.op("ReduceMean", [sq], "mean_sq", axes=[1, 2], keepdims=1)  # [B,1,1]
    nothing = g.op("Mul", [h, "zero"], "zero_from_points")
    prior = PRIOR_INPUT
    if flat:
        g.const("square", np.array([-1, 6, 6], dtype=np.int64))
        prior = g.op("Reshape", [PRIOR_INPUT, "square"], "prior_square")
    scaled = g.op("Mul", [prior, "prior_factor"], "prior_scaled")
    g.op("Add", [scaled, nothing], "cholesky")
    if flat:
        doc = ("fixture-prior-flat: inputs points [B,256,3], scan_prior_cholesky declared [B,36] "
               "(the contract says [B,6,6]); otherwise prior_scaled. Must not load.")
        return finish_model(g, "scancov_fixture_prior_flat", LINEAR_NUM_POINTS,
                            prior_metadata("fixture-prior-flat"), doc, prior=True,
                            prior_shape=("batch", 36))
    doc = ("fixture-prior-scaled: inputs points [B,256,3], scan_prior_cholesky [B,6,6]; cholesky = "
           "2 scan_prior_cholesky + 0 mean(points^2), so Sigma = 4 P + floor. Untrained test fixture.")
    return finish_model(g, "scancov_fixture_prior_scaled", LINEAR_NUM_POINTS,
                        prior_metadata("fixture-prior-scaled"), doc, prior=True)


def prior_scaled_json() -> dict:
    lp = np.array(PRIOR_EXAMPLE, dtype=np.float32).astype(np.float64)
    l = PRIOR_FACTOR * lp
    sigma = l @ l.T + np.diag(FLOOR)
    return {
        "formula": "cholesky = factor * scan_prior_cholesky (+ 0 * mean(points^2)); Sigma = "
        "cholesky cholesky^T + diag(floor) = factor^2 * P + diag(floor), P = L_p L_p^T",
        "inputs": ["points", PRIOR_INPUT],
        "factor": PRIOR_FACTOR,
        "floor": FLOOR,
        "num_points": LINEAR_NUM_POINTS,
        "prior": PRIOR_METADATA,
        "example": {
            "scan_prior_cholesky": [float(x) for x in lp.reshape(36)],
            "cholesky": [float(x) for x in l.reshape(36)],
            "sigma": [float(x) for x in sigma.reshape(36)],
        },
    }


def two_part_reference(h: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(L [B,6,6], Σ = L Lᵀ + diag(floor) [B,6,6], p [B]) of two_part.onnx in float64 for
    h = mean over points of (x², y², z²) [B,3], from the float32 constants."""
    w, b = linear_weights()
    h = np.asarray(h, dtype=np.float64).reshape(-1, 3)
    z = h @ w.astype(np.float64) + b.astype(np.float64)
    l = np.zeros((len(h), 6, 6))
    for k, (i, j) in enumerate(tril_index()):
        l[:, i, j] = DSCALE[i] * np.logaddexp(0.0, z[:, k]) if i == j else OFFDIAG_SCALE * z[:, k]
    sigma = l @ np.swapaxes(l, -1, -2) + np.diag(FLOOR)
    pw = np.array(P_WEIGHTS, dtype=np.float32).astype(np.float64)
    logit = h @ pw + float(np.float32(P_BIAS))
    return l, sigma, 1.0 / (1.0 + np.exp(-logit))


def two_part_json() -> dict:
    w, b = linear_weights()
    h = np.square(np.array(EXAMPLE_POINT))
    l, sigma, p = two_part_reference(h)
    return {
        "formula": "h = mean over points of (x^2, y^2, z^2) (model input, m^2); z = h W + b; "
        "L[i,i] = dscale[i] softplus(z_k), L[i,j<i] = offdiag_scale z_k (k = i(i+1)/2 + j), as in "
        "linear.json; Sigma = L L^T + diag(floor) (the server adds scancov.floor); "
        "outlier_probability = 1 / (1 + exp(-(h . p_weights + p_bias)))",
        "W": [[float(x) for x in row] for row in w],
        "b": [float(x) for x in b],
        "dscale": DSCALE,
        "offdiag_scale": OFFDIAG_SCALE,
        "p_weights": [float(x) for x in np.array(P_WEIGHTS, dtype=np.float32)],
        "p_bias": float(np.float32(P_BIAS)),
        "floor": FLOOR,
        "num_points": LINEAR_NUM_POINTS,
        "example": {
            "input": f"{LINEAR_NUM_POINTS} copies of the point {EXAMPLE_POINT} (the model input, "
                     "after preprocessing)",
            "h": [float(x) for x in h],
            "cholesky": [float(x) for x in l[0].reshape(36)],
            "sigma": [float(x) for x in sigma[0].reshape(36)],
            "outlier_probability": float(p[0]),
        },
    }


def linear_json() -> dict:
    w, b = linear_weights()
    return {
        "W": [[float(x) for x in row] for row in w],
        "b": [float(x) for x in b],
        "dscale": DSCALE,
        "offdiag_scale": OFFDIAG_SCALE,
        "num_points": LINEAR_NUM_POINTS,
    }


def negative_diagonal_json() -> dict:
    w, b = linear_weights()
    return {
        "threshold_mean_sq_range": 2000,
        "formula": "L[i,i] = diag_scale * (diag_offset - s / diag_divisor), s = mean over points of |p|^2 "
        "(m^2), the same for all i; L[i,j<i] = offdiag_scale * z_k, z = h W + b as in linear.json",
        "diag_scale": NEG_DIAG_SCALE,
        "diag_offset": NEG_DIAG_OFFSET,
        "diag_divisor": NEG_DIAG_DIVISOR,
        "W": [[float(x) for x in row] for row in w],
        "b": [float(x) for x in b],
        "offdiag_scale": OFFDIAG_SCALE,
        "num_points": LINEAR_NUM_POINTS,
    }


def dump_json(obj: dict) -> bytes:
    return (json.dumps(obj, indent=2, sort_keys=False) + "\n").encode("utf-8")


def corrupt_bytes(linear: bytes) -> bytes:
    return linear[: int(len(linear) * 0.4)] + b"\xff" * 64


def fixture_files() -> dict[str, bytes]:
    """File name -> exact bytes, for every committed fixture."""
    linear = serialize(build_linear(metadata(LINEAR_NUM_POINTS, "fixture-linear")))
    wrong_meta = metadata(LINEAR_NUM_POINTS, "fixture-wrong-metadata")
    wrong_meta["scancov.num_points"] = "128"
    return {
        "linear.onnx": linear,
        "linear.json": dump_json(linear_json()),
        "negative_diagonal.onnx": serialize(build_negative_diagonal()),
        "negative_diagonal.json": dump_json(negative_diagonal_json()),
        "nan_output.onnx": serialize(build_nan_output()),
        "wrong_metadata.onnx": serialize(build_linear(wrong_meta, "fixture-wrong-metadata")),
        "missing_metadata.onnx": serialize(build_linear(None, "fixture-missing-metadata")),
        "corrupt.onnx": corrupt_bytes(linear),
        "two_part.onnx": serialize(build_two_part()),
        "two_part.json": dump_json(two_part_json()),
        "bad_probability.onnx": serialize(build_two_part(bad=True)),
        "prior_scaled.onnx": serialize(build_prior_scaled()),
        "prior_scaled.json": dump_json(prior_scaled_json()),
        "prior_flat.onnx": serialize(build_prior_scaled(flat=True)),
    }


def write_fixtures(out_dir: Path) -> dict[str, Path]:
    out_dir.mkdir(parents=True, exist_ok=True)
    written = {}
    for name, data in fixture_files().items():
        path = out_dir / name
        path.write_bytes(data)
        written[name] = path
    return written


# --------------------------------------------------------------------------- pointnet


def build_pointnet(
    num_points: int,
    voxel_size: str = "0.0",
    sampling: str = "fps",
    max_range: str = "80",
    seed: int = 0,
    scenario: str = "localization",
    width: int = 1024,
) -> onnx.ModelProto:
    """PointNet-size model with seeded random He-initialised weights (never trained).

    per point: 3 -> 64 -> 128 -> width (MatMul + Add + Relu on [B,N,C]; width 1024 is
    the classic PointNet); ReduceMax over N -> [B,width]; width -> 512 -> 256 (Relu);
    256 -> 21 (weights He * 0.01, no activation) -> shared head.  Biases are zero.
    """
    rng = np.random.default_rng(seed)
    g = GraphBuilder()

    def dense(x: str, name: str, fan_in: int, fan_out: int, relu: bool, scale: float = 1.0) -> str:
        w = (rng.standard_normal((fan_in, fan_out)) * math.sqrt(2.0 / fan_in) * scale).astype(np.float32)
        g.const(f"{name}_W", w)
        g.const(f"{name}_b", np.zeros(fan_out, dtype=np.float32))
        y = g.op("MatMul", [x, f"{name}_W"], f"{name}_mm")
        y = g.op("Add", [y, f"{name}_b"], f"{name}_lin" if relu else f"{name}_out")
        if relu:
            y = g.op("Relu", [y], f"{name}_out")
        return y

    x = "points"
    for idx, (cin, cout) in enumerate([(3, 64), (64, 128), (128, width)]):
        x = dense(x, f"pp{idx}", cin, cout, relu=True)
    x = g.op("ReduceMax", [x], "global_feature", axes=[1], keepdims=0)
    x = dense(x, "fc0", width, 512, relu=True)
    x = dense(x, "fc1", 512, 256, relu=True)
    z = dense(x, "fc2", 256, NUM_TRIL, relu=False, scale=0.01)
    v = add_v_head(g, z)
    add_tril_to_matrix(g, v, "cholesky")
    meta = metadata(
        num_points,
        "fixture-pointnet-random",
        voxel_size=voxel_size,
        sampling=sampling,
        max_range=max_range,
        scenario=scenario,
    )
    doc = f"fixture-pointnet-random (seed {seed}): random He-initialised PointNet, never trained; load tests only."
    return finish_model(g, "scancov_fixture_pointnet_random", num_points, meta, doc)


# --------------------------------------------------------------------------- CLI


def _float_str(text: str) -> str:
    try:
        value = float(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from exc
    if not math.isfinite(value) or value < 0:
        raise argparse.ArgumentTypeError(f"must be finite and >= 0: {text!r}")
    return text


def _positive_int(text: str) -> int:
    value = int(text)
    if value <= 0:
        raise argparse.ArgumentTypeError(f"must be > 0: {text!r}")
    return value


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m scancov_train.fixtures",
        description="Write untrained ONNX test-fixture models (never trained models).",
    )
    sub = parser.add_subparsers(dest="command", required=True)

    p_fix = sub.add_parser("fixtures", help="write the committed fixtures")
    p_fix.add_argument("--out-dir", type=Path, default=DEFAULT_OUT_DIR, help="default: %(default)s (relative to cwd)")

    p_pn = sub.add_parser("pointnet", help="write a random PointNet-size model for load tests")
    p_pn.add_argument("--out", type=Path, required=True)
    p_pn.add_argument("--num-points", type=_positive_int, required=True)
    p_pn.add_argument("--voxel-size", type=_float_str, default="0.0")
    p_pn.add_argument("--sampling", choices=["fps", "random"], default="fps")
    p_pn.add_argument("--max-range", type=_float_str, default="80")
    p_pn.add_argument("--seed", type=int, default=0)
    p_pn.add_argument("--scenario", default="localization")
    p_pn.add_argument("--width", type=_positive_int, default=1024,
                      help="global feature width (default: %(default)s, the classic PointNet)")

    args = parser.parse_args(argv)
    if args.command == "fixtures":
        for name, path in write_fixtures(args.out_dir).items():
            print(f"{path}  {path.stat().st_size} bytes")
    else:
        model = build_pointnet(
            args.num_points,
            voxel_size=args.voxel_size,
            sampling=args.sampling,
            max_range=args.max_range,
            seed=args.seed,
            scenario=args.scenario,
            width=args.width,
        )
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_bytes(serialize(model))
        print(f"{args.out}  {args.out.stat().st_size} bytes")
    return 0


if __name__ == "__main__":
    sys.exit(main())
