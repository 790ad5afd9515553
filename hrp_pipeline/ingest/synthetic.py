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

import cv2
import numpy as np

from hrp_pipeline.ingest import looks, photos, realism
from hrp_pipeline.ingest.realism import CODECS

__all__ = [
    "CONTACT_FIXED", "CONTACT_NONE", "CONTACT_PORTABLE", "SEG_ARM", "SEG_HAND", "SEG_OBJECT", "SEG_TABLE",
    "STYLES", "ClipTruth", "SyntheticClip", "SyntheticConfig", "generate_clip", "iter_clips",
]

#: 100DOH contact-state codes used by the generator.
CONTACT_NONE = 0
CONTACT_PORTABLE = 3
CONTACT_FIXED = 4

#: Values of :attr:`ClipTruth.segmentation` (visible layer per pixel; hand and forearm lie
#: over the object, the object over the table).
SEG_TABLE = 0
SEG_OBJECT = 1
SEG_HAND = 2
SEG_ARM = 3

_SHIFT = 4  # fixed-point bits for sub-pixel cv2 drawing
_ONE = 1 << _SHIFT
_MAX_LAYOUT_TRIES = 50
#: A frame is in contact when at least this many visible hand pixels touch the object (per
#: 128x128 frame; scaled by area): fewer is a graze of the object's edge, not a touch.
_MIN_CONTACT_POINTS = 12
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
class ClipTruth:
    """Exact per-frame ground truth of a synthetic clip (frame pixels; see the module docstring)."""

    plane_to_frame: np.ndarray  # (T, 3, 3) float64: table-plane coords -> frame pixels
    wrist_xy: np.ndarray  # (T, 2) float32 (x, y), inside the frame
    hand_box: np.ndarray  # (T, 4) float32 x1, y1, x2, y2: palm + fingers + thumb, not the forearm
    hand_side: int  # 0 left, 1 right (100DOH convention)
    contact_state: np.ndarray  # (T,) int8: 0 none, 3 portable, 4 fixed (100DOH codes)
    object_box: np.ndarray  # (T, 4) float32: the whole object, including the part under the hand
    contact_frame: int  # first frame with contact_state in (3, 4); -1 if none
    contact_points: tuple[np.ndarray, ...]  # per frame (n_t, 2) float32 (x, y); (0, 2) without contact
    skin_rgb: np.ndarray  # (3,) float32 RGB 0..255: the hand's tone before shading and lighting
    skin_band: str  # "light" | "medium" | "dark" by the ITA of skin_rgb (looks.skin_band)
    background: str  # the table's photo ("skimage:coffee", "user:kitchen.jpg") or "procedural"
    background_kind: str  # photos.BACKGROUND_KINDS: skin_toned, neutral, wood, warm, cool, procedural
    #: (T, H, W) uint8 visible layer per pixel: SEG_TABLE, SEG_OBJECT, SEG_HAND or SEG_ARM.
    segmentation: np.ndarray | None = None


@dataclass(frozen=True)
class SyntheticClip:
    clip_id: str  # f"synth-{index:05d}"
    frames: np.ndarray  # (T, H, W, 3) uint8 RGB
    truth: ClipTruth


# --------------------------------------------------------------------------------------------
# Hand model, in hand-local units: u runs from the wrist (u = 0) towards the fingers, v points
# to the thumb side; one unit is the hand length L (wrist to middle fingertip ~ 1.0).


def _capsule(p0: tuple[float, float], p1: tuple[float, float], radius: float, n: int = 7) -> np.ndarray:
    """Polygon of a segment ``p0 -> p1`` thickened by ``radius`` with round ends."""
    a, b = np.asarray(p0, float), np.asarray(p1, float)
    ang = math.atan2(b[1] - a[1], b[0] - a[0])
    end = ang + np.linspace(-math.pi / 2, math.pi / 2, n)  # half circle around b
    start = ang + np.linspace(math.pi / 2, 3 * math.pi / 2, n)  # half circle around a
    return np.concatenate([
        b + radius * np.stack([np.cos(end), np.sin(end)], 1),
        a + radius * np.stack([np.cos(start), np.sin(start)], 1),
    ])


def _finger(base: tuple[float, float], angle: float, length: float, radius: float) -> np.ndarray:
    tip = (base[0] + length * math.cos(angle), base[1] + length * math.sin(angle))
    return _capsule(base, tip, radius)


def _ellipse(centre: tuple[float, float], axes: tuple[float, float], n: int = 28) -> np.ndarray:
    t = np.linspace(0, 2 * math.pi, n, endpoint=False)
    return np.stack([centre[0] + axes[0] * np.cos(t), centre[1] + axes[1] * np.sin(t)], 1)


# Index, middle, ring, little: base (u, v), angle off the u axis (towards the thumb > 0),
# length, radius.
_FINGERS = (
    ((0.50, 0.135), 0.09, 0.41, 0.048),
    ((0.52, 0.045), 0.02, 0.46, 0.050),
    ((0.51, -0.045), -0.05, 0.43, 0.047),
    ((0.47, -0.13), -0.12, 0.33, 0.042),
)
_HAND_PARTS = (
    _ellipse((0.29, 0.0), (0.30, 0.205)),  # palm
    *(_finger(*f) for f in _FINGERS),
    _finger((0.20, 0.15), 0.80, 0.30, 0.056),  # thumb
)


