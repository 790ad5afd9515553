"""MetaWorld envs: the added top_cap2 camera, upright and non-blank frames, seeding, PNG views."""

from __future__ import annotations

import gc

import hrp_pipeline  # noqa: F401  (sets MUJOCO_GL before mujoco is imported)
import cv2
import mujoco
import numpy as np
import pytest
from metaworld.asset_path_utils import full_V3_path_for

from hrp_pipeline.sim.metaworld_env import (
    HORIZON,
    STOCK_CAMERAS,
    TASKS,
    BlankFrameError,
    assert_not_blank,
    build_model,
    make_env,
    write_camera_views,
)

MAGENTA = (1.0, 0.0, 1.0, 1.0)


@pytest.fixture(scope="module")
def env():
    """One rendering env for the module (docs/reference.md section 8: few envs per process)."""
    sim = make_env("assembly-v3", seed=0, image_size=64)
    yield sim
    sim.close()
    del sim
    gc.collect()


def test_top_cap2_is_added_with_the_cortexbench_pose():
    model = build_model(full_V3_path_for("sawyer_xyz/sawyer_assembly_peg.xml"))
    cam = model.camera("top_cap2")
    np.testing.assert_allclose(model.cam_pos[cam.id], [0.0, 0.9, 0.6])
    assert model.cam_mode[cam.id] == mujoco.mjtCamLight.mjCAMLIGHT_TARGETBODY
    assert model.cam_targetbodyid[cam.id] == model.body("tablelink").id
    assert model.cam_bodyid[cam.id] == 0  # on the world body, beside the stock cameras
    for name in STOCK_CAMERAS:
        model.camera(name)  # still there
    # Once placed, it looks straight at the table.
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    forward = -data.cam_xmat[cam.id].reshape(3, 3)[:, 2]
    to_table = data.xpos[model.body("tablelink").id] - data.cam_xpos[cam.id]
    np.testing.assert_allclose(forward, to_table / np.linalg.norm(to_table), atol=1e-9)


def test_unknown_camera_and_task_fail_with_the_choices():
    with pytest.raises(ValueError, match="available cameras: .*corner.*top_cap2"):
        make_env("assembly-v3", seed=0, camera="front")
    with pytest.raises(ValueError, match="unknown MetaWorld v3 task 'assembly'"):
        make_env("assembly", seed=0)


def test_assert_not_blank():
    with pytest.raises(BlankFrameError, match="gc.collect"):
        assert_not_blank(np.zeros((32, 32, 3), np.uint8))
    with pytest.raises(BlankFrameError):
        assert_not_blank(np.full((32, 32, 3), 127, np.uint8))
    frame = np.zeros((32, 32, 3), np.uint8)
    frame[16:] = 200
    assert assert_not_blank(frame) is frame


@pytest.mark.render
def test_observations_and_horizon(env):
    obs = env.reset(seed=0)
    assert obs["image"].shape == (64, 64, 3) and obs["image"].dtype == np.uint8
    assert obs["proprio"].shape == (4,) and obs["proprio"].dtype == np.float32
    assert obs["state"].shape == (39,)
    np.testing.assert_allclose(obs["proprio"][:3], env.mw_env.get_endeff_pos(), atol=1e-6)
    np.testing.assert_allclose(obs["state"][-3:], env.mw_env._target_pos)  # goal observable
    assert env.max_episode_steps == HORIZON == 500
    obs, reward, success, truncated, info = env.step(np.zeros(4, np.float32))
    assert isinstance(success, bool) and success == bool(info["success"]) and not truncated
    with pytest.raises(ValueError, match="shape"):
        env.step(np.zeros(3))


@pytest.mark.render
def test_reset_seed_fixes_the_task(env):
    first = env.reset(seed=5)["state"]
    other = env.reset(seed=6)["state"]
    again = env.reset(seed=5)["state"]
    np.testing.assert_array_equal(first, again)
    assert not np.allclose(first[-3:], other[-3:])  # another goal position


@pytest.mark.render
@pytest.mark.parametrize("task", ["assembly-v3", "drawer-open-v3"])
def test_the_first_frame_shows_the_episode_as_it_starts(task):
    """MetaWorld's reset moves the peg / the drawer by editing the model after its last forward
    pass. The reset frame must show the scene a forward pass gives for the model and state as
    they are (not where the data still puts those bodies), and drawing it that way must leave the
    physics alone: the same states as an env that renders nothing."""
    with make_env(task, seed=0, image_size=64, cull=False) as sim:
        first = sim.reset(seed=5)
        stepped = [sim.step(np.full(4, 0.3, np.float32))[0]["state"] for _ in range(20)]
        sim.reset(seed=5)
        model, data = sim.mw_env.model, sim.mw_env.data
        mujoco.mj_forward(model, data)  # what the env's data shows once forwarded, drawn by a renderer of our own
        renderer = mujoco.Renderer(model, 64, 64)
        renderer.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = False
        renderer.scene.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = False
        renderer.update_scene(data, camera=sim.camera_id)
        forwarded = renderer.render()
        renderer.close()
    with make_env(task, seed=0, render=False) as blind:
        blind_first = blind.reset(seed=5)
        blind_stepped = [blind.step(np.full(4, 0.3, np.float32))[0]["state"] for _ in range(20)]
    np.testing.assert_array_equal(first["image"], forwarded)
    np.testing.assert_array_equal(first["state"], blind_first["state"])
    np.testing.assert_array_equal(np.array(stepped), np.array(blind_stepped))
    gc.collect()


