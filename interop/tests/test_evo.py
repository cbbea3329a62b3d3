"""`uwnav-eval eval traj` against evo itself, on generated trajectories.

evo (PyPI, GPL) is a test oracle only: nothing links it. Each case writes a reference and an
estimate (random SE(3) walks; the estimate a Sim(3) copy with noise, with repeated and missing
stamps and a time offset), runs our command, and computes the same figures with evo's Python
API as `evo_ape` / `evo_rpe` do: association (`sync.associate_trajectories`), alignment
(`align` with or without scale, or scale alone, on the first n poses or all), then APE and RPE
(`metrics.APE`, `metrics.RPE`) in every mode the command offers. Every statistic must agree to
1e-6 relative.
"""

import itertools
import json
import subprocess
from pathlib import Path

import numpy as np
import pytest
from evo.core import metrics, sync
from evo.tools import file_interface
from scipy.spatial.transform import Rotation

REL_TOL = 1e-6
# Below this, metres, two errors are both zero to rounding (a repeated pose pairs with itself).
ABS_TOL = 1e-12
STATS = ("rmse", "mean", "median", "std", "min", "max", "sse")


def walk(rng, n):
    """n poses of a random SE(3) walk: 3-30 cm steps, a few degrees of turn each."""
    positions, rotations = [np.zeros(3)], [Rotation.identity()]
    heading = rng.normal(size=3)
    for _ in range(n - 1):
        heading = heading + rng.normal(scale=0.3, size=3)
        step = heading / np.linalg.norm(heading) * rng.uniform(0.03, 0.3)
        positions.append(positions[-1] + step)
        rotations.append(rotations[-1] * Rotation.from_rotvec(rng.normal(scale=0.05, size=3)))
    return np.array(positions), rotations


def estimate_of(rng, positions, rotations, scale):
    """The walk seen through a random Sim(3), with centimetre and sub-degree noise."""
    world = Rotation.from_rotvec(rng.normal(size=3))
    offset = rng.normal(scale=5.0, size=3)
    est_positions = np.array(
        [scale * world.apply(p) + offset + rng.normal(scale=0.02, size=3) for p in positions]
    )
    est_rotations = [
        world * r * Rotation.from_rotvec(rng.normal(scale=0.01, size=3)) for r in rotations
    ]
    return est_positions, est_rotations


def write_tum(path, stamps, positions, rotations):
    with open(path, "w") as f:
        for t, p, r in zip(stamps, positions, rotations):
            q = r.as_quat()  # x y z w, as TUM
            f.write(" ".join(repr(float(v)) for v in (t, *p, *q)) + "\n")


def write_kitti(path, positions, rotations):
    with open(path, "w") as f:
        for p, r in zip(positions, rotations):
            m = np.hstack([r.as_matrix(), p.reshape(3, 1)])
            f.write(" ".join(repr(float(v)) for v in m.ravel()) + "\n")


def write_euroc(path, stamps, positions, rotations):
    with open(path, "w") as f:
        f.write("#timestamp,p_x,p_y,p_z,q_w,q_x,q_y,q_z,v_x,v_y,v_z,w_x,w_y,w_z,a_x,a_y,a_z\n")
        for t, p, r in zip(stamps, positions, rotations):
            x, y, z, w = r.as_quat()
            row = [str(int(t))] + [repr(float(v)) for v in (*p, w, x, y, z)] + ["0"] * 9
            f.write(",".join(row) + "\n")


def make_case(tmp, seed, fmt):
    """Reference and estimate files of one generated case; returns their paths and offset."""
    rng = np.random.default_rng(seed)
    n = 400
    positions, rotations = walk(rng, n)
    scale = rng.uniform(0.5, 2.0)
    est_positions, est_rotations = estimate_of(rng, positions, rotations, scale)
    ref, est = tmp / f"ref-{seed}.{fmt}", tmp / f"est-{seed}.txt"
    if fmt == "kitti":
        write_kitti(ref, positions, rotations)
        write_kitti(est, est_positions, est_rotations)
        return ref, est, 0.0
    # Stamps at an uneven 10-30 Hz. Two kinds of case, by seed: the estimate drops a tenth of
    # its poses, jitters its stamps by up to 3 ms and runs on a clock offset by `offset`
    # seconds; or it keeps every pose, on the reference's own clock (stamps exactly equal).
    # Either way it repeats a few stamps with a pose 1 mm on, so which of the repeats is taken
    # shows in the figures.
    stamps = np.cumsum(rng.uniform(0.033, 0.1, size=n))
    sparse = seed % 2 == 0
    keep = np.sort(rng.choice(n, size=int(0.9 * n), replace=False)) if sparse else np.arange(n)
    repeats = set(rng.choice(keep[1:-1], size=5, replace=False).tolist())
    offset = float(rng.uniform(-0.5, 0.5)) if sparse else 0.0
    jitter = rng.uniform(-0.003, 0.003, size=n) if sparse else np.zeros(n)
    rows, row_positions = [], []
    for i in keep:
        rows.append(i)
        row_positions.append(est_positions[i])
        if i in repeats:
            rows.append(i)
            row_positions.append(est_positions[i] + 0.001)
    est_stamps = [stamps[i] - offset + jitter[i] for i in rows]
    write_tum(est, est_stamps, row_positions, [est_rotations[i] for i in rows])
    if fmt == "euroc":
        write_euroc(ref, np.round(stamps * 1e9), positions, rotations)
    else:
        write_tum(ref, stamps, positions, rotations)
    return ref, est, offset