def _creases() -> tuple[np.ndarray, ...]:
    """Short segments between neighbouring fingers, drawn darker so the fingers read apart."""
    out = []
    for (b0, a0, l0, _), (b1, a1, l1, _) in zip(_FINGERS, _FINGERS[1:]):
        base = 0.5 * (np.array(b0) + np.array(b1))
        ang = 0.5 * (a0 + a1)
        direction = np.array([math.cos(ang), math.sin(ang)])
        out.append(np.array([base + 0.1 * direction, base + (min(l0, l1) + 0.02) * direction]))
    return tuple(out)


_CREASES = _creases()
#: Local u of the farthest point of the hand (middle fingertip).
_TIP_U = max(float(p[:, 0].max()) for p in _HAND_PARTS)


def _arm_part(reach: float) -> np.ndarray:
    """Forearm: from just past the wrist backwards ``reach`` units, widening slightly."""
    return np.array([[0.08, 0.165], [0.08, -0.165], [-reach, -0.26], [-reach, 0.26]])


def _hand_frame(angle: float, right: bool) -> tuple[np.ndarray, np.ndarray]:
    """Unit vectors (d, n): d from wrist to fingers, n towards the thumb.

    Seen from above (the back of the hand), a right hand has its thumb on the left of d: in
    image coordinates (y down) that is ``(d_y, -d_x)``; a left hand is the mirror image.
    """
    d = np.array([math.cos(angle), math.sin(angle)])
    n = np.array([d[1], -d[0]]) if right else np.array([-d[1], d[0]])
    return d, n


def _to_plane(local: np.ndarray, wrist: np.ndarray, angle: float, length: float, right: bool) -> np.ndarray:
    d, n = _hand_frame(angle, right)
    return wrist + length * (local[..., :1] * d + local[..., 1:] * n)


# --------------------------------------------------------------------------------------------
# Colours. Rule for everything that must not look like skin: B >= R + 8 (module docstring).


def _not_skin(rgb: np.ndarray) -> np.ndarray:
    out = np.array(rgb, np.float32, copy=True)
    out[..., 0] = np.minimum(out[..., 0], out[..., 2] - 8.0)
    return np.clip(out, 0.0, 255.0)


# Skin tones at the ends of the per-clip range; both (and every mix of them, also darkened
# to 60 %) lie in both skin boxes.
_SKIN_LIGHT = np.array([232.0, 185.0, 150.0], np.float32)
_SKIN_DARK = np.array([150.0, 95.0, 65.0], np.float32)


def _table_texture(rng: np.random.Generator, height: int, width: int, scale: float) -> np.ndarray:
    """Static table texture, float32 (height, width, 3) RGB. ``scale`` = frame side / 128."""
    hue = rng.uniform(85, 125) if rng.random() < 0.7 else rng.uniform(40, 80)
    base = looks.hsv_to_rgb(hue, rng.uniform(0.08, 0.3), rng.uniform(0.5, 0.68))
    # Low-frequency shading: a coarse random grid blown up to the canvas.
    coarse = rng.normal(0.0, 1.0, (6, 6)).astype(np.float32)
    shade = cv2.resize(coarse, (width, height), interpolation=cv2.INTER_CUBIC)[..., None]
    tex = np.broadcast_to(base, (height, width, 3)) * (1.0 + 0.1 * shade)
    tex = np.ascontiguousarray(tex, np.float32)

    def colour() -> tuple[float, float, float]:
        if rng.random() < 0.6:  # a lighter or darker version of the base colour
            c = base * rng.uniform(0.45, 1.45)
        else:  # an accent in the allowed hues
            accent = rng.uniform(85, 130) if rng.random() < 0.6 else rng.uniform(40, 85)
            c = looks.hsv_to_rgb(accent, rng.uniform(0.1, 0.42), rng.uniform(0.3, 0.95))
        c = _not_skin(c)
        return (float(c[0]), float(c[1]), float(c[2]))

    n_shapes = int(height * width / 80)
    for _ in range(n_shapes):
        x, y = rng.uniform(0, width) * _ONE, rng.uniform(0, height) * _ONE
        r = math.exp(rng.uniform(math.log(1.0), math.log(9.0))) * scale
        kind = rng.random()
        if kind < 0.45:
            cv2.circle(tex, (int(x), int(y)), max(1, int(r * _ONE)), colour(), -1, cv2.LINE_AA, _SHIFT)
        elif kind < 0.6:
            cv2.circle(tex, (int(x), int(y)), max(1, int(r * _ONE)), colour(), max(1, int(r / 3)),
                       cv2.LINE_AA, _SHIFT)
        elif kind < 0.85:  # rotated box or triangle
            k = 3 if rng.random() < 0.4 else 4
            ang = rng.uniform(0, 2 * math.pi) + np.arange(k) * 2 * math.pi / k
            rad = r * rng.uniform(0.6, 1.4, k)
            pts = np.stack([x + _ONE * rad * np.cos(ang), y + _ONE * rad * np.sin(ang)], 1)
            cv2.fillPoly(tex, [pts.astype(np.int32)], colour(), cv2.LINE_AA, _SHIFT)
        else:  # short bar
            ang = rng.uniform(0, math.pi)
            dx, dy = 1.6 * r * math.cos(ang) * _ONE, 1.6 * r * math.sin(ang) * _ONE
            cv2.line(tex, (int(x - dx), int(y - dy)), (int(x + dx), int(y + dy)), colour(),
                     max(1, int(round(r / 2.5))), cv2.LINE_AA, _SHIFT)
    # Fine grain, equal in all channels (keeps B - R).
    grain = cv2.GaussianBlur(rng.normal(0.0, 9.0, (height, width)).astype(np.float32), (0, 0), 0.7)
    tex += grain[..., None]
    return _not_skin(np.clip(tex, 45.0, 250.0))


