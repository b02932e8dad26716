"""Image files in: the pixels of a PNG, JPEG or any other format Pillow decodes.

Every problem with a file raises :class:`~affordgrasp.errors.CloudFormatError` naming the path,
the error all of :mod:`affordgrasp.io`'s readers raise for a damaged or foreign file.

Memory is bounded: an image of more than :data:`MAX_IMAGE_PIXELS` pixels is refused from its
header, before any pixel is decoded (Pillow's own guard only warns below twice its limit).
"""

from __future__ import annotations

import io
import struct
import warnings
import zlib
from pathlib import Path
from typing import Any

import numpy as np

from affordgrasp.errors import CloudFormatError

__all__ = ["MAX_IMAGE_PIXELS", "load_image_array", "image_problem"]

MAX_IMAGE_PIXELS = 8192 * 8192
"""Most pixels (width x height) an image may have: 64 Mpixel, 192 MiB as 8-bit RGB."""

# What Pillow's format plugins raise, beyond OSError, on damaged or foreign bytes.
_DECODE_ERRORS = (OSError, SyntaxError, ValueError, TypeError, KeyError, IndexError, EOFError,
                  ZeroDivisionError, OverflowError, struct.error, zlib.error, UserWarning)


def load_image_array(path: Path, *, mode: str | None = None) -> np.ndarray:
    """Decode an image file with Pillow.

    Parameters
    ----------
    path
        The image file; its content, not its name, decides the format.
    mode
        A Pillow mode to convert to (``"RGB"`` turns palette, greyscale, CMYK and alpha images
        into (h, w, 3) colors), or None to keep the pixels as stored.

    Returns
    -------
    ndarray
        (h, w) or (h, w, c) as stored: uint8 for 8-bit images, uint16 for 16-bit
        greyscale PNGs (e.g. depth in millimetres).

    Raises
    ------
    CloudFormatError
        The file is missing, not an image, truncated, or of more than :data:`MAX_IMAGE_PIXELS`
        pixels (refused from its header, before decoding); the message names the path.
    """
    from PIL import Image, UnidentifiedImageError

    try:
        with warnings.catch_warnings():
            # Pillow warns of a "decompression bomb" from 89 Mpixel (the limit below refuses those),
            # and of corrupt metadata or a truncated read: a damaged file, refused here.
            warnings.simplefilter("ignore", Image.DecompressionBombWarning)
            warnings.simplefilter("error", UserWarning)
            # From memory: a damaged chunk length then cannot make a plugin's read() reserve gigabytes.
            with Image.open(io.BytesIO(Path(path).read_bytes())) as image:
                return _pixels(image, path, mode)
    except CloudFormatError:
        raise
    except Image.DecompressionBombError as exc:  # Pillow refuses twice its limit before our check
        raise CloudFormatError(f"{path}: expected an image of at most {MAX_IMAGE_PIXELS} pixels, got {exc}") from None
    except (UnidentifiedImageError, *_DECODE_ERRORS) as exc:
        raise CloudFormatError(f"{path}: expected a complete image file, got {exc}") from None


def _pixels(image: Any, path: Path, mode: str | None) -> np.ndarray:
    """The pixels of an open image, after its size is checked."""
    width, height = image.size
    if width * height > MAX_IMAGE_PIXELS:
        raise CloudFormatError(
            f"{path}: expected an image of at most {MAX_IMAGE_PIXELS} pixels, got "
            f"{width} x {height} = {width * height}"
        )
    image.load()
    if mode is not None:
        return np.asarray(image.convert(mode))
    if image.mode in ("I;16", "I;16B", "I;16L", "I"):
        # 16-bit greyscale PNGs open as "I;16" or "I" depending on the Pillow version.
        array = np.asarray(image)
        if array.dtype != np.uint16:
            if array.size and (array.min() < 0 or array.max() > np.iinfo(np.uint16).max):
                raise CloudFormatError(
                    f"{path}: expected 16-bit unsigned pixel values, got range "
                    f"[{array.min()}, {array.max()}]"
                )
            array = array.astype(np.uint16)
        return array
    array = np.asarray(image)
    if array.dtype.kind == "f" and not np.all(np.isfinite(array)):
        raise CloudFormatError(f"{path}: expected finite pixel values, got NaN or infinity")
    return array


def image_problem(path: Path) -> str | None:
    """Why an image file cannot be decoded, or None if it decodes (a full decode: slow)."""
    try:
        load_image_array(path)
    except CloudFormatError as exc:
        return str(exc).removeprefix(f"{path}: ")
    return None
