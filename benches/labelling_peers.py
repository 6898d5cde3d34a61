#!/usr/bin/env python3
"""Algorithm 1 (Monte Carlo ICP labelling) with a peer library's point-to-plane ICP as the engine:
Open3D 0.20's `registration_icp` (default) or small_gicp 1.0.1's `align`. The side-by-side
baselines of `benches/labelling.rs` / `examples/label_table.rs`.

    python benches/labelling_peers.py SEQUENCE_DIR [--engine open3d|small_gicp]
        [--scenario localization|slam] [--samples 100] [--frames 10 15 19] [--seed 0]

Same problem as scancov's `label_frame` (DESIGN §4): map = scans k−x … k+y except k (localization
x=10, y=20; slam x=10, y=0), placed with the reference poses in scan k's sensor frame
(T_k⁻¹·T_j), merged, voxelised at 1.0 m, normals from the 20 nearest neighbours; scan k voxelised
at 0.1 m; n starts T_init = Exp(ξ_o), ξ_o ~ N(0, diag σ²), σ = (1 m, 1 m, 0.2 m, 5°, 5°, 10°);
point-to-plane ICP, max correspondence distance 2.0 m, at most 50 iterations; ξ_i = Log(T̂_i);
Y = Σ ξ ξᵀ / (n − 1). Both engines draw the same ξ_o (same seed, same order of draws).

open3d (Open3D 0.20): normals by `estimate_normals(KDTreeSearchParamKNN(20))`;
`registration_icp(source, target, 2.0, T_init, TransformationEstimationPointToPlane(),
ICPConvergenceCriteria(1e-6, 1e-6, 50))`. Its convergence test is on the change of fitness and
inlier RMSE between iterations (here both 1e-6, Open3D's defaults), not on the step size
(scancov: ‖Δρ‖ < 1e-4 m, ‖Δφ‖ < 1e-5 rad); it builds the target's k-d tree inside every call.

small_gicp (1.0.1): the maps and scans are the same clouds as Open3D's (voxelised with a NumPy copy
of Open3D's `voxel_down_sample`, so this engine needs no Open3D for KITTI `.bin` scans). Prepared
once per frame, not per run: `small_gicp.PointCloud` of the map and of the scan, the map's
`small_gicp.KdTree`, and the map's normals from `small_gicp.estimate_normals(target, tree,
num_neighbors=20)` — small_gicp's own normal estimation (PCA of the 20 nearest neighbours, like
Open3D's), because its PointCloud has no way to take Open3D's normals in. Then per run
`small_gicp.align(target, source, tree, init_T_target_source=T_init,
registration_type='PLANE_ICP', max_correspondence_distance=2.0, num_threads=<cores>,
max_iterations=50, rotation_epsilon=0.1°, translation_epsilon=1e-3 m)` (the last two are
small_gicp's defaults, passed explicitly). Its optimiser is Levenberg–Marquardt (λ₀ = 1e-3, up to
10 damping trials per iteration on fixed correspondences; the 50 counts re-linearisations) and it
stops when one accepted step has ‖Δφ‖ ≤ 0.1° and ‖Δt‖ ≤ 1 mm, a step-size test like scancov's but
10× (rotation ~175×) looser. Its point-to-plane factor (`PointToPlaneICPFactor`) takes the
residual n ⊙ (q − T·p), the element-wise product with the normal (cost ½ Σ_axes (n_a r_a)²), not the
scalar n·(q − T·p) of Open3D and scancov: the same thing for axis-aligned normals, a weighted
point-to-point term otherwise. The "normals" time of this engine includes the k-d tree build.

Differences from scancov in both engines: every target point is used (scancov skips those whose
normal fit is flagged non-planar; neither library can); the voxel grid is anchored half a voxel
below the cloud's minimum corner (Open3D's rule, kept for small_gicp so the maps match), not at 0. The n runs go one after the other, each on all the cores
this process may use: Open3D parallelises the correspondence search and reduction internally
(OMP_NUM_THREADS has no effect on 0.20's ICP, so to compare on fewer cores pin the process, e.g.
`taskset -c 0`); small_gicp is given num_threads = len(os.sched_getaffinity(0)), so pinning works
for it the same way. Different random draws than scancov's (NumPy's generator), same distribution.
Each library is imported only when its engine is chosen (`.pcd`/`.ply` scans are read with Open3D
in both engines).

Prints the seconds of each frame with the breakdown (load, map build, normals, ICP), σ of Y per
axis, and frames per minute.
"""

import argparse
import importlib.metadata
import math
import os
import sys
import time
from pathlib import Path

import numpy as np


def parse_args():
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("sequence", type=Path)
    p.add_argument("--engine", choices=["open3d", "small_gicp"], default="open3d")
    p.add_argument("--scenario", choices=["localization", "slam"], default="localization")
    p.add_argument("--samples", type=int, default=100)
    p.add_argument("--frames", type=int, nargs="+", default=[10, 15, 19])
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--map-voxel", type=float, default=1.0)
    p.add_argument("--scan-voxel", type=float, default=0.1)
    p.add_argument("--neighbours", type=int, default=20)
    p.add_argument("--max-distance", type=float, default=2.0)
    p.add_argument("--max-iterations", type=int, default=50)
    p.add_argument(
        "--relative", type=float, default=1e-6, help="open3d: relative_fitness = relative_rmse"
    )
    p.add_argument(
        "--translation-eps", type=float, default=1e-3, help="small_gicp: translation_epsilon (m)"
    )
    p.add_argument(
        "--rotation-eps", type=float, default=0.1, help="small_gicp: rotation_epsilon (degrees)"
    )
    return p.parse_args()