def _object_patch(rng: np.random.Generator, w: float, h: float, scale: float) -> tuple[np.ndarray, np.ndarray]:
    """Textured rounded box: RGB float32 (ph, pw, 3) and alpha float32 (ph, pw) in 0..1.

    The box is centred on the patch centre ``((pw - 1) / 2, (ph - 1) / 2)``.
    """
    pw, ph = int(math.ceil(w)) + 4, int(math.ceil(h)) + 4
    hue = rng.choice([rng.uniform(100, 122), rng.uniform(50, 75), rng.uniform(132, 150)])
    base = _not_skin(looks.hsv_to_rgb(hue, rng.uniform(0.62, 0.9), rng.uniform(0.5, 0.85)))
    rgb = np.ascontiguousarray(np.broadcast_to(base, (ph, pw, 3)), np.float32)
    lighter = tuple(float(c) for c in _not_skin(base * 1.35))
    darker = tuple(float(c) for c in base * 0.55)
    # Stripes across the box, a few dots and a label-like inner rectangle.
    ang = rng.uniform(0, math.pi)
    step = rng.uniform(4.0, 7.0) * scale
    diag = math.hypot(pw, ph)
    for off in np.arange(-diag, diag, step):
        cx, cy = pw / 2 + off * math.cos(ang), ph / 2 + off * math.sin(ang)
        dx, dy = -diag * math.sin(ang), diag * math.cos(ang)
        cv2.line(rgb, (int((cx - dx) * _ONE), int((cy - dy) * _ONE)), (int((cx + dx) * _ONE), int((cy + dy) * _ONE)),
                 darker, max(1, int(step / 3.5)), cv2.LINE_AA, _SHIFT)
    for _ in range(int(rng.integers(3, 7))):
        c = (int(rng.uniform(0, pw) * _ONE), int(rng.uniform(0, ph) * _ONE))
        cv2.circle(rgb, c, int(rng.uniform(1.0, 2.5) * scale * _ONE), lighter, -1, cv2.LINE_AA, _SHIFT)
    iw, ih = w * rng.uniform(0.3, 0.5), h * rng.uniform(0.3, 0.5)
    x0, y0 = pw / 2 - iw / 2 + rng.uniform(-0.15, 0.15) * w, ph / 2 - ih / 2 + rng.uniform(-0.15, 0.15) * h
    cv2.rectangle(rgb, (int(x0 * _ONE), int(y0 * _ONE)), (int((x0 + iw) * _ONE), int((y0 + ih) * _ONE)), lighter,
                  -1, cv2.LINE_AA, _SHIFT)
    rgb += rng.normal(0.0, 4.0, (ph, pw, 1)).astype(np.float32)
    rgb = _not_skin(rgb)
    # Rounded outline, with darker rim as a hint of thickness.
    radius = rng.uniform(0.12, 0.3) * min(w, h)
    alpha = np.zeros((ph, pw), np.uint8)
    outline = (_rounded_rect(w, h, radius) + [(pw - 1) / 2, (ph - 1) / 2]) * _ONE
    cv2.fillPoly(alpha, [np.round(outline).astype(np.int32)], 255, cv2.LINE_AA, _SHIFT)
    rim = cv2.erode(alpha, np.ones((3, 3), np.uint8)) < 128
    rgb[rim] *= 0.8
    return rgb, alpha.astype(np.float32) / 255.0


def _rounded_rect(w: float, h: float, r: float, n: int = 6) -> np.ndarray:
    """Polygon of a ``w x h`` rectangle with corner radius ``r``, centred at the origin."""
    pts = []
    for cx, cy, a0 in ((w / 2 - r, h / 2 - r, 0.0), (-w / 2 + r, h / 2 - r, 0.5 * math.pi),
                       (-w / 2 + r, -h / 2 + r, math.pi), (w / 2 - r, -h / 2 + r, 1.5 * math.pi)):
        a = a0 + np.linspace(0, math.pi / 2, n)
        pts.append(np.stack([cx + r * np.cos(a), cy + r * np.sin(a)], 1))
    return np.concatenate(pts)


# --------------------------------------------------------------------------------------------
# The camera (its smooth random walk is realism.smooth_noise).


# Bounds of the camera walk (as fractions of the frame side, radians, log zoom, tilt).
_CAM_SHIFT = 0.08
_CAM_ROT = math.radians(5.0)
_CAM_ZOOM = 0.05
_CAM_TILT = 0.05  # relative depth change across half the frame side


