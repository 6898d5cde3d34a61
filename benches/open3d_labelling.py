#!/usr/bin/env python3
"""Algorithm 1 (Monte Carlo ICP labelling) with Open3D's point-to-plane ICP as the engine: the
side-by-side baseline of `benches/labelling.rs` / `examples/label_table.rs`.

    python benches/open3d_labelling.py SEQUENCE_DIR [--scenario localization|slam] [--samples 100]
        [--frames 10 15 19] [--seed 0]

Same problem as scancov's `label_frame` (DESIGN §4): map = scans k−x … k+y except k (localization
x=10, y=20; slam x=10, y=0), placed with the reference poses in scan k's sensor frame
(T_k⁻¹·T_j), merged, voxelised at 1.0 m, normals from the 20 nearest neighbours (Open3D
`KDTreeSearchParamKNN(20)`); scan k voxelised at 0.1 m; n starts T_init = Exp(ξ_o),
ξ_o ~ N(0, diag σ²), σ = (1 m, 1 m, 0.2 m, 5°, 5°, 10°); `registration_icp` point-to-plane, max
correspondence distance 2.0 m, at most 50 iterations; ξ_i = Log(T̂_i); Y = Σ ξ ξᵀ / (n − 1).

Differences Open3D does not let us remove: its convergence test is on the change of fitness and
inlier RMSE between iterations (here both 1e-6, Open3D's defaults), not on the step size
(scancov: ‖Δρ‖ < 1e-4 m, ‖Δφ‖ < 1e-5 rad); it uses every target point (scancov skips those whose
normal fit is flagged non-planar); its voxel grid is anchored at the cloud's minimum corner, not
at 0. The n runs go one after the other, each on all cores (Open3D parallelises the
correspondence search and reduction internally; OMP_NUM_THREADS has no effect on 0.20's ICP, so
to compare on fewer cores pin the process, e.g. `taskset -c 0`).
Different random draws than scancov's (NumPy's generator), same distribution.

Prints the seconds of each frame with the breakdown (load, map build, normals, ICP) and frames per
minute.
"""

import argparse
import math
import os
import sys
import time
from pathlib import Path

import numpy as np


def parse_args():
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("sequence", type=Path)
    p.add_argument("--scenario", choices=["localization", "slam"], default="localization")
    p.add_argument("--samples", type=int, default=100)
    p.add_argument("--frames", type=int, nargs="+", default=[10, 15, 19])
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--map-voxel", type=float, default=1.0)
    p.add_argument("--scan-voxel", type=float, default=0.1)
    p.add_argument("--neighbours", type=int, default=20)
    p.add_argument("--max-distance", type=float, default=2.0)
    p.add_argument("--max-iterations", type=int, default=50)
    p.add_argument("--relative", type=float, default=1e-6, help="relative_fitness = relative_rmse")
    return p.parse_args()


ARGS = parse_args()
import open3d as o3d  # noqa: E402  (after argument parsing: --help works without Open3D)

SIGMA = np.array([1.0, 1.0, 0.2, math.radians(5), math.radians(5), math.radians(10)])
WINDOWS = {"localization": (10, 20), "slam": (10, 0)}


# ---- SE(3), translation first: ξ = [ρ; φ] ------------------------------------------------------
def hat(v):
    return np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])


def so3_exp(phi):
    theta = np.linalg.norm(phi)
    k = hat(phi)
    if theta < 1e-10:
        return np.eye(3) + k
    return np.eye(3) + math.sin(theta) / theta * k + (1 - math.cos(theta)) / theta**2 * k @ k


def left_jacobian(phi):
    theta = np.linalg.norm(phi)
    k = hat(phi)
    if theta < 1e-10:
        return np.eye(3) + 0.5 * k
    return (
        np.eye(3)
        + (1 - math.cos(theta)) / theta**2 * k
        + (theta - math.sin(theta)) / theta**3 * k @ k
    )


def se3_exp(xi):
    t = np.eye(4)
    t[:3, :3] = so3_exp(xi[3:])
    t[:3, 3] = left_jacobian(xi[3:]) @ xi[:3]
    return t


def so3_log(r):
    cos = np.clip((np.trace(r) - 1) / 2, -1.0, 1.0)
    theta = math.acos(cos)
    w = np.array([r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1]])
    if theta < 1e-10:
        return 0.5 * w
    if math.pi - theta < 1e-6:  # near π: from the symmetric part
        b = (r + np.eye(3)) / 2
        axis = np.sqrt(np.maximum(np.diag(b), 0))
        i = int(np.argmax(axis))
        axis = b[i] / axis[i]
        axis /= np.linalg.norm(axis)
        return theta * axis
    return theta / (2 * math.sin(theta)) * w


def se3_log(t):
    phi = so3_log(t[:3, :3])
    rho = np.linalg.solve(left_jacobian(phi), t[:3, 3])
    return np.concatenate([rho, phi])


# ---- the sequence --------------------------------------------------------------------------------
def read_kitti_poses(path):
    rows = np.loadtxt(path, ndmin=2)
    poses = np.tile(np.eye(4), (len(rows), 1, 1))
    poses[:, :3, :] = rows.reshape(-1, 3, 4)
    return poses


