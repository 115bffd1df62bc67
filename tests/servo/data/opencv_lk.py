"""servo's tracker against OpenCV's calcOpticalFlowPyrLK on the same frames (docs/images.md).

    cargo run --release --example klt_frames -- configs/paper-fig4-images.toml DIR
    python3 tests/servo/data/opencv_lk.py DIR [WINDOW LEVELS ITERATIONS FB_PX]

Reads the frame pairs and tracks.csv the example wrote, tracks every feature's true first
pixel into the second frame with OpenCV (forward, then back for the same round-trip check as
servo's, EPS 0.01 px or ITERATIONS, OpenCV's default minimum eigenvalue 1e-4), and prints, for both trackers,
the tracks kept and the median and 95th percentile of their error against the true second
pixel, and the median distance between the two trackers' positions where both kept a track.
Defaults: paper-fig4-images's window 15, 3 levels (OpenCV's maxLevel 2), 30 iterations, 0.5 px.
"""
import csv
import sys
from collections import defaultdict

import cv2
import numpy as np


def percentile(values, q):
    return float(np.percentile(values, q)) if values else float("nan")


def main():
    folder = sys.argv[1]
    window, levels, iterations, fb = (int(sys.argv[2]) if len(sys.argv) > 2 else 15,
                                      int(sys.argv[3]) if len(sys.argv) > 3 else 3,
                                      int(sys.argv[4]) if len(sys.argv) > 4 else 30,
                                      float(sys.argv[5]) if len(sys.argv) > 5 else 0.5)
    pairs = defaultdict(list)
    with open(f"{folder}/tracks.csv") as f:
        for row in csv.DictReader(f):
            pairs[int(row["pair"])].append(row)
    criteria = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, iterations, 0.01)
    params = dict(winSize=(window, window), maxLevel=levels - 1, criteria=criteria,
                  minEigThreshold=1e-4)
    servo_err, cv_err, between, total = [], [], [], 0
    for pair, rows in sorted(pairs.items()):
        a = cv2.imread(f"{folder}/{pair}-0.png", cv2.IMREAD_GRAYSCALE)
        b = cv2.imread(f"{folder}/{pair}-1.png", cv2.IMREAD_GRAYSCALE)
        # OpenCV's pixel centres are at integers, servo's at + 0.5.
        p0 = np.array([[float(r["u0"]) - 0.5, float(r["v0"]) - 0.5] for r in rows], np.float32)
        p1, ok, _ = cv2.calcOpticalFlowPyrLK(a, b, p0, None, **params)
        back, ok_back, _ = cv2.calcOpticalFlowPyrLK(b, a, p1, None, **params)
        round_trip = np.linalg.norm(back - p0, axis=1)
        for r, q, good, good_back, trip in zip(rows, p1, ok[:, 0], ok_back[:, 0], round_trip):
            total += 1
            truth = np.array([float(r["u1"]), float(r["v1"])])
            mine = None
            if good and good_back and trip <= fb:
                mine = q + 0.5
                cv_err.append(float(np.linalg.norm(mine - truth)))
            if r["servo_u1"]:
                theirs = np.array([float(r["servo_u1"]), float(r["servo_v1"])])
                servo_err.append(float(np.linalg.norm(theirs - truth)))
                if mine is not None:
                    between.append(float(np.linalg.norm(theirs - mine)))
    for name, e in [("servo (optical-flow-lk)", servo_err), (f"OpenCV {cv2.__version__}", cv_err)]:
        print(f"{name:24s} kept {len(e)} of {total}: median {percentile(e, 50):.4f} px, "
              f"p95 {percentile(e, 95):.4f} px")
    print(f"between the two, where both kept a track ({len(between)}): median "
          f"{percentile(between, 50):.4f} px, p95 {percentile(between, 95):.4f} px")


if __name__ == "__main__":
    main()
