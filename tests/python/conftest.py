"""Fixtures the tests in tests/python share: scancov.v1's stubs compiled from proto/ at test time."""

import sys
from pathlib import Path

import pytest

from support import ROOT


@pytest.fixture(scope="session")
def pb(tmp_path_factory):
    """scancov.v1's messages and stubs, compiled from proto/ now."""
    from grpc_tools import protoc

    out = tmp_path_factory.mktemp("stubs")
    include = Path(protoc.__file__).parent / "_proto"
    protos = sorted(str(p.relative_to(ROOT / "proto"))
                    for p in (ROOT / "proto" / "scancov").rglob("*.proto"))
    code = protoc.main(
        ["protoc", f"-I{ROOT / 'proto'}", f"-I{include}", f"--python_out={out}",
         f"--grpc_python_out={out}", *protos]
    )
    assert code == 0, f"protoc failed on {protos}"
    sys.path.insert(0, str(out))
    from scancov.v1 import covariance_pb2, covariance_pb2_grpc  # noqa: E402
    from scancov.v1 import filter_pb2, filter_pb2_grpc, labelling_pb2, labelling_pb2_grpc
    from scancov.v1 import types_pb2

    class Modules:
        pass

    m = Modules()
    for name, mod in dict(covariance_pb2=covariance_pb2, covariance_pb2_grpc=covariance_pb2_grpc,
                          filter_pb2=filter_pb2, filter_pb2_grpc=filter_pb2_grpc,
                          labelling_pb2=labelling_pb2, labelling_pb2_grpc=labelling_pb2_grpc,
                          types_pb2=types_pb2).items():
        setattr(m, name, mod)
    return m
