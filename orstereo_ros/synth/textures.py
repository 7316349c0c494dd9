"""Layer textures: scikit-image sample photographs (recoloured, warped) and procedural patterns.

All textures are (h, w, 3) float32 RGB in [0, 1], lightly low-pass filtered so that
sub-pixel resampling in the right view stays faithful to the left view.
"""

from __future__ import annotations

import functools
import math

import cv2
import numpy as np

# Real photographs bundled with scikit-image (no network). `stereo_motorcycle` is excluded on
# purpose: it is the Middlebury 2014 scene we evaluate on.
PHOTO_NAMES: tuple[str, ...] = (
    'astronaut', 'coffee', 'chelsea', 'rocket', 'camera', 'brick', 'grass', 'gravel', 'text',
    'coins', 'page', 'moon', 'immunohistochemistry', 'hubble_deep_field', 'retina', 'clock',
    'cell', 'colorwheel', 'logo',
)
EXCLUDED_PHOTOS: frozenset[str] = frozenset({'stereo_motorcycle'})

# kind -> sampling weight
TEXTURE_WEIGHTS: dict[str, float] = {
    'photo': 0.45, 'noise': 0.2, 'stripes': 0.07, 'checker': 0.06, 'flat': 0.1,
    'repetitive': 0.12,
}
# The 'detail' scene preset's mix: a third of the layers carry fine 2-8 px detail.
DETAIL_TEXTURE_WEIGHTS: dict[str, float] = {
    'photo': 0.3, 'noise': 0.12, 'stripes': 0.05, 'checker': 0.04, 'flat': 0.06,
    'repetitive': 0.08, 'fine': 0.35,
}


@functools.cache
def photo_textures() -> tuple[np.ndarray, ...]:
    """Decode the available scikit-image photos once per process: (h, w, 3) float32 [0, 1]."""
    try:
        import skimage.data as skdata
    except ImportError:  # procedural textures only
        return ()
    out = []
    for name in PHOTO_NAMES:
        if name in EXCLUDED_PHOTOS:
            continue
        try:
            img = np.asarray(getattr(skdata, name)())
        except Exception:  # noqa: BLE001  (a sample that needs a download is skipped)
            continue
        if img.dtype == bool:
            img = img.astype(np.uint8) * 255
        if img.dtype != np.uint8:
            img = np.clip(img * (255.0 if img.max() <= 1.0 else 1.0), 0, 255).astype(np.uint8)
        if img.ndim == 2:
            img = np.repeat(img[:, :, None], 3, axis=2)
        img = img[:, :, :3]
        out.append(np.ascontiguousarray(img.astype(np.float32) / 255.0))
    return tuple(out)


def _loguniform(rng: np.random.Generator, lo: float, hi: float) -> float:
    return float(math.exp(rng.uniform(math.log(lo), math.log(hi))))


def random_colour(rng: np.random.Generator) -> np.ndarray:
    """(3,) float32 RGB in [0, 1]."""
    return rng.uniform(0.0, 1.0, 3).astype(np.float32)