def _camera_path(rng: np.random.Generator, config: SyntheticConfig, canvas_hw: tuple[int, int]) -> np.ndarray:
    """(T, 3, 3) plane-to-frame homographies around a centred, unit-scale base view."""
    T = config.frames_per_clip
    height, width = config.frame_size
    side = float(min(height, width))
    # Each parameter: bound * tanh(motion * 0.6 * z) for smooth unit noise z: a bounded walk
    # whose steps grow with camera_motion (0 = the base view in every frame).
    z = np.tanh(config.camera_motion * 0.6 * realism.smooth_noise(rng, T, 6, sigma=8.0))
    tx, ty = _CAM_SHIFT * side * z[:, 0], _CAM_SHIFT * side * z[:, 1]
    rot, zoom = _CAM_ROT * z[:, 2], np.exp(_CAM_ZOOM * z[:, 3])
    gx, gy = _CAM_TILT / (0.5 * side) * z[:, 4], _CAM_TILT / (0.5 * side) * z[:, 5]
    cp = np.array([(canvas_hw[1] - 1) / 2, (canvas_hw[0] - 1) / 2])  # canvas centre (plane)
    cf = np.array([(width - 1) / 2, (height - 1) / 2])  # frame centre
    hs = np.empty((T, 3, 3))
    for t in range(T):
        # p -> q = p - (cp + shift) -> tilt q / (1 + g.q) -> zoom * rotation -> + frame centre.
        centre = np.array([[1, 0, -(cp[0] + tx[t])], [0, 1, -(cp[1] + ty[t])], [0, 0, 1]])
        tilt = np.array([[1, 0, 0], [0, 1, 0], [gx[t], gy[t], 1]])
        c, s = zoom[t] * math.cos(rot[t]), zoom[t] * math.sin(rot[t])
        turn = np.array([[c, -s, cf[0]], [s, c, cf[1]], [0, 0, 1]])
        h = turn @ tilt @ centre
        hs[t] = h / h[2, 2]
    return hs


def _apply(h: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """Apply a 3x3 homography to (N, 2) points."""
    pts = np.asarray(pts, np.float64).reshape(-1, 2)
    q = pts @ h[:, :2].T + h[:, 2]
    return q[:, :2] / q[:, 2:3]


# --------------------------------------------------------------------------------------------
# Scene layout: per-frame poses of hand and object in plane coordinates.


@dataclass(frozen=True)
class _Layout:
    right: bool
    kind: int  # CONTACT_NONE / _PORTABLE / _FIXED: what the clip is meant to show
    hand_len: float
    tone: np.ndarray  # (3,) RGB skin tone
    obj_size: tuple[float, float]  # (w, h)
    wrist: np.ndarray  # (T, 2) plane
    hand_angle: np.ndarray  # (T,) radians
    obj_centre: np.ndarray  # (T, 2) plane
    obj_angle: np.ndarray  # (T,) radians


def _smoothstep(x: np.ndarray) -> np.ndarray:
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3.0 - 2.0 * x)


# Reach profile: speed ramps up over the first 40 % of the reach, stays constant, and ramps
# down over the last 20 %.
_EASE_IN, _EASE_OUT = 0.4, 0.2


def _ease(x: np.ndarray) -> np.ndarray:
    """Path fraction after a fraction ``x`` of the reach (trapezoidal speed, 0 -> 1)."""
    x = np.clip(x, 0.0, 1.0)
    vmax = 1.0 / (1.0 - 0.5 * (_EASE_IN + _EASE_OUT))
    return np.where(
        x < _EASE_IN,
        vmax * x * x / (2 * _EASE_IN),
        np.where(x <= 1 - _EASE_OUT, vmax * (_EASE_IN / 2 + x - _EASE_IN), 1 - vmax * (1 - x) ** 2 / (2 * _EASE_OUT)),
    )


def _ease_inverse(y: float) -> float:
    """x in [0, 1] with ease(x) = y (bisection; ``ease`` is increasing)."""
    lo, hi = 0.0, 1.0
    for _ in range(40):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if float(_ease(np.float64(mid))) < y else (lo, mid)
    return 0.5 * (lo + hi)


def _ray_box_entry(origin: np.ndarray, d: np.ndarray, centre: np.ndarray, angle: float, w: float, h: float) -> float:
    """Distance along ``origin + s d`` to where it enters the rotated ``w x h`` box (inf: misses)."""
    c, s = math.cos(angle), math.sin(angle)
    to_local = np.array([[c, s], [-s, c]])  # rotate plane vectors into the box frame
    o, v = to_local @ (origin - centre), to_local @ d
    lo, hi = -np.inf, np.inf
    for k, half in ((0, w / 2), (1, h / 2)):
        if abs(v[k]) < 1e-12:
            if abs(o[k]) > half:
                return math.inf
            continue
        a, b = (-half - o[k]) / v[k], (half - o[k]) / v[k]
        lo, hi = max(lo, min(a, b)), min(hi, max(a, b))
    return lo if lo <= hi and lo > 0 else math.inf


