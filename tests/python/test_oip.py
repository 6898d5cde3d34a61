"""The Open Inference Protocol checked with Triton's own client (issue 18): `tritonclient[grpc,http]`
from PyPI against a real `scancov serve` with API keys. Health, metadata, config, the repository
extension, inference on a real riverside02 scan over both protocols (binary tensors and JSON
data) equal to scancov's own Predict bit for bit, the curl-style raw REST predict, and errors
(unknown model, wrong datatype or shape, missing key, a predict key unloading) as OIP errors."""

import json
import os
import urllib.error
import urllib.request
from pathlib import Path

import grpc
import numpy as np
import pytest

from support import add_key, serve

tritonclient = pytest.importorskip("tritonclient")
import tritonclient.grpc as tgrpc  # noqa: E402
import tritonclient.http as thttp  # noqa: E402
from tritonclient.utils import InferenceServerException  # noqa: E402

MODEL = "localization"


def real_scan():
    """riverside02 frame 100 as float32 (N, 4) xyzi, or a skip without the real data."""
    root = os.environ.get("SCANCOV_REAL_DATA")
    if not root:
        pytest.skip("SCANCOV_REAL_DATA is not set")
    raw = (Path(root) / "riverside02" / "scans" / "000100.pcd").read_bytes()
    marker = b"DATA binary\n"
    header = raw[: raw.index(marker)].decode()
    assert "FIELDS x y z intensity" in header and "TYPE F F F F" in header, header
    body = raw[raw.index(marker) + len(marker):]
    return np.frombuffer(body, dtype="<f4").reshape(-1, 4).copy()


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    work = tmp_path_factory.mktemp("oip")
    (work / "data").mkdir()
    keys = work / "keys.txt"
    admin = add_key(keys, "admin", "ops")
    predict = add_key(keys, "predict", "vehicle")
    served = serve(work, "--data-root", str(work / "data"), "--workers", "0", "--api-keys",
                   str(keys))
    yield served, admin, predict
    served.stop()


def auth(key):
    return {"authorization": f"Bearer {key}"}


def own_predict(pb, served, key, scan):
    """scancov.v1.CovarianceService/Predict on the same scan: its covariance as float64 (6, 6)."""
    C = pb.covariance_pb2
    with grpc.insecure_channel(served.grpc) as ch:
        stub = pb.covariance_pb2_grpc.CovarianceServiceStub(ch)
        r = stub.Predict(C.PredictRequest(
            model=MODEL, scan=C.Scan(data=scan.tobytes(), layout=C.POINT_LAYOUT_XYZI),
            skip_scan_diagnostics=True), metadata=list(auth(key).items()), timeout=60)
    return np.array(r.covariance, dtype=np.float64).reshape(6, 6)


def test_health_and_metadata_over_both_protocols(server):
    served, _, predict = server
    h = thttp.InferenceServerClient(url=served.http)
    g = tgrpc.InferenceServerClient(url=served.grpc)
    # Health needs no key.
    assert h.is_server_live() and h.is_server_ready() and h.is_model_ready(MODEL)
    assert g.is_server_live() and g.is_server_ready() and g.is_model_ready(MODEL)
    for meta in (h.get_model_metadata(MODEL, headers=auth(predict)),
                 g.get_model_metadata(MODEL, headers=auth(predict), as_json=True)):
        assert meta["name"] == MODEL and meta["platform"] == "onnxruntime_onnx"
        inputs = {t["name"]: t for t in meta["inputs"]}
        assert inputs["points"]["datatype"] == "FP32"
        assert inputs["pose"]["datatype"] == "FP64"
        assert [int(d) for d in inputs["pose"]["shape"]] == [1, 7]
        outputs = {t["name"]: t for t in meta["outputs"]}
        assert [int(d) for d in outputs["covariance"]["shape"]] == [1, 6, 6]
        assert outputs["covariance"]["datatype"] == "FP64"
        assert meta["versions"]
    rest_meta = h.get_model_metadata(MODEL, headers=auth(predict))
    assert len(rest_meta["parameters"]["scancov.sha256"]) == 64
    config = g.get_model_config(MODEL, headers=auth(predict), as_json=True)["config"]
    assert config["name"] == MODEL
    assert config["parameters"]["scancov.sha256"]["string_value"] == \
        rest_meta["parameters"]["scancov.sha256"]
    assert json.loads(config["parameters"]["scancov.floor"]["string_value"])
    server_meta = h.get_server_metadata(headers=auth(predict))
    assert server_meta["name"] == "scancov"
    assert "model_repository" in server_meta["extensions"]


