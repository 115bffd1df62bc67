"""Writes opencv-distortion.csv: pixels of 3D points through distorting lenses, computed by
OpenCV's cv2.projectPoints (model "brown") and cv2.fisheye.projectPoints (model "fisheye"),
the independent reference of servo's lens models (tests/servo/lens.rs).

    python3 -m venv /tmp/cvenv
    /tmp/cvenv/bin/pip install numpy==2.2.1 opencv-python-headless==4.10.0.84
    /tmp/cvenv/bin/python tests/servo/data/opencv_distortion.py > tests/servo/data/opencv-distortion.csv
"""

import sys

import cv2
import numpy as np

K = np.array([[800.0, 0.0, 320.0], [0.0, 780.0, 250.0], [0.0, 0.0, 1.0]])
LENSES = [
    ("brown", [-0.28, 0.1, 0.001, -0.0005, 0.0]),  # OpenCV's order: k1, k2, p1, p2, k3
    ("brown", [-0.4, 0.25, -0.002, 0.003, -0.08]),
    ("brown", [0.15, -0.05, 0.0, 0.0, 0.01]),
    ("fisheye", [-0.05, 0.01, -0.002, 0.0005]),
    ("fisheye", [0.12, -0.08, 0.03, -0.005]),
]

rng = np.random.default_rng(20261224)
points = np.column_stack(
    [rng.uniform(-0.45, 0.45, 24), rng.uniform(-0.35, 0.35, 24), rng.uniform(0.8, 1.6, 24)]
)
zero = np.zeros(3)
out = sys.stdout
out.write("model,k1,k2,k3,k4,p1,p2,fx,fy,cx,cy,X,Y,Z,u,v\n")
for model, c in LENSES:
    if model == "brown":
        px, _ = cv2.projectPoints(points, zero, zero, K, np.array(c))
        k1, k2, p1, p2, k3 = c
        k4 = 0.0
    else:
        px, _ = cv2.fisheye.projectPoints(points.reshape(-1, 1, 3), zero, zero, K, np.array(c))
        k1, k2, k3, k4 = c
        p1 = p2 = 0.0
    for p, q in zip(points, px.reshape(-1, 2)):
        row = [k1, k2, k3, k4, p1, p2, K[0, 0], K[1, 1], K[0, 2], K[1, 2], *p, *q]
        out.write(model + "," + ",".join(repr(float(v)) for v in row) + "\n")
