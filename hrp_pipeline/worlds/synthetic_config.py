"""What the synthetic world generates: :class:`SyntheticConfig` (``params.yaml``: ``ingest.synthetic``).

Its own module so that the scene and the renderer (:mod:`hrp_pipeline.worlds.synthetic_scene`,
:mod:`hrp_pipeline.worlds.synthetic_render`) read it without importing the generator that uses them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from hrp_pipeline.worlds.realism import CODECS

#: Registered worlds (docs/design.md): ``realistic`` and ``procedural``.
STYLES = ("realistic", "procedural")


@dataclass(frozen=True)
class SyntheticConfig:
    """What to generate (``params.yaml``: ``ingest.synthetic``; ``frame_size`` is ``ingest.frame_size``)."""

    n_clips: int = 16
    frames_per_clip: int = 64
    frame_size: tuple[int, int] = (128, 128)  # (height, width) of output frames
    seed: int = 0
    p_no_contact: float = 0.1  # share of clips where the hand never touches the object
    p_fixed_contact: float = 0.25  # share of contact clips with a fixed object (state 4); else portable (3)
    camera_motion: float = 1.0  # scales the per-frame random camera motion (0 = static camera)
    noise_std: float = 2.0  # sensor noise, in grey levels
    style: str = "realistic"  # registered world: realistic | procedural (docs/design.md)
    backgrounds: str = ""  # realistic: a folder of the user's images as tables ("" = the bundled photos)
    lighting: float = 1.0  # realistic: scales lighting changes within a clip (0 = off)
    motion_blur: float = 1.0  # realistic: scales motion blur (camera and hand; 0 = off)
    codec: str = "mp4v"  # realistic: mp4v | jpeg | none, a real encode/decode round trip
    codec_quality: int = 30  # realistic, codec jpeg: JPEG quality 1..100 (mp4v takes none)

    def __post_init__(self) -> None:
        if self.style not in STYLES:
            raise ValueError(f"style must be one of {', '.join(STYLES)}, got {self.style!r}")
        if not isinstance(self.backgrounds, str):
            raise ValueError(f"backgrounds must be a folder path string, got {self.backgrounds!r}")
        for name in ("lighting", "motion_blur"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0):
                raise ValueError(f"{name} must be a finite number >= 0, got {value!r}")
        if self.codec not in CODECS:
            raise ValueError(f"codec must be one of {', '.join(CODECS)}, got {self.codec!r}")
        if not isinstance(self.codec_quality, (int, np.integer)) or not 1 <= self.codec_quality <= 100:
            raise ValueError(f"codec_quality must be an integer in 1..100, got {self.codec_quality!r}")
        if not isinstance(self.n_clips, int) or self.n_clips < 1:
            raise ValueError(f"n_clips must be a positive integer, got {self.n_clips!r}")
        if not isinstance(self.frames_per_clip, int) or self.frames_per_clip < 2:
            raise ValueError(f"frames_per_clip must be an integer >= 2, got {self.frames_per_clip!r}")
        try:
            size = tuple(self.frame_size)
        except TypeError:
            size = ()
        if len(size) != 2 or not all(isinstance(s, (int, np.integer)) and s >= 32 for s in size):
            raise ValueError(f"frame_size must be (height, width) with integer sides >= 32, got {self.frame_size!r}")
        object.__setattr__(self, "frame_size", (int(size[0]), int(size[1])))
        if not isinstance(self.seed, (int, np.integer)) or self.seed < 0:
            raise ValueError(f"seed must be a non-negative integer, got {self.seed!r}")
        for name in ("p_no_contact", "p_fixed_contact"):
            value = getattr(self, name)
            if not 0.0 <= value <= 1.0:
                raise ValueError(f"{name} must be a probability in [0, 1], got {value!r}")
        if not (math.isfinite(self.camera_motion) and self.camera_motion >= 0):
            raise ValueError(f"camera_motion must be a finite number >= 0, got {self.camera_motion!r}")
        if not (math.isfinite(self.noise_std) and self.noise_std >= 0):
            raise ValueError(f"noise_std must be a finite number >= 0, got {self.noise_std!r}")
