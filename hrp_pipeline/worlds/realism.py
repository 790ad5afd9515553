"""Camera effects of the realistic synthetic world: lighting changes, motion blur, a video codec.

:class:`Lighting` (per-frame gain, colour drift, spatial ramp), :func:`camera_blur` and :func:`line_kernel`
(motion blur) and :func:`apply_codec` (an ``mp4v`` or ``jpeg`` round trip, or ``none``); none of them
moves the ground truth.
Design notes (the formulas, the codecs measured): docs/design.md, section hrp_pipeline/worlds/realism.py.
"""

from __future__ import annotations

import math
import tempfile
from pathlib import Path

import cv2
import numpy as np

__all__ = ["CODECS", "Lighting", "apply_codec", "camera_blur", "line_kernel", "psnr", "smooth_noise"]

CODECS = ("mp4v", "jpeg", "none")


def smooth_noise(rng: np.random.Generator, n: int, dims: int, sigma: float) -> np.ndarray:
    """(n, dims) stationary Gaussian noise with unit variance, smoothed over ~sigma frames."""
    half = int(math.ceil(3 * sigma))
    kernel = np.exp(-0.5 * (np.arange(-half, half + 1) / sigma) ** 2)
    kernel /= math.sqrt(float(np.sum(kernel**2)))  # unit output variance
    raw = rng.standard_normal((n + 2 * half, dims))
    return np.stack([np.convolve(raw[:, k], kernel, mode="valid") for k in range(dims)], 1)


class Lighting:
    """Per-frame multiplicative lighting of one clip (see docs/design.md)."""

    def __init__(self, rng: np.random.Generator, n_frames: int, frame_hw: tuple[int, int], strength: float) -> None:
        self.strength = float(strength)
        z = smooth_noise(rng, n_frames, 5, sigma=10.0)
        t = np.arange(n_frames) / max(1, n_frames - 1)
        # A light switched, a cloud, the wearer turning to a window: one smooth step of 15-35 %
        # at a random moment, plus a slow wander.
        step = rng.choice([-1.0, 1.0]) * rng.uniform(0.15, 0.35)
        t0, width = rng.uniform(0.2, 0.8), rng.uniform(0.04, 0.15)
        self.gain = np.exp(self.strength * (step * (1 / (1 + np.exp(-(t - t0) / width)) - 0.5) + 0.08 * z[:, 0]))
        drift = rng.choice([-1.0, 1.0]) * rng.uniform(0.04, 0.1)  # warmer or cooler over the clip
        c = self.strength * (drift * (t - 0.5) + 0.02 * np.tanh(z[:, 1]))
        self.colour = np.stack([1 + c, np.ones_like(c), 1 - c], 1).astype(np.float32)
        height, width = frame_hw
        ang0 = rng.uniform(0, 2 * math.pi)
        self.angle = ang0 + 0.4 * z[:, 2]
        self.offset = 0.35 * np.tanh(z[:, 3])  # in half frame sides
        self.softness = rng.uniform(0.2, 0.45)
        ys, xs = np.mgrid[0:height, 0:width].astype(np.float32)
        self.u = (xs - (width - 1) / 2) / (0.5 * width)
        self.v = (ys - (height - 1) / 2) / (0.5 * height)

    def apply(self, t: int, img: np.ndarray) -> np.ndarray:
        """``img`` (float32 RGB 0..255) lit as frame ``t``; modifies and returns it."""
        if self.strength == 0:
            return img
        proj = self.u * math.cos(self.angle[t]) + self.v * math.sin(self.angle[t]) - self.offset[t]
        ramp = 1.0 - np.float32(min(0.6, 0.3 * self.strength)) / (1.0 + np.exp(-proj / self.softness))
        img *= ramp[..., None]
        img *= self.colour[t]
        gain = float(self.gain[t])
        p99 = float(np.percentile(img, 99))
        if p99 * gain > 255.0:
            gain = 255.0 / p99
        img *= np.float32(gain)
        return img


