"""Fixtures the tests in tests/python share: scancov.v1's messages and stubs, as the Python client
(`clients/python`, which `make test` installs) generated them from proto/ when it was built."""

import pytest


@pytest.fixture(scope="session")
def pb():
    """scancov.v1's messages and stubs."""
    from scancov.v1 import covariance_pb2, covariance_pb2_grpc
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
