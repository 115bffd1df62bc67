"""A Gymnasium environment on servo's closed loop, for learned controllers.

    from servo.gym import ServoEnv

    env = ServoEnv("configs/paper-fig4.toml")
    obs, info = env.reset(seed=1)
    while True:
        obs, reward, terminated, truncated, info = env.step(policy(obs))
        if terminated or truncated:
            break

The observation is the step's pixels (``measured`` and ``goal``, ``(N, 2)``, NaN where not
seen, with their masks); the action is the twist ``[vx, vy, vz, wx, wy, wz]`` in the camera
frame (m/s, rad/s). The reward is minus the mean image error of the features seen now and in
the goal image, in pixels over 100 (0 at the goal). An episode is one run of ``servo.Simulation``
with the scene's noise seeded by ``reset(seed=...)``: it terminates when the run converges or
fails (lost, diverged) and is truncated at the scene's ``max_steps``; ``info`` holds the
``servo.Observation`` and, once the run has ended, its ``status`` and ``summary``. Every
episode's run folder is ``out`` (default a temporary folder), replaced at each reset.
Needs ``gymnasium`` (``pip install gymnasium``).
"""

import tempfile

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from . import Scene, Simulation


class ServoEnv(gym.Env):
    """servo's loop as an environment: the twist as the action, the step's pixels as the observation."""

    metadata = {"render_modes": []}

    def __init__(self, scene, out=None, oracle=False, image_every=0, log_every=1):
        self.scene = Scene.load(scene) if isinstance(scene, str) else scene
        self.out = out if out is not None else tempfile.mkdtemp(prefix="servo-gym-")
        self.oracle = oracle
        self.logs = {"image_every": image_every, "log_every": log_every}
        n = self.scene.features
        pixels = spaces.Box(-np.inf, np.inf, (n, 2), np.float64)
        self.observation_space = spaces.Dict(
            {"measured": pixels, "visible": spaces.MultiBinary(n), "goal": pixels, "goal_visible": spaces.MultiBinary(n)}
        )
        self.action_space = spaces.Box(-np.inf, np.inf, (6,), np.float64)
        self._sim = None
        self._last = None

    def _observation(self, obs):
        return {
            "measured": obs.measured,
            "visible": obs.visible.astype(np.int8),
            "goal": obs.goal,
            "goal_visible": obs.goal_visible.astype(np.int8),
        }

    @staticmethod
    def _reward(obs):
        both = obs.visible & obs.goal_visible
        if not both.any():
            return 0.0
        return -float(np.mean(np.linalg.norm(obs.measured[both] - obs.goal[both], axis=1))) / 100.0

    def reset(self, seed=None, options=None):
        super().reset(seed=seed)
        if self._sim is not None:
            self._sim.close()
        scene = self.scene if seed is None else self.scene.changed(f"[noise]\nseed = {int(seed)}")
        self._sim = Simulation(scene, name="gym", out=self.out, force=True, oracle=self.oracle, **self.logs)
        self._last = self._sim.observe()
        return self._observation(self._last), {"observation": self._last}

    def step(self, action):
        if self._sim is None or self._last is None:
            raise RuntimeError("reset the environment first")
        self._sim.apply(np.asarray(action, dtype=np.float64))
        obs = self._sim.observe()
        if obs is None:
            summary = self._sim.summary
            status = summary["status"]
            info = {"observation": self._last, "status": status, "summary": summary}
            last, self._last = self._last, None
            reward = 0.0 if status == "converged" else self._reward(last)
            return self._observation(last), reward, status != "max_steps", status == "max_steps", info
        self._last = obs
        return self._observation(obs), self._reward(obs), False, False, {"observation": obs}

    def close(self):
        if self._sim is not None:
            self._sim.close()
            self._sim = None