def test_infer_equals_predict_bit_for_bit(pb, server):
    served, _, predict = server
    scan = real_scan()
    want = own_predict(pb, served, predict, scan)
    assert np.all(np.linalg.eigvalsh(want) > 0)

    h = thttp.InferenceServerClient(url=served.http)
    g = tgrpc.InferenceServerClient(url=served.grpc)
    got = {}
    # REST, binary tensor data (tritonclient's default), no outputs named.
    x = thttp.InferInput("points", [1, *scan.shape], "FP32")
    x.set_data_from_numpy(scan[None])
    got["rest binary"] = h.infer(MODEL, [x], headers=auth(predict)).as_numpy("covariance")
    # REST, the JSON data form both ways.
    x = thttp.InferInput("points", [1, *scan.shape], "FP32")
    x.set_data_from_numpy(scan[None], binary_data=False)
    out = thttp.InferRequestedOutput("covariance", binary_data=False)
    r = h.infer(MODEL, [x], outputs=[out], headers=auth(predict))
    assert r.get_response()["outputs"][0].get("data") is not None
    got["rest json"] = r.as_numpy("covariance")
    # gRPC, raw_input_contents.
    x = tgrpc.InferInput("points", [1, *scan.shape], "FP32")
    x.set_data_from_numpy(scan[None])
    r = g.infer(MODEL, [x], headers=auth(predict))
    got["grpc"] = r.as_numpy("covariance")
    assert r.get_response().model_name == MODEL
    for how, c in got.items():
        assert c.dtype == np.float64 and c.shape == (1, 6, 6), how
        assert np.array_equal(c[0], want), f"{how}: {c[0]} vs {want}"

    # The curl walk-through: raw bytes in, `scancov predict --json`'s JSON out.
    req = urllib.request.Request(
        f"http://{served.http}/v1/models/{MODEL}/predict?layout=xyzi", data=scan.tobytes(),
        headers={"content-type": "application/octet-stream", **auth(predict)})
    with urllib.request.urlopen(req, timeout=60) as resp:
        body = json.loads(resp.read())
    assert np.array_equal(np.array(body["covariance"]), want)
    assert body["model"]["name"] == MODEL and body["points_used"] > 0
    assert body["counts"]["input"] == len(scan)


def test_pose_gives_world_axes_and_big_scans_fit(server):
    served, _, predict = server
    scan = real_scan()
    h = thttp.InferenceServerClient(url=served.http)
    # 90° about z: the world-axes covariance is B Σ Bᵀ with B = blockdiag(R, R).
    s = np.sqrt(0.5)
    pose = np.array([[1.0, 2.0, 0.5, 0.0, 0.0, s, s]])
    x = thttp.InferInput("points", [1, *scan.shape], "FP32")
    x.set_data_from_numpy(scan[None])
    p = thttp.InferInput("pose", [1, 7], "FP64")
    p.set_data_from_numpy(pose)
    r = h.infer(MODEL, [x, p], headers=auth(predict))
    sigma, world = r.as_numpy("covariance")[0], r.as_numpy("covariance_world_axes")[0]
    R = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    B = np.kron(np.eye(2), R)
    assert np.allclose(world, B @ sigma @ B.T, rtol=1e-9, atol=1e-15)
    # A 120k-point scan as JSON is 3-4 MB: over the 1 MiB limit of the other REST routes.
    rng = np.random.default_rng(1)
    big = np.concatenate([scan + rng.normal(0, 0.01, scan.shape).astype("<f4")
                          for _ in range(9)])
    assert len(big) >= 120_000
    x = thttp.InferInput("points", [1, *big.shape], "FP32")
    x.set_data_from_numpy(big[None], binary_data=False)
    out = thttp.InferRequestedOutput("covariance", binary_data=False)
    c = h.infer(MODEL, [x], outputs=[out], headers=auth(predict)).as_numpy("covariance")[0]
    assert np.all(np.linalg.eigvalsh(c) > 0)


