"""Simulated environments built on simgen's scenes (simulation only: nothing here imports selfsrpe).

Importing this package registers the grasping environments with gymnasium:

- ``simgen/TabletopGrasp-v0``: scenes/tabletop.yaml (3-8 upright objects, scattered);
- ``simgen/PackedGrasp-v0``: scenes/packed.yaml (6-10 upright objects side by side, VGN's "packed");
- ``simgen/PileGrasp-v0``: scenes/pile.yaml (4-8 objects dropped in a heap, VGN's "pile").

``gymnasium.make("simgen/PackedGrasp-v0", ground_truth=True, render_mode="rgb_array")`` passes the
keyword arguments on to ``simgen.envs.grasp_env.GraspEnv``.
"""

from __future__ import annotations

import os

# Mesa's software rasteriser (llvmpipe) runs render threads that do not survive fork(): a process
# that rendered and then forks workers (gymnasium's async vector env does, by default on Linux)
# gets workers that hang at their first render. Single-threaded rasterising costs ~20 % of a
# 640x480 depth pass here (17 -> 20 ms) and keeps forked workers sound. Set it before any
# rendering in the process; a value already in the environment is kept.
os.environ.setdefault("LP_NUM_THREADS", "0")

from gymnasium.envs.registration import register, registry

from simgen.envs.grasp_env import GraspEnv, GraspEnvConfig, load_grasp_env_config
from simgen.envs.gripper_geometry import FRANKA_LIKE, GripperGeometry

#: Registered id -> recipe name in scenes/.
GRASP_ENV_IDS = {
    "simgen/TabletopGrasp-v0": "tabletop",
    "simgen/PackedGrasp-v0": "packed",
    "simgen/PileGrasp-v0": "pile",
}

for _env_id, _recipe in GRASP_ENV_IDS.items():
    if _env_id not in registry:
        register(id=_env_id, entry_point="simgen.envs.grasp_env:GraspEnv", kwargs={"recipe": _recipe},
                 max_episode_steps=None, disable_env_checker=False)

__all__ = ["GRASP_ENV_IDS", "FRANKA_LIKE", "GraspEnv", "GraspEnvConfig", "GripperGeometry", "load_grasp_env_config"]
