"""What MetaWorld's 39-d state vector holds, for the privileged ``pose`` reference and the probe.

MetaWorld v3 (``SawyerXYZEnv._get_obs``): this frame's 18 entries, the previous frame's copy of
them, then the goal position::

    [0:3]   hand (end-effector) xyz          [3]     gripper opening, 0..1
    [4:7]   object 1 xyz   [7:11]  its quaternion
    [11:14] object 2 xyz   [14:18] its quaternion   (zeros where a task has one object)
    [18:36] the previous frame's [0:18]
    [36:39] goal xyz (goal-observable envs, as the experts and this project use)

Pure numpy: no MuJoCo needed to read a stored state.
"""

from __future__ import annotations

import numpy as np

STATE_DIM = 39
HAND = slice(0, 3)
OBJECT = slice(4, 7)
OBJECTS = slice(4, 18)  # both objects' positions and quaternions
GOAL = slice(36, 39)

#: The privileged ``pose`` reference policy's input: the objects' poses and the goal (17 numbers).
POSE_DIM = (OBJECTS.stop - OBJECTS.start) + (GOAL.stop - GOAL.start)


def pose_features(state: np.ndarray) -> np.ndarray:
    """``(..., 39)`` states -> ``(..., POSE_DIM)`` float32: both objects' pose and the goal
    position, what a policy that saw the scene perfectly would know beyond its proprioception."""
    state = np.asarray(state)
    if state.shape[-1] != STATE_DIM:
        raise ValueError(f"expected MetaWorld states (..., {STATE_DIM}), got {state.shape}")
    return np.concatenate([state[..., OBJECTS], state[..., GOAL]], axis=-1).astype(np.float32)


#: The positions the probe reads out of an embedding, in :func:`probe_targets`' order.
PROBE_TARGETS = ("object", "goal", "hand")


def probe_targets(state: np.ndarray) -> dict[str, np.ndarray]:
    """``(N, 39)`` states -> the positions the probe reads out of an embedding: ``object``
    (object 1 xyz), ``goal`` (xyz) and ``hand`` (end-effector xyz), each ``(N, 3)`` float64."""
    state = np.asarray(state, dtype=np.float64)
    return {"object": state[:, OBJECT], "goal": state[:, GOAL], "hand": state[:, HAND]}