def _magenta_centroid(sim, size: int, world_pos) -> tuple[np.ndarray, np.ndarray]:
    """Move assembly's peg to ``world_pos``, paint it magenta, render; return the rendered
    centroid (row, col) and the pinhole projection of the peg's position, both in pixels.

    The projection uses MuJoCo's camera convention (looking along -z, +y up on the screen),
    independent of the code under test.
    """
    model, data = sim.mw_env.model, sim.mw_env.data
    peg = model.body("peg").id
    model.body_pos[peg] = world_pos
    for geom in np.nonzero(model.geom_bodyid == peg)[0]:
        model.geom_matid[geom] = -1
        model.geom_rgba[geom] = MAGENTA
    mujoco.mj_forward(model, data)
    frame = sim.render().astype(int)
    mask = (frame[..., 0] > 150) & (frame[..., 2] > 150) & (frame[..., 1] < 100)
    assert mask.sum() >= 10, "the peg is not visible"
    rows, cols = np.nonzero(mask)
    rendered = np.array([rows.mean() + 0.5, cols.mean() + 0.5])

    cam = sim.camera_id
    rot = data.cam_xmat[cam].reshape(3, 3)
    focal = (size / 2) / np.tan(np.deg2rad(model.cam_fovy[cam]) / 2)

    def project(point):
        x, y, z = rot.T @ (point - data.cam_xpos[cam])
        return np.array([size / 2 - focal * y / -z, size / 2 + focal * x / -z])

    at = project(data.xpos[peg])
    above = project(data.xpos[peg] + [0.0, 0.0, 0.1])
    # Upright means the world's up points up in the frame. If it points down in the raw
    # projection, the upright frame is the projection rotated by 180 degrees.
    if above[0] > at[0]:
        at = size - at
    return rendered, at


@pytest.mark.render
@pytest.mark.parametrize("camera", ["top_cap2", "corner"])
def test_frames_are_upright(camera):
    size = 96
    sim = make_env("assembly-v3", seed=0, image_size=size, camera=camera)
    try:
        sim.reset(seed=0)
        rendered, expected = _magenta_centroid(sim, size, [-0.15, 0.7, 0.05])
    finally:
        sim.close()
        del sim
        gc.collect()
    # The peg is off-centre in both directions, so a frame flipped about either axis (or both)
    # would show it far from where it is expected.
    assert np.abs((size - expected) - expected).min() > 10
    np.testing.assert_allclose(rendered, expected, atol=2.5)


@pytest.mark.render
def test_unmodified_top_cap2_frame_shows_the_red_hand_where_it_projects(env):
    # On a real frame: the robot's red hand is where the pinhole projection of body `hand` says
    # (it hangs in the top half of the view), and the vertically mirrored spot shows the table.
    frame = env.reset(seed=0)["image"].astype(float)
    model, data, cam = env.mw_env.model, env.mw_env.data, env.camera_id
    x, y, z = data.cam_xmat[cam].reshape(3, 3).T @ (data.body("hand").xpos - data.cam_xpos[cam])
    focal = 32 / np.tan(np.deg2rad(model.cam_fovy[cam]) / 2)
    row, col = int(32 - focal * y / -z), int(32 + focal * x / -z)
    assert row < 28

    def colour(r, c):
        return frame[r - 2 : r + 3, c - 2 : c + 3].reshape(-1, 3).mean(axis=0)

    red, green, _ = colour(row, col)
    assert red > 2 * green, "no red robot at the hand's projection"
    red, green, _ = colour(64 - row, col)
    assert red < 1.6 * green, "the mirrored spot should be wood, not robot"


@pytest.mark.render
def test_sequential_envs_render_non_blank_frames():
    # The supported way: close, drop the references, collect, then make the next env.
    first = make_env("drawer-open-v3", seed=0, image_size=48)
    assert first.reset()["image"].std() > 10
    first.close()
    del first
    gc.collect()
    second = make_env("hammer-v3", seed=0, image_size=48)
    try:
        assert second.reset()["image"].std() > 10
    finally:
        second.close()


