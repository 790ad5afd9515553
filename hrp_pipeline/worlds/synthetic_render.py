"""How the synthetic world looks and how a frame and its masks are drawn.

Table textures and objects (procedural, or a photo crop with a look in the realistic world), the
hand's skin, shading and shadows, and :class:`SceneRenderer`, which draws every frame of a clip
in plane coordinates and warps it into the frame with the camera's homography, with the truth
masks, boxes and contact points. The scene it draws is :mod:`hrp_pipeline.worlds.synthetic_scene`;
the world is described in :mod:`hrp_pipeline.worlds.synthetic`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import cv2
import numpy as np

from hrp_pipeline.worlds import looks, photos, realism
from hrp_pipeline.worlds.synthetic_scene import CREASES, HAND_PARTS, Layout, apply_homography, arm_part, to_plane
from hrp_pipeline.worlds.truth import CONTACT_NONE, SEG_ARM, SEG_HAND, SEG_OBJECT, SEG_TABLE, ClipTruth

if TYPE_CHECKING:
    from hrp_pipeline.worlds.synthetic_config import SyntheticConfig


_SHIFT = 4  # fixed-point bits for sub-pixel cv2 drawing
_ONE = 1 << _SHIFT
#: A frame is in contact when at least this many visible hand pixels touch the object (per
#: 128x128 frame; scaled by area): fewer is a graze of the object's edge, not a touch.
_MIN_CONTACT_POINTS = 12


# --------------------------------------------------------------------------------------------
# Colours. Rule for everything that must not look like skin: B >= R + 8 (the procedural world,
# :mod:`hrp_pipeline.worlds.synthetic`).


def _not_skin(rgb: np.ndarray) -> np.ndarray:
    out = np.array(rgb, np.float32, copy=True)
    out[..., 0] = np.minimum(out[..., 0], out[..., 2] - 8.0)
    return np.clip(out, 0.0, 255.0)


def table_texture(rng: np.random.Generator, height: int, width: int, scale: float) -> np.ndarray:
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


def object_patch(rng: np.random.Generator, w: float, h: float, scale: float) -> tuple[np.ndarray, np.ndarray]:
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
    outline = (rounded_rect(w, h, radius) + [(pw - 1) / 2, (ph - 1) / 2]) * _ONE
    cv2.fillPoly(alpha, [np.round(outline).astype(np.int32)], 255, cv2.LINE_AA, _SHIFT)
    rim = cv2.erode(alpha, np.ones((3, 3), np.uint8)) < 128
    rgb[rim] *= 0.8
    return rgb, alpha.astype(np.float32) / 255.0


def rounded_rect(w: float, h: float, r: float, n: int = 6) -> np.ndarray:
    """Polygon of a ``w x h`` rectangle with corner radius ``r``, centred at the origin."""
    pts = []
    for cx, cy, a0 in ((w / 2 - r, h / 2 - r, 0.0), (-w / 2 + r, h / 2 - r, 0.5 * math.pi),
                       (-w / 2 + r, -h / 2 + r, math.pi), (w / 2 - r, -h / 2 + r, 1.5 * math.pi)):
        a = a0 + np.linspace(0, math.pi / 2, n)
        pts.append(np.stack([cx + r * np.cos(a), cy + r * np.sin(a)], 1))
    return np.concatenate(pts)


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
class Look:
    """What the realistic world adds to a render (None in the procedural world)."""

    object_shadow: np.ndarray  # (ph, pw) float32 0..1, aligned with the object patch
    hand_shadow: tuple[np.ndarray, float, float]  # plane offset (2,), blur sigma, strength
    lighting: realism.Lighting
    motion_blur: float


class SceneRenderer:
    """Draws one clip's frames and truth for a layout; see :func:`generate_clip`."""

    def __init__(self, config: SyntheticConfig, table: np.ndarray, patch: tuple[np.ndarray, np.ndarray],
                 look: Look | None = None) -> None:
        self.config = config
        self.look = look
        self.table = table
        self.canvas_hw = table.shape[:2]
        self.patch_rgba = np.ascontiguousarray(np.dstack([patch[0], patch[1]]))
        self.dilate = np.ones((3, 3), np.uint8)
        height, width = config.frame_size
        self.min_points = max(3, round(_MIN_CONTACT_POINTS * height * width / 128**2))

    def render(self, layout: Layout, hs: np.ndarray, gains: np.ndarray, noise_rng: np.random.Generator,
               meta: dict) -> tuple[np.ndarray, ClipTruth] | None:
        """Frames and truth (``meta``: the ClipTruth fields about looks), None when a check fails."""
        config = self.config
        T = config.frames_per_clip
        height, width = config.frame_size
        hc, wc = self.canvas_hw
        arm = arm_part(4.0 * max(hc, wc) / layout.hand_len)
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
            view_roi = _roi(apply_homography(np.linalg.inv(h), frame_corners), (hc, wc), 3)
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
            parts = [to_plane(p, layout.wrist[t], layout.hand_angle[t], layout.hand_len, layout.right)
                     for p in HAND_PARTS]
            arm_pts = to_plane(arm, layout.wrist[t], layout.hand_angle[t], layout.hand_len, layout.right)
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
            for crease in CREASES:
                p0, p1 = np.round(to_plane(crease, layout.wrist[t], layout.hand_angle[t], layout.hand_len,
                                            layout.right) * _ONE).astype(np.int32)
                cv2.line(canvas, tuple(p0), tuple(p1), crease_colour, 1, cv2.LINE_AA, _SHIFT)
            hand = ha >= 128
            flags[hy0:hy1, hx0:hx1] |= (hand.view(np.uint8) << 1) | ((aa >= 128).view(np.uint8) << 2)
            # Contact in plane coordinates: hand pixels within 1 px of the object.
            touch = hand & (cv2.dilate(flags[hy0:hy1, hx0:hx1] & 1, self.dilate) > 0)
            ys, xs = np.nonzero(touch)
            if len(xs):
                q = apply_homography(h, np.stack([xs + hx0, ys + hy0], 1))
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
            wrist_xy[t] = apply_homography(h, layout.wrist[t])[0]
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


def _composite_hand(view: np.ndarray, alpha: np.ndarray, colour: np.ndarray, look: Look, layout: Layout,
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


def realistic_scene(config: SyntheticConfig, rng: np.random.Generator, canvas_hw: tuple[int, int]):
    """Table from a photo, its name and kind, the skin tone and band, and the clip's lighting."""
    table, name = photos.table_from_photo(rng, photos.load_photos(config.backgrounds), *canvas_hw)
    tone, band = looks.sample_skin_tone(rng)
    lighting = realism.Lighting(rng, config.frames_per_clip, config.frame_size, config.lighting)
    return table, name, photos.background_kind(table), tone, band, lighting
