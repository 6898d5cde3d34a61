"""The scancov gRPC client: covariances, labelling jobs, labels, evaluations and the EKF."""

from __future__ import annotations

import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Iterable, Iterator, Optional, Sequence, TextIO, Union

import grpc
import numpy as np

from scancov.v1 import covariance_pb2 as C
from scancov.v1 import covariance_pb2_grpc as C_grpc
from scancov.v1 import evaluation_pb2 as E
from scancov.v1 import evaluation_pb2_grpc as E_grpc
from scancov.v1 import filter_pb2 as F
from scancov.v1 import filter_pb2_grpc as F_grpc
from scancov.v1 import labelling_pb2 as L
from scancov.v1 import labelling_pb2_grpc as L_grpc
from scancov.v1 import types_pb2 as T

from .scans import read_scan

Points = Union[np.ndarray, str, Path]

_DONE = {T.JOB_STATE_SUCCEEDED, T.JOB_STATE_FAILED, T.JOB_STATE_CANCELLED}
_SCENARIOS = {"localization": T.SCENARIO_LOCALIZATION, "slam": T.SCENARIO_SLAM}


class ScancovError(RuntimeError):
    """A call the server refused or that failed: `code` is the gRPC status name."""

    def __init__(self, code: str, message: str):
        super().__init__(f"{code}: {message}")
        self.code, self.message = code, message


def _call(fn, *args, **kwargs):
    try:
        return fn(*args, **kwargs)
    except grpc.RpcError as e:
        raise ScancovError(e.code().name, e.details() or "") from None


@dataclass(frozen=True)
class Timings:
    """Milliseconds spent on the server."""

    preprocess: float
    queue: float
    inference: float
    total: float


@dataclass(frozen=True)
class Prediction:
    """One scan's predicted covariance of the ICP registration error."""

    #: (6, 6) float64, sensor frame, tangent order x y z roll pitch yaw (m², rad²).
    covariance: np.ndarray
    #: (6, 6) in world axes at the request's pose, when one was given.
    covariance_world_axes: Optional[np.ndarray]
    #: p of a two-part model (the chance ICP ends in another basin), else None.
    outlier_probability: Optional[float]
    model: str
    version: int
    sha256: str
    points_used: int
    timings: Timings
    request_id: str = ""


@dataclass(frozen=True)
class Labels:
    """A labelling job's labels as arrays, one row per frame (ascending)."""

    frames: np.ndarray  # (N,) int64
    covariances: np.ndarray  # (N, 6, 6) the Monte Carlo labels Y_k
    hessian_covariances: np.ndarray  # (N, 6, 6) the σ̂²H⁻¹ baseline
    means: np.ndarray  # (N, 6)
    converged_fraction: np.ndarray  # (N,)
    #: (N, n, 6) the samples ξ_i, when asked for (`labels(…, samples=True)`), else None.
    samples: Optional[np.ndarray]


@dataclass(frozen=True)
class FilteredRun:
    """One EKF run: filtered poses (N, 3, 4), covariances (N, 6, 6), NIS per frame."""

    mode: str
    times: np.ndarray
    poses: np.ndarray
    covariances: np.ndarray
    nis: np.ndarray
    mean_nis: float


def _matrix(values: Sequence[float], rows: int, cols: int) -> np.ndarray:
    return np.asarray(values, dtype=np.float64).reshape(rows, cols)


def _pose(pose) -> C.Pose:
    """A Pose from `[tx, ty, tz, qx, qy, qz, qw]` or a 4×4 / 3×4 matrix."""
    p = np.asarray(pose, dtype=np.float64)
    if p.shape == (7,):
        x, y, z, qx, qy, qz, qw = p
        return C.Pose(x=x, y=y, z=z, qx=qx, qy=qy, qz=qz, qw=qw)
    if p.shape in ((4, 4), (3, 4)):
        r, t = p[:3, :3], p[:3, 3]
        # Shepperd's method: the quaternion of a rotation matrix.
        tr = np.trace(r)
        if tr > 0:
            s = 2.0 * np.sqrt(tr + 1.0)
            q = [(r[2, 1] - r[1, 2]) / s, (r[0, 2] - r[2, 0]) / s, (r[1, 0] - r[0, 1]) / s, s / 4]
        else:
            i = int(np.argmax(np.diag(r)))
            j, k = (i + 1) % 3, (i + 2) % 3
            s = 2.0 * np.sqrt(1.0 + r[i, i] - r[j, j] - r[k, k])
            q = [0.0, 0.0, 0.0, (r[k, j] - r[j, k]) / s]
            q[i], q[j], q[k] = s / 4, (r[j, i] + r[i, j]) / s, (r[k, i] + r[i, k]) / s
        return C.Pose(x=t[0], y=t[1], z=t[2], qx=q[0], qy=q[1], qz=q[2], qw=q[3])
    raise ValueError(f"pose must be [tx, ty, tz, qx, qy, qz, qw] or a 4x4 / 3x4 matrix, got shape {p.shape}")


