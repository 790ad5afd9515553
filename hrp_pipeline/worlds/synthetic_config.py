"""What the synthetic world generates: :class:`SyntheticConfig` (``params.yaml``: ``ingest.synthetic``).

Its own module so that the scene and the renderer (:mod:`hrp_pipeline.worlds.synthetic_scene`,
:mod:`hrp_pipeline.worlds.synthetic_render`) read it without importing the generator that uses them.
"""

from __future__ import annotations

from typing import Annotated

from hrp_pipeline.config import FINITE_AT_LEAST_0, SHARE, at_least, one_of, section, sides_at_least, within
from hrp_pipeline.worlds.realism import CODECS

#: Registered worlds (docs/design.md): ``realistic`` and ``procedural``.
STYLES = ("realistic", "procedural")


@section
class SyntheticConfig:
    """What to generate (``params.yaml``: ``ingest.synthetic``; ``frame_size`` is ``ingest.frame_size``)."""

    n_clips: Annotated[int, at_least(1)] = 16
    frames_per_clip: Annotated[int, at_least(2)] = 64
    frame_size: Annotated[tuple[int, int], sides_at_least(32)] = (128, 128)  # (height, width) of output frames
    seed: Annotated[int, at_least(0)] = 0
    p_no_contact: Annotated[float, SHARE] = 0.1  # share of clips where the hand never touches the object
    p_fixed_contact: Annotated[float, SHARE] = 0.25  # share of contact clips with a fixed object (state 4); else portable (3)
    camera_motion: Annotated[float, FINITE_AT_LEAST_0] = 1.0  # scales the per-frame random camera motion (0 = static camera)
    noise_std: Annotated[float, FINITE_AT_LEAST_0] = 2.0  # sensor noise, in grey levels
    style: Annotated[str, one_of(STYLES)] = "realistic"  # registered world: realistic | procedural (docs/design.md)
    backgrounds: str = ""  # realistic: a folder of the user's images as tables ("" = the bundled photos)
    lighting: Annotated[float, FINITE_AT_LEAST_0] = 1.0  # realistic: scales lighting changes within a clip (0 = off)
    motion_blur: Annotated[float, FINITE_AT_LEAST_0] = 1.0  # realistic: scales motion blur (camera and hand; 0 = off)
    codec: Annotated[str, one_of(CODECS)] = "mp4v"  # realistic: mp4v | jpeg | none, a real encode/decode round trip
    codec_quality: Annotated[int, within(1, 100, low_open=False)] = 30  # realistic, codec jpeg: JPEG quality 1..100 (mp4v takes none)

    def __post_init__(self) -> None:  # the fields check themselves; a size given as a list or numpy ints is normalised
        object.__setattr__(self, "frame_size", (int(self.frame_size[0]), int(self.frame_size[1])))
