"""Reading photos robustly and writing result files atomically.

Photos are read by their content, never by their suffix (the PeGS2 ``*.jpg`` test
frames are TIFF data): OpenCV decodes the bytes, Pillow is the fallback for the
formats OpenCV lacks.  In memory a photo is a numpy array, colour images RGB
(not BGR); 16-bit and float photos are kept as they are and converted to a float
grey level in [0, 1] by :func:`to_float`.
"""

from __future__ import annotations

import csv
import io
import logging
import os
import tempfile
from pathlib import Path
from typing import Iterable, Sequence

import cv2
import numpy as np

from imaging.errors import ImagingError

log = logging.getLogger(__name__)

#: byte signatures of the image formats we accept; anything else is "not an image"
_SIGNATURES = (
    b"\x89PNG\r\n\x1a\n",
    b"\xff\xd8\xff",  # JPEG
    b"II*\x00",  # TIFF little-endian
    b"MM\x00*",  # TIFF big-endian
    b"II+\x00",  # BigTIFF
    b"MM\x00+",
    b"BM",  # BMP
    b"P1", b"P2", b"P3", b"P4", b"P5", b"P6",  # PNM
    b"RIFF",  # WebP
    b"\x00\x00\x00\x0cjP",  # JPEG 2000
)


def _looks_like_image(head: bytes) -> bool:
    return any(head.startswith(sig) for sig in _SIGNATURES)


def read_image(path: str | os.PathLike) -> np.ndarray:
    """Read a photo from disk, recognising the format by content.

    Parameters
    ----------
    path : str or path-like
        PNG, JPEG, TIFF (8 or 16 bit, any suffix), BMP, PNM or WebP file.

    Returns
    -------
    ndarray of shape (H, W, 3) or (H, W)
        RGB colour (alpha dropped) or grey image, dtype uint8, uint16 or float32
        as stored.

    Raises
    ------
    ImagingError
        The file is missing, empty, not an image, or cannot be decoded.
    """
    p = Path(path)
    if not p.exists():
        raise ImagingError(f"photo not found: {p} (check the path)")
    if p.is_dir():
        raise ImagingError(f"photo path is a folder, not a file: {p}")
    try:
        data = p.read_bytes()
    except OSError as exc:
        raise ImagingError(f"cannot read photo {p}: {exc.strerror or exc}") from None
    if not data:
        raise ImagingError(f"photo file is empty: {p}")
    if not _looks_like_image(data[:16]):
        raise ImagingError(f"not an image file (unknown format): {p}; give a PNG, JPEG or TIFF photo")
    img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
    if img is None:
        img = _read_with_pillow(data)
    if img is None or img.size == 0:
        raise ImagingError(f"cannot decode photo {p}: the file is damaged or truncated")
    if img.ndim == 3:
        if img.shape[2] == 1:
            img = img[:, :, 0]
        elif img.shape[2] == 4:
            img = cv2.cvtColor(img, cv2.COLOR_BGRA2RGB)
        elif img.shape[2] == 3:
            img = cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
        else:
            raise ImagingError(f"photo {p} has {img.shape[2]} channels; expected grey, RGB or RGBA")
    if img.ndim != 2 and img.ndim != 3:
        raise ImagingError(f"photo {p} is not a 2D image (shape {img.shape})")
    if min(img.shape[:2]) < 8:
        raise ImagingError(f"photo {p} is too small ({img.shape[1]}x{img.shape[0]} px)")
    return np.ascontiguousarray(img)


def _read_with_pillow(data: bytes) -> np.ndarray | None:
    try:
        from PIL import Image
    except ImportError:  # pragma: no cover - Pillow comes with matplotlib
        return None
    try:
        with Image.open(io.BytesIO(data)) as im:
            im.load()
            if im.mode in ("I;16", "I;16B", "I;16L", "I"):
                arr = np.asarray(im).astype(np.uint16)
            else:
                arr = np.asarray(im.convert("RGB" if im.mode not in ("L", "F") else im.mode))
    except Exception:  # noqa: BLE001 - any decoder failure means "cannot decode"
        return None
    if arr.ndim == 3:  # Pillow gives RGB; hand back in OpenCV's BGR so the caller is uniform
        arr = arr[:, :, ::-1]
    return np.ascontiguousarray(arr)


def to_float(img: np.ndarray) -> np.ndarray:
    """Scale an image to float32 in [0, 1] (uint8 / 255, uint16 / 65535, float as is).

    Parameters
    ----------
    img : ndarray of shape (H, W) or (H, W, C)

    Returns
    -------
    ndarray of the same shape, float32.
    """
    if img.dtype == np.uint8:
        return img.astype(np.float32) / np.float32(255.0)
    if img.dtype == np.uint16:
        return img.astype(np.float32) / np.float32(65535.0)
    if np.issubdtype(img.dtype, np.integer):
        info = np.iinfo(img.dtype)
        return (img.astype(np.float32) - info.min) / np.float32(info.max - info.min)
    out = img.astype(np.float32)
    if not np.all(np.isfinite(out)):
        raise ImagingError("photo contains NaN or infinite values")
    return out


def _atomic_target(path: Path) -> tuple[int, str]:
    path.parent.mkdir(parents=True, exist_ok=True)
    return tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)


def write_bytes_atomic(path: str | os.PathLike, data: bytes) -> None:
    """Write ``data`` to ``path`` via a temporary file in the same folder and ``os.replace``."""
    path = Path(path)
    fd, tmp = _atomic_target(path)
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)  # mkstemp creates 0600; give a normal file's mode
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def write_text_atomic(path: str | os.PathLike, text: str) -> None:
    """Write a text file atomically (UTF-8)."""
    write_bytes_atomic(path, text.encode("utf-8"))


def write_csv_atomic(path: str | os.PathLike, header: Sequence[str], rows: Iterable[Sequence]) -> None:
    """Write a CSV file atomically.

    Parameters
    ----------
    path : str or path-like
    header : sequence of str
        Column names.
    rows : iterable of sequences
        One sequence per row; ``None`` and NaN floats are written as empty fields.
    """
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(header)
    for row in rows:
        w.writerow(["" if (v is None or (isinstance(v, float) and v != v)) else v for v in row])
    write_text_atomic(path, buf.getvalue())


def write_image_atomic(path: str | os.PathLike, img: np.ndarray) -> None:
    """Write an RGB (or grey) uint8 image atomically; the format follows the suffix."""
    path = Path(path)
    ext = path.suffix.lower() or ".png"
    arr = cv2.cvtColor(img, cv2.COLOR_RGB2BGR) if img.ndim == 3 else img
    ok, enc = cv2.imencode(ext, arr)
    if not ok:
        raise ImagingError(f"cannot encode image as {ext}: {path} (use .png or .jpg)")
    write_bytes_atomic(path, enc.tobytes())