def _scan(points: Points) -> C.Scan:
    cloud = read_scan(points) if isinstance(points, (str, Path)) else np.asarray(points)
    if cloud.ndim != 2 or cloud.shape[1] not in (3, 4):
        raise ValueError(f"points must be an (N, 3) or (N, 4) array, got shape {cloud.shape}")
    layout = C.POINT_LAYOUT_XYZ if cloud.shape[1] == 3 else C.POINT_LAYOUT_XYZI
    return C.Scan(data=np.ascontiguousarray(cloud, dtype="<f4").tobytes(), layout=layout)


def _prediction(r) -> Prediction:
    world = _matrix(r.covariance_world_axes, 6, 6) if len(r.covariance_world_axes) == 36 else None
    t = r.timings
    return Prediction(
        covariance=_matrix(r.covariance, 6, 6),
        covariance_world_axes=world,
        outlier_probability=r.outlier_probability if r.HasField("outlier_probability") else None,
        model=r.model.name, version=r.model.version, sha256=r.model.sha256,
        points_used=r.points_used,
        timings=Timings(t.preprocess_ms, t.queue_ms, t.inference_ms, t.total_ms),
        request_id=r.request_id)


class _Progress:
    """A one-line progress bar on a terminal stream (plain lines elsewhere)."""

    def __init__(self, stream: TextIO, what: str):
        self.stream, self.what = stream, what
        self.tty = hasattr(stream, "isatty") and stream.isatty()
        self.last = None

    def show(self, job) -> None:
        p = job.progress
        state = T.JobState.Name(job.job_state).removeprefix("JOB_STATE_").lower()
        total = max(p.total, 1)
        width = 30
        filled = int(width * p.done / total)
        eta = f", ETA {p.eta_seconds:.0f} s" if p.HasField("eta_seconds") else ""
        line = (f"{self.what} {job.id} [{'#' * filled}{'.' * (width - filled)}] "
                f"{p.done}/{p.total} {state}{eta}")
        if line == self.last:
            return
        self.last = line
        if self.tty:
            self.stream.write("\r" + line)
        else:
            self.stream.write(line + "\n")
        self.stream.flush()

    def close(self) -> None:
        if self.tty and self.last is not None:
            self.stream.write("\n")
            self.stream.flush()


