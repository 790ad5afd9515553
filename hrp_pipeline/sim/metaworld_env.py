"""One rendering MetaWorld v3 env per task, with the CortexBench ``top_cap2`` camera.

:func:`make_env` builds a goal-observable single-task env and wraps it in :class:`SimEnv`, whose
observations are dicts of ``"image"`` (upright uint8 RGB), ``"proprio"`` and ``"state"``.
Design notes (seeds, the camera, rendering, upright frames, episodes): docs/design.md,
section hrp_pipeline/sim/metaworld_env.py.
"""

from __future__ import annotations

import copy
import gc
import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from hrp_pipeline.rendering import close_at_exit, configure_mujoco_gl, missing_backend_message

configure_mujoco_gl()  # before the first `import mujoco` (idempotent)

import cv2  # noqa: E402
import mujoco  # noqa: E402
import numpy as np  # noqa: E402
from metaworld.env_dict import ALL_V3_ENVIRONMENTS  # noqa: E402

#: The paper's five MetaWorld tasks (docs/reference.md section 7).
TASKS = ("assembly-v3", "bin-picking-v3", "button-press-topdown-v3", "drawer-open-v3", "hammer-v3")

#: Episode length of the CortexBench protocol (MetaWorld's ``max_path_length``).
HORIZON = 500

#: Cameras that ship with every MetaWorld v3 scene (``objects/assets/xyz_base.xml``).
STOCK_CAMERAS = ("topview", "corner", "corner2", "corner3", "corner4", "behindGripper", "gripperPOV")


@dataclass(frozen=True)
class CameraSpec:
    """A camera added to the world body at model-build time, aimed at a body."""

    name: str
    pos: tuple[float, float, float]
    target_body: str


#: CortexBench's camera (docs/reference.md section 7).
TOP_CAP2 = CameraSpec(name="top_cap2", pos=(0.0, 0.9, 0.6), target_body="tablelink")
ADDED_CAMERAS = (TOP_CAP2,)

PROPRIO_DIM = 4  # hand xyz + gripper opening: the first entries of the state vector
MAX_IMAGE_SIZE = 1024

_BLANK_RANGE = 8  # a frame whose pixel values span less than this is blank

#: Mesh geoms outside the camera's view spend one frame in this geom group, which no scene option
#: of ours shows (MuJoCo shows groups 0-2 by default; MetaWorld uses 0, 1 and 4).
_CULL_GROUP = 5
_CULL_MARGIN = 0.01  # m added to every bounding sphere before it is tested against the view


class BlankFrameError(RuntimeError):
    """A rendered frame is uniform (typically all zeros): the OpenGL context was lost."""


def assert_not_blank(frame: np.ndarray, what: str = "rendered frame") -> np.ndarray:
    """Return ``frame`` unchanged, or raise :class:`BlankFrameError` if it is uniform.

    MuJoCo renders an all-black image without any error when its OpenGL context is no longer
    current (docs/reference.md section 8), so every frame is checked.
    """
    sample = np.asarray(frame)[::4, ::4]
    if sample.size == 0 or int(sample.max()) - int(sample.min()) < _BLANK_RANGE:
        value = int(sample.max()) if sample.size else None
        raise BlankFrameError(
            f"{what} is blank (every pixel about {value}): the OpenGL context was probably lost. "
            "Keep one rendering env per process; close() an env, drop every reference to it and "
            "call gc.collect() before making the next one."
        )
    return frame


def needs_rotation(data: mujoco.MjData, camera_id: int) -> bool:
    """Whether frames of this camera must be rotated by 180 degrees to be upright.

    MuJoCo draws the camera's +y axis towards the top of the image; a camera whose +y points down
    in the world (negative z component) gives upside-down frames.
    """
    up_world_z = data.cam_xmat[camera_id].reshape(3, 3)[2, 1]
    return bool(up_world_z < 0)


