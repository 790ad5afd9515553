"""HRP pipeline: human affordances for robotic pre-training, as a staged DVC pipeline.

The reader API opens every artifact in one call::

    from hrp_pipeline import load_clips
    clips = load_clips("data/clips")
    clips.manifest            # pandas DataFrame, one row per clip
    clips.frames(clip_id)     # (T, H, W, 3) uint8 RGB
"""

from hrp_pipeline.rendering import configure_mujoco_gl

# MuJoCo reads MUJOCO_GL once, when it is first imported: choose a headless backend before any
# module of ours (or a user's notebook cell after `import hrp_pipeline`) imports it.
configure_mujoco_gl()

from hrp_pipeline.data import (  # noqa: E402
    ClipStore,
    load_clips,
    read_clip_qa,
    read_detections,
    read_ground_truth,
    read_labels,
    read_manifest,
    read_rejects,
)

__version__ = "0.1.0"

__all__ = [
    "ClipStore", "load_clips", "read_clip_qa", "read_detections", "read_ground_truth", "read_labels", "read_manifest",
    "read_rejects", "__version__",
]
