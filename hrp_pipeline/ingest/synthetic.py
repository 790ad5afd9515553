"""Synthetic egocentric clips with exact ground truth: the pipeline's built-in data source.

Two registered worlds (``SyntheticConfig.style``) share the layout, camera and truth below:

* ``realistic`` (the default): the table is a crop of a real photograph
  (:mod:`hrp_pipeline.ingest.photos`: wood, cardboard, skin-toned, warm, neutral and cool
  surfaces, warm tints), the object takes any colour or a photo texture and casts a contact
  shadow, the hand's tone spans the human range in three ITA bands
  (:mod:`hrp_pipeline.ingest.looks`) and casts a soft drop shadow, and the frames get lighting
  changes, motion blur (camera, and the hand's own motion) and a real codec round trip
  (:mod:`hrp_pipeline.ingest.realism`). Each clip records its ``skin_rgb``, ``skin_band``,
  ``background`` and ``background_kind``.
* ``procedural``: the original world, bit for bit (same seeds, same streams), described next.
  Its colours are chosen so that the colour-threshold hand detector cannot fail; use it for
  exact tests of geometry, not as evidence about real footage.

What neither world can show: the scene is one plane imaged by homographies (no depth, no
parallax, no objects standing up), the hand is a drawn 2-D silhouette that only translates and
turns (no articulation, no grasp shapes, no palm-up views), nothing occludes the hand, and
there is one hand and one object per clip.

Each clip shows one hand reaching for one object on a textured table, seen by a slowly
moving head-mounted camera. Everything a real clip would need a detector for is known
exactly, so every later stage (hand-object detection, homographies, contact points, labels)
can be checked against the truth on a laptop in seconds.

The scene
---------
The scene is flat and is drawn in *table-plane coordinates* (pixel indices of a canvas twice
the frame's size in each direction) and then imaged with a per-frame homography:

* **table**: a static, high-frequency texture (grain, speckles, rings, bars and blobs) in muted
  greys, blues and greens (HSV saturation at most 0.42, while objects have 0.62-0.9, so that
  objects stand out from the table). Every table colour has ``B >= R + 8``, which keeps it outside both
  skin boxes of :mod:`hrp_pipeline.vision.skin` (the YCrCb box needs ``R > B``; the HSV box
  needs red to be the largest channel), also after blending, flicker and sensor noise;
* **object**: a rounded, textured box in a saturated blue, green or purple (the same colour
  rule), lying on the table;
* **hand**: palm, four fingers and a thumb (on the side that matches a left or right hand
  seen from above) plus a forearm that runs from the wrist off the canvas (a right hand enters
  from the bottom right, a left one from the bottom left), in a per-clip skin tone that lies in
  both skin boxes, with darker edges as shading. The hand is drawn over the object.

Timeline: the hand idles away from the object, then reaches for it briskly (about 1-2 s at
10 fps); its fingertips cross the object's near edge at the first contact frame (about 38-62 %
into the clip) and end up well over it. In *portable* clips (contact state 3) hand and object
then move away together; in *fixed* clips (state 4) the hand stays on the object with a small
jitter and the object does not move. In no-contact clips the hand stops short of the object and
then withdraws. Contact never ends once begun.

The camera: ``plane_to_frame[t]`` maps plane coordinates to frame pixels. It is a smooth,
bounded random walk of translation (up to 8 % of the frame side), rotation (up to 5 degrees),
zoom (up to 5 %) and a slight perspective tilt around a centred base view, with steps scaled
by ``camera_motion``; the frame always stays inside the canvas. Because the whole scene is
planar, ``plane_to_frame[t2] @ inv(plane_to_frame[t1])`` is the exact frame ``t1 -> t2``
homography of the table; the hand and the object are drawn in the same plane, so the same
holds for them when they do not move in plane coordinates.

Frames are the canvas warped with bilinear interpolation, times a mild brightness flicker,
plus Gaussian sensor noise of ``noise_std`` grey levels.

Ground truth (all in frame pixels, ``x`` = column, ``y`` = row, pixel centres at integers)
-----------------------------------------------------------------------------------------
Masks of hand (palm + fingers + thumb), forearm and object are drawn in plane coordinates and
warped with the frame's homography (nearest neighbour). Boxes are the tight bounds of the
warped masks, ``(x_min, y_min, x_max, y_max)`` of covered pixel centres, so they are clipped to
the frame; the object box covers the whole object, including the part under the hand. Contact
points are the plane pixels of the hand mask within one pixel of the object (mask intersected
with the object mask dilated by a 3x3 square), each mapped into the frame by the homography
(sub-pixel ``float32``; those outside the frame are dropped). A frame is in contact when it
has at least 12 such points (per 128x128 frame, scaled with the frame area; fewer is a graze of
the edge and counts as no contact), and then ``contact_state`` is the clip's contact kind and
the points are kept; otherwise the state is 0 and there are none. ``segmentation`` gives the
visible layer of every frame pixel (table, object, hand, forearm) for tests and diagnostics.

The generator checks every clip before returning it (wrist, fingertips and object centre in
view in every frame; no contact before the first contact frame and contact after it; no touch
at all in no-contact clips) and redraws the scene layout when a check fails.

Randomness: clip ``k`` draws from ``np.random.SeedSequence(seed, spawn_key=(k,))`` (the
``k``-th child of ``SeedSequence(seed).spawn``), so it does not depend on ``n_clips``. The
scene, the camera, the noise and (realistic world) the looks use separate child streams: changing ``noise_std`` or
``camera_motion`` leaves the scene as it was (unless a layout had to be redrawn because the
moved camera would lose the hand from view, which the generator checks).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np

from hrp_pipeline.ingest import looks, photos, realism
from hrp_pipeline.ingest.realism import CODECS
from hrp_pipeline.ingest.synthetic_render import (
    Look,
    SceneRenderer,
    object_patch,
    realistic_scene,
    rounded_rect,
    table_texture,
)
from hrp_pipeline.ingest.synthetic_scene import camera_path, layout_fits, sample_layout
from hrp_pipeline.ingest.truth import CONTACT_FIXED, CONTACT_NONE, CONTACT_PORTABLE, ClipTruth

# The ground truth (ClipTruth, the contact codes, the segmentation layers): hrp_pipeline.ingest.truth.
__all__ = ["STYLES", "SyntheticClip", "SyntheticConfig", "generate_clip", "iter_clips"]

_MAX_LAYOUT_TRIES = 50
#: Registered worlds (module docstring): ``realistic`` and ``procedural``.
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
    style: str = "realistic"  # registered world: realistic | procedural (module docstring)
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


@dataclass(frozen=True)
class SyntheticClip:
    clip_id: str  # f"synth-{index:05d}"
    frames: np.ndarray  # (T, H, W, 3) uint8 RGB
    truth: ClipTruth


def generate_clip(config: SyntheticConfig, index: int) -> SyntheticClip:
    """Clip ``index`` of the synthetic source (deterministic in ``config`` and ``index``)."""
    if index < 0:
        raise ValueError(f"index must be >= 0, got {index}")
    height, width = config.frame_size
    hc, wc = 2 * height, 2 * width
    # spawn(4)[:3] are the same streams as spawn(3): the procedural world is as it always was.
    scene_ss, camera_ss, noise_ss, look_ss = np.random.SeedSequence(config.seed, spawn_key=(index,)).spawn(4)
    scene_rng = np.random.default_rng(scene_ss)
    camera_rng = np.random.default_rng(camera_ss)
    noise_rng = np.random.default_rng(noise_ss)
    look_rng = np.random.default_rng(look_ss)
    realistic = config.style == "realistic"

    # Each clip draws its contact kind independently: p_no_contact, p_fixed_contact are rates.
    if scene_rng.random() < config.p_no_contact:
        kind = CONTACT_NONE
    elif scene_rng.random() < config.p_fixed_contact:
        kind = CONTACT_FIXED
    else:
        kind = CONTACT_PORTABLE
    scale = min(height, width) / 128.0
    if realistic:
        table, name, table_kind, tone, band, lighting = realistic_scene(config, look_rng, (hc, wc))
        library = photos.load_photos(config.backgrounds)
        light_dir = look_rng.uniform(0, 2 * math.pi)
        shadow_shape = (look_rng.uniform(0.06, 0.14), look_rng.uniform(0.05, 0.09), look_rng.uniform(0.3, 0.5))
    else:
        table = table_texture(scene_rng, hc, wc, scale)
    hs = camera_path(camera_rng, config, (hc, wc))
    gains = (1.0 + 0.04 * np.tanh(realism.smooth_noise(camera_rng, config.frames_per_clip, 1, sigma=4.0)[:, 0]))
    gains = gains.astype(np.float32)
    # Base view -> plane: the centred camera sees the middle of the canvas at unit scale.
    offset = np.array([(wc - 1) / 2 - (width - 1) / 2, (hc - 1) / 2 - (height - 1) / 2])
    for _ in range(_MAX_LAYOUT_TRIES):
        layout = sample_layout(scene_rng, config, kind, offset)
        if layout is None or not layout_fits(layout, hs, config.frame_size):
            continue
        w, h = layout.obj_size
        if realistic:
            layout = dataclasses.replace(layout, tone=tone)
            radius = look_rng.uniform(0.12, 0.3) * min(w, h)
            rgb, alpha, shadow = looks.object_patch(look_rng, rounded_rect(w, h, radius), w, h, scale, library)
            L = layout.hand_len
            look = Look(shadow, (shadow_shape[0] * L * np.array([math.cos(light_dir), math.sin(light_dir)]),
                                  shadow_shape[1] * L, shadow_shape[2]), lighting, float(config.motion_blur))
            renderer = SceneRenderer(config, table, (rgb, alpha), look)
            meta = dict(skin_rgb=tone.astype(np.float32), skin_band=band, background=name, background_kind=table_kind)
        else:
            renderer = SceneRenderer(config, table, object_patch(scene_rng, w, h, scale))
            meta = dict(skin_rgb=layout.tone.astype(np.float32), skin_band=looks.skin_band(layout.tone),
                        background="procedural", background_kind="procedural")
        result = renderer.render(layout, hs, gains, noise_rng, meta)
        if result is not None:
            frames, truth = result
            if realistic:
                frames = realism.apply_codec(frames, config.codec, config.codec_quality)
            return SyntheticClip(f"synth-{index:05d}", frames, truth)
    raise RuntimeError(
        f"synthetic clip {index}: no valid scene layout in {_MAX_LAYOUT_TRIES} tries for {config}"
    )


def iter_clips(config: SyntheticConfig) -> Iterator[SyntheticClip]:
    """Clips ``0 .. n_clips - 1``, generated one at a time."""
    for index in range(config.n_clips):
        yield generate_clip(config, index)