ARGS = parse_args()
# After argument parsing, and only the chosen engine's library: --help and either engine work
# without the other library.
o3d = None
sg = None
if ARGS.engine == "open3d":
    import open3d as o3d  # noqa: E402
else:
    import small_gicp as sg  # noqa: E402

SIGMA = np.array([1.0, 1.0, 0.2, math.radians(5), math.radians(5), math.radians(10)])
WINDOWS = {"localization": (10, 20), "slam": (10, 0)}
CORES = len(os.sched_getaffinity(0))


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
            import open3d  # both engines read .pcd / .ply with Open3D

            pts = np.asarray(open3d.io.read_point_cloud(str(f)).points)
        keep = np.isfinite(pts).all(axis=1) & (np.abs(pts).sum(axis=1) > 0)
        return pts[keep]


def voxel_down_sample(points, voxel):
    """Open3D 0.20's `PointCloud.voxel_down_sample` in NumPy: cells of side `voxel` anchored at
    min corner − voxel/2, index ⌊(p − anchor) / voxel⌋, one point per occupied cell, the mean of
    its points (the same clouds, in another order)."""
    if len(points) == 0:
        return points
    anchor = points.min(axis=0) - voxel * 0.5
    cell = np.floor((points - anchor) / voxel).astype(np.int64)
    dims = cell.max(axis=0) + 1
    assert float(dims[0]) * float(dims[1]) * float(dims[2]) < 2.0**62, "voxel grid too large"
    key = (cell[:, 0] * dims[1] + cell[:, 1]) * dims[2] + cell[:, 2]
    _, inverse, counts = np.unique(key, return_inverse=True, return_counts=True)
    inverse = inverse.reshape(-1)
    sums = np.stack(
        [np.bincount(inverse, weights=points[:, a], minlength=len(counts)) for a in range(3)],
        axis=1,
    )
    return sums / counts[:, None]


class Open3DEngine:
    name = "open3d"

    def __init__(self):
        self.version = o3d.__version__
        self.estimation = o3d.pipelines.registration.TransformationEstimationPointToPlane()
        self.criteria = o3d.pipelines.registration.ICPConvergenceCriteria(
            relative_fitness=ARGS.relative,
            relative_rmse=ARGS.relative,
            max_iteration=ARGS.max_iterations,
        )

    def prepare(self, map_points, scan_points):
        """Voxelised map and scan; returns their point counts."""
        target = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(map_points))
        self.target = target.voxel_down_sample(ARGS.map_voxel)
        source = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(scan_points))
        self.source = source.voxel_down_sample(ARGS.scan_voxel)
        return len(self.target.points), len(self.source.points)

    def normals(self):
        self.target.estimate_normals(o3d.geometry.KDTreeSearchParamKNN(knn=ARGS.neighbours))

    def icp(self, init):
        r = o3d.pipelines.registration.registration_icp(
            self.source, self.target, ARGS.max_distance, init, self.estimation, self.criteria
        )
        return np.asarray(r.transformation)


class SmallGicpEngine:
    name = "small_gicp"

    def __init__(self):
        self.version = importlib.metadata.version("small_gicp")  # the module has no __version__

    def prepare(self, map_points, scan_points):
        """Voxelised map and scan as small_gicp clouds; returns their point counts."""
        self.target = sg.PointCloud(voxel_down_sample(map_points, ARGS.map_voxel))
        self.source = sg.PointCloud(voxel_down_sample(scan_points, ARGS.scan_voxel))
        return self.target.size(), self.source.size()

    def normals(self):
        """The map's k-d tree and normals, once per frame (reused by every run)."""
        self.tree = sg.KdTree(self.target, num_threads=CORES)
        sg.estimate_normals(
            self.target, self.tree, num_neighbors=ARGS.neighbours, num_threads=CORES
        )

    def icp(self, init):
        r = sg.align(
            self.target,
            self.source,
            self.tree,
            init_T_target_source=init,
            registration_type="PLANE_ICP",
            max_correspondence_distance=ARGS.max_distance,
            num_threads=CORES,
            max_iterations=ARGS.max_iterations,
            rotation_epsilon=math.radians(ARGS.rotation_eps),
            translation_epsilon=ARGS.translation_eps,
        )
        return np.asarray(r.T_target_source)


ENGINES = {"open3d": Open3DEngine, "small_gicp": SmallGicpEngine}


def label(seq, engine, k, rng):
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
    map_points, scan_points = engine.prepare(np.vstack(placed), scans[k])
    t2 = time.perf_counter()
    engine.normals()
    t3 = time.perf_counter()
    samples = []
    for _ in range(ARGS.samples):
        xi_o = rng.standard_normal(6) * SIGMA
        samples.append(se3_log(engine.icp(se3_exp(xi_o))))
    t4 = time.perf_counter()
    xi = np.array(samples)
    cov = xi.T @ xi / (len(xi) - 1)
    near = (np.linalg.norm(xi[:, :3], axis=1) < 0.5) & (
        np.linalg.norm(xi[:, 3:], axis=1) < math.radians(2)
    )
    return {
        "cov": cov,
        "converged": near.mean(),
        "map_points": map_points,
        "scan_points": scan_points,
        "load": t1 - t0,
        "map_build": t2 - t1,
        "normals": t3 - t2,
        "icp": t4 - t3,
        "total": t4 - t0,
    }


def main():
    seq = Sequence(ARGS.sequence)
    engine = ENGINES[ARGS.engine]()
    print(
        f"{engine.name} {engine.version}: {ARGS.sequence} ({len(seq)} scans), {ARGS.scenario}, "
        f"n = {ARGS.samples}, {CORES} cores"
    )
    totals = []
    for k in ARGS.frames:
        rng = np.random.default_rng([ARGS.seed, k])
        r = label(seq, engine, k, rng)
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
