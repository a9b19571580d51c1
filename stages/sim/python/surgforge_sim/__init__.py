"""surgforge's tumour-removal environment as a Gymnasium environment.

    import gymnasium as gym, surgforge_sim
    env = gym.make("surgforge/TumourRemoval-v0", scene_dir="build/sample/work/case_00000/scene")
    obs, info = env.reset(seed=0)
    obs, reward, terminated, truncated, info = env.step(env.action_space.sample())

Observations use the dataset's keys (so policies trained on a surgforge dataset or its LeRobot
export can be evaluated here unchanged):

- ``observation.images.color``: (H, W, 3) uint8, RGB
- ``observation.images.depth``: (H, W, 1) uint16, millimetres along the optical axis, 0 = no hit
- ``observation.state``: (16,) float32, the tool state (``STATE_NAMES``; mm, quaternion x y z w,
  cutting flag 0/1, jaw opening rad)

An action is the next 16-value state (the dataset's ``action``); the environment clamps it to the
workspace and the tools' speed limits and counts the clamps in ``info["clamps"]``.

``reset(seed=s, options={"state": x})`` starts at the 16-value state ``x`` (a recorded episode's
first state) instead of the tools' start poses.

Reward is sparse: 1 on the step that completes the task, 0 otherwise. ``terminated`` is true on
success and on every failure but the time limit, which is ``truncated``; ``info`` holds the
episode's metrics (``success``, ``failure``, ``path_coverage``, ``max_path_deviation_mm``,
``healthy_cut_mm``, ``max_penetration_mm``, ``duration_s``, ...).
"""

from __future__ import annotations

import json
import os
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from . import _native

__all__ = ["SurgforgeEnv", "STATE_NAMES"]

STATE_NAMES: list[str] = list(_native.state_names())
COLOR = "observation.images.color"
DEPTH = "observation.images.depth"
STATE = "observation.state"


class SurgforgeEnv(gym.Env):
    """One scene (a scene stage directory, a dataset's ``scenes/<patient>/``, or a variant of it)."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 30}

    def __init__(self, scene_dir: str | os.PathLike, params: dict[str, Any] | None = None, render_mode: str | None = None):
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode {render_mode!r}: only 'rgb_array' is supported")
        self.render_mode = render_mode
        self._env = _native.Env(os.fspath(scene_dir), json.dumps(params) if params is not None else None)
        p = json.loads(self._env.params())
        self.params = p
        self.metadata = {**self.metadata, "render_fps": int(round(p["control_hz"]))}
        h, w = self._env.height, self._env.width
        self._shape = (h, w)
        lo, hi = self._env.workspace()
        big = np.float32(np.finfo(np.float32).max)
        self.observation_space = spaces.Dict(
            {
                COLOR: spaces.Box(0, 255, (h, w, 3), np.uint8),
                DEPTH: spaces.Box(0, 65535, (h, w, 1), np.uint16),
                STATE: spaces.Box(-big, big, (16,), np.float32),
            }
        )
        low = np.array([*lo, -1, -1, -1, -1, *lo, -1, -1, -1, -1, 0, 0], dtype=np.float32)
        high = np.array([*hi, 1, 1, 1, 1, *hi, 1, 1, 1, 1, 1, p["jaw_max_rad"]], dtype=np.float32)
        self.action_space = spaces.Box(low, high, (16,), np.float32)
        self._last = None
        self._ended = False

    def _obs(self, rgb: bytes, depth: bytes, state) -> dict[str, np.ndarray]:
        h, w = self._shape
        obs = {
            COLOR: np.frombuffer(rgb, dtype=np.uint8).reshape(h, w, 3).copy(),
            DEPTH: np.frombuffer(depth, dtype="<u2").astype(np.uint16).reshape(h, w, 1),
            STATE: np.asarray(state, dtype=np.float32),
        }
        self._last = obs
        return obs

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        s = int(self.np_random.integers(0, 2**63 - 1)) if seed is None else int(seed) & (2**64 - 1)
        state = None if not options or options.get("state") is None else np.asarray(options["state"], dtype=np.float32)
        obs = self._obs(*self._env.reset(s, None if state is None else state.reshape(16).tolist()))
        self._ended = False
        return obs, json.loads(self._env.metrics())

    def step(self, action):
        a = np.asarray(action, dtype=np.float32).reshape(16)
        rgb, depth, state, done, info_json = self._env.step(a.tolist(), True)
        info = json.loads(info_json)
        m = info["metrics"]
        obs = self._obs(rgb, depth, state)
        reward = 1.0 if (done and m["success"] and not self._ended) else 0.0
        self._ended = self._ended or done
        truncated = bool(done and m["failure"] == "timeout")
        terminated = bool(done and not truncated)
        return obs, reward, terminated, truncated, {**m, "clamps_this_step": info["clamps"], "newly_cut": info["newly_cut"]}

    def render(self):
        if self.render_mode == "rgb_array":
            return None if self._last is None else self._last[COLOR]
        return None

    @property
    def cutting_path(self) -> np.ndarray:
        """The scene's cutting path, (N, 3) mm."""
        return np.asarray(self._env.cutting_path(), dtype=np.float64)

    def start_state(self) -> np.ndarray:
        return np.asarray(self._env.start_state(), dtype=np.float32)

    def episode_metrics(self) -> dict[str, Any]:
        return json.loads(self._env.metrics())


gym.register(id="surgforge/TumourRemoval-v0", entry_point="surgforge_sim:SurgforgeEnv")
