"""The synthetic world's scene in table-plane coordinates: what is where, frame by frame.

The hand model (palm, fingers, thumb and forearm as polygons in hand-local units), the camera's
smooth random walk (``plane_to_frame`` per frame) and the clip's layout and timeline (poses of
hand and object per frame, checked against the view). How it all looks and is drawn is
:mod:`hrp_pipeline.worlds.synthetic_render`; the world itself is described in
:mod:`hrp_pipeline.worlds.synthetic`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from hrp_pipeline.worlds import realism
from hrp_pipeline.worlds.truth import CONTACT_FIXED, CONTACT_NONE, CONTACT_PORTABLE

if TYPE_CHECKING:
    from hrp_pipeline.worlds.synthetic_config import SyntheticConfig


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
HAND_PARTS = (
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


CREASES = _creases()
#: Local u of the farthest point of the hand (middle fingertip).
_TIP_U = max(float(p[:, 0].max()) for p in HAND_PARTS)


def arm_part(reach: float) -> np.ndarray:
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


def to_plane(local: np.ndarray, wrist: np.ndarray, angle: float, length: float, right: bool) -> np.ndarray:
    d, n = _hand_frame(angle, right)
    return wrist + length * (local[..., :1] * d + local[..., 1:] * n)


# Skin tones at the ends of the per-clip range; both (and every mix of them, also darkened
# to 60 %) lie in both skin boxes.
_SKIN_LIGHT = np.array([232.0, 185.0, 150.0], np.float32)
_SKIN_DARK = np.array([150.0, 95.0, 65.0], np.float32)


# --------------------------------------------------------------------------------------------
# The camera (its smooth random walk is realism.smooth_noise).


# Bounds of the camera walk (as fractions of the frame side, radians, log zoom, tilt).
_CAM_SHIFT = 0.08
_CAM_ROT = math.radians(5.0)
_CAM_ZOOM = 0.05
_CAM_TILT = 0.05  # relative depth change across half the frame side


def camera_path(rng: np.random.Generator, config: SyntheticConfig, canvas_hw: tuple[int, int]) -> np.ndarray:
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


def apply_homography(h: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """Apply a 3x3 homography to (N, 2) points."""
    pts = np.asarray(pts, np.float64).reshape(-1, 2)
    q = pts @ h[:, :2].T + h[:, 2]
    return q[:, :2] / q[:, 2:3]


# --------------------------------------------------------------------------------------------
# Scene layout: per-frame poses of hand and object in plane coordinates.


@dataclass(frozen=True)
class Layout:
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


def sample_layout(rng: np.random.Generator, config: SyntheticConfig, kind: int, offset: np.ndarray) -> Layout | None:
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
    return Layout(right, kind, L, tone.astype(np.float32), (ow, oh), wrist + offset, angle, centre + offset,
                   obj_angle)


def layout_fits(layout: Layout, hs: np.ndarray, frame_hw: tuple[int, int]) -> bool:
    """Wrist, fingertips and object centre inside the frame in every frame (2 px margin)."""
    height, width = frame_hw
    for t in range(len(hs)):
        d, n = _hand_frame(layout.hand_angle[t], layout.right)
        w = layout.wrist[t]
        tips = np.array([w, w + layout.hand_len * _TIP_U * d, w + layout.hand_len * (0.45 * d + 0.4 * n),
                         layout.obj_centre[t]])
        q = apply_homography(hs[t], tips)
        if not (np.all(q >= 2.0) and np.all(q[:, 0] <= width - 3.0) and np.all(q[:, 1] <= height - 3.0)):
            return False
    return True