def _sample_layout(rng: np.random.Generator, config: SyntheticConfig, kind: int, offset: np.ndarray) -> _Layout | None:
    """One candidate layout (None when the draw is unusable). ``offset``: base view -> plane."""
    T = config.frames_per_clip
    height, width = config.frame_size
    side = float(min(height, width))
    right = bool(rng.random() < 0.5)
    # Everything is drawn for a right hand in base-view coordinates (frame pixels of the
    # centred camera), then mirrored left-right for a left hand.
    L = rng.uniform(0.30, 0.36) * side
    ow, oh = rng.uniform(0.2, 0.3) * side, rng.uniform(0.15, 0.24) * side
    # A no-contact hand stops short of the object: the object lies a little farther away.
    y_range = (0.2, 0.34) if kind == CONTACT_NONE else (0.25, 0.42)
    obj_c = np.array([rng.uniform(0.3, 0.55) * width, rng.uniform(*y_range) * height])
    obj_a = rng.uniform(-0.5, 0.5)
    w0 = np.array([rng.uniform(0.64, 0.78) * width, rng.uniform(0.7, 0.8) * height])
    # Aim at a point of the object near its centre; the fingers enter along the aim ray.
    c, s = math.cos(obj_a), math.sin(obj_a)
    aim = obj_c + np.array([[c, -s], [s, c]]) @ (rng.uniform(-0.2, 0.2, 2) * [ow, oh])
    d = (aim - w0) / np.linalg.norm(aim - w0)
    angle_c = math.atan2(d[1], d[0])
    tip_u = _TIP_U * L
    s_enter = _ray_box_entry(w0, d, obj_c, obj_a, ow, oh)
    if not math.isfinite(s_enter):
        return None
    if kind == CONTACT_NONE:
        depth = -rng.uniform(0.25, 0.45) * L  # fingertips stop short of the object
    else:
        depth = max(3.0, rng.uniform(0.15, 0.25) * L)  # fingertips this far over the near edge
    travel = s_enter + depth - tip_u  # wrist path length from w0 to the end of the reach
    if travel < (0.15 if kind == CONTACT_NONE else 0.4) * L:
        return None  # the object is too close to the start of the reach
    wc = w0 + travel * d
    angle_0 = angle_c + rng.uniform(-0.2, 0.2)
    n_perp = np.array([-d[1], d[0]])
    t = np.arange(T, dtype=np.float64)
    # The hand idles near its start, then reaches in `reach` frames, from t_start to ta, at a
    # brisk pace (trapezoidal speed profile), so that contact begins with a clear overlap.
    # t_start puts the moment the fingertips cross the object's edge (path fraction
    # 1 - depth / travel) at a target frame 38-60 % into the clip.
    reach = float(np.clip(round(rng.uniform(9, 17)), 1, max(1, round(0.4 * T))))  # ~1-2 s at 10 fps
    target = rng.uniform(0.38, 0.6) * (T - 1)
    x_cross = _ease_inverse(max(0.0, 1.0 - abs(depth) / travel))
    t_start = float(np.clip(target - x_cross * reach, 0.0, max(0.0, T - 1 - reach)))
    ta = t_start + reach
    e = _ease((t - t_start) / reach)[:, None]
    idle = realism.smooth_noise(rng, T, 3, sigma=5.0) * (1.0 - e)  # fades out during the reach
    bow = rng.uniform(-0.1, 0.1) * L * np.sin(np.pi * e)  # slightly curved reach
    wrist = w0 + e * (wc - w0) + bow * n_perp + 0.04 * L * idle[:, :2]
    angle = angle_0 + e[:, 0] * (angle_c - angle_0) + 0.03 * idle[:, 2]
    centre = np.repeat(obj_c[None], T, 0)
    obj_angle = np.full(T, obj_a)
    hold = float(rng.integers(1, 4))
    after = t > ta
    e2 = _smoothstep((t - ta - hold) / max(1.0, T - 1 - ta - hold))[:, None]
    if kind == CONTACT_PORTABLE:
        # Carry: hand and object turn by rho about the fingertips and shift by D, together.
        grasp = wc + tip_u * d
        phi = rng.uniform(-0.9, 0.9)  # carry direction: back towards the body, give or take
        back = -np.array([math.cos(phi) * d[0] - math.sin(phi) * d[1], math.sin(phi) * d[0] + math.cos(phi) * d[1]])
        D = back * rng.uniform(0.14, 0.24) * side
        rho = rng.uniform(-0.25, 0.25) * e2[:, 0]
        cr, sr = np.cos(rho)[:, None], np.sin(rho)[:, None]

        def move(p: np.ndarray) -> np.ndarray:
            q = p - grasp
            return grasp + np.concatenate([cr * q[:, :1] - sr * q[:, 1:], sr * q[:, :1] + cr * q[:, 1:]], 1) + e2 * D

        wrist = np.where(after[:, None], move(wrist), wrist)
        centre = np.where(after[:, None], move(centre), centre)
        angle = np.where(after, angle + rho, angle)
        obj_angle = np.where(after, obj_angle + rho, obj_angle)
    elif kind == CONTACT_FIXED:
        # Resting on the object: a jitter of ~1 % of the hand length, no object motion.
        jitter = realism.smooth_noise(rng, T, 3, sigma=3.0)
        wrist = wrist + after[:, None] * 0.012 * L * jitter[:, :2]
        angle = angle + after * 0.01 * jitter[:, 2]
    else:
        # Withdraw: back along the reach and a little sideways.
        w2 = -rng.uniform(0.15, 0.35) * L * d + rng.uniform(-0.15, 0.15) * L * n_perp
        wrist = wrist + e2 * w2
        angle = angle + e2[:, 0] * rng.uniform(-0.15, 0.15)
    if not right:  # mirror x -> (width - 1) - x
        wrist = wrist * [-1, 1] + [width - 1, 0]
        centre = centre * [-1, 1] + [width - 1, 0]
        angle = math.pi - angle
        obj_angle = -obj_angle
    tone = _SKIN_LIGHT + rng.uniform(0, 1) * (_SKIN_DARK - _SKIN_LIGHT)
    return _Layout(right, kind, L, tone.astype(np.float32), (ow, oh), wrist + offset, angle, centre + offset,
                   obj_angle)


