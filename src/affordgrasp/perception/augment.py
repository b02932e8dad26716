"""Photometric and framing augmentation of RGB crops, so that heads trained on renders carry over
to a real camera.

A rendered crop differs from a real one in ways that say nothing about what the object is: the
light (exposure, gamma, colour temperature), the optics (defocus blur), the sensor (shot and read
noise, JPEG compression) and how a segmenter frames the object (the crop's position and scale).
:func:`augment` draws one of each from :class:`AugmentOptions` with a seeded generator, so a
training set of augmented crops is the same for the same seed. Each training image gets
``copies`` augmented versions (:func:`augmented_copies`), which training labels and groups like
the original, so that grouped folds never put an original and its copy on two sides.

The ranges are those of consumer RGB-D cameras under indoor light: exposure within about one
stop, white balance off by up to ~15 % per channel, a blur of up to 1.5 px at the crop's
resolution, noise of a few grey levels, and a crop that may be off by 10 % of its size. Where the
crop comes with the object's mask, the background may be replaced by a random surface (a smooth
colour field with fine grain: a table top, a cloth, a wall), since a real table is rarely the
render's. Not modelled: clutter that overlaps the object, and geometric distortion.
"""

from __future__ import annotations

import io
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from affordgrasp.errors import InputError

slice_pair = tuple[int, int, int, int, int]

__all__ = ["DEFAULT_COPIES", "AugmentOptions", "augment", "augmented_copies"]

DEFAULT_COPIES = 2
"""Augmented copies of each training view, as the evaluation and the shipped model are trained."""


def _check_range(name: str, value: tuple[float, float], lo: float, hi: float) -> None:
    if (len(value) != 2 or not all(np.isfinite(v) for v in value) or not lo <= value[0] <= value[1] <= hi):
        raise InputError(f"expected {name} as (low, high) with {lo} <= low <= high <= {hi}, got {value!r}")


@dataclass(frozen=True)
class AugmentOptions:
    """Ranges each augmentation is drawn from (uniformly).

    Attributes
    ----------
    exposure_stops : (float, float)
        Exposure change, photographic stops (the image is scaled by 2**stops in linear light).
    gamma : (float, float)
        Display gamma applied after exposure (1 = unchanged).
    channel_gain : (float, float)
        Per-channel white-balance gain, drawn independently for R, G and B.
    blur_px : (float, float)
        Standard deviation of a Gaussian blur, pixels of the input crop.
    noise_std : (float, float)
        Standard deviation of additive Gaussian sensor noise, grey levels (0-255).
    jpeg_quality : (int, int)
        JPEG quality the crop is re-encoded at (100 = nearly lossless).
    crop_jitter : float
        Largest shift of the crop window and change of its size, as a fraction of the crop's side.
    background_p : float
        Probability that the background (outside the object's mask, when there is one) is replaced.
    """

    exposure_stops: tuple[float, float] = (-1.0, 1.0)
    gamma: tuple[float, float] = (0.8, 1.25)
    channel_gain: tuple[float, float] = (0.85, 1.15)
    blur_px: tuple[float, float] = (0.0, 1.5)
    noise_std: tuple[float, float] = (0.0, 6.0)
    jpeg_quality: tuple[int, int] = (40, 95)
    crop_jitter: float = 0.1
    background_p: float = 0.5

    def __post_init__(self) -> None:
        _check_range("exposure_stops", self.exposure_stops, -4.0, 4.0)
        _check_range("gamma", self.gamma, 0.1, 10.0)
        _check_range("channel_gain", self.channel_gain, 0.1, 10.0)
        _check_range("blur_px", self.blur_px, 0.0, 20.0)
        _check_range("noise_std", self.noise_std, 0.0, 128.0)
        _check_range("jpeg_quality", self.jpeg_quality, 1, 100)
        if not 0.0 <= self.crop_jitter < 0.5:
            raise InputError(f"expected crop_jitter in [0, 0.5), got {self.crop_jitter!r}")
        if not 0.0 <= self.background_p <= 1.0:
            raise InputError(f"expected background_p in [0, 1], got {self.background_p!r}")


def _jitter_crop(image: NDArray[Any], rng: np.random.Generator, jitter: float) -> slice_pair:
    """A window of the image moved and resized by up to ``jitter`` of its side (a segmenter's box
    is as often too large as too small): (top, left, height, width, pad)."""
    h, w = image.shape[:2]
    scale = 1.0 + rng.uniform(-jitter, jitter)
    ch, cw = max(2, round(h * scale)), max(2, round(w * scale))
    top = round((h - ch) / 2 + rng.uniform(-jitter, jitter) * h)
    left = round((w - cw) / 2 + rng.uniform(-jitter, jitter) * w)
    pad = max(0, -top, -left, top + ch - h, left + cw - w)
    return top, left, ch, cw, pad


