"""LiDAR odometry, `scancov odometry` beside KISS-ICP 1.3.0, interleaved on the same sequences.

Run by `make bench-odometry-peers` (it installs kiss-icp==1.3.0 from PyPI into .venv/ and builds
the release binary); by hand:

    SCANCOV_REAL_DATA=../shared/data/real .venv/bin/python benches/odometry_peers.py \
        [--rounds 3] [--threads 1 2] [--frames N] [--sequences urban highway mixed riverside02] \
        [--surface-roughness 0.02] [--kiss-time-scaled]
    .venv/bin/python benches/odometry_peers.py --quick     # 30 urban frames, 1 thread, 1 round

Sequences: simulated 10 Hz drives (`scancov simulate`, 120 frames, worlds urban / highway / mixed
at seeds 1 / 2 / 3, surface texture 0.02 m RMS as in the README's simulated test; snapshot scans,
so nothing to deskew), made once into out/odometry-peers/<world>; and the real riverside02 from
$SCANCOV_REAL_DATA, keyframes 0–165 only (its reference poses are not valid after 165), linked
into out/odometry-peers/riverside02-0-165. Without SCANCOV_REAL_DATA the real sequence is
skipped, and the script says so. `--frames N` keeps the first N frames of each (a linked copy
beside it).

Both tools run on the same scans with the same number of threads, each in a fresh process per
run: `scancov odometry --threads N` (its `slam` defaults: 10-scan local map, point-to-plane ICP)
and KISS-ICP's Python API (`KissICP(config).register_frame(points, timestamps)`, `last_pose`) in a
child of this script, so that its TBB thread limit, which KISS-ICP fixes once per process, is N
(config `registration.max_num_threads`). OMP/OpenBLAS/MKL/Rayon thread variables are N for both.
KISS-ICP keeps its default config except `data.deskew = False` (the scans are motion-compensated
and have no per-point times): max_range 100 m, min_range 0 m, voxel 1.0 m (max_range / 100), 20
points per voxel, adaptive threshold from 2.0 m, at most 500 iterations.

KISS-ICP does not use times.txt: its prediction is the last frame-to-frame motion whatever the
time between the frames, where scancov scales it by dt_k / dt_{k−1} (clamped to [0.5, 2]). That
matters on riverside02, whose keyframes are 0.2–21 s and 0.6–41 m apart; `--kiss-time-scaled`
adds a row there, KISS-ICP with its `last_delta` scaled the same way before each frame
(exp(ratio · log) in SE(3)), to tell the prediction from the registration.

Timing, per frame, frames 1..N−1 (frame 0 only starts the map), pooled over the rounds:
- scancov: each frame's `seconds` less its `stages.load` (reading the scan file) from
  `scancov odometry --json`: map building, normals, voxel filters and ICP;
- KISS-ICP: `register_frame` alone, around each call, on points read and converted to float64
  beforehand (as KISS-ICP's own pipeline times it).
ms/frame gives the median and the mean; frames/s is 1000 / mean. Each round runs every row once,
alternating which tool goes first.

Accuracy, from the last round's poses, with `scancov metrics` (evo's APE / RPE): APE is the RMSE
of the translation error with no alignment (both trajectories start at the reference's first pose:
scancov does so itself; KISS-ICP's poses, relative to its first scan, are premultiplied by it), and
RPE the RMSE of the translation error of consecutive-frame relative motions (delta 1 frame). Poses
are compared in the frame of poses.txt: camera poses when the sequence has calib.txt (simulated;
P_cam = Tr · P_lidar · Tr⁻¹ with Tr = cam_from_velo, as scancov writes them), LiDAR poses
otherwise (riverside02).
"""

import argparse
import json
import os
import platform
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
BINARY = ROOT / "target" / "release" / "scancov"
WORK = ROOT / "out" / "odometry-peers"
SIM_FRAMES = 120
SIM_SEEDS = {"urban": 1, "highway": 2, "mixed": 3}
SIM_ROUGHNESS = 0.02  # m RMS: asphalt-like texture, as the README's simulated test sets
RIVERSIDE_LAST = 165  # riverside02's reference poses are invalid after this keyframe
KISS_VERSION = "1.3.0"
KISS_MAX_RANGE = 100.0  # KISS-ICP's default (its KITTI and MulRan setting); voxel = 1.0 m
SCALED = "KISS-ICP, time-scaled guess"