def line_kernel(motion: np.ndarray) -> np.ndarray | None:
    """Normalised kernel of a segment ``-motion/2 .. motion/2`` centred on the middle pixel.

    None when the motion is under half a pixel (no visible blur).
    """
    length = float(np.hypot(*motion))
    if length < 0.5:
        return None
    half = int(math.ceil(length / 2)) + 1
    k = np.zeros((2 * half + 1, 2 * half + 1), np.float32)
    n = max(3, int(math.ceil(length * 3)) | 1)
    for s in np.linspace(-0.5, 0.5, n):
        x, y = half + s * motion[0], half + s * motion[1]
        x0, y0 = int(math.floor(x)), int(math.floor(y))
        fx, fy = x - x0, y - y0
        k[y0, x0] += (1 - fx) * (1 - fy)
        k[y0, x0 + 1] += fx * (1 - fy)
        k[y0 + 1, x0] += (1 - fx) * fy
        k[y0 + 1, x0 + 1] += fx * fy
    return k / k.sum()


def _apply_h(h: np.ndarray, p: np.ndarray) -> np.ndarray:
    q = h @ np.array([p[0], p[1], 1.0])
    return q[:2] / q[2]


def camera_motion(hs: np.ndarray, t: int, frame_hw: tuple[int, int]) -> np.ndarray:
    """Image motion (x, y) of the frame centre during one frame interval around frame ``t``."""
    height, width = frame_hw
    c = np.array([(width - 1) / 2, (height - 1) / 2])
    p = _apply_h(np.linalg.inv(hs[t]), c)  # the plane point at the centre of frame t
    a, b = max(0, t - 1), min(len(hs) - 1, t + 1)
    if a == b:
        return np.zeros(2)
    return (_apply_h(hs[b], p) - _apply_h(hs[a], p)) / (b - a)


def camera_blur(img: np.ndarray, motion: np.ndarray, amount: float) -> np.ndarray:
    """``img`` blurred along ``amount * motion`` (centred line kernel; unchanged when tiny)."""
    k = line_kernel(amount * np.asarray(motion, float))
    if k is None:
        return img
    return cv2.filter2D(img, -1, k, borderType=cv2.BORDER_REFLECT)


def psnr(a: np.ndarray, b: np.ndarray) -> float:
    mse = float(np.mean((a.astype(np.float64) - b.astype(np.float64)) ** 2))
    return math.inf if mse == 0 else 10 * math.log10(255.0**2 / mse)


def apply_codec(frames: np.ndarray, codec: str, quality: int, fps: float = 10.0) -> np.ndarray:
    """Encode ``frames`` ((T, H, W, 3) uint8 RGB) with a real codec and decode them back."""
    if codec == "none":
        return frames
    if codec == "jpeg":
        out = np.empty_like(frames)
        for t, f in enumerate(frames):
            ok, buf = cv2.imencode(".jpg", np.ascontiguousarray(f[..., ::-1]), [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
            if not ok:
                raise RuntimeError("JPEG encoding failed")
            out[t] = cv2.imdecode(buf, cv2.IMREAD_COLOR)[..., ::-1]
        return out
    if codec != "mp4v":
        raise ValueError(f"codec must be one of {', '.join(CODECS)}, got {codec!r}")
    n, height, width = frames.shape[:3]
    with tempfile.TemporaryDirectory(prefix="hrp-codec-") as tmp:
        path = str(Path(tmp) / "clip.mp4")
        writer = cv2.VideoWriter(path, cv2.CAP_FFMPEG, cv2.VideoWriter_fourcc(*"mp4v"), fps, (width, height))
        if not writer.isOpened():
            raise RuntimeError("OpenCV's VideoWriter cannot encode mp4v here (use codec: jpeg)")
        for f in frames:
            writer.write(np.ascontiguousarray(f[..., ::-1]))
        writer.release()
        reader = cv2.VideoCapture(path, cv2.CAP_FFMPEG)
        out = []
        while True:
            ok, f = reader.read()
            if not ok:
                break
            out.append(f[..., ::-1])
        reader.release()
    if len(out) != n or (out and out[0].shape[:2] != (height, width)):
        raise RuntimeError(f"mp4v round trip decoded {len(out)} frames of {n}")
    return np.ascontiguousarray(np.stack(out))