def _layout_fits(layout: _Layout, hs: np.ndarray, frame_hw: tuple[int, int]) -> bool:
    """Wrist, fingertips and object centre inside the frame in every frame (2 px margin)."""
    height, width = frame_hw
    for t in range(len(hs)):
        d, n = _hand_frame(layout.hand_angle[t], layout.right)
        w = layout.wrist[t]
        tips = np.array([w, w + layout.hand_len * _TIP_U * d, w + layout.hand_len * (0.45 * d + 0.4 * n),
                         layout.obj_centre[t]])
        q = _apply(hs[t], tips)
        if not (np.all(q >= 2.0) and np.all(q[:, 0] <= width - 3.0) and np.all(q[:, 1] <= height - 3.0)):
            return False
    return True


# --------------------------------------------------------------------------------------------
# Rendering.


def _box_of(mask: np.ndarray) -> np.ndarray:
    x, y, w, h = cv2.boundingRect(mask.view(np.uint8) if mask.dtype == bool else mask)
    if w == 0:
        return np.full(4, np.nan, np.float32)
    return np.array([x, y, x + w - 1, y + h - 1], np.float32)


def _roi(pts: np.ndarray, hw: tuple[int, int], pad: int = 2) -> tuple[int, int, int, int]:
    """Integer bounds (x0, y0, x1, y1), exclusive end, of points padded and clipped to ``hw``."""
    x0 = int(max(0, math.floor(pts[:, 0].min()) - pad))
    y0 = int(max(0, math.floor(pts[:, 1].min()) - pad))
    x1 = int(min(hw[1], math.ceil(pts[:, 0].max()) + pad + 1))
    y1 = int(min(hw[0], math.ceil(pts[:, 1].max()) + pad + 1))
    return x0, y0, max(x0, x1), max(y0, y1)


def _intersect(a: tuple[int, int, int, int], b: tuple[int, int, int, int]) -> tuple[int, int, int, int]:
    x0, y0 = max(a[0], b[0]), max(a[1], b[1])
    return x0, y0, max(x0, min(a[2], b[2])), max(y0, min(a[3], b[3]))


@dataclass(frozen=True)
class _Look:
    """What the realistic world adds to a render (None in the procedural world)."""

    object_shadow: np.ndarray  # (ph, pw) float32 0..1, aligned with the object patch
    hand_shadow: tuple[np.ndarray, float, float]  # plane offset (2,), blur sigma, strength
    lighting: realism.Lighting
    motion_blur: float