@pytest.mark.render
def test_collecting_an_old_env_late_does_not_blacken_the_new_one():
    # docs/reference.md section 8's pitfall: an old env collected after the new env's renderer exists.
    # Freeing an EGL context releases the thread's current context; SimEnv's renderer makes its
    # own context current before every frame, so the new env keeps rendering.
    old = make_env("drawer-open-v3", seed=0, image_size=48)
    old.reset()
    new = make_env("drawer-open-v3", seed=0, image_size=48)
    try:
        before = new.reset(seed=1)["image"]
        del old  # never closed: its renderer is freed by the garbage collector
        gc.collect()
        after = new.reset(seed=1)["image"]
        assert after.std() > 10
        np.testing.assert_array_equal(before, after)
    finally:
        new.close()


@pytest.mark.render
@pytest.mark.slow
def test_write_camera_views(tmp_path):
    paths = write_camera_views(tmp_path / "views", camera="top_cap2", image_size=32)
    assert [p.name for p in paths] == [f"{task}_top_cap2.png" for task in TASKS]
    for path in paths:
        image = cv2.imread(str(path))
        assert image.shape == (32, 32, 3)
        assert image.std() > 10
    assert not list((tmp_path / "views").glob(".*"))  # no temporary files left


@pytest.mark.render
@pytest.mark.parametrize("task", TASKS)
def test_culling_meshes_outside_the_view_keeps_every_frame(task):
    # Meshes whose bounding sphere is outside top_cap2's view (the robot's pedestal, head and upper
    # arm, most of the time) sit out each frame: the frames must be the same, pixel for pixel, over
    # an expert episode (the arm sweeps into and out of the view), and something must be culled.
    from hrp_pipeline.sim.experts import expert_policy
    from hrp_pipeline.sim.metaworld_env import outside_view

    sim = make_env(task, seed=0, image_size=64)
    policy = expert_policy(task)
    try:
        obs, culled, shown, hid = sim.reset(seed=3), [], set(), set()
        model, data = sim.mw_env.model, sim.mw_env.data
        groups = model.geom_group.copy()
        for step in range(120):
            obs = sim.step(np.clip(policy.get_action(obs["state"]), -1, 1))[0]
            if step % 4:
                continue
            hidden = outside_view(model, data, sim.camera_id)
            culled.append(int(hidden.sum()))
            shown |= set(np.flatnonzero(~hidden & (model.geom_type == mujoco.mjtGeom.mjGEOM_MESH)).tolist())
            hid |= set(np.flatnonzero(hidden).tolist())
            sim.culls = False
            full = sim.render()
            sim.culls = True
            np.testing.assert_array_equal(sim.render(), full, err_msg=f"{task}, step {step}")
        assert min(culled) > 0, "nothing was culled: the test would compare a frame with itself"
        assert shown & hid, "no mesh both culled in one frame and drawn in another: no decision tested"
        np.testing.assert_array_equal(model.geom_group, groups, err_msg="geom groups restored after every frame")
    finally:
        sim.close()
        del sim
        gc.collect()


def test_outside_view_of_points_around_a_camera():
    # A bare scene: one camera at the origin looking along -z (fovy 45). Only meshes are culled
    # (the sphere behind the camera stays), so small 4-vertex meshes sit in front of, at the edge
    # of, beside, above and behind the camera.
    xml = """<mujoco><asset><mesh name="m" vertex="0 0 0 .01 0 0 0 .01 0 0 0 .01"/></asset><worldbody>
      <camera name="c" pos="0 0 0" fovy="45"/>
      <geom name="front" type="mesh" mesh="m" pos="0 0 -1"/>
      <geom name="edge" type="mesh" mesh="m" pos="0.40 0 -1"/>
      <geom name="beside" type="mesh" mesh="m" pos="0.5 0 -1"/>
      <geom name="above" type="mesh" mesh="m" pos="0 0.5 -1"/>
      <geom name="behind" type="mesh" mesh="m" pos="0 0 1"/>
      <geom name="sphere" type="sphere" size=".01" pos="0 0 1"/></worldbody></mujoco>"""
    from hrp_pipeline.sim.metaworld_env import outside_view

    model = mujoco.MjModel.from_xml_string(xml)
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    hidden = dict(zip([model.geom(g).name for g in range(model.ngeom)], outside_view(model, data, 0)))
    # tan(22.5 deg) = 0.414: at depth 1 the view reaches x = 0.414 (edge: inside by the margin)
    assert hidden == {"front": False, "edge": False, "beside": True, "above": True, "behind": True,
                      "sphere": False}
    wide = outside_view(model, data, 0, aspect=1.5)  # 0.62 wide at depth 1: "beside" comes in
    assert not wide[model.geom("beside").id] and wide[model.geom("above").id]
