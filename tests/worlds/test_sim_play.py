"""The sim_play source: a MuJoCo hand in MetaWorld's scenes, and mixing sources in one ingest."""

import json

import numpy as np
import pytest
from typer.testing import CliRunner

from hrp_pipeline import load_clips, read_ground_truth, read_rejects
from hrp_pipeline.config import ConfigError, Params
from hrp_pipeline.worlds import sim_play, sim_play_scene
from hrp_pipeline.ingest.config import IngestConfig, split_counts
from hrp_pipeline.worlds.sim_play import SimPlayConfig, pose_frame, scene_for
from hrp_pipeline.worlds.sim_play_scene import ARM_GROUP, CONTACT_DIST
from stages.cli import app

mujoco = sim_play_scene.mujoco  # not imported directly: hrp_pipeline picks MUJOCO_GL before mujoco loads

SMALL = SimPlayConfig(n_clips=2, frames_per_clip=40, frame_size=(96, 96))


@pytest.fixture(scope="module", params=[0, 1], ids=["hammer-carried", "drawer-pressed"])
def played(request):
    """A clip of SMALL with its script: 0 carries the hammer (state 3), 1 presses the drawer (state 4)."""
    clip, script, env_seed = sim_play.generate_clip_and_script(SMALL, request.param)
    expected = {0: ("hammer-v3", 3), 1: ("drawer-open-v3", 4)}[request.param]
    assert (clip.task, int(clip.truth.contact_state.max())) == expected and clip.truth.contact_frame > 0
    return clip, script, env_seed


def _replay(clip, script, env_seed, t):
    scene = scene_for(clip.task, SMALL.frame_size)
    scene.reset(env_seed, clip.truth.skin_rgb)
    for k in range(t + 1):  # frames in order: a carried object is attached when the carry starts
        pose_frame(scene, script, k)
    return scene


@pytest.mark.slow
def test_wrist_and_boxes_match_the_rendered_geoms(played):
    clip, script, env_seed = played
    truth = clip.truth
    t = truth.contact_frame
    scene = _replay(clip, script, env_seed, t)
    # The wrist sphere alone (forearm capsule hidden): its pixels' centroid is the projected wrist.
    forearm = mujoco.mj_name2id(scene.model, mujoco.mjtObj.mjOBJ_GEOM, "hrp_forearm")
    scene.model.geom_group[forearm] = 5
    try:
        wrist_pixels = np.argwhere(scene.segmentation("arm") == scene.wrist_geom)
    finally:
        scene.model.geom_group[forearm] = ARM_GROUP
    centroid = wrist_pixels.mean(axis=0)[::-1]
    assert np.linalg.norm(centroid - truth.wrist_xy[t]) < 0.35  # measured: 0.05 px mean, 0.21 max
    # Every visible hand pixel of the full scene lies in the hand box; the box is the hand-only one.
    everything = sim_play.SimPlayScene._option((0, 1, 2, 3))
    scene.renderer.enable_segmentation_rendering()
    scene.renderer.update_scene(scene.data, camera=scene.camera_id, scene_option=everything)
    seg = scene.renderer.render()[..., 0]
    scene.renderer.disable_segmentation_rendering()
    ys, xs = np.nonzero(np.isin(seg, scene.hand_geoms))
    x1, y1, x2, y2 = truth.hand_box[t]
    assert len(xs) > 20 and xs.min() >= x1 and xs.max() <= x2 and ys.min() >= y1 and ys.max() <= y2
    hand_only = np.argwhere(np.isin(scene.segmentation("hand"), scene.hand_geoms))
    assert [hand_only[:, 1].min(), hand_only[:, 0].min(), hand_only[:, 1].max(), hand_only[:, 0].max()] == list(truth.hand_box[t])
    # The frame itself: the replayed render is the stored frame before the codec (close to it after).
    frame = scene.render()
    assert np.abs(frame.astype(int) - clip.frames[t].astype(int)).mean() < 12
    # The recorded skin tone is how the hand looks: the median of its visible pixels.
    ratio = np.median(frame[np.isin(seg, scene.hand_geoms)], axis=0) / truth.skin_rgb
    assert np.all((ratio > 0.88) & (ratio < 1.12)), ratio