def _window(image: NDArray[Any], window: slice_pair) -> NDArray[Any]:
    """The window of :func:`_jitter_crop`, edge-padded where it leaves the image."""
    top, left, ch, cw, pad = window
    widths = ((pad, pad), (pad, pad)) + ((0, 0),) * (image.ndim - 2)
    padded = np.pad(image, widths, mode="edge") if pad else image
    return padded[top + pad:top + pad + ch, left + pad:left + pad + cw]


def _surface(rng: np.random.Generator, height: int, width: int) -> NDArray[np.float32]:
    """(height, width, 3) linear RGB in [0, 1]: a smooth random colour field with fine grain."""
    from PIL import Image

    # Muted, as household surfaces are: one base colour, varied by about 15 % across the crop.
    cells = (int(rng.integers(2, 6)), int(rng.integers(2, 6)), 3)
    base = rng.uniform(0.1, 0.9, size=3)
    coarse = np.clip(base * (1.0 + rng.normal(0.0, 0.15, size=cells)), 0.0, 1.0)
    field = Image.fromarray(np.round(coarse * 255).astype(np.uint8)).resize((width, height), Image.BILINEAR)
    field = np.asarray(field, np.float32) / 255.0
    grain = rng.normal(0.0, rng.uniform(0.0, 0.08), size=(height, width, 1))
    return (np.clip(field + grain, 0.0, 1.0) ** 2.2).astype(np.float32)


def augment(image: NDArray[np.uint8], rng: np.random.Generator, options: AugmentOptions = AugmentOptions(), *,
            mask: NDArray[Any] | None = None) -> NDArray[np.uint8]:
    """One augmented copy of an (h, w, 3) uint8 RGB crop, drawn with ``rng``.

    Framing first (crop jitter), then the background (where ``mask``, an (h, w) array nonzero on
    the object, is given), light in linear space (exposure, white balance), display gamma, blur,
    sensor noise, and JPEG re-encoding last, as a camera pipeline orders them. The output is
    (h', w', 3) uint8; its size may differ from the input's by the crop jitter (the backbone
    resizes every crop).
    """
    from PIL import Image, ImageFilter

    image = np.asarray(image)
    if image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8 or min(image.shape[:2]) < 2:
        raise InputError(f"expected an (h, w, 3) uint8 RGB image of at least 2x2 pixels, got "
                         f"{image.shape} {image.dtype}")
    if mask is not None and np.shape(mask) != image.shape[:2]:
        raise InputError(f"expected a mask of the image's size {image.shape[:2]}, got {np.shape(mask)}")
    window = _jitter_crop(image, rng, options.crop_jitter)
    framed = _window(image, window)
    linear = (framed.astype(np.float32) / 255.0) ** 2.2
    if mask is not None and rng.uniform() < options.background_p:
        inside = _window(np.asarray(mask) != 0, window)
        linear = np.where(inside[..., None], linear, _surface(rng, *linear.shape[:2]))
    linear *= 2.0 ** rng.uniform(*options.exposure_stops)
    linear *= rng.uniform(*options.channel_gain, size=3).astype(np.float32)
    display = np.clip(linear, 0.0, 1.0) ** (1.0 / (2.2 * rng.uniform(*options.gamma)))
    pil = Image.fromarray(np.round(display * 255.0).astype(np.uint8))
    sigma = rng.uniform(*options.blur_px)
    if sigma > 0.05:
        pil = pil.filter(ImageFilter.GaussianBlur(radius=sigma))
    noisy = np.asarray(pil, dtype=np.float32) + rng.normal(0.0, rng.uniform(*options.noise_std),
                                                            size=(pil.height, pil.width, 3))
    pil = Image.fromarray(np.clip(np.round(noisy), 0, 255).astype(np.uint8))
    encoded = io.BytesIO()
    pil.save(encoded, format="JPEG", quality=int(rng.integers(options.jpeg_quality[0], options.jpeg_quality[1] + 1)))
    with Image.open(io.BytesIO(encoded.getvalue())) as decoded:
        return np.asarray(decoded.convert("RGB"), dtype=np.uint8)


def augmented_copies(rgb: NDArray[np.uint8], *, index: int, copies: int, seed: int = 0,
                     options: AugmentOptions = AugmentOptions(),
                     mask: NDArray[Any] | None = None) -> list[NDArray[np.uint8]]:
    """``copies`` augmented versions of the ``index``-th training image ``rgb`` (with its object
    ``mask`` when it has one).

    Copy ``k`` is drawn from a generator seeded with ``(seed, index, k)``: the same image list,
    seed and options give the same copies.
    """
    if isinstance(copies, bool) or not isinstance(copies, int) or copies < 0:
        raise InputError(f"expected copies as a non-negative integer, got {copies!r}")
    return [augment(rgb, np.random.default_rng([seed, index, k]), options, mask=mask) for k in range(copies)]
