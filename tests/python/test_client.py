"""The Python client (clients/python, installed by `make test`) against a live `scancov serve`:
predict from an array and from a file, predict_many in order, a labelling job followed with a
progress bar to its labels as arrays, the EKF, an evaluation, and errors as ScancovError."""

import io

import numpy as np
import pytest

from support import add_key, serve, simulate

scancov = pytest.importorskip("scancov")


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    work = tmp_path_factory.mktemp("client")
    data = simulate(work, frames=12, seed=3)
    keys = work / "keys.txt"
    key = add_key(keys, "admin", "client")
    served = serve(work, "--data-root", str(data), "--api-keys", str(keys))
    yield served, key, data / "urban"
    served.stop()


@pytest.fixture(scope="module")
def client(server):
    served, key, _ = server
    with scancov.Client(served.grpc, api_key=key) as c:
        yield c


def test_predict_from_array_file_and_stream(server, client):
    _, _, seq = server
    path = seq / "velodyne" / "000004.bin"
    p = client.predict(path)
    assert p.covariance.shape == (6, 6) and p.covariance.dtype == np.float64
    assert np.all(np.linalg.eigvalsh(p.covariance) > 0)
    assert p.model == "localization" and p.version >= 1 and len(p.sha256) == 64
    assert p.points_used > 0 and p.timings.total > 0
    # The array path sends the same bytes: the same answer, bit for bit.
    points = np.fromfile(path, dtype="<f4").reshape(-1, 4)
    assert np.array_equal(client.predict(points).covariance, p.covariance)
    # x y z only, and a pose: the world-axes covariance is B Σ Bᵀ.
    s = np.sqrt(0.5)
    q = client.predict(points[:, :3], pose=[0, 0, 0, 0, 0, s, s])
    R = np.array([[0.0, -1, 0], [1, 0, 0], [0, 0, 1]])
    B = np.kron(np.eye(2), R)
    assert np.allclose(q.covariance_world_axes, B @ q.covariance @ B.T, rtol=1e-9, atol=1e-15)
    # The same pose as a matrix.
    T = np.eye(4)
    T[:3, :3] = R
    r = client.predict(points[:, :3], pose=T)
    assert np.allclose(r.covariance_world_axes, q.covariance_world_axes, rtol=1e-9, atol=1e-15)
    # Many scans over one stream, answered in the order given (batched with each other, so equal
    # to single requests to float rounding: the model runs on batches of another size).
    frames = [seq / "velodyne" / f"{k:06d}.bin" for k in range(6)]
    many = list(client.predict_many(frames))
    assert len(many) == 6
    singles = [client.predict(f).covariance for f in frames]
    for k, m in enumerate(many):
        error = [np.abs(m.covariance - s).max() / np.abs(s).max() for s in singles]
        assert error[k] < 1e-4 and int(np.argmin(error)) == k, (k, error)


def test_labelling_job_with_progress_and_labels(client):
    job = client.submit_labelling("urban", scenario="slam", frame_start=2, frame_end=5,
                                  stride=1, samples=4, seed=1)
    out = io.StringIO()
    final = client.wait(job, progress=True, timeout=300, stream=out)
    assert final.progress.done == final.progress.total == 3
    lines = out.getvalue().splitlines()
    assert lines and f"job {job}" in lines[-1] and "3/3 succeeded" in lines[-1], lines
    labels = client.labels(job, samples=True)
    assert labels.frames.tolist() == [2, 3, 4]
    assert labels.covariances.shape == (3, 6, 6) and labels.means.shape == (3, 6)
    assert labels.samples.shape == (3, 4, 6)
    for y in labels.covariances:
        assert np.allclose(y, y.T) and np.all(np.diag(y) > 0)


def test_the_icp_preset_reaches_the_label_spec(client):
    job = client.submit_labelling("urban", scenario="slam", frame_start=2, frame_end=3,
                                  samples=2, icp_preset="accurate")
    label = client.job(job).labelling.label
    assert label.map_surface_variation == pytest.approx(0.03)
    assert label.icp.max_correspondence_distance == 1.0 and label.icp.kernel.parameter == 0.1
    plain = client.job(client.submit_labelling("urban", scenario="slam", frame_start=2,
                                               frame_end=3, samples=2)).labelling.label
    assert plain.map_surface_variation == pytest.approx(0.1) and plain.icp.kernel.parameter == 0
    with pytest.raises(scancov.ScancovError) as e:
        client.submit_labelling("urban", scenario="slam", icp_preset="fast")
    assert e.value.code == "INVALID_ARGUMENT" and "unknown ICP preset `fast`" in e.value.message
    client.wait(job, timeout=300)


def test_filter_and_evaluate(server, client):
    _, _, seq = server
    rows = np.loadtxt(seq / "poses.txt").reshape(-1, 3, 4)
    times = np.loadtxt(seq / "times.txt")
    covs = np.repeat((np.eye(6) * 1e-4)[None], len(rows), axis=0)
    runs = client.filter(times, rows, covariances=covs)
    assert set(runs) == {"per_frame", "fixed"}
    assert runs["per_frame"].poses.shape == (len(rows), 3, 4)
    assert runs["per_frame"].covariances.shape == (len(rows), 6, 6)
    predicted = client.filter(times, rows, model="localization", sequence="urban")
    assert predicted["per_frame"].poses.shape == (len(rows), 3, 4)
    result = client.evaluate("urban", window=5, timeout=600)
    assert result.ListFields(), "an empty evaluation result"


def test_errors_are_scancov_errors(server, client):
    served, _, _ = server
    points = np.random.default_rng(0).normal(0, 5, (500, 3)).astype("<f4")
    with pytest.raises(scancov.ScancovError) as e:
        client.predict(points, model="nope")
    assert e.value.code == "NOT_FOUND" and "nope" in e.value.message
    with pytest.raises(scancov.ScancovError) as e:
        client.predict(points[:10])
    assert e.value.code == "INVALID_ARGUMENT"
    with pytest.raises(ValueError):
        client.predict(np.zeros((5, 7)))
    with pytest.raises(ValueError):
        client.predict("scan.las")
    with scancov.Client(served.grpc) as anonymous, pytest.raises(scancov.ScancovError) as e:
        anonymous.predict(points)
    assert e.value.code == "UNAUTHENTICATED"
    with pytest.raises(scancov.ScancovError) as e:
        client.wait(10_000, timeout=10)
    assert e.value.code == "NOT_FOUND"
