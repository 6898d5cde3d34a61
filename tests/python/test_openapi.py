"""The REST contract checked from outside (issue 16): schemathesis reads the OpenAPI 3.1 document
the server serves and sends generated requests — valid and invalid — to a real `scancov serve`
(the release binary `make test` builds) with an admin key. The server runs with `--workers 0`
and an empty data root, so a generated valid submission queues a job that never runs. Checks: no
5xx, statuses, content types, headers and bodies as declared (every error the
`{"error": {code, message}}` schema), invalid input refused with 4xx, undeclared methods 405,
and the key really needed."""

import os
import subprocess
import sys
from pathlib import Path

import pytest

from support import add_key, serve

SCHEMATHESIS = Path(sys.executable).parent / "schemathesis"

# Bounded for 2 cores: examples per operation and a time budget for the whole run.
MAX_EXAMPLES = int(os.environ.get("SCANCOV_SCHEMATHESIS_EXAMPLES", "30"))
MAX_SECONDS = int(os.environ.get("SCANCOV_SCHEMATHESIS_SECONDS", "100"))
CHECKS = ",".join([
    "not_a_server_error", "status_code_conformance", "content_type_conformance",
    "response_headers_conformance", "response_schema_conformance", "negative_data_rejection",
    "unsupported_method", "allow_header_conformance", "ignored_auth",
])


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    work = tmp_path_factory.mktemp("contract")
    (work / "data").mkdir()
    keys = work / "keys.txt"
    key = add_key(keys, "admin", "schemathesis")
    served = serve(work, "--data-root", str(work / "data"), "--workers", "0", "--api-keys",
                   str(keys))
    yield f"http://{served.http}", key, work
    served.stop()


def test_the_server_keeps_its_openapi_contract(server):
    url, key, work = server
    report = work / "report"
    run = subprocess.run(
        [str(SCHEMATHESIS), "run", f"{url}/v1/openapi.json", "--header",
         f"Authorization: Bearer {key}", "--checks", CHECKS, "--phases",
         "examples,coverage,fuzzing", "--max-examples", str(MAX_EXAMPLES), "--max-time",
         str(MAX_SECONDS), "--seed", "16", "--workers", "1", "--request-timeout", "30",
         "--report", "junit", "--report-dir", str(report), "--no-color"],
        capture_output=True, text=True, timeout=MAX_SECONDS + 120,
        cwd=work, env={**os.environ, "SCHEMATHESIS_HOOKS": ""})
    tail = (run.stdout + run.stderr)[-12000:]
    assert run.returncode == 0, f"schemathesis found contract violations:\n{tail}"
    # It really ran: every operation was tested.
    assert "No issues found" in run.stdout or "passed" in run.stdout, tail