def read_calib_tr(path):
    for line in path.read_text().splitlines():
        if line.startswith("Tr:"):
            m = np.eye(4)
            m[:3, :] = np.array(line.split()[1:], dtype=float).reshape(3, 4)
            return m
    raise ValueError(f"{path}: no Tr line")


class Sequence:
    def __init__(self, root):
        velodyne, scans = root / "velodyne", root / "scans"
        if velodyne.is_dir():
            self.files = sorted(velodyne.glob("*.bin"))
        else:
            self.files = sorted(list(scans.glob("*.pcd")) + list(scans.glob("*.ply")))
        poses = read_kitti_poses(root / "poses.txt")
        calib = root / "calib.txt"
        if calib.is_file():  # KITTI camera poses → sensor poses: Tr⁻¹·T_cam·Tr
            tr = read_calib_tr(calib)
            poses = np.linalg.inv(tr) @ poses @ tr
        self.poses = poses
        assert len(self.poses) == len(self.files), "one pose per scan"

    def __len__(self):
        return len(self.files)

    def load(self, j):
        f = self.files[j]
        if f.suffix == ".bin":
            pts = np.fromfile(f, dtype=np.float32).reshape(-1, 4)[:, :3].astype(np.float64)
        else:
            pts = np.asarray(o3d.io.read_point_cloud(str(f)).points)
        keep = np.isfinite(pts).all(axis=1) & (np.abs(pts).sum(axis=1) > 0)
        return pts[keep]


def label(seq, k, rng):
    x, y = WINDOWS[ARGS.scenario]
    window = [j for j in range(max(0, k - x), min(len(seq) - 1, k + y) + 1) if j != k]
    t0 = time.perf_counter()
    scans = {j: seq.load(j) for j in window + [k]}
    t1 = time.perf_counter()
    k_from_world = np.linalg.inv(seq.poses[k])
    placed = []
    for j in window:
        m = k_from_world @ seq.poses[j]
        placed.append(scans[j] @ m[:3, :3].T + m[:3, 3])
    target = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.vstack(placed)))
    target = target.voxel_down_sample(ARGS.map_voxel)
    source = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(scans[k]))
    source = source.voxel_down_sample(ARGS.scan_voxel)
    t2 = time.perf_counter()
    target.estimate_normals(o3d.geometry.KDTreeSearchParamKNN(knn=ARGS.neighbours))
    t3 = time.perf_counter()
    estimation = o3d.pipelines.registration.TransformationEstimationPointToPlane()
    criteria = o3d.pipelines.registration.ICPConvergenceCriteria(
        relative_fitness=ARGS.relative,
        relative_rmse=ARGS.relative,
        max_iteration=ARGS.max_iterations,
    )
    samples = []
    for _ in range(ARGS.samples):
        xi_o = rng.standard_normal(6) * SIGMA
        r = o3d.pipelines.registration.registration_icp(
            source, target, ARGS.max_distance, se3_exp(xi_o), estimation, criteria
        )
        samples.append(se3_log(np.asarray(r.transformation)))
    t4 = time.perf_counter()
    xi = np.array(samples)
    cov = xi.T @ xi / (len(xi) - 1)
    near = (np.linalg.norm(xi[:, :3], axis=1) < 0.5) & (
        np.linalg.norm(xi[:, 3:], axis=1) < math.radians(2)
    )
    return {
        "cov": cov,
        "converged": near.mean(),
        "map_points": len(target.points),
        "scan_points": len(source.points),
        "load": t1 - t0,
        "map_build": t2 - t1,
        "normals": t3 - t2,
        "icp": t4 - t3,
        "total": t4 - t0,
    }


def main():
    seq = Sequence(ARGS.sequence)
    print(
        f"open3d {o3d.__version__}: {ARGS.sequence} ({len(seq)} scans), {ARGS.scenario}, "
        f"n = {ARGS.samples}, {len(os.sched_getaffinity(0))} cores"
    )
    totals = []
    for k in ARGS.frames:
        rng = np.random.default_rng([ARGS.seed, k])
        r = label(seq, k, rng)
        sd = np.sqrt(np.diag(r["cov"]))
        totals.append(r["total"])
        print(
            f"frame {k}: {r['total']:.2f} s (load {r['load']:.3f}, map {r['map_build']:.3f}, "
            f"normals {r['normals']:.3f}, icp {r['icp']:.2f}); map {r['map_points']} / scan "
            f"{r['scan_points']} points; σ {sd[0] * 100:.2f} {sd[1] * 100:.2f} {sd[2] * 100:.2f} cm "
            f"{math.degrees(sd[3]):.3f} {math.degrees(sd[4]):.3f} {math.degrees(sd[5]):.3f}°; "
            f"converged {r['converged']:.2f}",
            flush=True,
        )
    total = sum(totals)
    print(
        f"{len(totals)} frames in {total:.1f} s: {total / len(totals):.2f} s/frame, "
        f"{60 * len(totals) / total:.2f} frames/min"
    )


if __name__ == "__main__":
    sys.exit(main())