class _Renderer:
    """Draws one clip's frames and truth for a layout; see :func:`generate_clip`."""

    def __init__(self, config: SyntheticConfig, table: np.ndarray, patch: tuple[np.ndarray, np.ndarray],
                 look: _Look | None = None) -> None:
        self.config = config
        self.look = look
        self.table = table
        self.canvas_hw = table.shape[:2]
        self.patch_rgba = np.ascontiguousarray(np.dstack([patch[0], patch[1]]))
        self.dilate = np.ones((3, 3), np.uint8)
        height, width = config.frame_size
        self.min_points = max(3, round(_MIN_CONTACT_POINTS * height * width / 128**2))

    def render(self, layout: _Layout, hs: np.ndarray, gains: np.ndarray, noise_rng: np.random.Generator,
               meta: dict) -> tuple[np.ndarray, ClipTruth] | None:
        """Frames and truth (``meta``: the ClipTruth fields about looks), None when a check fails."""
        config = self.config
        T = config.frames_per_clip
        height, width = config.frame_size
        hc, wc = self.canvas_hw
        arm = _arm_part(4.0 * max(hc, wc) / layout.hand_len)
        frames = np.empty((T, height, width, 3), np.uint8)
        seg = np.empty((T, height, width), np.uint8)
        wrist_xy = np.empty((T, 2), np.float32)
        hand_box = np.empty((T, 4), np.float32)
        object_box = np.empty((T, 4), np.float32)
        state = np.zeros(T, np.int8)
        points: list[np.ndarray] = []
        ph, pw = self.patch_rgba.shape[:2]
        patch_centre = np.array([(pw - 1) / 2, (ph - 1) / 2])
        patch_corners = np.array([[0, 0], [pw - 1, 0], [pw - 1, ph - 1], [0, ph - 1]], float)
        hand_a = np.zeros((hc, wc), np.uint8)
        arm_a = np.zeros((hc, wc), np.uint8)
        flags = np.zeros((hc, wc), np.uint8)  # bit 0 object, bit 1 hand, bit 2 forearm
        crease_colour = tuple(float(v) for v in 0.7 * layout.tone)
        frame_corners = np.array([[0, 0], [width - 1, 0], [width - 1, height - 1], [0, height - 1]], float)
        look = self.look
        hand_pad = 4
        if look is not None:  # room for the drop shadow and the hand's motion blur
            offset, sigma, _ = look.hand_shadow
            speed = np.abs(np.diff(layout.wrist, axis=0)).max() if T > 1 else 0.0
            hand_pad += int(math.ceil(np.abs(offset).max() + 3 * sigma + look.motion_blur * speed)) + 2
        for t in range(T):
            h = hs[t]
            # Only the part of the plane that the camera sees is composited.
            view_roi = _roi(_apply(np.linalg.inv(h), frame_corners), (hc, wc), 3)
            canvas = self.table.copy()
            hand_a[:] = 0
            arm_a[:] = 0
            flags[:] = 0
            # Object: affine from patch pixels to plane (rotation about the patch centre).
            c, s = math.cos(layout.obj_angle[t]), math.sin(layout.obj_angle[t])
            rot = np.array([[c, -s], [s, c]])
            m = np.hstack([rot, (layout.obj_centre[t] - rot @ patch_centre)[:, None]])
            x0, y0, x1, y1 = _intersect(_roi(patch_corners @ rot.T + m[:, 2], (hc, wc)), view_roi)
            m_roi = m - np.array([[0, 0, x0], [0, 0, y0]])
            rgba = cv2.warpAffine(self.patch_rgba, m_roi, (x1 - x0, y1 - y0), flags=cv2.INTER_LINEAR)
            a = np.ascontiguousarray(rgba[..., 3])
            view = canvas[y0:y1, x0:x1]
            if look is not None:  # contact shadow on the table, under the object
                shadow = cv2.warpAffine(look.object_shadow, m_roi, (x1 - x0, y1 - y0), flags=cv2.INTER_LINEAR)
                view *= (1.0 - shadow)[..., None]
            view[:] = cv2.blendLinear(view, np.ascontiguousarray(rgba[..., :3]), 1.0 - a, a)
            obj = (a >= 0.5).view(np.uint8)
            flags[y0:y1, x0:x1] = obj
            # Hand and forearm, drawn part by part (fillPoly of several parts is even-odd).
            parts = [_to_plane(p, layout.wrist[t], layout.hand_angle[t], layout.hand_len, layout.right)
                     for p in _HAND_PARTS]
            arm_pts = _to_plane(arm, layout.wrist[t], layout.hand_angle[t], layout.hand_len, layout.right)
            for p in parts:
                cv2.fillPoly(hand_a, [np.round(p * _ONE).astype(np.int32)], 255, cv2.LINE_AA, _SHIFT)
            cv2.fillPoly(arm_a, [np.round(arm_pts * _ONE).astype(np.int32)], 255, cv2.LINE_AA, _SHIFT)
            hand_roi = _roi(np.concatenate(parts + [np.clip(arm_pts, -1, max(hc, wc) + 1)]), (hc, wc), hand_pad)
            hx0, hy0, hx1, hy1 = _intersect(hand_roi, view_roi)
            ha, aa = hand_a[hy0:hy1, hx0:hx1], arm_a[hy0:hy1, hx0:hx1]
            alpha = cv2.max(ha, aa).astype(np.float32) * (1.0 / 255.0)
            # Shading: darker towards the outline (a blurred alpha is ~1 inside, ~0.5 on edges).
            inner = cv2.GaussianBlur(alpha, (0, 0), max(0.8, 0.05 * layout.hand_len))
            colour = (inner * np.float32(0.38) + np.float32(0.62))[..., None] * layout.tone
            view = canvas[hy0:hy1, hx0:hx1]
            if look is None:
                view[:] = cv2.blendLinear(view, colour, 1.0 - alpha, alpha)
            else:
                _composite_hand(view, alpha, colour, look, layout, t)
            for crease in _CREASES:
                p0, p1 = np.round(_to_plane(crease, layout.wrist[t], layout.hand_angle[t], layout.hand_len,
                                            layout.right) * _ONE).astype(np.int32)
                cv2.line(canvas, tuple(p0), tuple(p1), crease_colour, 1, cv2.LINE_AA, _SHIFT)
            hand = ha >= 128
            flags[hy0:hy1, hx0:hx1] |= (hand.view(np.uint8) << 1) | ((aa >= 128).view(np.uint8) << 2)
            # Contact in plane coordinates: hand pixels within 1 px of the object.
            touch = hand & (cv2.dilate(flags[hy0:hy1, hx0:hx1] & 1, self.dilate) > 0)
            ys, xs = np.nonzero(touch)
            if len(xs):
                q = _apply(h, np.stack([xs + hx0, ys + hy0], 1))
                inside = (q[:, 0] >= -0.5) & (q[:, 0] < width - 0.5) & (q[:, 1] >= -0.5) & (q[:, 1] < height - 0.5)
                q = q[inside]
                if layout.kind == CONTACT_NONE:
                    return None  # the hand grazed the object in a no-contact clip: redraw
            else:
                q = np.zeros((0, 2))
            if len(q) >= self.min_points:
                state[t] = layout.kind
                points.append(q.astype(np.float32))
            else:  # not touching, or only grazing the object's edge
                points.append(np.zeros((0, 2), np.float32))
            # Image the plane.
            img = cv2.warpPerspective(canvas, h, (width, height), flags=cv2.INTER_LINEAR,
                                      borderMode=cv2.BORDER_REFLECT)
            f = cv2.warpPerspective(flags, h, (width, height), flags=cv2.INTER_NEAREST,
                                    borderMode=cv2.BORDER_REFLECT)
            if look is None:
                img *= gains[t]
            else:
                img = look.lighting.apply(t, img)
                if look.motion_blur > 0:
                    img = realism.camera_blur(img, realism.camera_motion(hs, t, (height, width)), look.motion_blur)
            if config.noise_std > 0:
                img += noise_rng.standard_normal(img.shape, dtype=np.float32) * np.float32(config.noise_std)
            np.clip(img, 0, 255, out=img)
            frames[t] = (img + 0.5).astype(np.uint8)  # img >= 0: +0.5 then truncate rounds
            seg[t] = np.where(f & 2, SEG_HAND, np.where(f & 4, SEG_ARM, np.where(f & 1, SEG_OBJECT, SEG_TABLE)))
            hand_box[t] = _box_of((f & 2) > 0)
            object_box[t] = _box_of((f & 1) > 0)
            wrist_xy[t] = _apply(h, layout.wrist[t])[0]
        contact = np.flatnonzero(state)
        if layout.kind == CONTACT_NONE:
            if len(contact):
                return None
            contact_frame = -1
        else:
            # Starts without contact, touches once and stays in contact.
            if len(contact) == 0 or contact[0] == 0 or len(contact) != T - contact[0]:
                return None
            contact_frame = int(contact[0])
        if np.isnan(hand_box).any() or np.isnan(object_box).any():
            return None
        truth = ClipTruth(
            plane_to_frame=hs,
            wrist_xy=wrist_xy,
            hand_box=hand_box,
            hand_side=int(layout.right),
            contact_state=state,
            object_box=object_box,
            contact_frame=contact_frame,
            contact_points=tuple(points),
            segmentation=seg,
            **meta,
        )
        return frames, truth


