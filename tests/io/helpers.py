"""What the cloud-format tests share: PCD headers written by hand, the check of a format error."""

from __future__ import annotations

from pathlib import Path

import pytest

from affordgrasp.errors import CloudFormatError
from affordgrasp.io.clouds import read_cloud


def pcd_header(fields: str, size: str, type_: str, points: int, data: str) -> bytes:
    """A PCD v0.7 header, one value per field, unorganised, identity viewpoint."""
    count = " ".join("1" for _ in fields.split())
    return (
        f"# .PCD v0.7\nVERSION 0.7\nFIELDS {fields}\nSIZE {size}\nTYPE {type_}\nCOUNT {count}\n"
        f"WIDTH {points}\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS {points}\nDATA {data}\n"
    ).encode()


def assert_format_error(path: Path, pattern: str, **kwargs) -> None:
    """Reading ``path`` raises a CloudFormatError matching ``pattern`` and naming the path."""
    with pytest.raises(CloudFormatError, match=pattern) as info:
        read_cloud(path, **kwargs)
    assert str(path) in str(info.value)
