"""Human play in the robot's world: a hand and forearm rendered with MuJoCo in MetaWorld's scenes.

A small, controlled stand-in for human video, not Ego4D: a scripted hand reaches for a MetaWorld task's
object and carries it or presses on it, seen by a head-like camera, with exact ground truth.
Entry points: :func:`generate_clip`, :class:`SimPlayConfig`, :class:`SimPlayClip` (the MuJoCo side:
:mod:`hrp_pipeline.worlds.sim_play_scene`).
Design notes (how it is built, its truth, its limits): docs/design.md, section hrp_pipeline/worlds/sim_play.py.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Annotated

import numpy as np

from hrp_pipeline.config import FINITE_AT_LEAST_0, SHARE, all_of, at_least, one_of, section, sides_at_least, within
from hrp_pipeline.worlds import looks, realism
from hrp_pipeline.worlds.realism import CODECS
from hrp_pipeline.worlds.sim_play_scene import (
    CAMERA_POS,
    TASK_OBJECTS,
    TOUCH_LOCAL,
    SimPlayScene,
    box_of,
    hand_parts,
    mat_quat,
    project,
    scene_for,
    unit,
)
from hrp_pipeline.worlds.truth import CONTACT_NONE, CONTACT_PORTABLE, ClipTruth
from hrp_pipeline.sim.metaworld_env import TASKS

__all__ = ["TASK_OBJECTS", "SimPlayClip", "SimPlayConfig", "SimPlayScene", "generate_clip",
           "generate_clip_and_script", "pose_frame", "project", "scene_for"]


_MAX_TRIES = 30
_MIN_CAMERA_DISTANCE = 0.55  # metres from the camera to the touched geom


@section
class SimPlayConfig:
    """``params.yaml``: ``ingest.sim_play`` (``frame_size`` is ``ingest.frame_size``)."""

    n_clips: Annotated[int, at_least(1)] = 10
    frames_per_clip: Annotated[int, at_least(16)] = 64
    frame_size: Annotated[tuple[int, int], sides_at_least(32)] = (128, 128)
    seed: Annotated[int, at_least(0)] = 0
    tasks: Annotated[tuple[str, ...], all_of(tuple(TASK_OBJECTS))] = TASKS
    p_no_contact: Annotated[float, SHARE] = 0.1
    camera_motion: Annotated[float, FINITE_AT_LEAST_0] = 1.0  # scales the head-like camera motion (0 = still camera)
    codec: Annotated[str, one_of(CODECS)] = "mp4v"  # mp4v | jpeg | none, a real encode/decode round trip
    codec_quality: Annotated[int, within(1, 100, low_open=False)] = 30  # codec jpeg: quality 1..100

    def __post_init__(self) -> None:  # the fields check themselves; lists and numpy ints are normalised
        object.__setattr__(self, "tasks", tuple(self.tasks))
        object.__setattr__(self, "frame_size", tuple(int(s) for s in self.frame_size))


@dataclass(frozen=True)
class SimPlayClip:
    clip_id: str
    task: str
    frames: np.ndarray  # (T, H, W, 3) uint8 RGB
    truth: ClipTruth


# -- the script of one clip ---------------------------------------------------------------------
def _ease(x: np.ndarray) -> np.ndarray:
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3 - 2 * x)


def _look_quat(pos: np.ndarray, target: np.ndarray, roll: float) -> np.ndarray:
    f = unit(target - pos)
    right = unit(np.cross(f, [0.0, 0.0, 1.0]))
    up = np.cross(right, f)
    right, up = math.cos(roll) * right + math.sin(roll) * up, -math.sin(roll) * right + math.cos(roll) * up
    return mat_quat(np.stack([right, up, -f], axis=1))


@dataclass
class _Script:
    wrist: np.ndarray  # (T, 3)
    R: np.ndarray  # (3, 3) hand axes
    curl: np.ndarray  # (T,)
    arm_dir: np.ndarray  # (T, 3)
    carry_from: int  # frame from which the object follows the hand (T: never)
    cam_pos: np.ndarray  # (T, 3)
    cam_quat: np.ndarray  # (T, 4)
    right: bool
    object_poses: list = field(default_factory=list)  # per frame (pos, quat) or None, set by _play


def pose_frame(scene: SimPlayScene, script: _Script, t: int) -> None:
    """Put ``scene`` in frame ``t`` of a played ``script`` (for tests and diagnostics)."""
    poses, _ = hand_parts(script.wrist[t], script.R, script.curl[t], script.right, script.arm_dir[t])
    scene.set_pose(poses, script.cam_pos[t], script.cam_quat[t], script.object_poses[t])


def _hand_axes(yaw: float, pitch: float, roll: float) -> np.ndarray:
    x = np.array([math.cos(yaw) * math.cos(pitch), math.sin(yaw) * math.cos(pitch), -math.sin(pitch)])
    y = unit(np.cross([0.0, 0.0, 1.0], x))
    z = np.cross(x, y)
    y, z = math.cos(roll) * y + math.sin(roll) * z, -math.sin(roll) * y + math.cos(roll) * z
    return np.stack([x, y, z], axis=1)


def _touch_height(scene: SimPlayScene, above: np.ndarray, R: np.ndarray, curl: float, right: bool,
                  shoulder: np.ndarray, cam) -> float | None:
    """The wrist height (over ``above``) at which the hand first touches the object, lowered in 2 mm steps."""
    for h in np.arange(0.12, -0.06, -0.002):
        wrist = above + np.array([0, 0, h])
        poses, _ = hand_parts(wrist, R, curl, right, unit(shoulder - wrist))
        scene.set_pose(poses, *cam)
        if len(scene.contacts()):
            return float(h)
    return None


def _script(scene: SimPlayScene, config: SimPlayConfig, rng: np.random.Generator, kind: int) -> _Script | None:
    T = config.frames_per_clip
    right = bool(rng.random() < 0.5)
    target = scene.data.geom_xpos[scene.touch_geom].copy()
    # The person stands on the camera's side (+y); the right shoulder is on the camera's right (-x).
    # The arm comes in from the camera's side of the table, diagonally from the hand's side.
    angle = math.radians(rng.uniform(25.0, 70.0)) * (1 if right else -1)
    reach = rng.uniform(0.38, 0.48)
    shoulder = target + np.array([-math.sin(angle) * reach, math.cos(angle) * reach, rng.uniform(0.2, 0.3)])
    to_object = target[:2] - shoulder[:2]
    yaw = math.atan2(to_object[1], to_object[0]) + rng.uniform(-0.25, 0.25)
    R = _hand_axes(yaw, rng.uniform(0.12, 0.3), (1 if right else -1) * rng.uniform(-0.15, 0.25))
    above = target - R @ TOUCH_LOCAL
    above[2] = target[2]
    # The camera: near top_cap2, aimed at the table, with a head-like sway.
    cm = config.camera_motion
    base_pos = np.array(CAMERA_POS) + rng.uniform(-0.03, 0.03, 3)
    if np.linalg.norm(base_pos - target) < _MIN_CAMERA_DISTANCE:  # a tall object (the button): step back
        base_pos = target + _MIN_CAMERA_DISTANCE * unit(base_pos - target)
    base_look = 0.4 * scene.table_centre + 0.6 * target + rng.uniform(-0.03, 0.03, 3)
    base_look[2] = 0.0
    cam_pos = base_pos + 0.012 * cm * realism.smooth_noise(rng, T, 3, sigma=5.0)
    cam_look = base_look + 0.015 * cm * realism.smooth_noise(rng, T, 3, sigma=6.0)
    roll = math.radians(1.5) * cm * realism.smooth_noise(rng, T, 1, sigma=6.0)[:, 0]
    cam_quat = np.stack([_look_quat(p, q, r) for p, q, r in zip(cam_pos, cam_look, roll)])
    # The hand keeps its shape from the touch on (so a carried object stays in contact).
    reach_curl = rng.uniform(0.35, 0.6) if kind == CONTACT_PORTABLE else rng.uniform(0.1, 0.35)
    h_touch = _touch_height(scene, above, R, reach_curl, right, shoulder, (cam_pos[0], cam_quat[0]))
    if h_touch is None:
        scene.failure = "the hand found no touch lowering onto the object"
        return None
    touch = above + np.array([0, 0, h_touch - rng.uniform(0.003, 0.006)])
    t_c = round(rng.uniform(0.38, 0.62) * T)
    t_a = max(2, t_c - int(rng.integers(10, 19)))
    back = unit(np.r_[shoulder[:2] - touch[:2], 0.0])
    side = np.array([-back[1], back[0], 0.0])
    idle = (touch + back * rng.uniform(0.03, 0.09) + side * rng.uniform(0.04, 0.09) * rng.choice([-1, 1])
            + [0, 0, rng.uniform(0.05, 0.09)])
    pre = touch + np.array([0, 0, 0.035])
    t = np.arange(T, dtype=float)
    wrist = np.repeat(idle[None], T, axis=0) + 0.004 * realism.smooth_noise(rng, T, 3, sigma=4.0)
    curl = np.full(T, reach_curl)
    reach = _ease((t - t_a) / max(1, t_c - 3 - t_a))[:, None]
    wrist = np.where((t < t_c - 3)[:, None], wrist * (1 - reach) + pre * reach, wrist)
    carry_from = T
    if kind == CONTACT_NONE:
        hover = touch + np.array([0, 0, rng.uniform(0.03, 0.055)])
        down = _ease((t - (t_c - 3)) / 3)[:, None]
        leave = _ease((t - t_c - rng.integers(3, 8)) / max(1, T - t_c - 8))[:, None]
        late = (1 - down) * pre + down * hover
        late = late * (1 - leave) + leave * idle
        wrist = np.where((t >= t_c - 3)[:, None], late, wrist)
    else:
        down = ((t - (t_c - 3)) / 3)[:, None]
        wrist = np.where(((t >= t_c - 3) & (t <= t_c))[:, None], (1 - down) * pre + down * touch, wrist)
        if kind == CONTACT_PORTABLE:
            carry_from = min(T, t_c + 3)
            dest = touch + np.array([*(side[:2] * rng.uniform(-0.08, 0.08) + back[:2] * rng.uniform(0.0, 0.06)),
                                     rng.uniform(0.05, 0.11)])
            move = _ease((t - carry_from) / max(1, T - carry_from - 2))[:, None]
            wrist = np.where((t > t_c)[:, None], touch * (1 - move) + dest * move, wrist)
        else:
            jitter = 0.0015 * realism.smooth_noise(rng, T, 3, sigma=3.0) * [1, 1, 0]
            wrist = np.where((t > t_c)[:, None], touch + jitter, wrist)
    arm_dir = np.stack([unit(shoulder - w) for w in wrist])
    return _Script(wrist, R, curl, arm_dir, carry_from, cam_pos, cam_quat, right)


def _play(scene: SimPlayScene, script: _Script, kind: int, render: bool):
    """Pose every frame; returns (per-frame data, frames or None) or None when a check fails."""
    T = len(script.wrist)
    h, w = scene.renderer.height, scene.renderer.width
    rel = None
    script.object_poses = []
    states, points, planes, wrists, hand_boxes, object_boxes, frames = [], [], [], [], [], [], []
    for t in range(T):
        poses, tips = hand_parts(script.wrist[t], script.R, script.curl[t], script.right, script.arm_dir[t])
        object_pose = None
        if t >= script.carry_from and scene.free_qpos is not None:
            palm = (script.wrist[t], script.R)
            if rel is None:
                ob = scene.object_body
                R_o = scene.data.xmat[ob].reshape(3, 3).copy()
                rel = (palm[1].T @ (scene.data.xpos[ob] - palm[0]), palm[1].T @ R_o)
            object_pose = (palm[0] + palm[1] @ rel[0], mat_quat(palm[1] @ rel[1]))
        scene.set_pose(poses, script.cam_pos[t], script.cam_quat[t], object_pose)
        script.object_poses.append(object_pose)
        touching = scene.contacts()
        states.append(kind if len(touching) else CONTACT_NONE)
        M = scene.camera_matrix()
        wrist_px = project(M, script.wrist[t])[0]
        view = project(M, np.vstack([tips, scene.data.geom_xpos[scene.touch_geom][None]]))
        inside = np.all((view >= 1) & (view <= [w - 2, h - 2]))
        if not inside or not (1 <= wrist_px[0] <= w - 2 and 1 <= wrist_px[1] <= h - 2):
            scene.failure = f"frame {t}: wrist, a fingertip or the object out of view"
            return None
        pts = project(M, touching) if len(touching) else np.zeros((0, 2))
        pts = pts[(pts[:, 0] >= 0) & (pts[:, 0] <= w - 1) & (pts[:, 1] >= 0) & (pts[:, 1] <= h - 1)]
        points.append(pts.astype(np.float32))
        planes.append(M[:, [0, 1, 3]])
        wrists.append(wrist_px)
        if render:
            frames.append(scene.render())
            hand = box_of(np.isin(scene.segmentation("hand"), scene.hand_geoms))
            obj = box_of(np.isin(scene.segmentation("scene"), scene.object_visible))
            if hand is None or obj is None:
                scene.failure = f"frame {t}: hand or object not visible"
                return None
            hand_boxes.append(hand)
            object_boxes.append(obj)
    states = np.array(states, np.int8)
    touched = np.nonzero(states)[0]
    if kind == CONTACT_NONE:
        if len(touched):
            scene.failure = f"no-contact clip touches the object at frame {touched[0]}"
            return None
    elif len(touched) == 0 or touched[0] < 1 or not np.all(states[touched[0]:]):
        scene.failure = f"contact frames {touched.tolist()} do not start after frame 0 and last to the end"
        return None
    data = {"states": states, "points": points, "planes": np.array(planes), "wrists": np.array(wrists, np.float32),
            "hand_boxes": np.array(hand_boxes), "object_boxes": np.array(object_boxes)}
    return data, (np.stack(frames) if render else None)


def generate_clip(config: SimPlayConfig, index: int) -> SimPlayClip:
    """Clip ``index`` of the sim_play source (deterministic in ``config`` and ``index``)."""
    return generate_clip_and_script(config, index)[0]


def generate_clip_and_script(config: SimPlayConfig, index: int) -> tuple[SimPlayClip, _Script, int]:
    """The clip, its played script and the env's reset seed (replay: ``scene.reset`` + :func:`pose_frame`)."""
    if index < 0:
        raise ValueError(f"index must be >= 0, got {index}")
    rng = np.random.default_rng(np.random.SeedSequence(config.seed, spawn_key=(index,)))
    task = config.tasks[int(rng.integers(len(config.tasks)))]
    scene = scene_for(task, config.frame_size)
    kind = CONTACT_NONE if rng.random() < config.p_no_contact else scene.spec.kind
    tone, _ = looks.sample_skin_tone(rng)  # the band is recomputed from the tone, as in the synthetic world
    for _ in range(_MAX_TRIES):
        env_seed = int(rng.integers(2**31 - 1))
        scene.reset(env_seed, tone)
        script = _script(scene, config, rng, kind)
        if script is None:
            continue
        scene.reset(env_seed, tone)  # the probe moved the hand; a carried object moves in the check
        if _play(scene, script, kind, render=False) is None:
            continue
        scene.reset(env_seed, tone)
        result = _play(scene, script, kind, render=True)
        if result is None:
            continue
        data, frames = result
        states = data["states"]
        contact_frame = int(np.nonzero(states)[0][0]) if states.any() else -1
        truth = ClipTruth(
            plane_to_frame=data["planes"],
            wrist_xy=data["wrists"],
            hand_box=data["hand_boxes"].astype(np.float32),
            hand_side=int(script.right),
            contact_state=states,
            object_box=data["object_boxes"].astype(np.float32),
            contact_frame=contact_frame,
            contact_points=tuple(p if s else np.zeros((0, 2), np.float32) for p, s in zip(data["points"], states)),
            skin_rgb=tone.astype(np.float32),
            skin_band=looks.skin_band(tone),
            background=f"metaworld:{task}",
            background_kind="metaworld",
        )
        frames = realism.apply_codec(frames, config.codec, config.codec_quality)
        return SimPlayClip(f"simplay-{index:05d}", task, frames, truth), script, env_seed
    raise RuntimeError(f"sim_play clip {index} ({task}): no valid script in {_MAX_TRIES} tries; "
                       f"last reason: {scene.failure}")
