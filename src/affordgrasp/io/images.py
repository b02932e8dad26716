"""Image files in: the pixels of a PNG, JPEG or any other format Pillow decodes.

Every problem with a file raises :class:`~affordgrasp.errors.CloudFormatError` naming the path,
the error all of :mod:`affordgrasp.io`'s readers raise for a damaged or foreign file.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from affordgrasp.errors import CloudFormatError

__all__ = ["load_image_array", "image_problem"]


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
        The file is missing, not an image, or truncated; the message names the path.
    """
    from PIL import Image, UnidentifiedImageError

    try:
        with Image.open(path) as image:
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
            return np.asarray(image)
    except (OSError, UnidentifiedImageError, Image.DecompressionBombError, SyntaxError,
            ValueError) as exc:
        if isinstance(exc, CloudFormatError):
            raise
        raise CloudFormatError(f"{path}: expected a complete image file, got {exc}") from None


def image_problem(path: Path) -> str | None:
    """Why an image file cannot be decoded, or None if it decodes (a full decode: slow)."""
    try:
        load_image_array(path)
    except CloudFormatError as exc:
        return str(exc).removeprefix(f"{path}: ")
    return None
