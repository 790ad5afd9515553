"""Human play in the robot's world: a hand and forearm rendered with MuJoCo in MetaWorld's scenes.

What it is: a small, controlled stand-in for human video, **not Ego4D**. Each clip is one of the
paper's MetaWorld tasks (``SimPlayConfig.tasks``) with the task's own table, objects and lighting,
its objects placed by the env's seeded reset, the robot hidden, and a human-like right or left
hand (palm, four fingers of three segments, a thumb of three, a forearm running off-frame, in a
skin tone drawn over the human range by :func:`hrp_pipeline.ingest.looks.sample_skin_tone`)
that reaches for the task's object, touches it, and then carries it (the portable objects:
assembly's nut, bin-picking's block, the hammer; 100DOH state 3) or keeps pressing on it (the
fixed ones: the button, the drawer handle; state 4); in a share of clips (``p_no_contact``) it
stops short and withdraws. A camera near the evaluation view (``top_cap2``, across the table from
the robot) sways, turns and rolls a little like a head. The frames go through a real codec round
trip (``codec``).

How it is built: the task's XML is loaded into a :class:`mujoco.MjSpec`, the CortexBench camera
(for the env's own code) and a free ``play_cam`` camera are added, and every hand part is a
*mocap* body of its own (palm ellipsoid, 15 capsule segments, forearm capsule with a wrist
sphere). This module computes the pose of every part from the wrist pose and the finger flexion
(forward kinematics in numpy) and writes them to ``mocap_pos``/``mocap_quat``; nothing is
simulated after the env's reset: each frame is ``mj_forward`` on the scripted poses (carried
objects follow the hand rigidly through their free joint). So a clip is fixed by its seed.

Ground truth (the :class:`~hrp_pipeline.ingest.synthetic.ClipTruth` contract, frame pixels, pixel
centres at integers):

* ``plane_to_frame[t]``: the homography from the table plane ``z = 0`` (plane coordinates are
  world ``(x, y)`` in metres) to frame ``t``, from the camera's pose (``cam_xpos``/``cam_xmat``
  after ``mj_forward``) and its ``fovy``, the same pinhole MuJoCo renders with. Hand and
  objects stand above that plane, so for them ``P[t2] @ inv(P[t1])`` is only the table-plane
  approximation the method itself makes (parallax of a few pixels for head motion of ~1 cm).
* ``wrist_xy``: the projection of the wrist point (the wrist sphere's centre).
* ``skin_rgb``: the median colour of the rendered hand (within ~5 %; the material is the tone
  divided by the scenes' light gain), ``skin_band`` its ITA band.
* ``hand_box``: the bounds of the palm, finger and thumb pixels of a segmentation render that
  shows only those geoms (the forearm and everything else hidden), so it covers the hand where
  the object hides it; ``object_box``: the bounds of the object's pixels in a segmentation render
  without the hand (the object as the scene shows it, also where the hand covers it).
* ``contact_state``: the clip's kind in frames where MuJoCo's contact list (after
  ``mj_forward``) has a hand geom within :data:`CONTACT_DIST` of an object geom, else 0;
  ``contact_points``: those contacts' positions projected into the frame (a few points, not a
  dense patch as in the synthetic source). Every clip is checked before rendering (wrist,
  fingertip and object in view in every frame; contact never ends once begun; none at all in
  no-contact clips) and redrawn when a check fails.

What it cannot show: real hands (no skin texture, nails or wrinkles; rigid capsules interpenetrate
the object a few millimetres instead of deforming), real grasps (carried objects are glued to
the hand), real heads (the motion is a smooth random walk), real scenes (one of five MetaWorld
tables, no clutter, MuJoCo's simple lighting with shadows off). It tests the pipeline on a
skin-coloured hand over a wood-toned table and on a 3-D scene with parallax, not on Ego4D.

Randomness: clip ``k`` draws from ``np.random.SeedSequence(seed, spawn_key=(k,))``; the env's
reset seed comes from it too, so the clip does not depend on ``n_clips`` or on what the process
rendered before.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from hrp_pipeline.rendering import close_at_exit, configure_mujoco_gl

configure_mujoco_gl()  # before the first `import mujoco`

import mujoco  # noqa: E402
import numpy as np  # noqa: E402
from metaworld.env_dict import ALL_V3_ENVIRONMENTS  # noqa: E402

from hrp_pipeline.ingest import looks, realism  # noqa: E402
from hrp_pipeline.ingest.realism import CODECS  # noqa: E402
from hrp_pipeline.ingest.synthetic import CONTACT_FIXED, CONTACT_NONE, CONTACT_PORTABLE, ClipTruth  # noqa: E402
from hrp_pipeline.sim.metaworld_env import ADDED_CAMERAS, TASKS, assert_not_blank  # noqa: E402

__all__ = ["CONTACT_DIST", "TASK_OBJECTS", "SimPlayClip", "SimPlayConfig", "SimPlayScene", "generate_clip",
           "generate_clip_and_script", "pose_frame", "scene_for"]

#: A hand geom this close (metres) to an object geom, by MuJoCo's contact list, is a touch.
CONTACT_DIST = 0.001
#: Geom groups: MetaWorld uses 0, 1 (visual) and 4 (collision, hidden); the hand takes 2, the
#: forearm 3, and the robot's visual geoms are moved to 5 (hidden).
HAND_GROUP, ARM_GROUP, ROBOT_GROUP = 2, 3, 5
PLAY_CAMERA = "play_cam"
_HAND_MARGIN = 0.005  # contacts are listed from this distance on
_MAX_TRIES = 30
#: MetaWorld's lights render a material about 1.2 times as bright as its colour (median over the
#: hand's pixels, 1.14-1.24 measured over the five scenes): the skin material is the tone divided
#: by it, so that the rendered hand's median colour is the recorded ``skin_rgb``.
_LIGHT_GAIN = 1.2
_MIN_CAMERA_DISTANCE = 0.55  # metres from the camera to the touched geom
#: The play camera: a little behind and above top_cap2 (0, 0.9, 0.6), a little wider (fovy 45).
_CAMERA_POS, _CAMERA_FOVY = (0.0, 0.95, 0.7), 50.0


@dataclass(frozen=True)
class TaskObject:
    body: str  # the object's root body (the whole subtree is the object)
    touch_geom: str  # the geom the hand goes for ("": the object's first visible geom)
    kind: int  # CONTACT_PORTABLE (carried) or CONTACT_FIXED (pressed)


#: The object each task's hand goes for.
TASK_OBJECTS = {
    "assembly-v3": TaskObject("RoundNut", "WrenchHandle", CONTACT_PORTABLE),
    "bin-picking-v3": TaskObject("obj", "", CONTACT_PORTABLE),  # its block's geom has no name
    "button-press-topdown-v3": TaskObject("button", "btnGeom", CONTACT_FIXED),
    "drawer-open-v3": TaskObject("drawer_link", "objGeom", CONTACT_FIXED),
    "hammer-v3": TaskObject("hammerbody", "HammerHandle", CONTACT_PORTABLE),
}


@dataclass(frozen=True)
class SimPlayConfig:
    """``params.yaml``: ``ingest.sim_play`` (``frame_size`` is ``ingest.frame_size``)."""

    n_clips: int = 10
    frames_per_clip: int = 64
    frame_size: tuple[int, int] = (128, 128)
    seed: int = 0
    tasks: tuple[str, ...] = TASKS
    p_no_contact: float = 0.1
    camera_motion: float = 1.0  # scales the head-like camera motion (0 = still camera)
    codec: str = "mp4v"  # mp4v | jpeg | none, a real encode/decode round trip
    codec_quality: int = 30  # codec jpeg: quality 1..100

    def __post_init__(self) -> None:
        object.__setattr__(self, "tasks", tuple(self.tasks))
        object.__setattr__(self, "frame_size", tuple(int(s) for s in self.frame_size))
        unknown = [t for t in self.tasks if t not in TASK_OBJECTS]
        if unknown or not self.tasks:
            raise ValueError(f"tasks must be a non-empty list of {', '.join(TASK_OBJECTS)}, got {list(self.tasks)}")
        if not isinstance(self.n_clips, int) or self.n_clips < 1:
            raise ValueError(f"n_clips must be a positive integer, got {self.n_clips!r}")
        if not isinstance(self.frames_per_clip, int) or self.frames_per_clip < 16:
            raise ValueError(f"frames_per_clip must be an integer >= 16, got {self.frames_per_clip!r}")
        if len(self.frame_size) != 2 or min(self.frame_size) < 32:
            raise ValueError(f"frame_size must be (height, width) with sides >= 32, got {self.frame_size!r}")
        if not isinstance(self.seed, int) or self.seed < 0:
            raise ValueError(f"seed must be a non-negative integer, got {self.seed!r}")
        if not 0.0 <= self.p_no_contact <= 1.0:
            raise ValueError(f"p_no_contact must be a probability in [0, 1], got {self.p_no_contact!r}")
        if not (math.isfinite(self.camera_motion) and self.camera_motion >= 0):
            raise ValueError(f"camera_motion must be a finite number >= 0, got {self.camera_motion!r}")
        if self.codec not in CODECS:
            raise ValueError(f"codec must be one of {', '.join(CODECS)}, got {self.codec!r}")
        if not 1 <= self.codec_quality <= 100:
            raise ValueError(f"codec_quality must be in 1..100, got {self.codec_quality!r}")


@dataclass(frozen=True)
class SimPlayClip:
    clip_id: str
    task: str
    frames: np.ndarray  # (T, H, W, 3) uint8 RGB
    truth: ClipTruth


# -- the hand: parts in hand-local coordinates (right hand; x to the fingers, y to the thumb, z up)
@dataclass(frozen=True)
class _Chain:
    name: str
    base: tuple[float, float, float]
    yaw: float  # splay in the hand plane (radians, towards +y)
    pitch: float  # initial downward angle
    lengths: tuple[float, ...]
    radii: tuple[float, ...]
    flex: tuple[float, ...]  # flexion per joint per unit of curl


_CHAINS = (
    _Chain("index", (0.086, 0.029, -0.002), 0.07, 0.0, (0.040, 0.024, 0.019), (0.0092, 0.0086, 0.0080), (0.5, 0.8, 0.6)),
    _Chain("middle", (0.089, 0.010, -0.002), 0.0, 0.0, (0.044, 0.027, 0.021), (0.0094, 0.0088, 0.0082), (0.5, 0.8, 0.6)),
    _Chain("ring", (0.086, -0.009, -0.002), -0.07, 0.0, (0.041, 0.025, 0.020), (0.0088, 0.0083, 0.0077), (0.5, 0.8, 0.6)),
    _Chain("little", (0.079, -0.027, -0.003), -0.15, 0.0, (0.032, 0.019, 0.017), (0.0080, 0.0075, 0.0070), (0.5, 0.8, 0.6)),
    _Chain("thumb", (0.028, 0.034, -0.008), 0.6, 0.2, (0.036, 0.030, 0.024), (0.0120, 0.0105, 0.0095), (0.25, 0.4, 0.5)),
)
_PALM_CENTRE = (0.047, 0.0, 0.0)
_PALM_AXES = (0.050, 0.042, 0.014)
_ARM_LENGTH, _ARM_RADIUS, _WRIST_RADIUS = 0.45, 0.029, 0.026
_TOUCH_LOCAL = np.array([0.085, 0.0, 0.0])  # the point (knuckles) the hand puts over the object


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v)


def _quat_z_along(d: np.ndarray) -> np.ndarray:
    """A quaternion whose rotation takes +z to the unit vector ``d``."""
    helper = np.array([0.0, 0.0, 1.0]) if abs(d[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    x = _unit(np.cross(helper, d))
    y = np.cross(d, x)
    return _mat_quat(np.stack([x, y, d], axis=1))


def _mat_quat(R: np.ndarray) -> np.ndarray:
    q = np.zeros(4)
    mujoco.mju_mat2Quat(q, np.ascontiguousarray(R, float).reshape(9))
    return q


def hand_parts(wrist: np.ndarray, R: np.ndarray, curl: float, right: bool, arm_dir: np.ndarray):
    """World poses (pos, quat) of every mocap part, in :func:`add_hand` order, and the fingertips.

    ``R``'s columns are the hand's axes in the world (x to the fingers, y to the thumb of a right
    hand, z the back of the hand); a left hand mirrors the local y coordinates.
    """
    m = np.array([1.0, 1.0 if right else -1.0, 1.0])
    poses = [(wrist, _mat_quat(R))]  # palm (its geom is offset to the palm centre)
    tips = []
    for chain in _CHAINS:
        p = wrist + R @ (np.array(chain.base) * m)
        yaw = chain.yaw * m[1]
        d_plane = np.array([math.cos(yaw), math.sin(yaw), 0.0])
        angle = chain.pitch
        for length, flex in zip(chain.lengths, chain.flex):
            angle += flex * curl
            d = R @ (math.cos(angle) * d_plane + math.sin(angle) * np.array([0.0, 0.0, -1.0]))
            poses.append((p, _quat_z_along(d)))
            p = p + length * d
        tips.append(p)
    poses.append((wrist, _quat_z_along(arm_dir)))  # forearm, from the wrist to the elbow
    return poses, np.array(tips)


def add_hand(spec: mujoco.MjSpec) -> None:
    """Add the hand's mocap bodies (palm, 15 segments, forearm) and the play camera to ``spec``."""
    skin = spec.add_material()
    skin.name = "hrp_skin"
    skin.specular = 0.15
    skin.shininess = 0.2
    skin.rgba = [0.8, 0.6, 0.5, 1.0]

    def body(name: str) -> mujoco.MjsBody:
        b = spec.worldbody.add_body()
        b.name = name
        b.mocap = True
        b.pos = [0.0, 0.0, -5.0]  # out of the way during the env's reset
        return b

    def geom(b: mujoco.MjsBody, kind, size, pos, group: int, name: str) -> None:
        g = b.add_geom()
        g.name, g.type, g.size, g.pos, g.group = name, kind, size, pos, group
        g.material = "hrp_skin"
        g.contype, g.conaffinity, g.margin = 2, 1, _HAND_MARGIN  # touches the scene, never itself

    palm = body("hrp_palm")
    geom(palm, mujoco.mjtGeom.mjGEOM_ELLIPSOID, list(_PALM_AXES), list(_PALM_CENTRE), HAND_GROUP, "hrp_palm")
    for chain in _CHAINS:
        for k, (length, radius) in enumerate(zip(chain.lengths, chain.radii)):
            b = body(f"hrp_{chain.name}{k}")
            geom(b, mujoco.mjtGeom.mjGEOM_CAPSULE, [radius, length / 2, 0], [0, 0, length / 2], HAND_GROUP,
                 f"hrp_{chain.name}{k}")
    arm = body("hrp_forearm")
    geom(arm, mujoco.mjtGeom.mjGEOM_CAPSULE, [_ARM_RADIUS, _ARM_LENGTH / 2, 0], [0, 0, _ARM_LENGTH / 2 + 0.02],
         ARM_GROUP, "hrp_forearm")
    geom(arm, mujoco.mjtGeom.mjGEOM_SPHERE, [_WRIST_RADIUS, 0, 0], [0, 0, 0], ARM_GROUP, "hrp_wrist")
    camera = spec.worldbody.add_camera()
    camera.name = PLAY_CAMERA
    camera.pos = list(_CAMERA_POS)
    camera.fovy = _CAMERA_FOVY


