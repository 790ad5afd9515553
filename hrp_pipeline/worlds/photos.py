"""Real photographs as table surfaces for the realistic synthetic world.

:func:`load_photos` gives the bundled photos (files inside the installed wheels, nothing downloaded)
or the user's own folder; :func:`table_from_photo` crops one into a clip's table and
:func:`background_kind` names the crop's kind (``neutral``, ``wood``, ``skin_toned``, ``warm``, ``cool``).
Design notes (the library, the crops, the kind rule): docs/design.md, section hrp_pipeline/worlds/photos.py.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from hrp_pipeline.vision.skin import skin_color_mask

__all__ = [
    "BACKGROUND_KINDS", "IMAGE_SUFFIXES", "Photo", "background_kind", "bundled_photos", "load_photos",
    "table_from_photo", "user_photos",
]

#: Kinds a realistic clip's table can be (``procedural`` is the original generator's table).
BACKGROUND_KINDS = ("skin_toned", "neutral", "wood", "warm", "cool", "procedural")
IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png", ".bmp", ".tif", ".tiff", ".webp")

_SKIMAGE_COLOUR = ("astronaut.png", "chelsea.png", "coffee.png", "hubble_deep_field.jpg", "ihc.png",
                   "motorcycle_left.png", "retina.jpg", "rocket.jpg")
_SKIMAGE_TEXTURES = ("brick.png", "grass.png", "gravel.png")
_SKLEARN_COLOUR = ("china.jpg", "flower.jpg")
#: Grey -> RGB palettes for the texture photos: (dark end, light end).
PALETTES = {
    "wood": ((78.0, 46.0, 24.0), (196.0, 142.0, 88.0)),
    "cardboard": ((120.0, 88.0, 56.0), (214.0, 178.0, 130.0)),
    "skin": ((150.0, 96.0, 72.0), (238.0, 192.0, 160.0)),
    # Ordinary counters too (granite, slate, laminate): real kitchens are not all wood.
    "stone": ((62.0, 64.0, 66.0), (204.0, 204.0, 200.0)),
    "slate": ((44.0, 56.0, 72.0), (150.0, 168.0, 188.0)),
    "laminate": ((58.0, 74.0, 66.0), (176.0, 194.0, 182.0)),
}
_MAX_SIDE = 512  # photos are stored downscaled to this longer side (canvases are 256 at 128 px)


@dataclass(frozen=True)
class Photo:
    name: str  # "skimage:coffee", "sklearn:china", "skimage:brick@wood", "user:kitchen/a.jpg"
    rgb: np.ndarray  # (h, w, 3) uint8


def _read(path: Path) -> np.ndarray | None:
    """RGB uint8 of an image file, downscaled to ``_MAX_SIDE`` (None when unreadable)."""
    bgr = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if bgr is None or min(bgr.shape[:2]) < 16:
        return None
    scale = _MAX_SIDE / max(bgr.shape[:2])
    if scale < 1:
        bgr = cv2.resize(bgr, (round(bgr.shape[1] * scale), round(bgr.shape[0] * scale)), interpolation=cv2.INTER_AREA)
    return np.ascontiguousarray(bgr[..., ::-1])


def _palette(grey: np.ndarray, palette: str) -> np.ndarray:
    """Map a grey photo onto a palette, stretching its 2-98 % range over the palette."""
    g = grey.astype(np.float32)
    lo, hi = np.percentile(g, [2, 98])
    x = np.clip((g - lo) / max(1.0, hi - lo), 0, 1)[..., None]
    dark, light = (np.array(c, np.float32) for c in PALETTES[palette])
    return np.clip(dark + x * (light - dark) + 0.5, 0, 255).astype(np.uint8)


@functools.cache
def bundled_photos() -> tuple[Photo, ...]:
    """The colour photos and palette-mapped textures that ship with scikit-image and scikit-learn."""
    import skimage.data
    import sklearn.datasets

    skimage_dir = Path(skimage.data.__file__).parent
    sklearn_dir = Path(sklearn.datasets.__file__).parent / "images"
    out = []
    for folder, lib, names in ((skimage_dir, "skimage", _SKIMAGE_COLOUR), (sklearn_dir, "sklearn", _SKLEARN_COLOUR)):
        for name in names:
            rgb = _read(folder / name)
            if rgb is None:
                raise FileNotFoundError(f"bundled photo {folder / name} is missing: reinstall {lib}")
            out.append(Photo(f"{lib}:{Path(name).stem}", rgb))
    for name in _SKIMAGE_TEXTURES:
        rgb = _read(skimage_dir / name)
        if rgb is None:
            raise FileNotFoundError(f"bundled photo {skimage_dir / name} is missing: reinstall scikit-image")
        grey = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY)
        for palette in PALETTES:
            out.append(Photo(f"skimage:{Path(name).stem}@{palette}", _palette(grey, palette)))
    return tuple(out)


@functools.cache
def user_photos(folder: str) -> tuple[Photo, ...]:
    """Every readable image below ``folder`` (recursive, sorted); ValueError when there is none."""
    root = Path(folder)
    if not root.is_dir():
        raise ValueError(f"ingest.synthetic.backgrounds: {folder!r} is not a folder")
    paths = sorted(p for p in root.rglob("*") if p.is_file() and p.suffix.lower() in IMAGE_SUFFIXES)
    out = []
    for path in paths:
        rgb = _read(path)
        if rgb is not None:
            out.append(Photo(f"user:{path.relative_to(root).as_posix()}", rgb))
    if not out:
        raise ValueError(f"ingest.synthetic.backgrounds: no readable image ({', '.join(IMAGE_SUFFIXES)}) "
                         f"found in {folder!r}")
    return tuple(out)


def load_photos(backgrounds: str) -> tuple[Photo, ...]:
    """The user's folder when ``backgrounds`` is set, else the bundled set."""
    return user_photos(str(backgrounds)) if backgrounds else bundled_photos()