# --- sequences -------------------------------------------------------------------------------

def scan_files(seq):
    """The sequence's scans in frame order (velodyne/*.bin, else scans/*.pcd), as scancov lists
    them."""
    for sub, ext in (("velodyne", ".bin"), ("scans", ".pcd")):
        d = seq / sub
        if d.is_dir():
            return sub, sorted(p for p in d.iterdir()
                               if p.suffix.lower() == ext and not p.name.startswith("."))
    sys.exit(f"{seq}: no velodyne/*.bin or scans/*.pcd")


def simulated(world, roughness):
    """out/odometry-peers/<world> (or <world>-roughness<R> for another texture): SIM_FRAMES
    frames of `scancov simulate`, made once."""
    name = world if roughness == SIM_ROUGHNESS else f"{world}-roughness{roughness:g}"
    seq = WORK / name
    if (seq / "poses.txt").is_file():
        made = json.loads((seq / "world.json").read_text())
        made = made["sensor"]["surface_roughness"], made["seed"], made["frames"]
        if made != (roughness, SIM_SEEDS[world], SIM_FRAMES):
            sys.exit(f"{seq} was simulated with surface roughness {made[0]}, seed {made[1]}, "
                     f"{made[2]} frames, not {roughness}, {SIM_SEEDS[world]}, {SIM_FRAMES}: "
                     "remove it to make it again")
        return seq
    partial = WORK / f".{name}.partial"
    if partial.exists():
        shutil.rmtree(partial)
    print(f"simulating {world} (seed {SIM_SEEDS[world]}, {SIM_FRAMES} frames, surface roughness "
          f"{roughness:g} m) into {seq}", file=sys.stderr)
    subprocess.run([str(BINARY), "simulate", "--world", world, "--frames", str(SIM_FRAMES),
                    "--seed", str(SIM_SEEDS[world]), "--surface-roughness", str(roughness),
                    "--out", str(partial)],
                   check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    partial.rename(seq)
    return seq


def first_frames(src, dst, count):
    """A sequence directory `dst` holding the first `count` frames of `src`: links to its scans,
    the first `count` lines of its per-frame files, and its calib.txt. Remade on every run."""
    sub, scans = scan_files(src)
    if len(scans) < count:
        sys.exit(f"{src} has {len(scans)} scans, fewer than the {count} asked for")
    if dst.exists():
        shutil.rmtree(dst)
    (dst / sub).mkdir(parents=True)
    for scan in scans[:count]:
        (dst / sub / scan.name).symlink_to(scan.resolve())
    for name in ("poses.txt", "times.txt", "wheel_speed.txt"):
        if (src / name).is_file():
            lines = (src / name).read_text().splitlines(keepends=True)
            (dst / name).write_text("".join(lines[:count]))
    if (src / "calib.txt").is_file():
        shutil.copyfile(src / "calib.txt", dst / "calib.txt")
    return dst


def sequences(names, frames, roughness):
    """(name, directory) of each sequence to run, made under out/odometry-peers/."""
    out = []
    for name in names:
        if name in SIM_SEEDS:
            if frames is not None and frames > SIM_FRAMES:
                sys.exit(f"--frames {frames}: the simulated sequences have {SIM_FRAMES} frames")
            seq = simulated(name, roughness)
            if frames is not None and frames < SIM_FRAMES:
                seq = first_frames(seq, seq.with_name(f"{seq.name}-0-{frames - 1}"), frames)
            out.append((name, seq))
            continue
        root = os.environ.get("SCANCOV_REAL_DATA")
        if not root:
            print("SCANCOV_REAL_DATA is not set: skipping the real sequence riverside02 "
                  "(set it to the directory holding riverside02/)", file=sys.stderr)
            continue
        src = Path(root) / "riverside02"
        if not src.is_dir():
            sys.exit(f"{src}: missing (SCANCOV_REAL_DATA={root})")
        count = RIVERSIDE_LAST + 1 if frames is None else min(frames, RIVERSIDE_LAST + 1)
        out.append((f"riverside02 0–{count - 1}",
                    first_frames(src, WORK / f"riverside02-0-{count - 1}", count)))
    return out


# --- reading scans and poses (for KISS-ICP) ----------------------------------------------------

def read_scan(path):
    """x y z of a scan (.bin or .pcd), through the project's Python client (installed into .venv
    by `make test`: `pip install ./clients/python`)."""
    from scancov.scans import read_scan as read_points
    return read_points(path)[:, :3]


def read_kitti_poses(path):
    rows = np.loadtxt(path, ndmin=2)
    poses = np.tile(np.eye(4), (len(rows), 1, 1))
    poses[:, :3, :] = rows.reshape(-1, 3, 4)
    return poses


def read_cam_from_velo(seq):
    """calib.txt's Tr (or Tr_velo_to_cam) as a 4×4, or None without calib.txt."""
    path = seq / "calib.txt"
    if not path.is_file():
        return None
    for line in path.read_text().splitlines():
        key, _, values = line.partition(":")
        if key.strip() in ("Tr", "Tr_velo_to_cam"):
            tr = np.eye(4)
            tr[:3, :] = np.array(values.split(), dtype=float).reshape(3, 4)
            return tr
    sys.exit(f"{path}: no Tr line")


def hat(v):
    return np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])