class Client:
    """A connection to a scancov server's gRPC port.

    >>> import scancov
    >>> c = scancov.Client("localhost:50051", api_key=None)
    >>> p = c.predict("scan.bin")          # or an (N, 3) / (N, 4) float array
    >>> p.covariance.shape
    (6, 6)
    """

    def __init__(self, addr: str = "localhost:50051", api_key: Optional[str] = None,
                 timeout: float = 60.0, max_message_bytes: int = 64 << 20):
        options = [("grpc.max_receive_message_length", max_message_bytes),
                   ("grpc.max_send_message_length", max_message_bytes)]
        self._channel = grpc.insecure_channel(addr, options=options)
        self._metadata = [("authorization", f"Bearer {api_key}")] if api_key else []
        self.timeout = timeout
        self._cov = C_grpc.CovarianceServiceStub(self._channel)
        self._jobs = L_grpc.LabellingServiceStub(self._channel)
        self._eval = E_grpc.EvaluationServiceStub(self._channel)
        self._filter = F_grpc.FilterServiceStub(self._channel)

    def close(self) -> None:
        self._channel.close()

    def __enter__(self) -> "Client":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def _kw(self, timeout: Optional[float] = None) -> dict:
        return {"metadata": self._metadata, "timeout": timeout or self.timeout}

    # Covariances.

    def predict(self, points: Points, model: str = "", pose=None) -> Prediction:
        """The covariance of one scan: an (N, 3) / (N, 4) float array (x y z [intensity], sensor
        frame, metres) or a path to a `.bin` (KITTI), `.npy` or `.pcd` (ascii / binary) file. With
        `pose` (`[tx, ty, tz, qx, qy, qz, qw]` or a 4×4 matrix, world_from_sensor) the answer also
        has the covariance in world axes. `model` empty: the server's default."""
        request = C.PredictRequest(model=model, scan=_scan(points), skip_scan_diagnostics=True)
        if pose is not None:
            request.pose.CopyFrom(_pose(pose))
        return _prediction(_call(self._cov.Predict, request, **self._kw()))

    def predict_many(self, scans: Iterable[Points], model: str = "") -> Iterator[Prediction]:
        """Predictions for many scans over one PredictStream, in the order given (the server
        answers in completion order; this reorders). A scan the server refuses raises
        ScancovError when its turn comes."""
        def requests():
            for i, points in enumerate(scans):
                yield C.PredictRequest(model=model, scan=_scan(points), request_id=str(i),
                                       skip_scan_diagnostics=True)

        pending, following = {}, 0
        stream = self._cov.PredictStream(requests(), metadata=self._metadata)
        try:
            for r in stream:
                pending[int(r.request_id)] = r
                while following in pending:
                    r = pending.pop(following)
                    following += 1
                    if r.WhichOneof("result") == "error":
                        raise ScancovError(r.error.code, r.error.message)
                    yield _prediction(r.prediction)
        except grpc.RpcError as e:
            raise ScancovError(e.code().name, e.details() or "") from None

    def models(self) -> list:
        """Every model name with its state (the ModelStatus messages)."""
        return list(_call(self._cov.ListModels, C.ListModelsRequest(), **self._kw()).models)

    # Labelling jobs.

    def submit_labelling(self, sequence: str, scenario: str = "localization",
                         frame_start: Optional[int] = None, frame_end: Optional[int] = None,
                         stride: Optional[int] = None, samples: Optional[int] = None,
                         seed: Optional[int] = None, idempotency_key: str = "",
                         icp_preset: str = "") -> int:
        """Queues a Monte Carlo labelling job over frames [frame_start, frame_end) of a sequence
        under the server's data root; returns its id. Unset values take the server's defaults;
        `icp_preset` is "labelling" (the default) or "accurate" (README "ICP and its defaults")."""
        if scenario not in _SCENARIOS:
            raise ValueError(f"scenario must be one of {sorted(_SCENARIOS)}, got {scenario!r}")
        spec = L.LabellingSpec(sequence=sequence, scenario_enum=_SCENARIOS[scenario],
                               icp_preset=icp_preset)
        for name, value in dict(frame_start=frame_start, frame_end=frame_end, stride=stride,
                                samples=samples, seed=seed).items():
            if value is not None:
                setattr(spec, name, value)
        request = L.SubmitJobRequest(labelling=spec, idempotency_key=idempotency_key)
        return _call(self._jobs.SubmitJob, request, **self._kw()).id

    def job(self, job_id: int):
        """The job (labelling or evaluation) as the server reports it now."""
        return _call(self._jobs.GetJob, L.GetJobRequest(id=job_id), **self._kw())

    def cancel(self, job_id: int):
        return _call(self._jobs.CancelJob, L.CancelJobRequest(id=job_id), **self._kw())

    def wait(self, job_id: int, progress: bool = False, timeout: Optional[float] = None,
             stream: TextIO = sys.stderr):
        """Follows a job (labelling or evaluation) until it ends and returns its final state;
        `progress` draws a bar on `stream`. Raises ScancovError if the job failed or was
        cancelled, TimeoutError after `timeout` seconds."""
        deadline = None if timeout is None else time.monotonic() + timeout
        bar = _Progress(stream, "job") if progress else None
        last = None
        try:
            while True:
                left = None if deadline is None else max(deadline - time.monotonic(), 0.001)
                try:
                    for job in self._jobs.WatchJob(L.WatchJobRequest(id=job_id),
                                                   metadata=self._metadata, timeout=left):
                        last = job
                        if bar:
                            bar.show(job)
                        if job.job_state in _DONE:
                            break
                except grpc.RpcError as e:
                    if e.code() == grpc.StatusCode.DEADLINE_EXCEEDED:
                        raise TimeoutError(f"job {job_id} did not end within {timeout} s") from None
                    raise ScancovError(e.code().name, e.details() or "") from None
                if last is not None and last.job_state in _DONE:
                    break
        finally:
            if bar:
                bar.close()
        if last.job_state != T.JOB_STATE_SUCCEEDED:
            state = T.JobState.Name(last.job_state)
            raise ScancovError(state, f"job {job_id} ended {state}: {last.error}")
        return last

    def labels(self, job_id: int, samples: bool = False) -> Labels:
        """Every label of a labelling job, as arrays."""
        rows, token = [], ""
        while True:
            page = _call(self._jobs.ListLabels,
                         L.ListLabelsRequest(job_id=job_id, page_size=1000, page_token=token,
                                             include_samples=samples), **self._kw())
            rows.extend(page.labels)
            token = page.next_page_token
            if not token:
                break
        rows.sort(key=lambda r: r.frame)
        n = len(rows)
        stack = lambda f, shape: np.array([f(r) for r in rows], dtype=np.float64).reshape(n, *shape)
        return Labels(
            frames=np.array([r.frame for r in rows], dtype=np.int64),
            covariances=stack(lambda r: list(r.covariance), (6, 6)),
            hessian_covariances=stack(lambda r: list(r.hessian_covariance), (6, 6)),
            means=stack(lambda r: list(r.mean), (6,)),
            converged_fraction=np.array([r.converged_fraction for r in rows], dtype=np.float64),
            samples=(np.array([np.reshape(r.sample_values, (-1, 6)) for r in rows])
                     if samples else None))

    # Evaluations and the EKF.

    def evaluate(self, sequence: str, model: str = "", scenario: str = "",
                 window: Optional[int] = None, wait: bool = True, progress: bool = False,
                 timeout: Optional[float] = None):
        """Runs an evaluation (odometry → EKF with per-frame vs fixed covariances → APE/RPE) and,
        with `wait`, returns its EvaluationResult message; else its id."""
        request = E.SubmitEvaluationRequest(sequence=sequence, model=model, scenario=scenario)
        if window is not None:
            request.window = window
        job_id = _call(self._eval.SubmitEvaluation, request, **self._kw()).job.id
        if not wait:
            return job_id
        self.wait(job_id, progress=progress, timeout=timeout)
        return _call(self._eval.GetEvaluation, E.GetEvaluationRequest(id=job_id),
                     **self._kw()).result

    def filter(self, times: Sequence[float], poses, covariances=None, model: str = "",
               sequence: str = "", mode: str = "both") -> dict:
        """Filters a trajectory with the SE(3) EKF: `poses` (N, 3, 4) or (N, 4, 4)
        world_from_sensor, with per-frame `covariances` (N, 6, 6), or `model` and `sequence`
        for the server to predict them from the sequence's scans. Returns {mode: FilteredRun}."""
        poses = np.asarray(poses, dtype=np.float64)
        if poses.ndim != 3 or poses.shape[1:] not in ((3, 4), (4, 4)):
            raise ValueError(f"poses must be (N, 3, 4) or (N, 4, 4), got shape {poses.shape}")
        request = F.FilterRequest(times=list(times), mode=mode,
                                  poses=[F.Matrix(values=p[:3].ravel()) for p in poses])
        if covariances is not None:
            cov = np.asarray(covariances, dtype=np.float64).reshape(len(poses), 36)
            request.covariances.CopyFrom(
                F.Covariances(covariances=[F.Matrix(values=c) for c in cov]))
        elif model or sequence:
            request.predict.CopyFrom(F.PredictCovariances(model=model, sequence=sequence))
        else:
            raise ValueError("give covariances, or model and sequence to predict them")
        response = _call(self._filter.FilterTrajectory, request, **self._kw())
        runs = {}
        for run in response.runs:
            name = T.RunMode.Name(run.run_mode).removeprefix("RUN_MODE_").lower()
            runs[name] = FilteredRun(
                mode=name,
                times=np.array([p.time for p in run.poses]),
                poses=np.array([np.reshape(p.pose, (3, 4)) for p in run.poses]),
                covariances=np.array([np.reshape(p.covariance, (6, 6)) for p in run.poses]),
                nis=np.array([p.nis for p in run.poses]),
                mean_nis=run.mean_nis)
        return runs
