"""Layered synthetic stereo renderer: textured planar layers, exact GT in both views.

A scene is a back-to-front stack of layers (a background plane, then polygons, ellipses, thin
bars, wires and random blobs). Each layer is a texture and an alpha mask in left-view
coordinates plus a planar disparity field d = a + b·x + c·y (left-view pixels, positive,
x_right = x_left - d). The left view paints each layer at its own pixels; the right view paints
each layer at x_r = x_l - d, solving the plane for the right view,
d_r(x_r, y) = (a + b·x_r + c·y) / (1 - b), and sampling mask and texture at x_l = x_r + d_r
(cv2.remap: bicubic texture, bilinear alpha, nearest-pixel coverage), so disparities are real
valued and both views agree to sub-pixel accuracy. Painting is back to front with a disparity
test (a layer covers a pixel only where it is nearer, i.e. its disparity is larger), which
makes the result a true rendering of planar 3-D patches: occlusion order and disparity always
agree, even where slanted layers interpenetrate.

SCENE_PRESETS names scene recipes: 'default' (RenderConfig(), what every existing seed, cache and
validation set was rendered with) and 'detail', which adds the fine full-resolution structure a
low-resolution pass loses (what phase 2 must recover): cables, lattices and trusses of 1-3 px
bars, clusters of small specks, a fine 2-8 px texture, more and stronger slant, beside the usual
large surfaces. Thin widths and fine periods are in pixels whatever the image size.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field, replace

import cv2
import numpy as np

from orstereo_ros.errors import ConfigError
from orstereo_ros.synth.occlusion import occlusion_from_disparities, out_of_view_mask
from orstereo_ros.synth.photometric import PhotometricConfig, augment_pair, to_uint8
from orstereo_ros.synth.textures import (
    DETAIL_TEXTURE_WEIGHTS,
    TEXTURE_MAKERS,
    TEXTURE_WEIGHTS,
    random_texture,
    value_noise,
)

SHAPE_WEIGHTS: dict[str, float] = {
    'polygon': 0.25, 'ellipse': 0.2, 'bar': 0.17, 'wire': 0.13, 'blob': 0.15, 'star': 0.1,
}
THIN_KINDS: tuple[str, ...] = ('cable', 'lattice', 'truss', 'specks')  # see _thin_mask
SHAPE_KINDS: frozenset[str] = frozenset(SHAPE_WEIGHTS) | frozenset(THIN_KINDS)
DETAIL_SHAPE_WEIGHTS: dict[str, float] = {
    'polygon': 0.12, 'ellipse': 0.08, 'bar': 0.08, 'wire': 0.06, 'blob': 0.08, 'star': 0.04,
    'cable': 0.16, 'lattice': 0.16, 'truss': 0.1, 'specks': 0.12,
}
_SHIFT = 4  # cv2 drawing sub-pixel bits: vertices at 1/16 px
_ONE = 1 << _SHIFT


@dataclass(frozen=True)
class RenderConfig:
    """Scene and augmentation settings of `render_pair`.

    The scene's disparity range is sampled per call: dmax = max_disparity * U(disparity_fraction);
    the background plane lies in [0, background_fraction_max * dmax] (its lowest value drawn from
    background_fraction), shapes lie in [0, dmax], and with probability front_at_max the
    nearest shape reaches 0.9-1.0 x dmax. A layer's plane is fronto-parallel with probability
    fronto_probability, else slanted by up to max_slope_x / max_slope_y px per px and by at
    most slant_span * dmax across its box.
    """

    num_shapes: tuple[int, int] = (5, 20)
    disparity_fraction: tuple[float, float] = (0.3, 1.0)
    background_fraction: tuple[float, float] = (0.0, 0.3)
    background_fraction_max: float = 0.45
    front_at_max: float = 0.6
    max_slope_x: float = 0.3  # |b| bound: right-view stretch 1/(1-b) stays in [0.77, 1.43]
    max_slope_y: float = 1.0
    hole_probability: float = 0.15
    fronto_probability: float = 0.3
    slant_span: float = 0.5
    shape_weights: dict[str, float] = field(default_factory=lambda: dict(SHAPE_WEIGHTS))
    texture_weights: dict[str, float] = field(default_factory=lambda: dict(TEXTURE_WEIGHTS))
    photometric: PhotometricConfig | None = field(default_factory=PhotometricConfig)

    def __post_init__(self) -> None:
        lo, hi = self.num_shapes
        if lo < 0 or hi < lo:
            raise ConfigError(f'num_shapes must be 0 <= lo <= hi, got {self.num_shapes}')
        flo, fhi = self.disparity_fraction
        if not 0.0 < flo <= fhi <= 1.0:
            msg = f'disparity_fraction must satisfy 0 < lo <= hi <= 1, got {(flo, fhi)}'
            raise ConfigError(msg)
        if not 0.0 <= self.max_slope_x < 0.9:
            raise ConfigError(f'max_slope_x must be in [0, 0.9), got {self.max_slope_x}')
        if not 0.0 <= self.fronto_probability <= 1.0 or not self.slant_span > 0.0:
            raise ConfigError('fronto_probability must be in [0, 1] and slant_span > 0, got '
                              f'{self.fronto_probability}, {self.slant_span}')
        for what, weights, known in (('shape', self.shape_weights, SHAPE_KINDS),
                                     ('texture', self.texture_weights, set(TEXTURE_MAKERS))):
            if not set(weights) <= known or min(weights.values(), default=-1.0) < 0.0:
                raise ConfigError(f'{what}_weights must map kinds of {sorted(known)} to weights '
                                  f'>= 0, got {weights}')


SCENE_PRESETS: dict[str, RenderConfig] = {
    'default': RenderConfig(),
    'detail': RenderConfig(num_shapes=(8, 28), background_fraction_max=0.6, max_slope_x=0.45,
                           max_slope_y=1.5, fronto_probability=0.1, slant_span=1.5,
                           shape_weights=dict(DETAIL_SHAPE_WEIGHTS),
                           texture_weights=dict(DETAIL_TEXTURE_WEIGHTS)),
}


def scene_config(scene: str = 'default', **changes: object) -> RenderConfig:
    """The RenderConfig of a named scene preset (SCENE_PRESETS), with fields replaced (its
    weight tables copied, so the presets stay as they are)."""
    if scene not in SCENE_PRESETS:
        raise ConfigError(f'scene must be one of {sorted(SCENE_PRESETS)}, got {scene!r}')
    preset = SCENE_PRESETS[scene]
    return replace(preset, **{'shape_weights': dict(preset.shape_weights),
                              'texture_weights': dict(preset.texture_weights), **changes})


@dataclass
class Layer:
    """One planar textured layer, in left-view coordinates.

    Attributes:
        x0, y0: full-image left-view position of the layer's top-left pixel.
        texture: (h, w, 3) float32 RGB in [0, 1].
        mask: (h, w) float32 alpha in [0, 1] (>= 0.5 = covered), or None for full coverage.
        plane: (a, b, c) with d = a + b·x + c·y in full-image left-view pixels.
    """

    x0: int
    y0: int
    texture: np.ndarray
    mask: np.ndarray | None
    plane: tuple[float, float, float]


@dataclass
class SyntheticPair:
    """A rendered stereo pair with exact ground truth.

    Attributes:
        left, right: (H, W, 3) uint8 RGB.
        disp_left, disp_right: (H, W) float32 px, positive, x_right = x_left - d; disp_right
            is indexed by right-view pixels.
        occlusion: (H, W) bool, True = left pixel occluded in the right view or out of view
            (see synth.occlusion).
        out_of_view: (H, W) bool, True = left pixel whose match leaves the right image
            (a subset of occlusion).
        valid: (H, W) bool, GT defined (all True for rendered scenes).
        max_disparity: the disparity range sampled for this pair (px).
    """

    left: np.ndarray
    right: np.ndarray
    disp_left: np.ndarray
    disp_right: np.ndarray
    occlusion: np.ndarray
    out_of_view: np.ndarray
    valid: np.ndarray
    max_disparity: float


def _composite(img: np.ndarray, zbuf: np.ndarray, disp: np.ndarray, alpha: np.ndarray | None,
               cover: np.ndarray | None, tex: np.ndarray) -> None:
    """Paint a layer over img/zbuf in place where it is nearer (larger disparity).

    Colour blends with the soft `alpha` (anti-aliased edges); the GT disparity takes the layer
    where `cover` (hard coverage) is set.
    """
    front = disp > zbuf
    if alpha is None:
        img[front] = tex[front]
        zbuf[front] = disp[front]
        return
    a = np.where(front, alpha, 0.0).astype(np.float32)
    img += a[:, :, None] * (tex - img)
    solid = front & cover
    zbuf[solid] = disp[solid]


def _plane_range(layer: Layer) -> tuple[float, float]:
    """Min and max of the layer's plane over its bounding box (at the corners)."""
    a, b, c = layer.plane
    h, w = layer.texture.shape[:2]
    xs = (layer.x0, layer.x0 + w - 1)
    ys = (layer.y0, layer.y0 + h - 1)
    vals = [a + b * x + c * y for x in xs for y in ys]
    return min(vals), max(vals)