def _two_tone(t: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Map a scalar field t in [0, 1] (h, w) to RGB between two random colours."""
    c0, c1 = random_colour(rng), random_colour(rng)
    return (c0[None, None, :] + t[:, :, None] * (c1 - c0)[None, None, :]).astype(np.float32)


def value_noise(rng: np.random.Generator, h: int, w: int, scale: float,
                octaves: int = 4) -> np.ndarray:
    """Multi-scale value noise, (h, w) float32 in [0, 1]; `scale` = coarsest cell size in px."""
    acc = np.zeros((h, w), np.float32)
    amp, total, cell = 1.0, 0.0, max(scale, 2.0)
    for _ in range(octaves):
        gh, gw = max(2, int(h / cell) + 2), max(2, int(w / cell) + 2)
        grid = rng.random((gh, gw), dtype=np.float32)
        acc += amp * cv2.resize(grid, (w, h), interpolation=cv2.INTER_CUBIC)
        total += amp
        amp *= rng.uniform(0.4, 0.8)
        cell /= 2.0
        if cell < 1.5:
            break
    acc /= total
    lo, hi = float(acc.min()), float(acc.max())
    return (acc - lo) / max(hi - lo, 1e-6)


def _coords(h: int, w: int, angle: float) -> np.ndarray:
    ys, xs = np.mgrid[0:h, 0:w].astype(np.float32)
    return xs * math.cos(angle) + ys * math.sin(angle)


def _recolour(img: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Random colour mixing around identity, gain and offset; optional grey tint."""
    if rng.random() < 0.3:
        grey = img.mean(axis=2, keepdims=True)
        return np.clip(grey * (0.5 + random_colour(rng)), 0.0, 1.0)
    mix = np.eye(3, dtype=np.float32) + rng.normal(0.0, 0.25, (3, 3)).astype(np.float32)
    out = img @ mix.T
    out = out * rng.uniform(0.6, 1.3) + rng.uniform(-0.2, 0.2, 3).astype(np.float32)
    return np.clip(out, 0.0, 1.0)


def photo_texture(rng: np.random.Generator, h: int, w: int, size_factor: float) -> np.ndarray:
    """A rotated, rescaled, recoloured crop of a scikit-image photo, (h, w, 3) float32."""
    photos = photo_textures()
    if not photos:
        return noise_texture(rng, h, w, size_factor)
    src = photos[int(rng.integers(len(photos)))]
    sh, sw = src.shape[:2]
    zoom = _loguniform(rng, 0.35, 2.5) * math.sqrt(max(size_factor, 1.0))
    angle = rng.uniform(0.0, 360.0)
    m = cv2.getRotationMatrix2D((sw / 2.0, sh / 2.0), angle, zoom)
    # Put a random source point at the texture centre.
    cx, cy = rng.uniform(0.2, 0.8) * sw, rng.uniform(0.2, 0.8) * sh
    px, py = m[:, :2] @ np.array([cx, cy]) + m[:, 2]
    m[:, 2] += np.array([w / 2.0 - px, h / 2.0 - py])
    interp = cv2.INTER_LINEAR if zoom >= 1.0 else cv2.INTER_AREA
    out = cv2.warpAffine(src, m, (w, h), flags=interp, borderMode=cv2.BORDER_REFLECT101)
    if rng.random() < 0.5:
        out = out[:, ::-1]
    return _recolour(np.ascontiguousarray(out), rng)


def noise_texture(rng: np.random.Generator, h: int, w: int, size_factor: float) -> np.ndarray:
    """Coloured multi-scale noise, (h, w, 3) float32."""
    scale = _loguniform(rng, 4.0, 120.0) * size_factor
    t = value_noise(rng, h, w, scale, octaves=int(rng.integers(2, 7)))
    if rng.random() < 0.5:  # independent noise per channel: colourful texture
        return np.stack([t, value_noise(rng, h, w, scale), value_noise(rng, h, w, scale)], 2)
    return _two_tone(t, rng)


def stripes_texture(rng: np.random.Generator, h: int, w: int, size_factor: float) -> np.ndarray:
    """Sine or square stripes at a random angle and period, (h, w, 3) float32."""
    period = _loguniform(rng, 3.0, 60.0) * size_factor
    u = _coords(h, w, rng.uniform(0.0, math.pi)) * (2.0 * math.pi / period)
    t = 0.5 + 0.5 * np.sin(u + rng.uniform(0.0, 2.0 * math.pi))
    if rng.random() < 0.5:
        t = (t > 0.5).astype(np.float32)
    return _two_tone(t.astype(np.float32), rng)


def checker_texture(rng: np.random.Generator, h: int, w: int, size_factor: float) -> np.ndarray:
    """Checkerboard at a random angle and cell size, (h, w, 3) float32."""
    cell = _loguniform(rng, 3.0, 50.0) * size_factor
    angle = rng.uniform(0.0, math.pi / 2.0)
    u = np.floor(_coords(h, w, angle) / cell)
    v = np.floor(_coords(h, w, angle + math.pi / 2.0) / cell)
    t = ((u + v) % 2.0).astype(np.float32)
    return _two_tone(t, rng)


def flat_texture(rng: np.random.Generator, h: int, w: int, size_factor: float) -> np.ndarray:
    """Nearly uniform colour (a textureless region), (h, w, 3) float32."""
    colour = random_colour(rng)
    out = np.empty((h, w, 3), np.float32)
    out[:] = colour
    if rng.random() < 0.5:  # a faint gradient, as under real lighting
        g = _coords(h, w, rng.uniform(0.0, 2.0 * math.pi))
        g = (g - g.min()) / max(float(np.ptp(g)), 1.0)
        out += (rng.uniform(-0.15, 0.15) * g)[:, :, None]
    return np.clip(out, 0.0, 1.0)


def repetitive_texture(rng: np.random.Generator, h: int, w: int,
                       size_factor: float) -> np.ndarray:
    """A small random tile repeated over the texture (ambiguous matches), (h, w, 3) float32."""
    ph = max(3, int(_loguniform(rng, 4.0, 48.0) * size_factor))
    pw = max(3, int(_loguniform(rng, 4.0, 48.0) * size_factor))
    kind = rng.random()
    if kind < 0.4:
        tile = photo_texture(rng, ph, pw, 1.0)
    elif kind < 0.8:
        tile = _two_tone(value_noise(rng, ph, pw, max(ph, pw) / 2.0), rng)
    else:  # dots / bricks: a disc on a background
        yy, xx = np.mgrid[0:ph, 0:pw].astype(np.float32)
        r = min(ph, pw) * rng.uniform(0.2, 0.45)
        t = (((yy - ph / 2.0) ** 2 + (xx - pw / 2.0) ** 2) < r * r).astype(np.float32)
        tile = _two_tone(t, rng)
    reps = (h // ph + 2, w // pw + 2, 1)
    out = np.tile(tile, reps)
    oy, ox = int(rng.integers(ph)), int(rng.integers(pw))
    return np.ascontiguousarray(out[oy:oy + h, ox:ox + w])


def fine_texture(rng: np.random.Generator, h: int, w: int, size_factor: float) -> np.ndarray:
    """High-frequency detail at 2-8 px whatever the image size (gravel, foliage, fabric, print):
    fine noise, a fine sine grating or woven cross-grating, or a coarser texture modulated by
    fine noise; (h, w, 3) float32. Detail a low-resolution pass cannot see."""
    k = rng.random()
    if k < 0.35:
        scale = _loguniform(rng, 2.0, 8.0)
        if rng.random() < 0.5:
            return np.stack([value_noise(rng, h, w, scale, 2) for _ in range(3)], 2)
        return _two_tone(value_noise(rng, h, w, scale, 2), rng)
    if k < 0.6:
        t = np.zeros((h, w), np.float32)
        for _ in range(int(rng.integers(1, 3))):
            u = _coords(h, w, rng.uniform(0.0, math.pi)) * (2.0 * math.pi
                                                             / _loguniform(rng, 3.0, 8.0))
            t += 0.5 + 0.5 * np.sin(u + rng.uniform(0.0, 2.0 * math.pi))
        return _two_tone(t / float(max(t.max(), 1e-6)), rng)
    base = (photo_texture if rng.random() < 0.6 else noise_texture)(rng, h, w, size_factor)
    fine = value_noise(rng, h, w, _loguniform(rng, 2.0, 6.0), 2)
    return np.clip(base * (1.0 + rng.uniform(0.4, 1.0) * (fine[:, :, None] - 0.5)), 0.0, 1.0)


TEXTURE_MAKERS = {
    'photo': photo_texture, 'noise': noise_texture, 'stripes': stripes_texture,
    'checker': checker_texture, 'flat': flat_texture, 'repetitive': repetitive_texture,
    'fine': fine_texture,
}


def random_texture(rng: np.random.Generator, h: int, w: int, size_factor: float = 1.0,
                   weights: dict[str, float] | None = None) -> np.ndarray:
    """Sample a texture kind by weight and make an (h, w, 3) float32 RGB texture in [0, 1].

    Args:
        size_factor: image size relative to a 256-px reference; pattern periods scale with it.
        weights: kind -> weight (defaults to TEXTURE_WEIGHTS).
    """
    weights = weights or TEXTURE_WEIGHTS
    kinds = list(weights)
    p = np.array([weights[k] for k in kinds], np.float64)
    kind = kinds[int(rng.choice(len(kinds), p=p / p.sum()))]
    tex = TEXTURE_MAKERS[kind](rng, h, w, size_factor)
    if kind != 'flat' and rng.random() < 0.3:  # smooth illumination / albedo variation
        shade = value_noise(rng, h, w, _loguniform(rng, 20.0, 200.0) * size_factor, 2)
        tex = tex * (1.0 - 0.5 * rng.random() * shade[:, :, None])
    # Band-limit (anti-alias) so that sub-pixel resampling is faithful.
    tex = cv2.GaussianBlur(tex.astype(np.float32), (0, 0), 0.6)
    return np.clip(tex, 0.0, 1.0)
