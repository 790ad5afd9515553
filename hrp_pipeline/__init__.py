"""HRP pipeline: human affordances for robotic pre-training, as a staged DVC pipeline.

The reader API opens every artifact in one call::

    from hrp_pipeline import load_clips
    clips = load_clips("data/clips")
    clips.manifest            # pandas DataFrame, one row per clip
    clips.frames(clip_id)     # (T, H, W, 3) uint8 RGB

The readers live in :mod:`hrp_pipeline.data` and are imported on first use: ``import
hrp_pipeline`` (and so every ``hrp-pipeline`` command, ``--help`` included) does not pay for
pandas and zarr until something reads an artifact.
"""

from hrp_pipeline.rendering import configure_mujoco_gl

# MuJoCo reads MUJOCO_GL once, when it is first imported: choose a headless backend before any
# module of ours (or a user's notebook cell after `import hrp_pipeline`) imports it.
configure_mujoco_gl()

__version__ = "0.1.0"

_READERS = (
    "ClipStore", "load_clips", "read_clip_qa", "read_detections", "read_ground_truth", "read_labels", "read_manifest",
    "read_rejects",
)
__all__ = [*_READERS, "__version__"]


def __getattr__(name: str):
    """The readers of :mod:`hrp_pipeline.data`, imported when first asked for (PEP 562)."""
    if name in _READERS:
        from hrp_pipeline import data

        return getattr(data, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted({*globals(), *_READERS})