@pytest.mark.slow
def test_plane_homography_and_contacts_agree_with_mujoco(played):
    clip, script, env_seed = played
    truth = clip.truth
    j, T = truth.contact_frame, len(truth.contact_state)
    # A table point (z = 0) projected by each frame's camera is where the homographies send it.
    scene = scene_for(clip.task, SMALL.frame_size)
    scene.reset(env_seed, truth.skin_rgb)
    point = np.array([0.03, 0.66, 0.0])
    seen = []
    for t in range(T):
        pose_frame(scene, script, t)
        seen.append(sim_play.project(scene.camera_matrix(), point)[0])
        if t in (j - 1, j, T - 1):
            # Contact state vs MuJoCo's own distance between hand and object geoms.
            dist = min(mujoco.mj_geomDistance(scene.model, scene.data, int(h), int(o), 0.05, None)
                       for h in scene.hand_geoms for o in scene.object_geoms)
            if truth.contact_state[t]:
                assert dist < CONTACT_DIST + 1e-6, (t, dist)
            else:
                assert dist > CONTACT_DIST - 1e-6, (t, dist)
    a, b = 0, T - 1
    H = truth.plane_to_frame[b] @ np.linalg.inv(truth.plane_to_frame[a])
    mapped = H @ np.array([*seen[a], 1.0])
    np.testing.assert_allclose(mapped[:2] / mapped[2], seen[b], atol=1e-6)
    assert np.linalg.norm(seen[a] - seen[b]) > 0.3  # the camera did move
    # Contact never ends once begun; the points lie in the frame at the contact frame.
    assert truth.contact_state[:j].max() == 0 and truth.contact_state[j:].min() > 0
    assert len(truth.contact_points[j]) > 0
    assert np.all((truth.contact_points[j] >= 0) & (truth.contact_points[j] <= 95))
    if truth.contact_state[j] == 3:  # carried: the object leaves its place (in the plane, beyond the camera's sway)
        start, end = (np.linalg.inv(truth.plane_to_frame[t]) @ [*(truth.object_box[t][:2] + truth.object_box[t][2:]) / 2, 1]
                      for t in (j, T - 1))
        assert np.linalg.norm(start[:2] / start[2] - end[:2] / end[2]) > 0.03  # metres


@pytest.mark.slow
def test_clips_are_deterministic():
    clip = sim_play.generate_clip(SMALL, 1)
    other = sim_play.generate_clip(SMALL, 2)  # something else rendered in between: a no-contact clip
    assert other.truth.contact_frame == -1 and not other.truth.contact_state.any()
    assert all(len(p) == 0 for p in other.truth.contact_points)
    again = sim_play.generate_clip(SMALL, 1)
    np.testing.assert_array_equal(again.frames, clip.frames)
    for name in ("plane_to_frame", "wrist_xy", "hand_box", "object_box", "contact_state"):
        np.testing.assert_array_equal(getattr(again.truth, name), getattr(clip.truth, name))
    assert again.frames.shape == (40, 96, 96, 3) and again.frames.dtype == np.uint8
    assert again.truth.background == f"metaworld:{again.task}" and again.truth.skin_band in ("light", "medium", "dark")


def test_share_arithmetic():
    assert split_counts((0.5, 0.5), 7) == [4, 3]
    assert split_counts((0.6667, 0.3333), 24) == [16, 8]
    assert split_counts((0.2, 0.3, 0.5), 10) == [2, 3, 5]
    assert sum(split_counts((1 / 3, 1 / 3, 1 / 3), 100)) == 100


