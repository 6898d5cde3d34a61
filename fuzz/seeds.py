"""Seed corpora for the fuzz targets (issue 16).

`python fuzz/seeds.py` writes the committed corpus fuzz/corpus/<target>/: small synthetic inputs
in each format, laid out like the real files (the PCD headers of riverside02 and nuscenes, the
CloudCompare PLY of small_gicp_pair, KITTI poses/times/calib), and protobuf requests encoded with
stubs compiled from proto/ (needs grpcio-tools: use .venv/bin/python). Deterministic.

`python fuzz/seeds.py --real OUT` writes cuts of the real data (SCANCOV_REAL_DATA) to OUT/<target>/
instead; `make fuzz` seeds its scratch corpus with them. The real data is never copied into the
repository (the brief's rule), so those cuts are not committed: a departure from the issue's
"seed corpus from the real data", said in the closing note."""

import os
import struct
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
CORPUS = ROOT / "fuzz" / "corpus"
REAL = Path(os.environ.get("SCANCOV_REAL_DATA", ROOT.parent / "shared" / "data" / "real"))
POINTS = 48  # per cut scan: libFuzzer mutates small inputs best


def put(target, name, data):
    d = CORPUS / target
    d.mkdir(parents=True, exist_ok=True)
    (d / name).write_bytes(data if isinstance(data, bytes) else data.encode())


def header_end(data, marker):
    i = data.index(marker)
    return data.index(b"\n", i) + 1


def cut_pcd(path, n):
    """A PCD's header with WIDTH/POINTS set to n and its first n binary records."""
    data = path.read_bytes()
    end = header_end(data, b"DATA")
    lines = data[:end].decode().splitlines()
    sizes = counts = None
    out = []
    for line in lines:
        key = line.split(" ")[0]
        if key == "SIZE":
            sizes = [int(v) for v in line.split()[1:]]
        if key == "COUNT":
            counts = [int(v) for v in line.split()[1:]]
        if key in ("WIDTH", "POINTS"):
            line = f"{key} {n}"
        out.append(line)
    record = sum(s * c for s, c in zip(sizes, counts))
    return ("\n".join(out) + "\n").encode() + data[end:end + n * record], record, out


def pcd_ascii(binary_header, body, fields):
    values = struct.iter_unpack("<" + "f" * fields, body)
    head = "\n".join(l if not l.startswith("DATA") else "DATA ascii" for l in binary_header)
    return head + "\n" + "".join(" ".join(f"{v:.6g}" for v in p) + "\n" for p in values)


def cut_ply(path, n):
    data = path.read_bytes()
    end = header_end(data, b"end_header")
    head = data[:end].decode()
    props = sum(1 for l in head.splitlines() if l.startswith("property float"))
    head = "\n".join(f"element vertex {n}" if l.startswith("element vertex") else l
                     for l in head.splitlines()) + "\n"
    body = data[end:end + n * 4 * props]
    ascii_head = head.replace("binary_little_endian", "ascii")
    rows = struct.iter_unpack("<" + "f" * props, body)
    return head.encode() + body, ascii_head + "".join(
        " ".join(f"{v:.6g}" for v in r) + "\n" for r in rows)


def head_lines(path, n):
    return "".join(path.read_text().splitlines(keepends=True)[:n])


def synthetic_points(n, fields):
    """n points on a 20 m ring with a little height, `fields` floats each (intensity last)."""
    import math
    rows = []
    for i in range(n):
        a = 2 * math.pi * i / n
        row = [20 * math.cos(a), 20 * math.sin(a), 0.5 * math.sin(3 * a), (i % 7) / 7.0]
        rows.append(row[:fields])
    return rows


PCD_HEADER = """# .PCD v0.7 - Point Cloud Data file format
VERSION 0.7
FIELDS {fields}
SIZE {sizes}
TYPE {types}
COUNT {counts}
WIDTH {n}
HEIGHT 1
VIEWPOINT 0 0 0 1 0 0 0
POINTS {n}
DATA {data}
"""