def _composite_hand(view: np.ndarray, alpha: np.ndarray, colour: np.ndarray, look: _Look, layout: _Layout,
                    t: int) -> None:
    """Realistic hand: a soft drop shadow on what lies below, then the hand blurred by its motion."""
    offset, sigma, strength = look.hand_shadow
    m = np.array([[1, 0, offset[0]], [0, 1, offset[1]]], np.float32)
    shadow = cv2.GaussianBlur(cv2.warpAffine(alpha, m, alpha.shape[::-1]), (0, 0), sigma)
    view *= (1.0 - np.float32(strength) * shadow)[..., None]
    premult = colour * alpha[..., None]
    a, b = max(0, t - 1), min(len(layout.wrist) - 1, t + 1)
    kernel = realism.line_kernel(look.motion_blur * (layout.wrist[b] - layout.wrist[a]) / max(1, b - a))
    if kernel is not None:
        alpha = cv2.filter2D(alpha, -1, kernel, borderType=cv2.BORDER_CONSTANT)
        premult = cv2.filter2D(premult, -1, kernel, borderType=cv2.BORDER_CONSTANT)
    view *= (1.0 - alpha)[..., None]
    view += premult


def _realistic_scene(config: SyntheticConfig, rng: np.random.Generator, canvas_hw: tuple[int, int]):
    """Table from a photo, its name and kind, the skin tone and band, and the clip's lighting."""
    table, name = photos.table_from_photo(rng, photos.load_photos(config.backgrounds), *canvas_hw)
    tone, band = looks.sample_skin_tone(rng)
    lighting = realism.Lighting(rng, config.frames_per_clip, config.frame_size, config.lighting)
    return table, name, photos.background_kind(table), tone, band, lighting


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
        table, name, table_kind, tone, band, lighting = _realistic_scene(config, look_rng, (hc, wc))
        library = photos.load_photos(config.backgrounds)
        light_dir = look_rng.uniform(0, 2 * math.pi)
        shadow_shape = (look_rng.uniform(0.06, 0.14), look_rng.uniform(0.05, 0.09), look_rng.uniform(0.3, 0.5))
    else:
        table = _table_texture(scene_rng, hc, wc, scale)
    hs = _camera_path(camera_rng, config, (hc, wc))
    gains = (1.0 + 0.04 * np.tanh(realism.smooth_noise(camera_rng, config.frames_per_clip, 1, sigma=4.0)[:, 0]))
    gains = gains.astype(np.float32)
    # Base view -> plane: the centred camera sees the middle of the canvas at unit scale.
    offset = np.array([(wc - 1) / 2 - (width - 1) / 2, (hc - 1) / 2 - (height - 1) / 2])
    for _ in range(_MAX_LAYOUT_TRIES):
        layout = _sample_layout(scene_rng, config, kind, offset)
        if layout is None or not _layout_fits(layout, hs, config.frame_size):
            continue
        w, h = layout.obj_size
        if realistic:
            layout = dataclasses.replace(layout, tone=tone)
            radius = look_rng.uniform(0.12, 0.3) * min(w, h)
            rgb, alpha, shadow = looks.object_patch(look_rng, _rounded_rect(w, h, radius), w, h, scale, library)
            L = layout.hand_len
            look = _Look(shadow, (shadow_shape[0] * L * np.array([math.cos(light_dir), math.sin(light_dir)]),
                                  shadow_shape[1] * L, shadow_shape[2]), lighting, float(config.motion_blur))
            renderer = _Renderer(config, table, (rgb, alpha), look)
            meta = dict(skin_rgb=tone.astype(np.float32), skin_band=band, background=name, background_kind=table_kind)
        else:
            renderer = _Renderer(config, table, _object_patch(scene_rng, w, h, scale))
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
