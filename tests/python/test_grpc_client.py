"""The gRPC contract checked from outside Rust: stubs generated from proto/ with grpcio-tools when
`make test` installs the Python client (clients/python), a real `scancov serve` (the release binary `make test` builds) on free ports, and only
the typed proto fields read — no JSON parser. Run by `make test` (issue 14)."""

import os
import sys
import time
from pathlib import Path

import pytest

from support import serve, simulate


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    """`scancov serve` with the shipped models and a 3-frame simulated sequence `urban`."""
    work = tmp_path_factory.mktemp("server")
    data = simulate(work, frames=3, seed=1)
    served = serve(work, "--data-root", str(data))
    yield served.grpc
    served.stop()


@pytest.fixture(scope="module")
def channel(server):
    import grpc

    with grpc.insecure_channel(server, options=[("grpc.max_receive_message_length", 64 << 20)]) as ch:
        grpc.channel_ready_future(ch).result(timeout=10)
        yield ch


def test_labelling_job_and_labels_are_typed(pb, channel):
    L, T = pb.labelling_pb2, pb.types_pb2
    stub = pb.labelling_pb2_grpc.LabellingServiceStub(channel)
    spec = L.LabellingSpec(sequence="urban", scenario_enum=T.SCENARIO_SLAM, frame_start=1,
                           frame_end=3, stride=1, samples=3, seed=5)
    job = stub.SubmitJob(L.SubmitJobRequest(labelling=spec))
    assert job.job_kind == T.JOB_KIND_LABELLING
    assert job.job_state in (T.JOB_STATE_QUEUED, T.JOB_STATE_RUNNING)
    assert job.WhichOneof("resolved") == "labelling"
    resolved = job.labelling
    assert (resolved.sequence, resolved.frame_start, resolved.frame_end) == ("urban", 1, 3)
    assert resolved.label.scenario == T.SCENARIO_SLAM
    assert (resolved.label.samples, resolved.label.seed) == (3, 5)
    assert (resolved.label.previous_scans, resolved.label.next_scans) == (10, 0)
    assert len(resolved.label.sigma) == 6
    assert resolved.label.icp.kernel.kind == T.RobustKernel.KIND_NONE

    states = [u.job_state for u in stub.WatchJob(L.WatchJobRequest(id=job.id), timeout=300)]
    assert states[-1] == T.JOB_STATE_SUCCEEDED, states

    labels = stub.ListLabels(L.ListLabelsRequest(job_id=job.id, include_samples=True)).labels
    assert [l.frame for l in labels] == [1, 2]
    for label in labels:
        assert label.scenario_enum == T.SCENARIO_SLAM
        assert len(label.covariance) == 36 and all(label.covariance[i * 7] > 0 for i in range(6))
        assert len(label.sample_values) == 3 * 6
        assert len(label.mean) == 6
        assert len(label.stats.runs) == 3
        assert all(r.iterations >= 1 for r in label.stats.runs)
        # slam: the scans before the frame (fewer than 10 of them here).
        assert label.stats.window.scans == label.frame
        assert label.stats.map_points > 0 and label.stats.timings.icp > 0
        assert label.label_spec.samples == 3


def test_models_report_typed_status(pb, channel):
    C = pb.covariance_pb2
    stub = pb.covariance_pb2_grpc.CovarianceServiceStub(channel)
    models = {m.name: m for m in stub.ListModels(C.ListModelsRequest()).models}
    assert {"localization", "slam"} <= set(models)
    for m in models.values():
        assert m.ready
        assert m.HasField("serving") and m.serving.version == m.serving_version
        assert len(m.serving.sha256) == 64
        assert m.serving.preprocess.num_points > 0
        assert m.serving.label_spec.samples >= 2
        assert m.HasField("counters")
        serving = [v for v in m.versions if v.version == m.serving_version]
        assert serving[0].version_state == C.MODEL_VERSION_STATE_SERVING


def test_filter_runs_are_typed(pb, channel):
    F, T = pb.filter_pb2, pb.types_pb2
    stub = pb.filter_pb2_grpc.FilterServiceStub(channel)
    n = 20
    poses = [F.Matrix(values=[1, 0, 0, 0.5 * k, 0, 1, 0, 0, 0, 0, 1, 0]) for k in range(n)]
    cov = [0.0] * 36
    for i in range(6):
        cov[i * 7] = 1e-4 if i < 3 else 1e-6
    request = F.FilterRequest(
        times=[0.1 * k for k in range(n)], poses=poses,
        covariances=F.Covariances(covariances=[F.Matrix(values=cov) for _ in range(n)]),
        run_modes=[T.RUN_MODE_FIXED, T.RUN_MODE_PER_FRAME])
    answer = stub.FilterTrajectory(request)
    assert [r.run_mode for r in answer.runs] == [T.RUN_MODE_FIXED, T.RUN_MODE_PER_FRAME]
    for run in answer.runs:
        assert len(run.poses) == n
        assert run.gated_frames == sum(p.gated for p in run.poses)
        assert abs(run.poses[-1].pose[3] - 0.5 * (n - 1)) < 0.05
    assert len(answer.fixed_covariance) == 36