def _env_class(task: str) -> type:
    """The MetaWorld v3 class of ``task``, subclassed so that its model gets the added cameras."""
    if task not in ALL_V3_ENVIRONMENTS:
        raise ValueError(f"unknown MetaWorld v3 task {task!r}; the paper's tasks are {', '.join(TASKS)}")
    base = ALL_V3_ENVIRONMENTS[task]

    def _initialize_simulation(self) -> tuple[mujoco.MjModel, mujoco.MjData]:
        model = build_model(self.fullpath)
        # The offscreen buffer must hold the frames we render.
        model.vis.global_.offwidth = max(model.vis.global_.offwidth, self.width)
        model.vis.global_.offheight = max(model.vis.global_.offheight, self.height)
        return model, mujoco.MjData(model)

    return type(f"{base.__name__}WithCameras", (base,), {"_initialize_simulation": _initialize_simulation})


def build_model(xml_path: str | Path) -> mujoco.MjModel:
    """Compile a MetaWorld scene with :data:`ADDED_CAMERAS` added to its world body."""
    spec = mujoco.MjSpec.from_file(str(xml_path))
    for added in ADDED_CAMERAS:
        camera = spec.worldbody.add_camera()
        camera.name = added.name
        camera.pos = list(added.pos)
        camera.mode = mujoco.mjtCamLight.mjCAMLIGHT_TARGETBODY
        camera.targetbody = added.target_body
    return spec.compile()


def camera_names(model: mujoco.MjModel) -> list[str]:
    return [mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_CAMERA, i) for i in range(model.ncam)]


def outside_view(model: mujoco.MjModel, data: mujoco.MjData, camera_id: int, aspect: float = 1.0) -> np.ndarray:
    """Which of ``model``'s geoms are meshes whose bounding sphere lies wholly outside the view of
    camera ``camera_id`` (a perspective camera; frames ``aspect`` wide per unit of height), as
    ``data`` places them. Such a geom gives no pixel, so a frame drawn without it is the same
    frame (as long as nothing draws shadows or reflections). All ``False`` for a camera this
    test does not model (orthographic, or given by sensor intrinsics)."""
    hidden = np.zeros(model.ngeom, dtype=bool)
    if model.cam_orthographic[camera_id] or np.any(model.cam_sensorsize[camera_id]):
        return hidden
    # Every geom's centre in camera coordinates: x right, y up, looking along -z.
    local = (data.geom_xpos - data.cam_xpos[camera_id]) @ data.cam_xmat[camera_id].reshape(3, 3)
    depth = -local[:, 2]
    radius = model.geom_rbound + _CULL_MARGIN
    half_height = math.tan(math.radians(float(model.cam_fovy[camera_id])) / 2)
    for half, axis in ((half_height * aspect, 0), (half_height, 1)):
        # signed distance to the side plane |axis| = depth * half, positive inside the view
        inside = (depth * half - np.abs(local[:, axis])) / math.sqrt(1 + half * half)
        hidden |= inside < -radius
    hidden |= depth < float(model.vis.map.znear * model.stat.extent) - radius  # before the near plane
    return hidden & (model.geom_type == mujoco.mjtGeom.mjGEOM_MESH)


def _no_renderer_hint() -> str:
    # MuJoCo picks its OpenGL backend once, from MUJOCO_GL at its first import.
    wanted = os.environ.get("MUJOCO_GL", "")
    chosen = getattr(getattr(mujoco, "gl_context", None), "_MUJOCO_GL", wanted)
    if wanted and chosen != wanted:
        return (
            f"mujoco was imported (MUJOCO_GL={chosen!r}) before hrp_pipeline chose MUJOCO_GL={wanted!r}: "
            "import hrp_pipeline before mujoco or metaworld."
        )
    return missing_backend_message()


