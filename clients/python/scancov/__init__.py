"""scancov's Python client: `scancov.Client(addr, api_key=…)` over the server's gRPC port.

    import scancov
    with scancov.Client("localhost:50051") as c:
        p = c.predict("000000.bin")                     # Prediction: covariance (6, 6), …
        job = c.submit_labelling("urban-demo", frame_start=10, frame_end=40, stride=10)
        c.wait(job, progress=True)                      # a progress bar until it ends
        labels = c.labels(job)                          # Labels: frames, covariances (N, 6, 6)

The gRPC stubs (`scancov.v1`) are generated from the server's `proto/` when the package is built.
"""

from .client import Client, FilteredRun, Labels, Prediction, ScancovError, Timings
from .scans import read_scan

__all__ = ["Client", "FilteredRun", "Labels", "Prediction", "ScancovError", "Timings", "read_scan"]