def so3_left_jacobian(phi):
    theta, k = np.linalg.norm(phi), hat(phi)
    if theta < 1e-9:
        return np.eye(3) + k / 2
    return (np.eye(3) + (1 - np.cos(theta)) / theta**2 * k
            + (theta - np.sin(theta)) / theta**3 * k @ k)


def se3_scaled(t, ratio):
    """exp(ratio · log(t)) of a rigid 4×4, with SE(3)'s own log and exp (src/geometry's Se3)."""
    r = t[:3, :3]
    angle = np.arccos(np.clip((np.trace(r) - 1) / 2, -1, 1))
    axis = np.array([r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1]])
    phi = axis * (0.5 if angle < 1e-9 else angle / (2 * np.sin(angle)))
    rho = np.linalg.solve(so3_left_jacobian(phi), t[:3, 3])
    phi, rho = ratio * phi, ratio * rho
    theta, k = np.linalg.norm(phi), hat(phi)
    rot = np.eye(3) + k if theta < 1e-9 else (
        np.eye(3) + np.sin(theta) / theta * k + (1 - np.cos(theta)) / theta**2 * k @ k)
    out = np.eye(4)
    out[:3, :3], out[:3, 3] = rot, so3_left_jacobian(phi) @ rho
    return out


def write_kitti_poses(path, poses):
    np.savetxt(path, poses[:, :3, :].reshape(-1, 12), fmt="%.12e")


# --- the two tools -----------------------------------------------------------------------------

def thread_env(threads):
    env = dict(os.environ)
    for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS",
                "RAYON_NUM_THREADS"):
        env[var] = str(threads)
    return env


def run_scancov(seq, threads, out):
    result = subprocess.run(
        [str(BINARY), "odometry", "--sequence", str(seq), "--out", str(out), "--json",
         "--threads", str(threads)],
        check=True, capture_output=True, text=True, env=thread_env(threads))
    summary = json.loads(result.stdout)
    # Less the frame's scan reading, where the binary reports it (`stages.load`).
    seconds = [f["seconds"] - f.get("stages", {}).get("load", 0.0) for f in summary["per_frame"]]
    return np.array(seconds[1:]), summary["failed"]


def run_kiss(seq, threads, out, time_scaled=False):
    result = subprocess.run(
        [sys.executable, __file__, "--kiss-worker", str(seq), "--threads", str(threads),
         "--kiss-out", str(out)] + (["--kiss-time-scaled"] if time_scaled else []),
        check=True, capture_output=True, text=True, env=thread_env(threads))
    summary = json.loads(result.stdout)
    return np.array(summary["seconds"][1:]), 0


def kiss_config(threads):
    from kiss_icp.config import load_config

    config = load_config(None)  # KISS-ICP's defaults; voxel_size = max_range / 100
    assert config.data.max_range == KISS_MAX_RANGE and config.mapping.voxel_size == 1.0
    config.data.deskew = False
    config.registration.max_num_threads = threads
    return config