def render_layers(layers: Sequence[Layer], height: int, width: int
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Render layers (back to front) into both views.

    Returns:
        left, right: (H, W, 3) float32 RGB in [0, 1]; disp_left, disp_right: (H, W) float32 px
        (-inf where no layer covers a pixel; a full background layer avoids that).
    """
    views = []
    for right_view in (False, True):
        img = np.zeros((height, width, 3), np.float32)
        zbuf = np.full((height, width), -np.inf, np.float32)
        for layer in layers:
            a, b, c = layer.plane
            h, w = layer.texture.shape[:2]
            ya, yb = max(layer.y0, 0), min(layer.y0 + h, height)
            if right_view:
                dlo, dhi = _plane_range(layer)
                xa = max(0, math.floor(layer.x0 - dhi) - 1)
                xb = min(width, math.ceil(layer.x0 + w - 1 - dlo) + 2)
            else:
                xa, xb = max(layer.x0, 0), min(layer.x0 + w, width)
            if ya >= yb or xa >= xb:
                continue
            xs = np.arange(xa, xb, dtype=np.float64)[None, :]
            ys = np.arange(ya, yb, dtype=np.float64)[:, None]
            if right_view:
                d = (a + b * xs + c * ys) / (1.0 - b)
                map_x = (xs + d - layer.x0).astype(np.float32)
                map_y = np.ascontiguousarray(
                    np.broadcast_to((ys - layer.y0).astype(np.float32), map_x.shape))
                tex = cv2.remap(layer.texture, map_x, map_y, cv2.INTER_CUBIC,
                                borderMode=cv2.BORDER_REPLICATE)
                alpha = cover = None
                if layer.mask is not None:
                    alpha = cv2.remap(layer.mask, map_x, map_y, cv2.INTER_LINEAR,
                                      borderMode=cv2.BORDER_CONSTANT, borderValue=0.0)
                    # Hard coverage from the nearest left pixel (cvRound, like the occlusion
                    # rule's np.rint), so both views' GT agree pixel for pixel at edges.
                    cover = cv2.remap(layer.mask, map_x, map_y, cv2.INTER_NEAREST,
                                      borderMode=cv2.BORDER_CONSTANT, borderValue=0.0) >= 0.5
            else:
                d = a + b * xs + c * ys
                sl = (slice(ya - layer.y0, yb - layer.y0), slice(xa - layer.x0, xb - layer.x0))
                tex = layer.texture[sl]
                alpha = None if layer.mask is None else layer.mask[sl]
                cover = None if alpha is None else alpha >= 0.5
            _composite(img[ya:yb, xa:xb], zbuf[ya:yb, xa:xb], d.astype(np.float32), alpha, cover,
                       tex)
        views.append((img, zbuf))
    (left, disp_left), (right, disp_right) = views
    return left, right, disp_left, disp_right


def _loguniform(rng: np.random.Generator, lo: float, hi: float) -> float:
    return float(math.exp(rng.uniform(math.log(lo), math.log(hi))))


def _fit_plane(rng: np.random.Generator, base: float, xc: float, yc: float, half_w: float,
               half_h: float, lo: float, hi: float, config: RenderConfig,
               dmax: float) -> tuple[float, float, float]:
    """Random plane through (xc, yc) near `base`, kept inside [lo, hi] over the box."""
    span_max = config.slant_span * dmax
    bx = rng.uniform(-1.0, 1.0) * min(config.max_slope_x, span_max / max(2.0 * half_w, 1.0))
    cy = rng.uniform(-1.0, 1.0) * min(config.max_slope_y, span_max / max(2.0 * half_h, 1.0))
    if rng.random() < config.fronto_probability:  # fronto-parallel layers are common
        bx, cy = 0.0, 0.0
    span = abs(bx) * half_w + abs(cy) * half_h
    room = (hi - lo) / 2.0
    if span > room > 0:
        bx, cy, span = bx * room / span, cy * room / span, room
    centre = float(np.clip(base, lo + span, hi - span))
    return centre - bx * xc - cy * yc, bx, cy


def _shape_mask(rng: np.random.Generator, kind: str, size: float, config: RenderConfig
                ) -> np.ndarray:
    """Rasterize one shape centred in its own box: (h, w) float32 alpha (anti-aliased)."""
    if kind in THIN_KINDS:
        return _thin_mask(rng, kind, size)
    if kind in ('bar', 'wire'):
        length = size * _loguniform(rng, 0.3, 1.6)
        if kind == 'bar':
            thick = _loguniform(rng, 1.0, max(1.5, 0.05 * size))
        else:
            thick = _loguniform(rng, 1.0, max(1.2, 1.0 + size / 300.0))
        half = length / 2.0 + thick + 3.0
        box = int(math.ceil(2 * half))
        mask = np.zeros((box, box), np.uint8)
        centre = np.array([box / 2.0, box / 2.0])
        angle = rng.uniform(0.0, math.pi)
        direction = np.array([math.cos(angle), math.sin(angle)])
        if kind == 'bar':
            normal = np.array([-direction[1], direction[0]])
            p = [centre + sa * direction * length / 2.0 + sb * normal * thick / 2.0
                 for sa, sb in ((-1, -1), (1, -1), (1, 1), (-1, 1))]
            pts = np.round(np.array(p) * _ONE).astype(np.int32)
            cv2.fillPoly(mask, [pts], 255, cv2.LINE_AA, _SHIFT)
        else:  # a gently curving wire: a few points along a bent line
            n = int(rng.integers(3, 7))
            t = np.linspace(-0.5, 0.5, n)[:, None] * length
            normal = np.array([-direction[1], direction[0]])
            bend = rng.normal(0.0, 0.06 * length) * (1.0 - (2.0 * t / length) ** 2)
            p = centre + t * direction + bend * normal
            pts = np.round(p * _ONE).astype(np.int32)
            cv2.polylines(mask, [pts], False, 255, max(1, int(round(thick))), cv2.LINE_AA, _SHIFT)
        return mask.astype(np.float32) / 255.0
    r = size * _loguniform(rng, 0.03, 0.45)
    box = int(math.ceil(2 * r)) + 6
    centre = np.array([box / 2.0, box / 2.0])
    mask = np.zeros((box, box), np.uint8)
    if kind == 'ellipse':
        axes = (int(r * _ONE), int(r * rng.uniform(0.25, 1.0) * _ONE))
        c = tuple(int(v * _ONE) for v in centre)
        cv2.ellipse(mask, c, axes, rng.uniform(0, 360), 0, 360, 255, -1, cv2.LINE_AA, _SHIFT)
    elif kind in ('polygon', 'star'):
        n = int(rng.integers(3, 9)) if kind == 'polygon' else int(rng.integers(5, 14))
        ang = np.sort(rng.uniform(0.0, 2.0 * math.pi, n))
        rad = r * (rng.uniform(0.6, 1.0, n) if kind == 'polygon' else rng.uniform(0.2, 1.0, n))
        p = centre + np.stack([np.cos(ang), np.sin(ang)], 1) * rad[:, None]
        cv2.fillPoly(mask, [np.round(p * _ONE).astype(np.int32)], 255, cv2.LINE_AA, _SHIFT)
    else:  # blob: thresholded smooth noise under a radial window
        yy, xx = np.mgrid[0:box, 0:box].astype(np.float32)
        rr = np.sqrt((xx - centre[0]) ** 2 + (yy - centre[1]) ** 2) / r
        field_ = value_noise(rng, box, box, max(r / 2.0, 2.0), octaves=3) * (1.0 - rr)
        soft = np.clip((field_ - 0.25) * max(r, 4.0) / 4.0 + 0.5, 0.0, 1.0)
        return soft.astype(np.float32)
    alpha = mask.astype(np.float32) / 255.0
    if kind != 'blob' and rng.random() < config.hole_probability:  # a hole to see through
        hole = np.zeros_like(mask)
        hc = tuple(int(v * _ONE) for v in centre + rng.uniform(-0.2, 0.2, 2) * r)
        ha = (int(r * rng.uniform(0.2, 0.5) * _ONE), int(r * rng.uniform(0.2, 0.5) * _ONE))
        cv2.ellipse(hole, hc, ha, rng.uniform(0, 360), 0, 360, 255, -1, cv2.LINE_AA, _SHIFT)
        alpha *= 1.0 - hole.astype(np.float32) / 255.0
    return alpha


def _line_px(rng: np.random.Generator) -> int:
    """Width of a thin bar: 1-3 px whatever the image size (full-resolution detail)."""
    return int(rng.integers(1, 4))


def _draw(mask: np.ndarray, pts: np.ndarray, thick: int, closed: bool = False) -> None:
    """Anti-aliased polyline through (n, 2) float points (sub-pixel vertices)."""
    cv2.polylines(mask, [np.round(pts * _ONE).astype(np.int32)], closed, 255, thick,
                  cv2.LINE_AA, _SHIFT)


def _thin_mask(rng: np.random.Generator, kind: str, size: float) -> np.ndarray:
    """Thin structures of the 'detail' preset: (h, w) float32 alpha cropped to its content.

    cable: 1-3 parallel sagging cables across much of the image; lattice: a rotated panel of
    bars (grating or railing), a grid or a diagonal mesh (a fence), often framed; truss: two
    chords joined by zigzag struts (a bridge truss, a crane jib); specks: a cluster of small
    discs (1.5-6 px radius: leaves, gravel, rivets). All bars are 1-3 px (chords up to 4).
    """
    angle = rng.uniform(0.0, math.pi)
    u = np.array([math.cos(angle), math.sin(angle)])
    n = np.array([-u[1], u[0]])
    if kind == 'cable':
        length = size * _loguniform(rng, 0.5, 1.6)
        t = np.linspace(-0.5, 0.5, 33)[:, None]
        sag = rng.uniform(-0.12, 0.12) * length * (1.0 - 4.0 * t ** 2)
        count, gap = int(rng.integers(1, 4)), rng.uniform(3.0, 12.0)
        box = int(math.ceil(length + 2.0 * (abs(sag).max() + count * gap))) + 8
        mask = np.zeros((box, box), np.uint8)
        for i in range(count):
            _draw(mask, box / 2.0 + t * length * u + (sag + i * gap) * n, _line_px(rng))
    elif kind == 'lattice':
        half = np.array([size * _loguniform(rng, 0.1, 0.6), size * _loguniform(rng, 0.1, 0.6)])
        reach = float(np.hypot(*half))
        box = int(math.ceil(2.0 * reach)) + 8
        c = np.full(2, box / 2.0)
        corners = np.array([c + sa * half[0] * u + sb * half[1] * n
                            for sa, sb in ((-1, -1), (1, -1), (1, 1), (-1, 1))])
        tilt = math.pi / 4.0 if rng.random() < 0.3 else 0.0  # diagonal mesh
        lines = np.zeros((box, box), np.uint8)
        for k in range(1 if rng.random() < 0.4 else 2):  # bars only, or a grid
            a = angle + tilt + k * math.pi / 2.0
            d, e = np.array([math.cos(a), math.sin(a)]), np.array([-math.sin(a), math.cos(a)])
            pitch, thick = _loguniform(rng, 4.0, 24.0), _line_px(rng)
            for off in np.arange(-reach + rng.uniform(0.0, pitch), reach, pitch):
                _draw(lines, np.array([c + off * e - reach * d, c + off * e + reach * d]), thick)
        panel = np.zeros_like(lines)
        cv2.fillPoly(panel, [np.round(corners * _ONE).astype(np.int32)], 255, cv2.LINE_AA,
                     _SHIFT)
        mask = (lines.astype(np.uint16) * panel // 255).astype(np.uint8)
        if rng.random() < 0.6:  # a frame
            _draw(mask, corners, _line_px(rng) + int(rng.integers(0, 2)), closed=True)
    elif kind == 'truss':
        length = size * _loguniform(rng, 0.3, 1.2)
        depth = _loguniform(rng, 6.0, max(8.0, 0.2 * length))
        panels = max(2, int(round(length / (depth * rng.uniform(0.7, 1.6)))))
        box = int(math.ceil(length + depth)) + 8
        c = np.full(2, box / 2.0)
        mask = np.zeros((box, box), np.uint8)
        t = np.linspace(-0.5, 0.5, panels + 1)[:, None] * length
        top, bottom = c + t * u - depth / 2.0 * n, c + t * u + depth / 2.0 * n
        chord = _line_px(rng) + int(rng.integers(0, 2))
        _draw(mask, top[[0, -1]], chord)
        _draw(mask, bottom[[0, -1]], chord)
        zig = np.where((np.arange(panels + 1) % 2 == 0)[:, None], top, bottom)
        strut = _line_px(rng)
        _draw(mask, zig, strut)
        if rng.random() < 0.5:  # verticals too (a Pratt / Warren-with-verticals truss)
            for p, q in zip(top, bottom, strict=True):
                _draw(mask, np.array([p, q]), strut)
    else:  # specks
        spread = size * _loguniform(rng, 0.04, 0.25)
        box = int(math.ceil(2.0 * spread)) + 20
        mask = np.zeros((box, box), np.uint8)
        for _ in range(int(rng.integers(4, 21))):
            pos = box / 2.0 + rng.uniform(-spread, spread, 2)
            r = _loguniform(rng, 1.5, 6.0)
            axes = (int(r * _ONE), int(r * rng.uniform(0.4, 1.0) * _ONE))
            cv2.ellipse(mask, tuple(int(v * _ONE) for v in pos), axes, rng.uniform(0, 360), 0,
                        360, 255, -1, cv2.LINE_AA, _SHIFT)
    x, y, w, h = cv2.boundingRect(mask)
    if w == 0:  # nothing landed in the box
        return np.zeros((1, 1), np.float32)
    return mask[y:y + h, x:x + w].astype(np.float32) / 255.0


def sample_layers(rng: np.random.Generator, height: int, width: int, dmax: float,
                  config: RenderConfig) -> list[Layer]:
    """Random scene: a background plane then shapes, back to front (increasing disparity)."""
    size = float(min(height, width))
    sf = size / 256.0
    # Background: a plane covering every right-view ray, x_l in [0, W - 1 + its max disparity].
    bg_hi = config.background_fraction_max * dmax
    bg_width = width + int(math.ceil(bg_hi)) + 3
    base = rng.uniform(*config.background_fraction) * dmax
    plane = _fit_plane(rng, base, bg_width / 2.0, height / 2.0, bg_width / 2.0, height / 2.0,
                       0.0, bg_hi, config, dmax)
    layers = [Layer(0, 0, random_texture(rng, height, bg_width, sf, config.texture_weights),
                    None, plane)]
    n = int(rng.integers(config.num_shapes[0], config.num_shapes[1] + 1))
    bases = np.sort(rng.uniform(0.05, 1.0, n)) * dmax
    if n and rng.random() < config.front_at_max:
        bases[-1] = rng.uniform(0.9, 1.0) * dmax
    kinds = list(config.shape_weights)
    p = np.array([config.shape_weights[k] for k in kinds], np.float64)
    p /= p.sum()
    for base in bases:
        kind = kinds[int(rng.choice(len(kinds), p=p))]
        mask = _shape_mask(rng, kind, size, config)
        h, w = mask.shape
        # Centre anywhere its right-view image can land inside the frame.
        xc = rng.uniform(-0.1 * width, width + base)
        yc = rng.uniform(-0.1 * height, 1.1 * height)
        x0, y0 = int(round(xc - w / 2.0)), int(round(yc - h / 2.0))
        if y0 >= height or y0 + h <= 0:
            continue
        plane = _fit_plane(rng, float(base), x0 + w / 2.0, y0 + h / 2.0, w / 2.0, h / 2.0,
                           0.0, dmax, config, dmax)
        tex = random_texture(rng, h, w, sf, config.texture_weights)
        layers.append(Layer(x0, y0, tex, mask, plane))
    return layers


def render_pair(seed: int, height: int, width: int, max_disparity: float,
                config: RenderConfig | None = None) -> SyntheticPair:
    """Render a random layered stereo pair, deterministic in `seed`.

    Args:
        seed: seeds np.random.default_rng; the same seed, size and config give the same pair.
        height, width: image size in px (any size, e.g. 4112x3008).
        max_disparity: upper bound of the disparity range (px); the pair's own range is
            max_disparity * U(config.disparity_fraction).
        config: scene and photometric settings (RenderConfig() when None).

    Returns:
        SyntheticPair with uint8 images and exact float32 GT (see SyntheticPair).
    """
    config = config or RenderConfig()
    if height < 8 or width < 8:
        raise ConfigError(f'image size must be at least 8x8, got {height}x{width}')
    if not max_disparity > 0:
        raise ConfigError(f'max_disparity must be > 0, got {max_disparity}')
    rng = np.random.default_rng(seed)
    dmax = float(max_disparity) * rng.uniform(*config.disparity_fraction)
    layers = sample_layers(rng, height, width, dmax, config)
    left_f, right_f, disp_left, disp_right = render_layers(layers, height, width)
    if config.photometric is None:
        left, right = to_uint8(left_f), to_uint8(right_f)
    else:
        left, right = augment_pair(left_f, right_f, rng, config.photometric, min(height, width)
                                   / 256.0)
    occlusion = occlusion_from_disparities(disp_left, disp_right)
    return SyntheticPair(
        left=left, right=right, disp_left=disp_left, disp_right=disp_right,
        occlusion=occlusion, out_of_view=out_of_view_mask(disp_left),
        valid=np.isfinite(disp_left), max_disparity=dmax)