def evo_figures(ref_path, est_path, fmt, offset, align, n_align, delta, unit, all_pairs,
                from_reference):
    """APE and RPE statistics as evo_ape and evo_rpe compute them."""
    if fmt == "kitti":
        ref = file_interface.read_kitti_poses_file(ref_path)
        est = file_interface.read_kitti_poses_file(est_path)
    else:
        if fmt == "euroc":
            ref = file_interface.read_euroc_csv_trajectory(ref_path)
        else:
            ref = file_interface.read_tum_trajectory_file(ref_path)
        est = file_interface.read_tum_trajectory_file(est_path)
        ref, est = sync.associate_trajectories(ref, est, max_diff=0.01, offset_2=offset)
    if align != "none":
        est.align(
            ref,
            correct_scale=align == "sim3",
            correct_only_scale=align == "scale",
            n=n_align if n_align else -1,
        )
    ape = metrics.APE(metrics.PoseRelation.translation_part)
    ape.process_data((ref, est))
    rpe = metrics.RPE(
        metrics.PoseRelation.translation_part,
        delta=delta,
        delta_unit=metrics.Unit.meters if unit == "m" else metrics.Unit.frames,
        rel_delta_tol=0.1,
        all_pairs=all_pairs,
        pairs_from_reference=from_reference,
    )
    rpe.process_data((ref, est))
    return (
        {"count": len(ape.error), **ape.get_all_statistics()},
        {"count": len(rpe.error), **rpe.get_all_statistics()},
    )


def our_figures(uwnav_eval, out, ref, est, fmt, offset, align, n_align, delta, unit,
                all_pairs, from_reference):
    args = [
        uwnav_eval, "eval", "traj", "--ref", ref, "--est", est, "--format", fmt,
        "--est-format", "kitti" if fmt == "kitti" else "tum",
        "--align", align, "--delta", repr(delta), "--delta-unit", unit,
        "--t-max-diff", "0.01", f"--t-offset={offset!r}", "--out", out,
    ]
    if n_align:
        args += ["--n-align", str(n_align)]
    if all_pairs:
        args.append("--all-pairs")
    if from_reference:
        args.append("--pairs-from-reference")
    subprocess.run(args, check=True, stdout=subprocess.DEVNULL, timeout=300)
    report = json.loads((Path(out) / "traj.json").read_text())
    return report["ape"], report["rpe"]


def assert_agree(ours, evo, what):
    assert ours["count"] == evo["count"], f"{what}: {ours['count']} pairs, evo {evo['count']}"
    for name in STATS:
        a, b = ours[name], float(evo[name])
        assert abs(a - b) <= REL_TOL * abs(b) + ABS_TOL, (
            f"{what} {name}: ours {a!r}, evo {b!r}, relative {abs(a - b) / max(abs(b), 1e-300):.2e}"
        )


# Every mode the command offers, each on its own generated case (seed = index), so that the
# cases vary too: formats x alignments x RPE modes, and alignment on the first poses only.
ALIGNMENTS = ["none", "se3", "sim3", "scale"]
RPE_MODES = [
    (1, "frames", False, False),
    (10, "frames", False, False),
    (5, "frames", True, False),
    (1.0, "m", False, False),
    (2.5, "m", True, False),
    (1.0, "m", False, True),
]
CASES = [
    (fmt, align, None, *mode)
    for fmt, align, mode in itertools.product(["tum", "kitti", "euroc"], ALIGNMENTS, RPE_MODES)
    if not (fmt != "tum" and mode[3])  # pairs on the reference: once per alignment, on TUM
] + [("tum", "sim3", 50, 1.0, "m", False, False), ("kitti", "se3", 100, 10, "frames", True, False)]


@pytest.mark.parametrize("case", range(len(CASES)))
def test_traj_equals_evo(case, uwnav_eval, tmp_path):
    fmt, align, n_align, delta, unit, all_pairs, from_reference = CASES[case]
    ref, est, offset = make_case(tmp_path, case, fmt)
    what = f"case {case} ({fmt}, align {align}, n {n_align}, delta {delta} {unit}, " \
        f"all pairs {all_pairs}, from reference {from_reference})"
    settings = (fmt, offset, align, n_align, delta, unit, all_pairs, from_reference)
    evo_ape, evo_rpe = evo_figures(ref, est, *settings)
    ours_ape, ours_rpe = our_figures(uwnav_eval, tmp_path / "out", ref, est, *settings)
    assert_agree(ours_ape, evo_ape, f"APE, {what}")
    assert_agree(ours_rpe, evo_rpe, f"RPE, {what}")