def build_model(xml_path: str) -> mujoco.MjModel:
    spec = mujoco.MjSpec.from_file(str(xml_path))
    for added in ADDED_CAMERAS:  # the env's own code may look for it
        camera = spec.worldbody.add_camera()
        camera.name = added.name
        camera.pos = list(added.pos)
        camera.mode = mujoco.mjtCamLight.mjCAMLIGHT_TARGETBODY
        camera.targetbody = added.target_body
    add_hand(spec)
    return spec.compile()


def _env_class(task: str) -> type:
    base = ALL_V3_ENVIRONMENTS[task]

    def _initialize_simulation(self):
        model = build_model(self.fullpath)
        return model, mujoco.MjData(model)

    return type(f"{base.__name__}WithHand", (base,), {"_initialize_simulation": _initialize_simulation})


def _subtree(model: mujoco.MjModel, root: int) -> set[int]:
    out = set()
    for b in range(model.nbody):
        a = b
        while a != 0 and a != root:
            a = model.body_parentid[a]
        if a == root:
            out.add(b)
    return out


class SimPlayScene:
    """One task's env with the hand, a renderer and the ids the truth needs (one per task and process)."""

    def __init__(self, task: str, frame_size: tuple[int, int]):
        self.task = task
        self.spec = TASK_OBJECTS[task]
        height, width = frame_size
        env = _env_class(task)(render_mode=None, width=width, height=height)
        # What metaworld's goal-observable classes do (as in sim/metaworld_env.SimEnv): every
        # reset draws object and goal positions from the env's seeded generator.
        env._partially_observable = False
        env._set_task_called = True
        env._freeze_rand_vec = False
        env.seeded_rand_vec = True
        self.env, self.model, self.data = env, env.model, env.data
        model = self.model
        name = lambda kind, i: mujoco.mj_id2name(model, kind, i)  # noqa: E731
        body_ids = {name(mujoco.mjtObj.mjOBJ_BODY, i): i for i in range(model.nbody)}
        robot = _subtree(model, body_ids["base"]) | {body_ids["mocap"]}
        for g in range(model.ngeom):
            if model.geom_bodyid[g] in robot and model.geom_group[g] < 3:
                model.geom_group[g] = ROBOT_GROUP
        part_names = ["hrp_palm"] + [f"hrp_{c.name}{k}" for c in _CHAINS for k in range(len(c.lengths))] + ["hrp_forearm"]
        self.mocap_ids = [int(model.body_mocapid[body_ids[n]]) for n in part_names]
        self.hand_geoms = np.array([g for g in range(model.ngeom) if model.geom_group[g] == HAND_GROUP])
        self.arm_geoms = np.array([g for g in range(model.ngeom) if model.geom_group[g] == ARM_GROUP])
        self.wrist_geom = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, "hrp_wrist")
        self.object_bodies = _subtree(model, body_ids[self.spec.body])
        self.object_geoms = np.array([g for g in range(model.ngeom) if model.geom_bodyid[g] in self.object_bodies])
        self.object_visible = np.array([g for g in self.object_geoms if model.geom_group[g] < 2])
        touch = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, self.spec.touch_geom) if self.spec.touch_geom else -1
        self.touch_geom = int(touch if touch in self.object_geoms else self.object_visible[0])
        joint = model.body_jntadr[body_ids[self.spec.body]]
        self.free_qpos = int(model.jnt_qposadr[joint]) if joint >= 0 and model.jnt_type[joint] == 0 else None
        self.object_body = body_ids[self.spec.body]
        self.camera_id = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, PLAY_CAMERA)
        self.failure = ""  # why the last script was rejected
        self.table_centre = self.data.xpos[body_ids["tablelink"]].copy()
        self._skin = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_MATERIAL, "hrp_skin")
        model.vis.quality.offsamples = 0  # before the context exists (REFERENCE.md section 8)
        self.renderer = mujoco.Renderer(model, height, width)
        close_at_exit(self.renderer)  # kept for the process (scene_for): closed before EGL goes at exit
        self.renderer.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = False
        self.renderer.scene.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = False
        self.options = {key: self._option(groups) for key, groups in
                        {"rgb": (0, 1, HAND_GROUP, ARM_GROUP), "hand": (HAND_GROUP,), "arm": (ARM_GROUP,),
                         "scene": (0, 1)}.items()}

    @staticmethod
    def _option(groups: tuple[int, ...]) -> mujoco.MjvOption:
        option = mujoco.MjvOption()
        option.geomgroup[:] = [1 if g in groups else 0 for g in range(6)]
        option.sitegroup[:] = 0
        return option

    # -- state -------------------------------------------------------------------------------
    def reset(self, seed: int, skin_rgb: np.ndarray) -> None:
        self.env.seed(int(seed))
        self.env.reset()
        self.model.mat_rgba[self._skin] = [*(np.asarray(skin_rgb, float) / 255.0 / _LIGHT_GAIN), 1.0]
        mujoco.mj_forward(self.model, self.data)

    def set_pose(self, poses, camera_pos: np.ndarray, camera_quat: np.ndarray, object_pose=None) -> None:
        for mocap, (pos, quat) in zip(self.mocap_ids, poses):
            self.data.mocap_pos[mocap] = pos
            self.data.mocap_quat[mocap] = quat
        if object_pose is not None and self.free_qpos is not None:
            self.data.qpos[self.free_qpos:self.free_qpos + 3] = object_pose[0]
            self.data.qpos[self.free_qpos + 3:self.free_qpos + 7] = object_pose[1]
        self.model.cam_pos[self.camera_id] = camera_pos
        self.model.cam_quat[self.camera_id] = camera_quat
        mujoco.mj_forward(self.model, self.data)

    def contacts(self) -> np.ndarray:
        """(n, 3) world positions of hand-object contacts closer than :data:`CONTACT_DIST`."""
        d = self.data
        n = d.ncon
        if n == 0:
            return np.zeros((0, 3))
        g1, g2 = d.contact.geom1[:n], d.contact.geom2[:n]
        hand = np.isin(g1, self.hand_geoms) | np.isin(g2, self.hand_geoms)
        obj = np.isin(g1, self.object_geoms) | np.isin(g2, self.object_geoms)
        keep = hand & obj & (d.contact.dist[:n] < CONTACT_DIST)
        return d.contact.pos[:n][keep].copy()

    # -- camera ------------------------------------------------------------------------------
    def camera_matrix(self) -> np.ndarray:
        """3x4 projection world -> frame pixels (pixel centres at integers) of the play camera now."""
        height, width = self.renderer.height, self.renderer.width
        f = (height / 2) / math.tan(math.radians(self.model.cam_fovy[self.camera_id]) / 2)
        K = np.array([[f, 0, width / 2 - 0.5], [0, -f, height / 2 - 0.5], [0, 0, 1.0]])
        R = self.data.cam_xmat[self.camera_id].reshape(3, 3)
        c = self.data.cam_xpos[self.camera_id]
        D = np.diag([1.0, 1.0, -1.0])  # MuJoCo cameras look along their -z
        return K @ D @ np.hstack([R.T, -(R.T @ c)[:, None]])

    def plane_to_frame(self) -> np.ndarray:
        """Homography from the table plane z = 0 (world x, y in metres) to frame pixels."""
        M = self.camera_matrix()
        return M[:, [0, 1, 3]]

    # -- rendering ---------------------------------------------------------------------------
    def render(self) -> np.ndarray:
        self.renderer.update_scene(self.data, camera=self.camera_id, scene_option=self.options["rgb"])
        return assert_not_blank(self.renderer.render().copy(), f"sim_play {self.task} frame")

    def segmentation(self, what: str) -> np.ndarray:
        """(H, W) geom id per pixel (-1: none) with only the ``what`` groups shown."""
        self.renderer.enable_segmentation_rendering()
        try:
            self.renderer.update_scene(self.data, camera=self.camera_id, scene_option=self.options[what])
            seg = self.renderer.render()
        finally:
            self.renderer.disable_segmentation_rendering()
        return np.where(seg[..., 1] == int(mujoco.mjtObj.mjOBJ_GEOM), seg[..., 0], -1)


