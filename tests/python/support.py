"""Helpers the tests in tests/python share: the release binary `make test` builds and a real
`scancov serve` on free ports."""

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
BINARY = ROOT / "target" / "release" / "scancov"


class Served:
    """A running `scancov serve`: its addresses, work directory and process."""

    def __init__(self, proc, fields, work):
        self.proc, self.work = proc, work
        self.grpc, self.http = fields["grpc"], fields["http"]

    def stop(self):
        self.proc.terminate()
        assert self.proc.wait(timeout=30) == 0, (self.work / "server.log").read_text()


def serve(work, *args):
    """Starts `scancov serve` on free ports with the shipped models; `args` add flags."""
    if not BINARY.exists():
        pytest.skip(f"{BINARY} is not built (make test builds it first)")
    log = open(work / "server.log", "w")
    proc = subprocess.Popen(
        [str(BINARY), "serve", "--grpc-addr", "127.0.0.1:0", "--http-addr", "127.0.0.1:0",
         "--db", str(work / "scancov.db"), "--models", str(ROOT / "models"), *args],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=log, text=True)
    line = proc.stdout.readline()
    if "scancov serving" not in line:
        proc.kill()
        pytest.fail(f"the server did not start: {line!r}; log: {(work / 'server.log').read_text()}")
    return Served(proc, dict(w.split("=", 1) for w in line.split() if "=" in w), work)


def simulate(work, frames, seed):
    """A simulated urban sequence `work/data/urban` (the release binary's `scancov simulate`);
    answers the data root. Skips when the binary is not built."""
    if not BINARY.exists():
        pytest.skip(f"{BINARY} is not built (make test builds it first)")
    data = work / "data"
    subprocess.run([str(BINARY), "simulate", "--world", "urban", "--frames", str(frames),
                    "--seed", str(seed), "--out", str(data / "urban")], check=True,
                   capture_output=True)
    return data


def add_key(keys, role, name):
    """A new API key of `role` in the key file `keys`."""
    return subprocess.run([str(BINARY), "keys", "add", "--file", str(keys), "--role", role,
                           "--name", name], check=True, capture_output=True,
                          text=True).stdout.strip()