def synthetic():
    for name, fields in (("xyzi", "x y z intensity"), ("xyz", "x y z")):
        k = len(fields.split())
        rows = synthetic_points(POINTS, k)
        head = dict(fields=fields, sizes=" ".join(["4"] * k), types=" ".join(["F"] * k),
                    counts=" ".join(["1"] * k), n=POINTS)
        put("pcd", f"{name}-binary.pcd", PCD_HEADER.format(**head, data="binary").encode()
            + b"".join(struct.pack("<" + "f" * k, *r) for r in rows))
        put("pcd", f"{name}-ascii.pcd", PCD_HEADER.format(**head, data="ascii")
            + "".join(" ".join(f"{v:.6g}" for v in r) + "\n" for r in rows))
    rows = synthetic_points(POINTS, 4)
    put("kitti_bin", "ring.bin", b"".join(struct.pack("<4f", *r) for r in rows))
    put("kitti_bin", "empty.bin", b"")
    ply = ("ply\nformat {fmt} 1.0\ncomment laid out like CloudCompare's export\n"
           f"element vertex {POINTS}\nproperty float x\nproperty float y\nproperty float z\n"
           "property float scalar_intensity\nend_header\n")
    put("ply", "ring-binary.ply", ply.format(fmt="binary_little_endian").encode()
        + b"".join(struct.pack("<4f", *r) for r in rows))
    put("ply", "ring-ascii.ply", ply.format(fmt="ascii")
        + "".join(" ".join(f"{v:.6g}" for v in r) + "\n" for r in rows))
    import math
    poses = []
    for i in range(4):
        c, s = math.cos(0.1 * i), math.sin(0.1 * i)
        poses.append(f"{c:.9g} {-s:.9g} 0 {1.5 * i} {s:.9g} {c:.9g} 0 {0.1 * i:.3g} 0 0 1 0\n")
    put("poses", "yawing.txt", "".join(poses))
    put("times", "ten-hertz.txt", "".join(f"{1565943695.228 + 0.1 * i:.6f}\n" for i in range(6)))
    put("times", "kitti.txt", "".join(f"{0.103736 * i:e}\n" for i in range(6)))


