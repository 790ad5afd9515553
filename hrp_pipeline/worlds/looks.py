"""Skin tones and objects of the realistic synthetic world.

Skin tones cover the human range, very light to very dark. A clip first draws a band (light,
medium or dark, equally likely), then a tone in it: an Individual Typology Angle
``ITA = atan((L* - 50) / b*)`` (degrees, CIELAB) uniform in the band's range with a margin (light
44..62, medium 13..38, dark -50..7), ``b*`` in 12..24 and ``a*`` in 7..16, so ``L* = 50 + b* tan(ITA)``
(kept in 22..80). The recorded band is recomputed from the final 8-bit RGB tone by the rule
light ``ITA > 41``, medium ``10 < ITA <= 41``, dark ``ITA <= 10`` (:func:`skin_band`).

Objects take any hue (skin-like ones included: a fifth of them are a skin tone, a third are
textured with a photo crop), with a darker rim that fades inwards (a hint of thickness) and a
soft contact shadow on the table (:func:`object_patch`).
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from hrp_pipeline.worlds.photos import Photo, crop_photo

__all__ = ["SKIN_BANDS", "hsv_to_rgb", "ita", "object_patch", "sample_skin_tone", "skin_band"]

SKIN_BANDS = ("light", "medium", "dark")
_ITA_RANGES = {"light": (44.0, 62.0), "medium": (13.0, 38.0), "dark": (-50.0, 7.0)}


def _lab_to_rgb(lab: np.ndarray) -> np.ndarray:
    px = np.asarray(lab, np.float32).reshape(1, 1, 3)
    return np.clip(cv2.cvtColor(px, cv2.COLOR_Lab2RGB)[0, 0] * 255.0, 0, 255)


def ita(rgb: np.ndarray) -> float:
    """Individual Typology Angle, in degrees, of an RGB colour (0..255)."""
    px = (np.asarray(rgb, np.float32).reshape(1, 1, 3) / 255.0).astype(np.float32)
    L, _, b = cv2.cvtColor(px, cv2.COLOR_RGB2Lab)[0, 0]
    return math.degrees(math.atan2(float(L) - 50.0, float(b)))


def skin_band(rgb: np.ndarray) -> str:
    """light (ITA > 41), medium (10 < ITA <= 41) or dark (ITA <= 10)."""
    angle = ita(rgb)
    return "light" if angle > 41 else "medium" if angle > 10 else "dark"


def sample_skin_tone(rng: np.random.Generator) -> tuple[np.ndarray, str]:
    """(float32 RGB tone with integer values, band): band uniform, then a tone in it."""
    band = SKIN_BANDS[int(rng.integers(3))]
    lo, hi = _ITA_RANGES[band]
    for _ in range(100):
        angle = math.radians(rng.uniform(lo, hi))
        b = rng.uniform(12.0, 24.0)
        L = 50.0 + b * math.tan(angle)
        if not 22.0 <= L <= 80.0:
            continue
        tone = np.round(_lab_to_rgb([L, rng.uniform(7.0, 16.0), b])).astype(np.float32)
        if skin_band(tone) == band:
            return tone, band
    raise RuntimeError(f"no skin tone found in band {band}")  # pragma: no cover - ranges have margins


def hsv_to_rgb(h: float, s: float, v: float) -> np.ndarray:
    """OpenCV-scale hue (0..180), saturation and value in 0..1 -> float RGB 0..255."""
    px = np.array([[[h, s * 255.0, v * 255.0]]], np.float32)
    px[..., 1:] = np.clip(px[..., 1:], 0, 255)
    return cv2.cvtColor(px.astype(np.uint8), cv2.COLOR_HSV2RGB)[0, 0].astype(np.float32)


def object_patch(rng: np.random.Generator, outline: np.ndarray, w: float, h: float, scale: float,
                 photos: tuple[Photo, ...]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Object of any colour: RGB float32 (ph, pw, 3), alpha (ph, pw) and shadow (ph, pw), 0..1.

    ``outline`` is the object's polygon centred at the origin; the box is centred on the patch
    centre ``((pw - 1) / 2, (ph - 1) / 2)``. The shadow is a blurred, slightly grown and offset
    copy of the alpha (where the object meets the table), drawn on the table before the object.
    """
    pad = int(math.ceil(6 * scale)) + 2
    pw, ph = int(math.ceil(w)) + 2 * pad, int(math.ceil(h)) + 2 * pad
    look = rng.random()
    if look < 0.2:  # skin-coloured (a wooden spoon, bread, a cardboard box)
        base = sample_skin_tone(rng)[0] * rng.uniform(0.85, 1.1)
    else:
        base = hsv_to_rgb(rng.uniform(0, 180), rng.uniform(0.15, 0.9), rng.uniform(0.3, 0.95))
    if look >= 0.65 and photos:  # textured with a photo crop
        photo = photos[int(rng.integers(len(photos)))]
        rgb = crop_photo(rng, photo, ph, pw, min_share=0.15)
        rgb = 0.6 * rgb + 0.4 * base
    else:
        rgb = np.ascontiguousarray(np.broadcast_to(base, (ph, pw, 3)), np.float32)
        if rng.random() < 0.6:  # a label-like inner rectangle in another colour
            label = tuple(float(c) for c in hsv_to_rgb(rng.uniform(0, 180), rng.uniform(0, 0.8), rng.uniform(0.3, 1)))
            iw, ih = w * rng.uniform(0.3, 0.55), h * rng.uniform(0.3, 0.55)
            x0 = pw / 2 - iw / 2 + rng.uniform(-0.15, 0.15) * w
            y0 = ph / 2 - ih / 2 + rng.uniform(-0.15, 0.15) * h
            cv2.rectangle(rgb, (int(x0 * 16), int(y0 * 16)), (int((x0 + iw) * 16), int((y0 + ih) * 16)), label,
                          -1, cv2.LINE_AA, 4)
    rgb = rgb + rng.normal(0.0, 3.0, (ph, pw, 1)).astype(np.float32)
    alpha = np.zeros((ph, pw), np.uint8)
    pts = (outline + [(pw - 1) / 2, (ph - 1) / 2]) * 16
    cv2.fillPoly(alpha, [np.round(pts).astype(np.int32)], 255, cv2.LINE_AA, 4)
    a = alpha.astype(np.float32) / 255.0
    # Rim: darker within ~2 px of the outline, fading inwards (a blurred alpha is ~0.5 there).
    inner = cv2.GaussianBlur(a, (0, 0), max(1.0, 1.6 * scale))
    rgb *= (0.62 + 0.38 * np.clip(2 * inner - 0.6, 0, 1) / 1.4)[..., None]
    # Contact shadow: grown, offset, blurred alpha.
    off = rng.uniform(0.5, 2.0, 2) * scale * rng.choice([-1, 1], 2)
    m = np.array([[1, 0, off[0]], [0, 1, off[1]]], np.float32)
    grown = cv2.dilate(alpha, np.ones((3, 3), np.uint8), iterations=max(1, round(scale)))
    shadow = cv2.warpAffine(grown.astype(np.float32) / 255.0, m, (pw, ph))
    shadow = cv2.GaussianBlur(shadow, (0, 0), 2.0 * scale) * np.float32(rng.uniform(0.35, 0.6))
    return np.clip(rgb, 0, 255).astype(np.float32), a, shadow