def step_ratios(seq, count):
    """dt_k / dt_{k−1} clamped to [0.5, 2] (1 where undefined), as scancov scales its
    constant-velocity guess (src/odometry.rs); all 1 without times.txt."""
    ratios = np.ones(count)
    if (seq / "times.txt").is_file():
        t = np.loadtxt(seq / "times.txt", ndmin=1)
        for k in range(2, count):
            dt_prev, dt = t[k - 1] - t[k - 2], t[k] - t[k - 1]
            if dt_prev > 0 and dt > 0:
                ratios[k] = np.clip(dt / dt_prev, 0.5, 2.0)
    return ratios


def kiss_worker(seq, threads, out, time_scaled):
    """One KISS-ICP run over `seq` in this (fresh) process: poses to `out` in the frame of
    poses.txt, the per-frame `register_frame` seconds as JSON on stdout. `time_scaled`: before
    each frame, scale KISS-ICP's prediction (`last_delta`, the last frame-to-frame motion) by
    the ratio of the time steps, as scancov does; otherwise KISS-ICP exactly as shipped."""
    import kiss_icp
    from kiss_icp.kiss_icp import KissICP

    _, scans = scan_files(seq)
    clouds = [read_scan(p) for p in scans]  # float32, untimed
    ratios = step_ratios(seq, len(scans))
    odometry = KissICP(config=kiss_config(threads))
    no_times = np.array([])
    seconds, relative = [], []
    for k, cloud in enumerate(clouds):
        points = np.ascontiguousarray(cloud, dtype=np.float64)  # untimed, as a loader would
        start = time.perf_counter()
        if time_scaled and ratios[k] != 1:
            odometry.last_delta = se3_scaled(odometry.last_delta, ratios[k])
        odometry.register_frame(points, no_times)
        seconds.append(time.perf_counter() - start)
        relative.append(np.array(odometry.last_pose))  # lidar_0 from lidar_k
    relative = np.array(relative)
    reference = read_kitti_poses(seq / "poses.txt")[0]
    tr = read_cam_from_velo(seq)
    if tr is None:
        poses = reference @ relative
    else:
        # scancov: sensor_0 = Tr⁻¹ · cam_0 · Tr, sensor_k = sensor_0 · relative_k, written back
        # as cam_k = Tr · sensor_k · Tr⁻¹ (src/cloud/io/calib.rs).
        velo_from_cam = np.linalg.inv(tr)
        sensor = (velo_from_cam @ reference @ tr) @ relative
        poses = tr @ sensor @ velo_from_cam
    write_kitti_poses(out, poses)
    json.dump({"seconds": seconds, "version": kiss_icp.__version__}, sys.stdout)


def metrics(reference, estimate):
    out = subprocess.run(
        [str(BINARY), "metrics", "--reference", str(reference), "--estimate", str(estimate),
         "--align", "none", "--delta", "1", "--delta-unit", "frames", "--json"],
        check=True, capture_output=True, text=True).stdout
    v = json.loads(out)
    return v["ape"]["translation_m"]["rmse"], v["rpe"]["translation_m"]["rmse"]


# --- main --------------------------------------------------------------------------------------

