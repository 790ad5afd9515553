"""The MuJoCo side of the sim_play source: a hand and forearm added to MetaWorld's scenes.

:func:`build_model` loads a task's XML into a :class:`mujoco.MjSpec` and adds the CortexBench
camera (for the env's own code), a free ``play_cam`` camera and the hand: every part a *mocap*
body of its own (palm ellipsoid, 15 capsule segments, forearm capsule with a wrist sphere).
:func:`hand_parts` is the forward kinematics (numpy) from the wrist pose and the finger flexion
to every part's pose. :class:`SimPlayScene` is one task's env with that model, a renderer (RGB
and segmentation, the robot hidden) and what the ground truth needs: the hand-object contacts
(:data:`CONTACT_DIST`), the camera's projection and the table plane's homography. One scene per
task and process (:func:`scene_for`).

The clips themselves (scripts, checks, ground truth) are :mod:`hrp_pipeline.worlds.sim_play`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from hrp_pipeline.rendering import close_at_exit, configure_mujoco_gl

configure_mujoco_gl()  # before the first `import mujoco`

import mujoco  # noqa: E402
import numpy as np  # noqa: E402
from metaworld.env_dict import ALL_V3_ENVIRONMENTS  # noqa: E402

from hrp_pipeline.worlds.truth import CONTACT_FIXED, CONTACT_PORTABLE  # noqa: E402
from hrp_pipeline.sim.metaworld_env import ADDED_CAMERAS, assert_not_blank  # noqa: E402

__all__ = ["ARM_GROUP", "CAMERA_POS", "CONTACT_DIST", "HAND_GROUP", "PLAY_CAMERA", "TASK_OBJECTS", "TOUCH_LOCAL",
           "SimPlayScene", "TaskObject", "box_of", "build_model", "hand_parts", "mat_quat", "project", "scene_for",
           "unit"]


#: A hand geom this close (metres) to an object geom, by MuJoCo's contact list, is a touch.
CONTACT_DIST = 0.001
#: Geom groups: MetaWorld uses 0, 1 (visual) and 4 (collision, hidden); the hand takes 2, the
#: forearm 3, and the robot's visual geoms are moved to 5 (hidden).
HAND_GROUP, ARM_GROUP, ROBOT_GROUP = 2, 3, 5
PLAY_CAMERA = "play_cam"
_HAND_MARGIN = 0.005  # contacts are listed from this distance on
#: MetaWorld's lights render a material about 1.2 times as bright as its colour (median over the
#: hand's pixels, 1.14-1.24 measured over the five scenes): the skin material is the tone divided
#: by it, so that the rendered hand's median colour is the recorded ``skin_rgb``.
_LIGHT_GAIN = 1.2
#: The play camera: a little behind and above top_cap2 (0, 0.9, 0.6), a little wider (fovy 45).
CAMERA_POS, CAMERA_FOVY = (0.0, 0.95, 0.7), 50.0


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
TOUCH_LOCAL = np.array([0.085, 0.0, 0.0])  # the point (knuckles) the hand puts over the object


def unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v)


def _quat_z_along(d: np.ndarray) -> np.ndarray:
    """A quaternion whose rotation takes +z to the unit vector ``d``."""
    helper = np.array([0.0, 0.0, 1.0]) if abs(d[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    x = unit(np.cross(helper, d))
    y = np.cross(d, x)
    return mat_quat(np.stack([x, y, d], axis=1))


def mat_quat(R: np.ndarray) -> np.ndarray:
    q = np.zeros(4)
    mujoco.mju_mat2Quat(q, np.ascontiguousarray(R, float).reshape(9))
    return q


def hand_parts(wrist: np.ndarray, R: np.ndarray, curl: float, right: bool, arm_dir: np.ndarray):
    """World poses (pos, quat) of every mocap part, in :func:`add_hand` order, and the fingertips.

    ``R``'s columns are the hand's axes in the world (x to the fingers, y to the thumb of a right
    hand, z the back of the hand); a left hand mirrors the local y coordinates.
    """
    m = np.array([1.0, 1.0 if right else -1.0, 1.0])
    poses = [(wrist, mat_quat(R))]  # palm (its geom is offset to the palm centre)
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
    camera.pos = list(CAMERA_POS)
    camera.fovy = CAMERA_FOVY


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
        model.vis.quality.offsamples = 0  # before the context exists (docs/reference.md section 8)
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


def box_of(mask: np.ndarray) -> np.ndarray | None:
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
