"""servo: homography-based visual servoing, with laws written in Python.

The Rust library is the one implementation: ``servo.run`` drives the same closed loop,
noise, stop rules and run folders as the ``servo`` command line, calling a Python law once a
step.

    import numpy as np
    import servo

    scene = servo.Scene.load("configs/paper-fig4.toml")

    def pbvs(obs):                      # an oracle law: it reads the true pose
        g = obs.goal_from_current       # 4 x 4, (R, t) = C*TC
        lv, lw = scene.gains
        v = -lv * (g[:3, :3].T @ g[:3, 3])
        w = -lw * servo.theta_u(g[:3, :3])
        return np.concatenate([v, w])   # [vx, vy, vz, wx, wy, wz], camera frame
    pbvs.oracle = True

    summary = servo.run(scene, pbvs, out="runs/my-pbvs", force=True)
    print(summary["status"], summary["steps"])
"""

from ._servo import Observation, Scene, SceneError, Simulation, Vision, __version__, batch, laws, run, theta_u

__all__ = ["Observation", "Scene", "SceneError", "Simulation", "Vision", "batch", "laws", "run", "theta_u", "__version__"]