def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    parser.add_argument("--frames", type=int, default=None,
                        help=f"first N frames of each sequence (simulated: of {SIM_FRAMES}; "
                             f"riverside02: of {RIVERSIDE_LAST + 1})")
    parser.add_argument("--sequences", nargs="+", default=[*SIM_SEEDS, "riverside02"],
                        choices=[*SIM_SEEDS, "riverside02"])
    parser.add_argument("--surface-roughness", type=float, default=SIM_ROUGHNESS, metavar="M",
                        help="texture of the simulated worlds (m RMS; 0: exact planes)")
    parser.add_argument("--quick", action="store_true",
                        help="smoke test: 30 urban frames, 1 thread, 1 round")
    parser.add_argument("--kiss-worker", type=Path, help=argparse.SUPPRESS)
    parser.add_argument("--kiss-out", type=Path, help=argparse.SUPPRESS)
    parser.add_argument("--kiss-time-scaled", action="store_true",
                        help="also a KISS-ICP row whose prediction is scaled by the time steps "
                             "as scancov's is (on sequences with irregular times.txt)")
    args = parser.parse_args()
    if args.kiss_worker:
        return kiss_worker(args.kiss_worker, args.threads[0], args.kiss_out,
                           args.kiss_time_scaled)
    if args.quick:
        args.frames, args.sequences, args.threads, args.rounds = 30, ["urban"], [1], 1
    if args.frames is not None and args.frames < 2:
        sys.exit("--frames must be at least 2")
    if not BINARY.is_file():
        sys.exit(f"{BINARY} is missing: cargo build --release")
    try:
        import kiss_icp
    except ModuleNotFoundError:
        sys.exit(f"kiss_icp is missing: {sys.executable} -m pip install kiss-icp=={KISS_VERSION}")
    if kiss_icp.__version__ != KISS_VERSION:
        print(f"warning: kiss_icp {kiss_icp.__version__}, not {KISS_VERSION}", file=sys.stderr)

    WORK.mkdir(parents=True, exist_ok=True)
    seqs = sequences(args.sequences, args.frames, args.surface_roughness)
    if not seqs:
        sys.exit("no sequence to run")
    tools = {"scancov": run_scancov, "KISS-ICP": run_kiss,
             SCALED: lambda seq, threads, out: run_kiss(seq, threads, out, time_scaled=True)}
    rows = []  # the tools of each sequence
    for _, seq in seqs:
        scaled = args.kiss_time_scaled and (step_ratios(seq, len(scan_files(seq)[1])) != 1).any()
        rows.append(["scancov", "KISS-ICP"] + ([SCALED] if scaled else []))
    times, failed = {}, {}
    with tempfile.TemporaryDirectory(prefix="odometry-peers-") as tmp:
        tmp = Path(tmp)
        for r in range(args.rounds):
            for s, (name, seq) in enumerate(seqs):
                order = rows[s] if r % 2 == 0 else rows[s][::-1]
                for threads in args.threads:
                    for tool in order:
                        print(f"round {r + 1}/{args.rounds}: {name}, {threads} thread(s), {tool}",
                              file=sys.stderr)
                        out = tmp / f"{s}-{threads}-{list(tools).index(tool)}.txt"
                        seconds, fails = tools[tool](seq, threads, out)
                        times.setdefault((s, threads, tool), []).append(seconds)
                        failed[(s, threads, tool)] = fails
        # The last round's poses (scancov's do not depend on the threads).
        accuracy = {(s, threads, tool): metrics(
                        seqs[s][1] / "poses.txt",
                        tmp / f"{s}-{threads}-{list(tools).index(tool)}.txt")
                    for s, threads, tool in times}

    cpu = next((line.split(":", 1)[1].strip() for line in
                Path("/proc/cpuinfo").read_text().splitlines() if line.startswith("model name")),
               platform.processor())
    print(f"LiDAR odometry, scancov beside KISS-ICP {kiss_icp.__version__}, {args.rounds} "
          f"interleaved round(s), {cpu}, {os.cpu_count()} logical CPUs")
    print("ms/frame over frames 1..N−1 of every round; APE without alignment (both start at the "
          "reference's first pose); RPE delta 1 frame; translation RMSE in m")
    if any(name in SIM_SEEDS for name, _ in seqs):
        print(f"simulated: {SIM_FRAMES}-frame drives at seeds "
              + ", ".join(f"{w} {seed}" for w, seed in SIM_SEEDS.items())
              + f", surface roughness {args.surface_roughness:g} m")
    print()
    print("| sequence | frames | threads | tool | ms/frame median | ms/frame mean | frames/s "
          "| APE RMSE (m) | RPE (m) |")
    print("|---|---:|---:|---|---:|---:|---:|---:|---:|")
    for s, (name, seq) in enumerate(seqs):
        frames = len(scan_files(seq)[1])
        for threads in args.threads:
            fps = {}
            for tool in rows[s]:
                key = (s, threads, tool)
                t = 1e3 * np.concatenate(times[key])
                fps[tool] = 1e3 / t.mean()
                ape, rpe = accuracy[key]
                label = tool + (f" ({failed[key]} failed)" if failed[key] else "")
                print(f"| {name} | {frames} | {threads} | {label} | {np.median(t):.1f} | "
                      f"{t.mean():.1f} | {fps[tool]:.1f} | {ape:.3f} | {rpe:.4f} |")
            print(f"| {name} | {frames} | {threads} | *scancov fps / KISS-ICP fps* | | | "
                  f"*{fps['scancov'] / fps['KISS-ICP']:.2f}×* | | |")


if __name__ == "__main__":
    main()