def project(M: np.ndarray, points: np.ndarray) -> np.ndarray:
    p = np.asarray(points, float).reshape(-1, 3)
    h = M @ np.hstack([p, np.ones((len(p), 1))]).T
    return (h[:2] / h[2]).T


def _box(mask: np.ndarray) -> np.ndarray | None:
    ys, xs = np.nonzero(mask)
    if len(xs) == 0:
        return None
    return np.array([xs.min(), ys.min(), xs.max(), ys.max()], np.float32)


_SCENES: dict[tuple[str, tuple[int, int]], SimPlayScene] = {}


def scene_for(task: str, frame_size: tuple[int, int]) -> SimPlayScene:
    """The process's scene of ``task`` (built once and kept: freeing a GL context can blank others)."""
    key = (task, tuple(frame_size))
    if key not in _SCENES:
        _SCENES[key] = SimPlayScene(task, frame_size)
    return _SCENES[key]


# -- the script of one clip ---------------------------------------------------------------------
def _ease(x: np.ndarray) -> np.ndarray:
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3 - 2 * x)


def _look_quat(pos: np.ndarray, target: np.ndarray, roll: float) -> np.ndarray:
    f = _unit(target - pos)
    right = _unit(np.cross(f, [0.0, 0.0, 1.0]))
    up = np.cross(right, f)
    right, up = math.cos(roll) * right + math.sin(roll) * up, -math.sin(roll) * right + math.cos(roll) * up
    return _mat_quat(np.stack([right, up, -f], axis=1))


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
    y = _unit(np.cross([0.0, 0.0, 1.0], x))
    z = np.cross(x, y)
    y, z = math.cos(roll) * y + math.sin(roll) * z, -math.sin(roll) * y + math.cos(roll) * z
    return np.stack([x, y, z], axis=1)