@pytest.mark.parametrize(("ingest", "message"), [
    ({"sources": [{"source": "youtube", "share": 1.0}]}, "unknown source 'youtube'"),
    ({"sources": [{"source": "synthetic", "share": 0.5}, {"source": "sim_play", "share": 0.4}]},
     "the shares must add up to 1, got 0.9"),
    ({"sources": [{"source": "synthetic", "share": 0.5}, {"source": "synthetic", "share": 0.5}]}, "appear once"),
    ({"sources": [{"source": "synthetic", "share": 0.99}, {"source": "sim_play", "share": 0.01}], "mix_clips": 10},
     "would get no clip"),
    ({"sources": [{"source": "synthetic", "share": -0.5}, {"source": "sim_play", "share": 1.5}]}, "must be in (0, 1]"),
    ({"sim_play": {"tasks": ["reach-v3"]}}, "sim_play.tasks must be a non-empty list"),
])
def test_config_errors(ingest, message):
    with pytest.raises(ConfigError) as err:
        IngestConfig.from_params(Params.of({"ingest": ingest}))
    assert message in str(err.value)


def test_task_table_matches_the_config():
    from hrp_pipeline.ingest.config import SIM_PLAY_TASKS

    assert tuple(sim_play.TASK_OBJECTS) == SIM_PLAY_TASKS


@pytest.mark.slow
def test_mixed_ingest_through_the_cli(write_params, tmp_path):
    params = write_params({
        "sources": [{"source": "synthetic", "share": 0.5}, {"source": "sim_play", "share": 0.5}], "mix_clips": 3,
        "synthetic": {"frames_per_clip": 36}, "sim_play": {"frames_per_clip": 36}, "workers": 1,
        "frame_size": [64, 64],
    })
    result = CliRunner().invoke(app, ["ingest", "--params", str(params), "--out", str(tmp_path / "clips")])
    assert result.exit_code == 0, result.output
    assert "ingest (synthetic+sim_play): kept 3 clips" in result.output
    m = load_clips(tmp_path / "clips").manifest
    assert list(m.source) == ["synthetic", "synthetic", "sim_play"]
    assert list(m.clip_id) == ["synth-00000", "synth-00001", "simplay-00000"] and m.clip_id.is_unique
    truth = read_ground_truth(tmp_path / "clips")
    assert set(truth.clip_id) == set(m.clip_id) and len(truth) == 3 * 36
    summary = json.loads((tmp_path / "clips" / "summary.json").read_text())
    assert summary["clips_by_source"] == {"synthetic": 2, "sim_play": 1}


def test_mix_with_a_listed_source_keeps_its_first_clips(write_video, write_params, tmp_path):
    """A listed source keeps the first share * mix_clips clips of its listing; an id already taken is rejected."""
    videos = tmp_path / "videos"
    for name in ("a", "b", "c", "synth-00000"):  # the last one collides with the synthetic source's first id
        write_video(videos / f"{name}.mp4", n_frames=60, fps=30)

    def mix(synthetic_share, mix_clips):
        return write_params({
            "sources": [{"source": "synthetic", "share": synthetic_share},
                        {"source": "video_dir", "share": 1 - synthetic_share}], "mix_clips": mix_clips,
            "synthetic": {"frames_per_clip": 24}, "video_dir": {"path": str(videos)}, "workers": 1, "fps": 10,
            "frame_size": [48, 48],
        }, future_offset=10)

    params = mix(0.25, 4)
    result = CliRunner().invoke(app, ["ingest", "--params", str(params), "--out", str(tmp_path / "clips")])
    assert result.exit_code == 0, result.output
    m = load_clips(tmp_path / "clips").manifest
    assert list(m.clip_id) == ["synth-00000", "a", "b", "c"]  # 1 + 3: the fourth video is beyond video_dir's share
    assert list(m.source) == ["synthetic", "video_dir", "video_dir", "video_dir"]
    assert set(read_ground_truth(tmp_path / "clips").clip_id) == {"synth-00000"}  # truth only where there is one
    # With room for all four videos, the colliding one is rejected, not silently dropped.
    params = mix(0.2, 5)
    result = CliRunner().invoke(app, ["ingest", "--params", str(params), "--out", str(tmp_path / "clips2")])
    assert result.exit_code == 0, result.output
    rejects = read_rejects(tmp_path / "clips2")
    assert list(rejects.clip_id) == ["synth-00000"] and "already came from another source" in rejects.detail[0]
    assert len(load_clips(tmp_path / "clips2").manifest) == 4
