"""Flat pictures of potential fields: slices as heat maps with contour lines, profiles f(r) as plots.

The field of a constraint is f(r(P, C) / R) (paper eq. 2 with the metrics of section 3): the
fraction of the offset by which P moves, 1 on the constraint, 0 from distance R on. It is read
off the deformer itself (|displacement| / |offset|), so the pictures show what the core computes.
The images are numpy arrays; text and lines are drawn with Pillow (imported when used).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from ..errors import InputError, require

__all__ = ["slice_field", "colormap", "heatmap", "profile_plot", "label", "grid", "RED", "BLUE"]

#: Colors (RGB 0-255) of the constraint and of the boundary of its region of influence
#: (those of :data:`metadeform.viz.COLORS`).
RED = (217, 26, 26)
BLUE = (115, 158, 242)

_STOPS = np.array([0.0, 0.3, 0.65, 1.0])
_COLORS = np.array([[40, 20, 100], [170, 40, 120], [245, 140, 50], [255, 240, 170]], dtype=np.float64)


def _pil() -> Any:
    return require("PIL", "metadeform.gallery (figure pictures)", "pip install 'metadeform[render]'")


def _plane(normal: Sequence[float]) -> tuple[np.ndarray, np.ndarray]:
    n = np.asarray(normal, dtype=np.float64)
    n = n / np.linalg.norm(n)
    helper = np.array([0.0, 1.0, 0.0]) if abs(n[1]) < 0.9 else np.array([1.0, 0.0, 0.0])
    u = np.cross(helper, n)
    u /= np.linalg.norm(u)
    return u, np.cross(n, u)


def slice_field(
    entry: dict, normal: Sequence[float] = (0.0, 0.0, 1.0), half: float | None = None, n: int = 201
) -> tuple[np.ndarray, np.ndarray]:
    """The field f of one constraint on a square slice through its centre.

    Parameters
    ----------
    entry : dict
        A spec entry with a ``center`` (a point constraint) and a nonzero ``offset``.
    normal : (3,) array_like
        Normal of the slice's plane.
    half : float, optional
        Half the side of the square, world units (default 1.5 R).
    n : int
        Samples along each side.

    Returns
    -------
    field : (n, n) float64 ndarray
        f at each sample, row 0 at the top (+v), column 0 at the left (-u).
    points : (n, n, 3) float64 ndarray
        The samples, world units.
    """
    from ..deformer import Deformer

    if "center" not in entry or not np.any(entry.get("offset", [0, 0, 0])):
        raise InputError("entry: expected a constraint with a 'center' and a nonzero 'offset'")
    d = Deformer.from_spec({"constraints": [entry]})
    c = np.asarray(entry["center"], dtype=np.float64)
    radius = float(entry.get("radius") or max(entry["radii"]))
    half = 1.5 * radius if half is None else float(half)
    u, v = _plane(normal)
    s = np.linspace(-half, half, n)
    pts = c + s[None, :, None] * u + s[::-1][:, None, None] * v
    disp = d.displacement(pts.reshape(-1, 3))
    field = np.linalg.norm(disp, axis=1) / np.linalg.norm(entry["offset"])
    return field.reshape(n, n), pts


def colormap(values: np.ndarray) -> np.ndarray:
    """Heat colors of values in [0, 1] (dark violet at 0, pale yellow at 1), ``(..., 3)`` floats in [0, 1]."""
    f = np.clip(np.asarray(values, dtype=np.float64), 0.0, 1.0)
    return np.stack([np.interp(f, _STOPS, _COLORS[:, k]) for k in range(3)], axis=-1) / 255.0


def heatmap(field: np.ndarray, levels: int = 10, center: bool = True) -> np.ndarray:
    """A field in [0, 1] as a heat map with contour lines.

    Parameters
    ----------
    field : (H, W) float ndarray
    levels : int
        Contour lines at 1/levels, 2/levels, ... (dark); the boundary of the support (f > 0) in
        :data:`BLUE`; where f = 0, white.
    center : bool
        Mark the centre pixel (the constraint) in :data:`RED`.

    Returns
    -------
    (H, W, 3) uint8 ndarray
    """
    f = np.clip(np.asarray(field, dtype=np.float64), 0.0, 1.0)
    rgb = colormap(f) * 255.0
    rgb[f <= 0] = 255.0
    band = np.floor(f * levels - 1e-9).astype(np.int64)
    edge = np.zeros(f.shape, dtype=bool)
    edge[:-1] |= band[:-1] != band[1:]
    edge[:, :-1] |= band[:, :-1] != band[:, 1:]
    rgb[edge & (f > 0)] = (20, 20, 20)
    support = f > 0
    rim = np.zeros(f.shape, dtype=bool)
    rim[:-1] |= support[:-1] != support[1:]
    rim[:, :-1] |= support[:, :-1] != support[:, 1:]
    for shift in ((0, 1), (1, 0)):  # two pixels wide
        rim |= np.roll(rim, shift, axis=(0, 1))
    rgb[rim] = BLUE
    if center:
        h, w = f.shape
        r = max(2, min(h, w) // 60)
        rgb[h // 2 - r : h // 2 + r + 1, w // 2 - r : w // 2 + r + 1] = RED
    return rgb.astype(np.uint8)


def label(image: np.ndarray, text: str, size: int = 14, pad: int = 4) -> np.ndarray:
    """The image with a white band on top holding ``text`` (black)."""
    pil = _pil()
    from PIL import ImageDraw, ImageFont

    img = np.asarray(image, dtype=np.uint8)
    band = size + 2 * pad
    out = np.full((img.shape[0] + band, img.shape[1], 3), 255, dtype=np.uint8)
    out[band:] = img
    canvas = pil.Image.fromarray(out)
    ImageDraw.Draw(canvas).text((pad, pad), text, fill=(0, 0, 0), font=ImageFont.load_default(size=size))
    return np.asarray(canvas)


def grid(images: Sequence[np.ndarray], cols: int, gap: int = 8) -> np.ndarray:
    """Images of one size in rows of ``cols``, on white, ``gap`` pixels apart."""
    if not images:
        raise InputError("images: expected at least one image")
    h, w = images[0].shape[:2]
    rows = -(-len(images) // cols)
    out = np.full((rows * h + (rows - 1) * gap, cols * w + (cols - 1) * gap, 3), 255, dtype=np.uint8)
    for k, im in enumerate(images):
        if im.shape[:2] != (h, w):
            raise InputError(f"images[{k}]: expected {h}x{w}, got {im.shape[0]}x{im.shape[1]}")
        r, c = divmod(k, cols)
        out[r * (h + gap) : r * (h + gap) + h, c * (w + gap) : c * (w + gap) + w] = im
    return out


def profile_plot(entry: dict, width: int = 360, height: int = 300) -> np.ndarray:
    """A plot of the profile f(r) of a constraint's potential, r from 0 to 1.15 R.

    The curve is read off the deformer along the offset's direction from the centre of a point
    constraint; the plateau R_U and the radius R are marked.

    Parameters
    ----------
    entry : dict
        A point constraint's spec entry (with ``radius``).
    width, height : int
        Pixels.

    Returns
    -------
    (height, width, 3) uint8 ndarray
    """
    from ..deformer import Deformer

    pil = _pil()
    from PIL import ImageDraw, ImageFont

    d = Deformer.from_spec({"constraints": [entry]})
    radius = float(entry["radius"])
    plateau = float(entry.get("plateau", 0.0) or 0.0)
    off = np.asarray(entry["offset"], dtype=np.float64)
    direction = off / np.linalg.norm(off)
    r = np.linspace(0.0, 1.15 * radius, 400)
    pts = np.asarray(entry["center"], dtype=np.float64) + r[:, None] * direction
    f = np.linalg.norm(d.displacement(pts), axis=1) / np.linalg.norm(off)
    canvas = pil.Image.new("RGB", (width, height), (255, 255, 255))
    draw = ImageDraw.Draw(canvas)
    font = ImageFont.load_default(size=13)
    left, right, top, bottom = 44, width - 14, 28, height - 36

    def xy(rr: np.ndarray, ff: np.ndarray) -> list[tuple[float, float]]:
        x = left + (right - left) * rr / (1.15 * radius)
        y = bottom - (bottom - top) * ff
        return list(zip(x.tolist(), y.tolist()))

    draw.line([(left, top), (left, bottom), (right, bottom)], fill=(0, 0, 0), width=1)
    for val in (plateau, radius):
        if val > 0:
            ((x, _),) = xy(np.array([val]), np.array([0.0]))
            draw.line([(x, top), (x, bottom)], fill=BLUE, width=1)
    draw.line(xy(r, f), fill=RED, width=3)
    draw.text((left - 14, top - 6), "1", fill=(0, 0, 0), font=font)
    draw.text((left - 14, bottom - 8), "0", fill=(0, 0, 0), font=font)
    ((xr, _),) = xy(np.array([radius]), np.array([0.0]))
    draw.text((xr - 4, bottom + 4), "R", fill=(0, 0, 0), font=font)
    if plateau > 0:
        ((xu, _),) = xy(np.array([plateau]), np.array([0.0]))
        draw.text((xu - 8, bottom + 4), "R_U", fill=(0, 0, 0), font=font)
    draw.text((left, height - 18), "distance r (world units)", fill=(0, 0, 0), font=font)
    draw.text((left + 6, 6), "potential f(r)", fill=(0, 0, 0), font=font)
    return np.asarray(canvas)
