"""Typed params of the ``ingest`` stage (the ``ingest`` section and ``future_offset``).

One source (``ingest.source``) or a mix (``ingest.sources``: a list of ``{source, share}``):
a mix takes ``mix_clips`` clips in all, ``share * mix_clips`` from each source (largest
remainder rounding, so the counts add up to ``mix_clips``). A generated source (synthetic,
sim_play) generates that many clips (its own ``n_clips`` is then not used); a listed source
(video_dir, ego4d) keeps the first that many of its listing (all of them when it has fewer).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Annotated, ClassVar

from hrp_pipeline.config import (FUTURE_OFFSET, Check, ConfigError, FutureOffset, Params, as_mapping, at_least,
                                 from_mapping, one_of, section)
from hrp_pipeline.zarr_stores import FrameCodec
from hrp_pipeline.worlds.synthetic import SyntheticConfig

SOURCES = ("synthetic", "sim_play", "video_dir", "ego4d")
#: Largest side of a stored frame: 4.6x the paper's 224 px, and 0.9 GB per 30-s clip in memory at 10 fps.
MAX_FRAME_SIDE = 1024
_SHARE_TOLERANCE = 1e-6
#: The scenes sim_play has an object script for (hrp_pipeline.worlds.sim_play.TASK_OBJECTS).
SIM_PLAY_TASKS = ("assembly-v3", "bin-picking-v3", "button-press-topdown-v3", "drawer-open-v3", "hammer-v3")


@dataclass(frozen=True)
class SimPlayParams:
    """``ingest.sim_play`` (see :mod:`hrp_pipeline.worlds.sim_play`; imported lazily: MuJoCo)."""

    n_clips: int = 10
    frames_per_clip: int = 64
    seed: int = 0
    tasks: tuple[str, ...] = SIM_PLAY_TASKS
    p_no_contact: float = 0.1
    camera_motion: float = 1.0
    codec: str = "mp4v"
    codec_quality: int = 30

    def __post_init__(self) -> None:  # the rest is checked by sim_play.SimPlayConfig
        unknown = [t for t in self.tasks if t not in SIM_PLAY_TASKS]
        if unknown or not self.tasks:
            raise ValueError(f"sim_play.tasks must be a non-empty list of {', '.join(SIM_PLAY_TASKS)}, "
                             f"got {list(self.tasks)}")


@dataclass(frozen=True)
class SourceShare:
    source: str
    share: float


def split_counts(shares: tuple[float, ...], total: int) -> list[int]:
    """Clip counts per share that add up to ``total`` (largest remainder; ties to the earlier)."""
    exact = [share * total for share in shares]
    counts = [int(x) for x in exact]
    order = sorted(range(len(shares)), key=lambda i: (-(exact[i] - counts[i]), i))
    for i in order[: total - sum(counts)]:
        counts[i] += 1
    return counts


@dataclass(frozen=True)
class VideoDirConfig:
    path: str = ""  # folder of videos, relative to the repo root or absolute
    clips_csv: str = ""  # optional CSV of (video, start_sec, end_sec[, clip_id]); "" = one clip per video


@dataclass(frozen=True)
class Ego4DConfig:
    root: str = ""  # the Ego4D download folder (the one holding v2/)
    annotations: str = ""  # fho_main.json; "" = <root>/v2/annotations/fho_main.json
    video_subdir: str = "v2/full_scale"  # where <video_uid>.mp4 files lie, under root


@section
class IngestConfig:
    source: Annotated[str, one_of(SOURCES)] = "synthetic"
    fps: Annotated[float, Check(lambda v: v > 0, "must be positive")] = 10.0  # frames kept per second of video
    frame_size: tuple[int, int] = (128, 128)  # (height, width) of stored frames
    workers: Annotated[int, at_least(1)] = 2  # decoding processes for the video sources (the output does not depend on it)
    frame_codec: str = "lossless"  # how frames.zarr stores frames: lossless | jpeg (zarr_stores.FRAME_CODECS)
    frame_quality: int = 95  # frame_codec jpeg: JPEG quality 1..100
    future_offset: FutureOffset = FUTURE_OFFSET  # the label horizon k: clips with at most k frames are dropped
    synthetic: SyntheticConfig = field(default_factory=SyntheticConfig)
    video_dir: VideoDirConfig = field(default_factory=VideoDirConfig)
    ego4d: Ego4DConfig = field(default_factory=Ego4DConfig)
    sim_play: SimPlayParams = field(default_factory=SimPlayParams)
    sources: tuple[SourceShare, ...] = ()  # a mix; empty: the one ``source``
    mix_clips: int = 32  # clips in all when mixing ``sources``

    #: The params.yaml keys this stage reads (dvc.yaml lists exactly these).
    PARAMS: ClassVar[tuple[str, ...]] = ("ingest", "future_offset")

    def __post_init__(self) -> None:
        self.frame_store_codec  # noqa: B018 - validates frame_codec and frame_quality
        for entry in self.sources:
            if entry.source not in SOURCES:
                raise ValueError(f"sources: unknown source {entry.source!r}; known: {', '.join(SOURCES)}")
            if not (entry.share > 0 and entry.share <= 1):
                raise ValueError(f"sources: the share of {entry.source!r} must be in (0, 1], got {entry.share!r}")
        names = [entry.source for entry in self.sources]
        if len(set(names)) != len(names):
            raise ValueError(f"sources: each source may appear once, got {names}")
        if self.sources and abs(sum(e.share for e in self.sources) - 1.0) > _SHARE_TOLERANCE:
            raise ValueError(f"sources: the shares must add up to 1, got {sum(e.share for e in self.sources):g} "
                             f"({', '.join(f'{e.source} {e.share:g}' for e in self.sources)})")
        if not isinstance(self.mix_clips, int) or self.mix_clips < 1:
            raise ValueError(f"mix_clips must be a positive integer, got {self.mix_clips!r}")
        if self.sources and 0 in split_counts(tuple(e.share for e in self.sources), self.mix_clips):
            raise ValueError(f"sources: with mix_clips {self.mix_clips} some source would get no clip; "
                             "raise mix_clips or its share")
        if min(self.frame_size) < 16:
            raise ValueError(f"frame_size sides must be at least 16 px, got {self.frame_size}")
        if max(self.frame_size) > MAX_FRAME_SIDE:
            h, w = self.frame_size
            raise ValueError(
                f"frame_size sides must be at most {MAX_FRAME_SIDE} px, got {self.frame_size}: the encoders read "
                f"112-224 px, and a clip is held whole in memory, {h * w * 3 * 300 / 1e9:.1f} GB for 30 s at "
                f"10 fps per worker at this size (docs/real-data.md, section 4: disk per 1K clips)")
        if self.synthetic.frame_size != self.frame_size:
            raise ValueError("synthetic.frame_size is derived from ingest.frame_size; do not set it")
        if "video_dir" in self.source_names and not self.video_dir.path:
            raise ValueError("source 'video_dir' needs ingest.video_dir.path")
        if "ego4d" in self.source_names and not self.ego4d.root:
            raise ValueError("source 'ego4d' needs ingest.ego4d.root")

    @property
    def frame_store_codec(self) -> FrameCodec:
        return FrameCodec(self.frame_codec, self.frame_quality)

    @property
    def source_names(self) -> tuple[str, ...]:
        return tuple(e.source for e in self.sources) if self.sources else (self.source,)

    def plan(self) -> list[tuple[str, int | None]]:
        """(source, number of clips) in order; None: all the source has (or its own n_clips)."""
        if not self.sources:
            return [(self.source, None)]
        counts = split_counts(tuple(e.share for e in self.sources), self.mix_clips)
        return [(e.source, n) for e, n in zip(self.sources, counts)]

    @classmethod
    def from_params(cls, params: Params) -> IngestConfig:
        values = params.part("ingest", "future_offset")
        synthetic = dict(as_mapping(values.get("synthetic"), "ingest.synthetic"))
        if "frame_size" in synthetic:
            raise ConfigError("ingest.synthetic.frame_size: set ingest.frame_size instead")
        frame_size = values.get("frame_size", list(cls.frame_size))
        values["synthetic"] = {**synthetic, "frame_size": frame_size}
        return from_mapping(cls, values, "ingest")