def real_cuts():
    for seq in ("riverside02", "nuscenes_keyframes"):
        binary, record, header = cut_pcd(REAL / seq / "scans" / "000000.pcd", POINTS)
        put("pcd", f"{seq}-binary.pcd", binary)
        end = header_end(binary, b"DATA")
        put("pcd", f"{seq}-ascii.pcd", pcd_ascii(header, binary[end:], record // 4))
        # The same points as a KITTI .bin (x y z intensity, intensity 0 where absent).
        recs = [struct.unpack_from("<" + "f" * (record // 4), binary, end + i * record)
                for i in range(POINTS)]
        put("kitti_bin", f"{seq}.bin",
            b"".join(struct.pack("<4f", *(r + (0.0,) * 4)[:4]) for r in recs))
    put("kitti_bin", "empty.bin", b"")
    binary, ascii_text = cut_ply(REAL / "small_gicp_pair" / "source.ply", POINTS)
    put("ply", "small_gicp-binary.ply", binary)
    put("ply", "small_gicp-ascii.ply", ascii_text)


    put("poses", "riverside02.txt", head_lines(REAL / "riverside02" / "poses.txt", 4))
    put("poses", "kitti00.txt", head_lines(REAL / "kitti00_trajectories" / "KITTI_00_gt.txt", 4))
    put("times", "riverside02.txt", head_lines(REAL / "riverside02" / "times.txt", 6))
    put("times", "kitti00.txt",
        head_lines(REAL / "kitti00_trajectories" / "KITTI_00_gt_times.txt", 6))


def texts():
    # KITTI odometry sequence 00's calib.txt layout (P0..P3 abbreviated, Tr as published).
    put("calib", "kitti00.txt",
        "P0: 718.856 0 607.1928 0 0 718.856 185.2157 0 0 0 1 0\n"
        "Tr: 4.276802385584e-04 -9.999672484946e-01 -8.084491683471e-03 -1.198459927713e-02 "
        "-7.210626507497e-03 8.081198471645e-03 -9.999413164504e-01 -5.403984729748e-02 "
        "9.999738645903e-01 4.859485810390e-04 -7.206933692422e-03 -2.921968648686e-01\n")
    put("calib", "identity.txt", "Tr_velo_to_cam: 1 0 0 0 0 1 0 0 0 0 1 0\n")
    put("config", "server.toml",
        'db = "scancov.db"\ndata_root = "data"\nworkers = 2\nlease_seconds = 5.0\n'
        'http_addr = "127.0.0.1:8080"\nmax_batch = 8\nlog_format = "json"\n')
    put("config", "empty.toml", "")


def protos():
    from grpc_tools import protoc

    out = Path(tempfile.mkdtemp())
    include = Path(protoc.__file__).parent / "_proto"
    protos = sorted(str(p.relative_to(ROOT / "proto")) for p in (ROOT / "proto").rglob("*.proto"))
    assert protoc.main(["protoc", f"-I{ROOT / 'proto'}", f"-I{include}",
                        f"--python_out={out}", *protos]) == 0
    sys.path.insert(0, str(out))
    from scancov.v1 import covariance_pb2, filter_pb2

    scan = (CORPUS / "kitti_bin" / "ring.bin").read_bytes()
    xyz = b"".join(scan[i:i + 12] for i in range(0, len(scan), 16))
    put("predict_request", "xyzi.pb", covariance_pb2.PredictRequest(
        model="slam", scan=covariance_pb2.Scan(data=scan, layout=covariance_pb2.POINT_LAYOUT_XYZI),
        pose=covariance_pb2.Pose(x=1, y=2, z=0.5, qw=1), request_id="seed").SerializeToString())
    put("predict_request", "xyz.pb", covariance_pb2.PredictRequest(
        scan=covariance_pb2.Scan(data=xyz, layout=covariance_pb2.POINT_LAYOUT_XYZ),
        skip_scan_diagnostics=True).SerializeToString())
    put("predict_request", "strided.pb", covariance_pb2.PredictRequest(
        scan=covariance_pb2.Scan(data=scan, layout=covariance_pb2.POINT_LAYOUT_STRIDED, stride=4),
    ).SerializeToString())
    eye = [1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0]
    moved = [1, 0, 0, 1, 0, 1, 0, 0, 0, 0, 1, 0]
    cov = [0.01 if i % 7 == 0 else 0.0 for i in range(36)]
    put("filter_request", "given.pb", filter_pb2.FilterRequest(
        times=[0.0, 0.1], poses=[filter_pb2.Matrix(values=eye), filter_pb2.Matrix(values=moved)],
        covariances=filter_pb2.Covariances(covariances=[filter_pb2.Matrix(values=cov)] * 2),
        mode="both", settings=filter_pb2.FilterSettings(gate_chi2=22.46, measurement="increment"),
    ).SerializeToString())
    put("filter_request", "predict.pb", filter_pb2.FilterRequest(
        times=[0.0], poses=[filter_pb2.Matrix(values=eye)],
        predict=filter_pb2.PredictCovariances(model="slam", sequence="urban"),
        fixed_covariance=filter_pb2.Matrix(values=cov)).SerializeToString())


if __name__ == "__main__":
    if sys.argv[1:2] == ["--real"]:
        CORPUS = Path(sys.argv[2])
        real_cuts()
    else:
        synthetic()
        texts()
        protos()
    for d in sorted(CORPUS.iterdir()):
        print(f"{d.name}: {len(list(d.iterdir()))} seeds, {sum(f.stat().st_size for f in d.iterdir())} bytes")
