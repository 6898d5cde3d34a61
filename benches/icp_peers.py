"""ICP on the real small_gicp pair, scancov beside small_gicp, interleaved on the same cores.

Run by `make bench-icp-peers` (it installs small_gicp from PyPI into .venv/ and builds the release
binary). Both register the pair's source onto its target from identity with the same settings:
source voxel 0.1 m, target voxel 0.25 m, normals over k = 20 neighbours, correspondences within
1.0 m. Only the registration is timed: scancov's `registration_ms` (`scancov icp --json`, the ICP
iterations alone) and small_gicp's `align` on clouds it preprocessed beforehand. Each round runs
every row once; the table gives the median and the range over the rounds, and each row's distance
from the pair's reference transform.

    SCANCOV_REAL_DATA=../shared/data/real .venv/bin/python benches/icp_peers.py [--rounds 9] [--threads 1]
"""

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
BINARY = ROOT / "target" / "release" / "scancov"


def read_ply(path):
    """x y z of a binary little-endian PLY of float32 properties (the pair's format)."""
    raw = path.read_bytes()
    end = raw.index(b"end_header\n") + len(b"end_header\n")
    header = raw[:end].decode().splitlines()
    if "format binary_little_endian 1.0" not in header:
        sys.exit(f"{path}: not a binary little-endian PLY")
    count = next(int(line.split()[2]) for line in header if line.startswith("element vertex"))
    props = [line.split()[2] for line in header if line.startswith("property float")]
    data = np.frombuffer(raw, dtype="<f4", count=count * len(props), offset=end)
    points = data.reshape(count, len(props))
    return points[:, [props.index("x"), props.index("y"), props.index("z")]].astype(np.float64)


def nearest_rotation(m):
    """The rotation nearest `m` (the reference file's 6 digits leave its block ~1e-6 off
    orthonormal; scancov re-orthonormalises it the same way on reading)."""
    u, _, vt = np.linalg.svd(m)
    r = u @ vt
    return r if np.linalg.det(r) > 0 else u @ np.diag([1, 1, -1]) @ vt


def error_cm_deg(estimate, reference):
    ref = reference.copy()
    ref[:3, :3] = nearest_rotation(ref[:3, :3])
    delta = np.linalg.inv(ref) @ estimate
    r = delta[:3, :3]
    # atan2 of the skew and symmetric parts: accurate at small angles, where arccos is not.
    skew = np.array([r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1]]) / 2
    angle = np.arctan2(np.linalg.norm(skew), (np.trace(r) - 1) / 2)
    return 100 * np.linalg.norm(delta[:3, 3]), np.degrees(angle)


def scancov_row(pair, preset, threads):
    def run():
        out = subprocess.run(
            [str(BINARY), "icp", "--source", str(pair / "source.ply"), "--target",
             str(pair / "target.ply"), "--preset", preset, "--max-correspondence-distance", "1.0",
             "--threads", str(threads), "--json"],
            check=True, capture_output=True, text=True).stdout
        v = json.loads(out)
        return v["registration_ms"], np.array(v["transform"])
    return run


def small_gicp_row(pair, threads):
    import small_gicp

    source, _ = small_gicp.preprocess_points(read_ply(pair / "source.ply"), 0.1, 20, threads)
    target, tree = small_gicp.preprocess_points(read_ply(pair / "target.ply"), 0.25, 20, threads)

    def run():
        start = time.perf_counter()
        r = small_gicp.align(target, source, tree, np.eye(4), registration_type="PLANE_ICP",
                             max_correspondence_distance=1.0, num_threads=threads)
        return 1e3 * (time.perf_counter() - start), np.asarray(r.T_target_source)
    return run


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=9)
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args()
    root = os.environ.get("SCANCOV_REAL_DATA")
    if not root:
        sys.exit("SCANCOV_REAL_DATA is not set: the pair is real data")
    pair = Path(root) / "small_gicp_pair"
    reference = np.loadtxt(pair / "T_target_source.txt").reshape(4, 4)
    import small_gicp  # noqa: F401  (fail before the runs when it is missing)

    rows = {
        "scancov --preset accurate": scancov_row(pair, "accurate", args.threads),
        "scancov --preset labelling (1.0 m)": scancov_row(pair, "labelling", args.threads),
        "small_gicp PLANE_ICP": small_gicp_row(pair, args.threads),
    }
    times = {name: [] for name in rows}
    last = {}
    for _ in range(args.rounds):
        for name, run in rows.items():
            ms, transform = run()
            times[name].append(ms)
            last[name] = transform
    print(f"real small_gicp pair, {args.threads} thread(s), {args.rounds} interleaved rounds")
    print(f"| {'row':36} | median ms | range ms    | from the reference |")
    print(f"|{'-' * 38}|-----------|-------------|--------------------|")
    for name in rows:
        t = np.array(times[name])
        cm, deg = error_cm_deg(last[name], reference)
        print(f"| {name:36} | {np.median(t):9.1f} | {t.min():5.1f}–{t.max():5.1f} | "
              f"{cm:5.2f} cm / {deg:.3f}° |")


if __name__ == "__main__":
    main()
