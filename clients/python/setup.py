"""Builds the client with its gRPC stubs generated from ../../proto (grpcio-tools, a build
requirement): `scancov.v1.*_pb2` / `*_pb2_grpc` and their `.pyi` type stubs land in the wheel,
never in the source tree. Build from a checkout: `pip install ./clients/python`."""

from pathlib import Path

from setuptools import setup
from setuptools.command.build_py import build_py

HERE = Path(__file__).resolve().parent
PROTO = HERE.parent.parent / "proto"


class BuildWithStubs(build_py):
    def run(self):
        super().run()
        from grpc_tools import protoc

        protos = sorted(str(p.relative_to(PROTO)) for p in (PROTO / "scancov").rglob("*.proto"))
        if not protos:
            raise SystemExit(f"no .proto files under {PROTO}: build the client from a scancov checkout")
        out = Path(self.build_lib)
        include = Path(protoc.__file__).parent / "_proto"
        code = protoc.main(["protoc", f"-I{PROTO}", f"-I{include}", f"--python_out={out}",
                            f"--pyi_out={out}", f"--grpc_python_out={out}", *protos])
        if code != 0:
            raise SystemExit(f"protoc failed on {protos}")
        (out / "scancov" / "v1" / "__init__.py").write_text("")


setup(cmdclass={"build_py": BuildWithStubs})