def _touch_height(scene: SimPlayScene, above: np.ndarray, R: np.ndarray, curl: float, right: bool,
                  shoulder: np.ndarray, cam) -> float | None:
    """The wrist height (over ``above``) at which the hand first touches the object, lowered in 2 mm steps."""
    for h in np.arange(0.12, -0.06, -0.002):
        wrist = above + np.array([0, 0, h])
        poses, _ = hand_parts(wrist, R, curl, right, _unit(shoulder - wrist))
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
    above = target - R @ _TOUCH_LOCAL
    above[2] = target[2]
    # The camera: near top_cap2, aimed at the table, with a head-like sway.
    cm = config.camera_motion
    base_pos = np.array(_CAMERA_POS) + rng.uniform(-0.03, 0.03, 3)
    if np.linalg.norm(base_pos - target) < _MIN_CAMERA_DISTANCE:  # a tall object (the button): step back
        base_pos = target + _MIN_CAMERA_DISTANCE * _unit(base_pos - target)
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
    back = _unit(np.r_[shoulder[:2] - touch[:2], 0.0])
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
    arm_dir = np.stack([_unit(shoulder - w) for w in wrist])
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
            object_pose = (palm[0] + palm[1] @ rel[0], _mat_quat(palm[1] @ rel[1]))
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
            hand = _box(np.isin(scene.segmentation("hand"), scene.hand_geoms))
            obj = _box(np.isin(scene.segmentation("scene"), scene.object_visible))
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
