"""Synthetic egocentric clips with exact ground truth: the pipeline's built-in data source.

Two registered worlds (``SyntheticConfig.style``): ``realistic`` (photo tables, human skin tones, camera
effects) and ``procedural`` (the original, detector-friendly world, for exact tests of geometry).
Entry points: :func:`generate_clip` (clip ``index`` of a config), :func:`iter_clips`, :class:`SyntheticClip`.
Design notes (the scene, the camera, every ground-truth field, randomness): docs/design.md,
section hrp_pipeline/worlds/synthetic.py.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np

from hrp_pipeline.worlds import looks, photos, realism
from hrp_pipeline.worlds.synthetic_render import (
    Look,
    SceneRenderer,
    object_patch,
    realistic_scene,
    rounded_rect,
    table_texture,
)
from hrp_pipeline.worlds.synthetic_config import STYLES, SyntheticConfig
from hrp_pipeline.worlds.synthetic_scene import camera_path, layout_fits, sample_layout
from hrp_pipeline.worlds.truth import CONTACT_FIXED, CONTACT_NONE, CONTACT_PORTABLE, ClipTruth

# The ground truth (ClipTruth, the contact codes, the segmentation layers): hrp_pipeline.worlds.truth.
__all__ = ["STYLES", "SyntheticClip", "SyntheticConfig", "generate_clip", "iter_clips"]

_MAX_LAYOUT_TRIES = 50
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
