"""Cost of a Python law per step: the same run with the built-in pbvs-oracle, with the same law
written in numpy (tests/test_servo.py) given to `servo.run` and stepped through
`servo.Simulation`, and with a law that returns zeros at once. Prints the median of `--repeat`
runs.

    python python/benchmarks/overhead.py [--scene configs/paper-fig4.toml] [--repeat 15]
"""

import argparse
import statistics
import tempfile
import time

import numpy as np

import servo


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--scene", default="configs/paper-fig4.toml")
    parser.add_argument("--repeat", type=int, default=15)
    args = parser.parse_args()
    scene = servo.Scene.load(args.scene)
    lv, lw = scene.gains

    def numpy_pbvs(obs):
        g = obs.goal_from_current
        v = -lv * (g[:3, :3].T @ g[:3, 3])
        return np.concatenate([v, -lw * servo.theta_u(g[:3, :3])])

    numpy_pbvs.oracle = True

    def zeros(obs):
        return (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)

    zeros.oracle = True
    laws = [("pbvs-oracle (built in)", "pbvs-oracle"), ("numpy pbvs", numpy_pbvs), ("zeros", zeros)]
    with tempfile.TemporaryDirectory() as tmp:
        # The zeros law runs to max_steps: time it per step like the others.
        for label, law in laws:
            times, steps = [], 0
            for k in range(args.repeat):
                start = time.perf_counter()
                summary = servo.run(scene, law, out=f"{tmp}/{k}-{label}", image_every=0)
                times.append(time.perf_counter() - start)
                steps = summary["steps"]
            per_step = statistics.median(times) / steps * 1e6
            print(f"{label:24} {steps:6} steps  {per_step:8.1f} us a step (median of {args.repeat})")
        # The same law stepped from Python (servo.Simulation: the loop in its own thread).
        times, steps = [], 0
        for k in range(args.repeat):
            start = time.perf_counter()
            sim = servo.Simulation(scene, name="stepped", out=f"{tmp}/{k}-stepped", oracle=True, image_every=0)
            while (obs := sim.observe()) is not None:
                sim.apply(numpy_pbvs(obs))
            times.append(time.perf_counter() - start)
            steps = sim.summary["steps"]
        per_step = statistics.median(times) / steps * 1e6
        print(f"{'numpy pbvs, Simulation':24} {steps:6} steps  {per_step:8.1f} us a step (median of {args.repeat})")


if __name__ == "__main__":
    main()