class SimEnv:
    """A goal-observable MetaWorld v3 task that returns image + proprio + state observations.

    Build it with :func:`make_env`. Use it as a context manager, or call :meth:`close`.
    """

    def __init__(self, task: str, seed: int, image_size: int, camera: str, fast_render: bool = True,
                 render: bool = True, cull: bool = True):
        if not 8 <= image_size <= MAX_IMAGE_SIZE:
            raise ValueError(f"image_size must be in [8, {MAX_IMAGE_SIZE}], got {image_size}")
        self.task = task
        self.image_size = image_size
        self.camera = camera
        self.fast_render = fast_render
        self.renders = bool(render)
        # Culling needs shadows and reflections off: an unseen geom could cast one into view.
        self.culls = bool(cull) and fast_render
        self.max_episode_steps = HORIZON
        self._env: Any = _env_class(task)(render_mode=None, width=image_size, height=image_size)
        names = camera_names(self._env.model)
        if camera not in names:
            self._env.close()
            raise ValueError(f"no camera {camera!r} in the {task} scene; available cameras: {', '.join(names)}")
        self.camera_id = names.index(camera)
        self._renderer: mujoco.Renderer | None = None
        self._rotate = False
        self._steps = 0
        try:
            self._make_goal_observable(seed)
            if self.renders:
                self._make_renderer()
        except Exception:
            self._env.close()
            raise

    # -- set-up ------------------------------------------------------------------------------
    def _make_goal_observable(self, seed: int) -> None:
        # What metaworld's `*-goal-observable` classes do, without their fixed per-seed task: the
        # goal position is part of the state (the experts read it) and every reset draws object
        # and goal positions from the env's seeded generator.
        env = self._env
        env._partially_observable = False
        del env.sawyer_observation_space  # cached with the goal hidden; recomputed on access
        env.observation_space = env.sawyer_observation_space
        env._set_task_called = True
        env._freeze_rand_vec = False
        env.seeded_rand_vec = True
        env.max_path_length = HORIZON
        env.seed(int(seed))

    def _make_renderer(self) -> None:
        model = self._env.model
        if self.fast_render:
            model.vis.quality.offsamples = 0  # read by the MjrContext when it is created
        try:
            renderer = mujoco.Renderer(model, self.image_size, self.image_size)
        except Exception as exc:  # no usable OpenGL: say why and how to get one
            raise RuntimeError(f"cannot create a MuJoCo renderer ({exc}).\n{_no_renderer_hint()}") from exc
        if self.fast_render:
            renderer.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = False
            renderer.scene.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = False
        self._scene_option = mujoco.MjvOption()
        self._scene_option.geomgroup[_CULL_GROUP] = 0
        if np.any(self._env.model.geom_group == _CULL_GROUP):
            self.culls = False  # the scene uses the group already: never hide by moving geoms there
        self._renderer = renderer
        close_at_exit(renderer)  # before MuJoCo's EGL display goes, at exit

    # -- the env API -------------------------------------------------------------------------
    @property
    def action_dim(self) -> int:
        return int(self._env.action_space.shape[0])

    @property
    def mw_env(self) -> Any:
        """The wrapped MetaWorld env (for raw stepping without rendering, e.g. benchmarks)."""
        return self._env

    def reset(self, seed: int | None = None) -> dict[str, np.ndarray]:
        """Start an episode; with ``seed``, reseed first (the episode is then fixed by the seed)."""
        if seed is not None:
            self._env.seed(int(seed))
        state, _ = self._env.reset()
        self._steps = 0
        # MetaWorld's reset moves some bodies by editing the model after its last forward pass
        # (assembly's peg and drawer-open's drawer: `model.body_pos`), so until the first step
        # the env's data still puts them where they were: the first frame is drawn from a
        # forwarded copy (docs/design.md). The env's own data stays as MetaWorld left it, so
        # the physics, the state and every later frame are the same, bit for bit.
        view = self._forwarded_copy() if self.renders else self._env.data
        self._rotate = needs_rotation(view, self.camera_id)
        return self._observation(state, view)

    def _forwarded_copy(self) -> mujoco.MjData:
        view = copy.copy(self._env.data)  # MjData's copy duplicates its buffers
        mujoco.mj_forward(self._env.model, view)
        return view

    def step(self, action: np.ndarray) -> tuple[dict[str, np.ndarray], float, bool, bool, dict[str, Any]]:
        """Apply ``action`` (4 values in [-1, 1]); returns ``(obs, reward, success, truncated, info)``."""
        if self._steps >= self.max_episode_steps:
            raise RuntimeError(f"the episode is over ({self.max_episode_steps} steps): call reset()")
        action = np.asarray(action, dtype=np.float32)
        if action.shape != (self.action_dim,):
            raise ValueError(f"action must have shape ({self.action_dim},), got {action.shape}")
        state, reward, _, _, info = self._env.step(action)
        self._steps += 1
        truncated = self._steps >= self.max_episode_steps
        return self._observation(state), float(reward), bool(info["success"]), truncated, info

    def render(self) -> np.ndarray:
        """The current frame from the env's camera: (S, S, 3) uint8 RGB, upright, never blank."""
        return self._render(self._env.data)

    def _render(self, data: mujoco.MjData) -> np.ndarray:
        if self._renderer is None:
            raise RuntimeError("render() after close()" if self.renders else "this env was made with render=False")
        model = self._env.model
        # The meshes outside the view sit out this frame (the same pixels, drawn faster).
        hidden = outside_view(model, data, self.camera_id) if self.culls else np.zeros(model.ngeom, dtype=bool)
        groups = model.geom_group[hidden].copy()
        model.geom_group[hidden] = _CULL_GROUP
        try:
            self._renderer.update_scene(data, camera=self.camera_id, scene_option=self._scene_option)
        finally:
            model.geom_group[hidden] = groups
        frame = self._renderer.render()
        if self._rotate:
            frame = np.ascontiguousarray(frame[::-1, ::-1])
        return assert_not_blank(frame, f"{self.task} frame from camera {self.camera!r}")

    def _observation(self, state: np.ndarray, view: mujoco.MjData | None = None) -> dict[str, np.ndarray]:
        state = np.array(state, dtype=np.float64)
        obs = {"image": self._render(self._env.data if view is None else view)} if self.renders else {}
        return {**obs, "proprio": state[:PROPRIO_DIM].astype(np.float32), "state": state}

    # -- clean-up ----------------------------------------------------------------------------
    def _close_renderer(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    def close(self) -> None:
        """Free the renderer and the env. Drop your references and ``gc.collect()`` afterwards."""
        self._close_renderer()
        if self._env is not None:
            self._env.close()
            self._env = None

    def __enter__(self) -> SimEnv:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()

    def __repr__(self) -> str:
        return f"SimEnv(task={self.task!r}, image_size={self.image_size}, camera={self.camera!r})"


def make_env(
    task: str, seed: int, image_size: int = 128, camera: str = "top_cap2", *, fast_render: bool = True,
    render: bool = True, cull: bool = True,
) -> SimEnv:
    """One rendering env for ``task``. ``fast_render=False`` keeps MetaWorld's slow default visuals
    (4x MSAA, shadows, reflections); it exists for benchmarks. ``render=False``: no images.
    ``cull=False`` draws every mesh, also those outside the view (:func:`outside_view`): the same
    frames, slower; for tests and benchmarks."""
    return SimEnv(task, seed, image_size, camera, fast_render=fast_render, render=render, cull=cull)


def write_camera_views(out_dir: str | Path, camera: str = "top_cap2", image_size: int = 256) -> list[Path]:
    """Render the first frame of every task in :data:`TASKS` to ``out_dir/<task>_<camera>.png``.

    One env at a time, each closed and collected before the next (docs/reference.md section 8).
    """
    out_dir = Path(out_dir)
    known = (*(c.name for c in ADDED_CAMERAS), *STOCK_CAMERAS)
    if camera not in known:  # before the folder exists
        raise ValueError(f"unknown camera {camera!r}: one of {', '.join(known)}")
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = []
    for task in TASKS:
        env = make_env(task, seed=0, image_size=image_size, camera=camera)
        try:
            frame = env.reset()["image"]
        finally:
            env.close()
            del env
            gc.collect()
        path = out_dir / f"{task}_{camera}.png"
        ok, png = cv2.imencode(".png", cv2.cvtColor(frame, cv2.COLOR_RGB2BGR))
        if not ok:
            raise RuntimeError(f"cannot encode {path}")
        tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
        tmp.write_bytes(png.tobytes())
        os.replace(tmp, path)
        paths.append(path)
    return paths