def pick_photo(rng: np.random.Generator, photos: tuple[Photo, ...]) -> Photo:
    """Half colour photos, half palette-mapped textures in the bundled set; uniform otherwise."""
    textures = [p for p in photos if "@" in p.name]
    others = [p for p in photos if "@" not in p.name]
    if textures and others:
        pool = textures if rng.random() < 0.5 else others
    else:
        pool = list(photos)
    return pool[int(rng.integers(len(pool)))]


def crop_photo(rng: np.random.Generator, photo: Photo, height: int, width: int,
               min_share: float = 0.35) -> np.ndarray:
    """A random crop of ``photo`` (aspect of the output, flipped / turned at random) as float32 RGB."""
    img = photo.rgb
    turns = int(rng.integers(4))
    img = np.rot90(img, turns)
    if rng.random() < 0.5:
        img = img[:, ::-1]
    ph, pw = img.shape[:2]
    aspect = width / height
    full_h = min(ph, pw / aspect)  # largest crop of the output's aspect
    ch = full_h * rng.uniform(min_share, 1.0)
    cw = ch * aspect
    y0 = rng.uniform(0, ph - ch)
    x0 = rng.uniform(0, pw - cw)
    # Affine crop + resize in one step (sub-pixel crop window; area-like when shrinking).
    sx, sy = width / cw, height / ch
    src = np.ascontiguousarray(img)
    if sx < 1:
        k = max(1, int(round(1 / sx)))
        src = cv2.blur(src, (k, k)) if k > 1 else src
    m = np.array([[sx, 0, -x0 * sx + 0.5 * (sx - 1)], [0, sy, -y0 * sy + 0.5 * (sy - 1)]])
    out = cv2.warpAffine(src, m, (width, height), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)
    return out.astype(np.float32)


#: A table crop needs this many SIFT keypoints per 128x128 of canvas (the frame sees a quarter
#: of the canvas): a blank sky or the smooth inside of a cup has no measurable camera motion.
MIN_KEYPOINTS_PER_128PX = 60
#: Crops tried before the most textured one is kept.
_CROP_TRIES = 8


def texture_keypoints(rgb: np.ndarray) -> int:
    """SIFT keypoints of a float or uint8 RGB image (the texture a homography can be fitted on)."""
    grey = cv2.cvtColor(np.clip(np.asarray(rgb, np.float32), 0, 255).astype(np.uint8), cv2.COLOR_RGB2GRAY)
    return len(cv2.SIFT_create().detect(grey, None))


def table_from_photo(rng: np.random.Generator, photos: tuple[Photo, ...], height: int,
                     width: int) -> tuple[np.ndarray, str]:
    """(float32 RGB table of ``height x width``, photo name), warm-tinted in 40 % of draws.

    A crop with fewer than :data:`MIN_KEYPOINTS_PER_128PX` SIFT keypoints per 128 x 128 pixels
    in the middle of the canvas (what the camera sees) is redrawn (another photo, another crop), up to 8 times; then the most textured is kept.
    """
    # The camera looks at the middle of the canvas (a quarter of it): count keypoints there.
    middle = (slice(height // 4, height - height // 4), slice(width // 4, width - width // 4))
    need = MIN_KEYPOINTS_PER_128PX * (height // 2) * (width // 2) / 128**2
    best = None
    for _ in range(_CROP_TRIES):
        photo = pick_photo(rng, photos)
        table = crop_photo(rng, photo, height, width)
        keypoints = texture_keypoints(table[middle])
        if best is None or keypoints > best[0]:
            best = (keypoints, photo, table)
        if keypoints >= need:
            break
    _, photo, table = best
    if rng.random() < 0.4:  # warm light / varnish: red up, blue down
        a = rng.uniform(0.08, 0.22)
        table *= np.array([1 + a, 1 + 0.3 * a, 1 - a], np.float32)
    return np.clip(table, 0, 255), photo.name


def background_kind(rgb: np.ndarray) -> str:
    """Kind of a table crop (uint8 or float RGB 0..255) by the rule in docs/design.md."""
    img = np.clip(np.asarray(rgb, np.float32) + 0.5, 0, 255).astype(np.uint8)
    lab = cv2.cvtColor(img.astype(np.float32) / 255.0, cv2.COLOR_RGB2Lab).reshape(-1, 3)
    chroma = float(np.hypot(lab[:, 1], lab[:, 2]).mean())
    if chroma < 10:
        return "neutral"
    hue = math.degrees(math.atan2(float(lab[:, 2].mean()), float(lab[:, 1].mean())))
    if 50 <= hue <= 80 and float(lab[:, 0].mean()) < 55 and chroma >= 14:
        return "wood"
    if float(skin_color_mask(img).mean()) >= 0.6:
        return "skin_toned"
    if -30 <= hue <= 100:
        return "warm"
    return "cool"
