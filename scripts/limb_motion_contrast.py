#!/usr/bin/env python3
"""Moving against still limbs, by the diver's range: what the 2D tracks and the lifted poses
carry of a kick (README, "The lifted motion by the diver's range"). SYNTHETIC recordings only:
it needs the simulator's ground truth.

  python limb_motion_contrast.py 2d RECORDING.mcap ...
      the second difference of the limb ends (wrists, ankles; left-hip-relative, pixels per
      frame^2) in the truth projected into the image and in the simulated detector's keypoints
      (frames whose joints are all at least 0.2 sure), for triples of consecutive frames split at
      the median true 3D acceleration (left-hip-relative, every joint): moving and still halves.
  python limb_motion_contrast.py lifted LIFTED.mcap ...
      the same for the lifted poses of `diverwatch lift run` (m/s^2), with second differences over
      1, 3, 5, 7 and 10 grid steps (0.1 to 1 s), split at the median of the truth's.

Prints medians per range band (the bands of `eval`). Reads MCAP with the PyPI `mcap` reader that
scripts/setup.sh installs into the project's venv; no other dependency.
"""

import bisect
import json
import math
import statistics
import sys
from collections import defaultdict

from mcap.reader import make_reader

LEFT_HIP, RIGHT_HIP = 6, 7
ENDS = (4, 5, 10, 11)
BANDS = ((0, 3), (3, 5), (5, 7), (7, 9), (9, 1e9))
DT = 0.1


def read(path):
    """Camera info, truth per track [(t, joints)], 2D per track {t: [(x, y, conf)]}, 3D per track {t: joints}."""
    cam, truth, kp, pose = None, defaultdict(list), defaultdict(dict), defaultdict(dict)
    with open(path, "rb") as f:
        for _, channel, message in make_reader(f).iter_messages():
            topic, d = channel.topic, json.loads(message.data)
            if topic.endswith("camera/front/info"):
                cam = d
            elif topic.endswith("truth/pose3d"):
                truth[d["track_id"]].append((d["header"]["capture_ns"], d["joints"]))
            elif topic.endswith("/pose2d"):
                kp[d["track_id"]][d["header"]["capture_ns"]] = [(k["x"], k["y"], k["confidence"]) for k in d["keypoints"]]
            elif topic.endswith("/pose3d"):
                pose[d["track_id"]][d["header"]["capture_ns"]] = d["joints"]
    return cam, truth, kp, pose


def rel(joints):
    r = joints[LEFT_HIP]
    return [[c - rc for c, rc in zip(j, r)] for j in joints]


def second_difference(a, b, c, joints):
    """Mean norm over `joints` of a - 2 b + c (lists of points)."""
    return statistics.fmean(math.dist([0.0] * len(a[j]), [x - 2 * y + z for x, y, z in zip(a[j], b[j], c[j])]) for j in joints)


def hip_range(joints):
    return math.hypot(*[(a + b) / 2 for a, b in zip(joints[LEFT_HIP], joints[RIGHT_HIP])])


def report(rows, unit):
    """rows: (range, true value, truth-side measure, observed measure)."""
    median = statistics.median(r[1] for r in rows)
    for lo, hi in BANDS:
        band = [r for r in rows if lo <= r[0] < hi]
        moving = [r for r in band if r[1] >= median]
        still = [r for r in band if r[1] < median]
        if len(moving) < 10 or len(still) < 10:
            continue
        m = lambda rs, k: statistics.median(r[k] for r in rs)  # noqa: E731
        name = f"{lo}-{hi} m" if hi < 1e9 else f">= {lo} m"
        print(f"  {name:>8} ({len(band)} triples): truth {m(moving, 2):.2f} moving / {m(still, 2):.2f} still "
              f"(x{m(moving, 2) / m(still, 2):.2f}), observed {m(moving, 3):.2f} / {m(still, 3):.2f} {unit} "
              f"(x{m(moving, 3) / m(still, 3):.2f})")


def two_d(paths):
    rows = []
    for path in paths:
        cam, truth, kp, _ = read(path)
        fx, fy = cam["fx"], cam["fy"]
        for track, samples in truth.items():
            seen = kp.get(track, {})
            for (ta, a), (tb, b), (tc, c) in zip(samples, samples[1:], samples[2:]):
                if not all(t in seen for t in (ta, tb, tc)) or min(k[2] for t in (ta, tb, tc) for k in seen[t]) < 0.2:
                    continue
                true3d = second_difference(rel(a), rel(b), rel(c), [j for j in range(12) if j != LEFT_HIP]) / DT**2
                project = lambda js: rel([[fx * x / z, fy * y / z] for x, y, z in js])  # noqa: E731
                detected = lambda t: rel([[x, y] for x, y, _ in seen[t]])  # noqa: E731
                rows.append((hip_range(b), true3d, second_difference(project(a), project(b), project(c), ENDS),
                             second_difference(detected(ta), detected(tb), detected(tc), ENDS)))
    print("limb ends' second difference, pixels per frame^2 (truth projected | detector's keypoints), medians:")
    report(rows, "px/frame^2")


def lifted(paths):
    for span in (1, 3, 5, 7, 10):
        rows = []
        for path in paths:
            _, truth, _, pose = read(path)
            for track, lifted_poses in pose.items():
                times = sorted(lifted_poses)
                tt = [t for t, _ in truth[track]]

                def truth_at(t, samples=truth[track], tt=tt):
                    i = bisect.bisect_left(tt, t)
                    if i <= 0 or i >= len(tt):
                        return None
                    w = (t - tt[i - 1]) / (tt[i] - tt[i - 1])
                    return [[p + w * (q - p) for p, q in zip(ja, jb)] for ja, jb in zip(samples[i - 1][1], samples[i][1])]

                for k in range(span, len(times) - span):
                    a, b, c = times[k - span], times[k], times[k + span]
                    if abs((c - a) - 2 * span * 100_000_000) > 5_000_000:
                        continue
                    ts = [truth_at(t) for t in (a, b, c)]
                    if any(t is None for t in ts):
                        continue
                    scale = (span * DT) ** 2
                    true_ends = second_difference(*[rel(t) for t in ts], ENDS) / scale
                    rows.append((hip_range(ts[1]), true_ends, true_ends,
                                 second_difference(*[rel(lifted_poses[t]) for t in (a, b, c)], ENDS) / scale))
        print(f"limb ends' second difference over {span} grid step(s) ({span * DT:.1f} s), m/s^2 (truth | lifted), medians:")
        report(rows, "m/s^2")


if __name__ == "__main__":
    if len(sys.argv) < 3 or sys.argv[1] not in ("2d", "lifted"):
        sys.exit(__doc__)
    (two_d if sys.argv[1] == "2d" else lifted)(sys.argv[2:])