def expect_error(call, *words):
    with pytest.raises(InferenceServerException) as e:
        call()
    text = str(e.value)
    for w in words:
        assert w in text, text
    return e.value


def test_errors_are_oip_errors(server):
    served, _, predict = server
    scan = real_scan()[:2000]
    for client in (thttp, tgrpc):
        url = served.http if client is thttp else served.grpc
        c = client.InferenceServerClient(url=url)
        x = client.InferInput("points", [1, *scan.shape], "FP32")
        x.set_data_from_numpy(scan[None])
        expect_error(lambda: c.infer("nope", [x], headers=auth(predict)), "unknown model `nope`")
        wrong = client.InferInput("points", [1, *scan.shape], "FP64")
        wrong.set_data_from_numpy(scan[None].astype(np.float64))
        expect_error(lambda: c.infer(MODEL, [wrong], headers=auth(predict)), "must be FP32")
        flat = client.InferInput("points", list(scan.shape), "FP32")
        flat.set_data_from_numpy(scan)
        expect_error(lambda: c.infer(MODEL, [flat], headers=auth(predict)), "[1, P, 3]")
        other = client.InferInput("colour", [1, 3], "FP32")
        other.set_data_from_numpy(np.zeros((1, 3), dtype=np.float32))
        expect_error(lambda: c.infer(MODEL, [x, other], headers=auth(predict)), "no input `colour`")
        # No key: refused, and health still answers.
        expect_error(lambda: c.infer(MODEL, [x]), "Bearer")
        assert c.is_server_live()
        expect_error(lambda: c.get_model_metadata("nope", headers=auth(predict)), "unknown model")
    # The REST error body is the protocol's {"error": "<message>"}.
    req = urllib.request.Request(f"http://{served.http}/v2/models/nope", headers=auth(predict))
    with pytest.raises(urllib.error.HTTPError) as e:
        urllib.request.urlopen(req, timeout=10)
    assert e.value.code == 404
    body = json.loads(e.value.read())
    assert isinstance(body["error"], str) and "unknown model" in body["error"]


def test_repository_extension_unloads_and_loads(server):
    served, admin, predict = server
    for client in (thttp, tgrpc):
        url = served.http if client is thttp else served.grpc
        c = client.InferenceServerClient(url=url)
        index = c.get_model_repository_index(headers=auth(predict))
        if client is tgrpc:
            index = [{"name": m.name, "version": m.version, "state": m.state}
                     for m in index.models]
        ready = {m["name"] for m in index if m["state"] == "READY"}
        assert {"localization", "slam"} <= ready, index
        # A predict key may not unload; an admin key may.
        expect_error(lambda: c.unload_model("slam", headers=auth(predict)), "admin")
        c.unload_model("slam", headers=auth(admin))
        assert not c.is_model_ready("slam")
        assert not c.is_server_ready()
        x = client.InferInput("points", [1, 500, 3], "FP32")
        x.set_data_from_numpy(np.random.default_rng(0).normal(0, 5, (1, 500, 3)).astype("<f4"))
        expect_error(lambda: c.infer("slam", [x], headers=auth(predict)), "unloaded")
        c.load_model("slam", headers=auth(admin))
        assert c.is_model_ready("slam") and c.is_server_ready()
        r = c.infer("slam", [x], headers=auth(predict))
        assert r.as_numpy("covariance").shape == (1, 6, 6)
