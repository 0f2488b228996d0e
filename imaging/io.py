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


#: Largest photo accepted, in pixels (width x height). The largest camera sensors in use
#: have 100-150 megapixels; 250 MP admits any of them while refusing a decompression bomb
#: before it is decoded (a 250 MP RGB photo is 750 MB, and detection keeps several float32
#: copies of it). OpenCV's own limit is 2^30 pixels (CV_IO_MAX_IMAGE_PIXELS).
MAX_PHOTO_PIXELS = 250_000_000


def _looks_like_image(head: bytes) -> bool:
    return any(head.startswith(sig) for sig in _SIGNATURES)


#: Suffixes of camera raw files. Most are TIFF inside, and OpenCV decodes their first image,
#: often a thumbnail: a NEF's 160 x 120 px preview was read as the photo and refused for its
#: scale, with no word of raw.
RAW_SUFFIXES = frozenset((".3fr", ".arw", ".cr2", ".cr3", ".crw", ".dcr", ".dng", ".erf", ".iiq", ".k25", ".kdc",
                          ".mef", ".mos", ".mrw", ".nef", ".nrw", ".orf", ".pef", ".raf", ".raw", ".rw2", ".rwl",
                          ".sr2", ".srf", ".srw", ".x3f"))
#: ISO base-media brands of HEIF photos (a phone's default) and of Canon's CR3 raw files
_HEIF_BRANDS = (b"heic", b"heix", b"heim", b"heis", b"hevc", b"hevx", b"mif1", b"msf1", b"avif")


def _unread_kind(path: Path, head: bytes) -> str | None:
    """The one-line error for a photo in a format this toolkit does not read but can name
    (camera raw, HEIF), else None."""
    raw = (path.suffix.lower() in RAW_SUFFIXES
           or (head[:4] == b"II*\x00" and head[8:10] == b"CR")  # Canon CR2: a TIFF marked at byte 8
           or head[:4] in (b"IIRO", b"IIRS", b"MMOR", b"IIU\x00")  # Olympus ORF, Panasonic RW2
           or head.startswith(b"FUJIFILMCCD-RAW") or (head[4:8] == b"ftyp" and head[8:12] == b"crx "))
    if raw:
        return (f"photo {path} is a camera raw file, which is not read (its embedded preview is not the photo): "
                "export it from the raw converter as a 16-bit TIFF, PNG or JPEG")
    if head[4:8] == b"ftyp" and head[8:12] in _HEIF_BRANDS:
        return (f"photo {path} is a HEIF/HEIC file (a phone's default format), which is not read: export it as "
                "JPEG or PNG (or set the camera to save JPEG)")
    return None


def image_size(data: bytes) -> tuple[int, int] | None:
    """Width and height in pixels read from an image file's header, without decoding it.

    Parameters
    ----------
    data : bytes
        The file's content (at least its header).

    Returns
    -------
    (int, int) or None
        ``(width, height)`` for PNG, JPEG, TIFF/BigTIFF, BMP, PNM and WebP; None where the
        header is not understood (the size is then checked after decoding).
    """
    try:
        if data.startswith(b"\x89PNG\r\n\x1a\n") and data[12:16] == b"IHDR":
            return int.from_bytes(data[16:20], "big"), int.from_bytes(data[20:24], "big")
        if data.startswith(b"\xff\xd8"):
            return _jpeg_size(data)
        if data[:4] in (b"II*\x00", b"MM\x00*", b"II+\x00", b"MM\x00+"):
            return _tiff_size(data)
        if data.startswith(b"BM") and len(data) >= 26:
            if int.from_bytes(data[14:18], "little") == 12:  # OS/2 core header: 16-bit sizes
                return int.from_bytes(data[18:20], "little"), int.from_bytes(data[20:22], "little")
            w = int.from_bytes(data[18:22], "little", signed=True)
            h = int.from_bytes(data[22:26], "little", signed=True)
            return abs(w), abs(h)  # a negative height means top-down rows
        if data[:1] == b"P" and data[1:2] in b"123456":
            return _pnm_size(data)
        if data.startswith(b"RIFF") and data[8:12] == b"WEBP":
            return _webp_size(data)
    except (IndexError, ValueError):
        return None
    return None


def _jpeg_size(data: bytes) -> tuple[int, int] | None:
    i = 2
    n = len(data)
    while i + 4 <= n:
        if data[i] != 0xFF:
            return None
        marker = data[i + 1]
        if marker == 0xFF:  # fill byte
            i += 1
            continue
        if marker in (0x01, 0xD8) or 0xD0 <= marker <= 0xD7:  # no length field
            i += 2
            continue
        length = int.from_bytes(data[i + 2:i + 4], "big")
        # SOF0..SOF15 carry the frame size; C4 (DHT), C8 (JPG), CC (DAC) are not frames
        if 0xC0 <= marker <= 0xCF and marker not in (0xC4, 0xC8, 0xCC):
            h = int.from_bytes(data[i + 5:i + 7], "big")
            w = int.from_bytes(data[i + 7:i + 9], "big")
            return w, h
        if marker in (0xD9, 0xDA):  # end of image / start of scan before any frame header
            return None
        i += 2 + length
    return None


def _tiff_size(data: bytes) -> tuple[int, int] | None:
    order = "little" if data[:2] == b"II" else "big"
    big = data[2:4] in (b"+\x00", b"\x00+")
    u = lambda a, b: int.from_bytes(data[a:b], order)  # noqa: E731 - a local reader
    ifd = u(8, 16) if big else u(4, 8)
    count = u(ifd, ifd + 8) if big else u(ifd, ifd + 2)
    start, size = (ifd + 8, 20) if big else (ifd + 2, 12)
    dims = {}
    for k in range(min(count, 4096)):
        e = start + k * size
        tag, typ = u(e, e + 2), u(e + 2, e + 4)
        if tag in (256, 257):  # ImageWidth, ImageLength; SHORT (3) or LONG (4) or LONG8 (16)
            v = e + (12 if big else 8)
            width = {3: 2, 4: 4, 16: 8}.get(typ)
            if width is None:
                return None
            dims[tag] = u(v, v + width)
        if len(dims) == 2:
            return dims[256], dims[257]
    return None


def _pnm_size(data: bytes) -> tuple[int, int] | None:
    tokens = []
    for line in data[2:512].split(b"\n"):
        line = line.split(b"#", 1)[0]
        tokens += line.split()
        if len(tokens) >= 2:
            return int(tokens[0]), int(tokens[1])
    return None


def _webp_size(data: bytes) -> tuple[int, int] | None:
    kind = data[12:16]
    if kind == b"VP8X":
        return 1 + int.from_bytes(data[24:27], "little"), 1 + int.from_bytes(data[27:30], "little")
    if kind == b"VP8L":
        bits = int.from_bytes(data[21:25], "little")
        return 1 + (bits & 0x3FFF), 1 + ((bits >> 14) & 0x3FFF)
    if kind == b"VP8 ":
        return int.from_bytes(data[26:28], "little") & 0x3FFF, int.from_bytes(data[28:30], "little") & 0x3FFF
    return None


def _check_pixels(p: Path, width: int, height: int) -> None:
    if width * height > MAX_PHOTO_PIXELS:
        raise ImagingError(
            f"photo {p} is {width}x{height} px ({width * height / 1e6:.0f} megapixels), over the limit of "
            f"{MAX_PHOTO_PIXELS / 1e6:.0f} megapixels; downscale or crop it (a rod needs only ~20 px across)")


def near_names(path) -> str:
    """A hint for a file that is not there, to add to the message: the same name in other
    letter case (file names are case-sensitive here, not on Windows or macOS), the same name
    with another extension, or the closest names of the same extension beside it; "" when
    there is none. Names are compared without their extension, which alone made "tr.csv"
    look like "nothere.csv"."""
    import difflib

    path = Path(path)
    try:
        names = sorted(p.name for p in path.parent.iterdir() if p.is_file())
    except OSError:
        return ""
    same = [n for n in names if n.lower() == path.name.lower()]
    if same:
        return f" (there is {same[0]}: file names are case-sensitive; write it as it is spelt)"
    stem, suffix = path.stem.lower(), path.suffix.lower()
    other_type = [n for n in names if Path(n).stem.lower() == stem]
    if other_type:
        return f" (there is {' and '.join(other_type)})"
    by_stem = {}
    for n in names:
        if Path(n).suffix.lower() == suffix:
            by_stem.setdefault(Path(n).stem, n)
    close = difflib.get_close_matches(path.stem, list(by_stem), n=3, cutoff=0.6)
    return f" (did you mean {' or '.join(by_stem[c] for c in close)}?)" if close else ""


def read_image(path: str | os.PathLike, mirror: bool = False) -> np.ndarray:
    """Read a photo from disk, recognising the format by content.

    Parameters
    ----------
    path : str or path-like
        PNG, JPEG, TIFF (8 or 16 bit, any suffix), BMP, PNM or WebP file.
    mirror : bool
        Mirror it left-right (after its EXIF orientation): for photos in which the lower
        half of the box moves to the left (:func:`mirror_roi` maps a region given on the
        photo as stored).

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
        raise ImagingError(f"photo not found: {p}{near_names(p) or ' (check the path)'}")
    if p.is_dir():
        raise ImagingError(f"photo path is a folder, not a file: {p}")
    try:
        data = p.read_bytes()
    except OSError as exc:
        raise ImagingError(f"cannot read photo {p}: {exc.strerror or exc}") from None
    if not data:
        raise ImagingError(f"photo file is empty: {p}")
    unread = _unread_kind(p, data[:16])
    if unread:
        raise ImagingError(unread)
    if not _looks_like_image(data[:16]):
        raise ImagingError(f"not an image file (unknown format): {p}; give a PNG, JPEG or TIFF photo")
    size = image_size(data)
    if size is not None:  # refused before decoding: the header alone says how big it is
        _check_pixels(p, *size)
    try:
        img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
    except cv2.error as exc:  # OpenCV asserts on its own pixel limit rather than returning None
        if "CV_IO_MAX_IMAGE_PIXELS" in str(exc):
            raise ImagingError(f"photo {p} is over OpenCV's limit of {2**30 / 1e6:.0f} megapixels and over this "
                               f"toolkit's {MAX_PHOTO_PIXELS / 1e6:.0f}; downscale or crop it") from None
        img = None
    if img is None:
        img = _read_with_pillow(data)
    if img is None or img.size == 0:
        raise ImagingError(f"cannot decode photo {p}: the file is damaged or truncated")
    _check_pixels(p, img.shape[1], img.shape[0])
    img = _orient(img, _exif_orientation(data))
    if mirror:
        img = np.ascontiguousarray(img[:, ::-1])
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


def semicolon_table(path) -> str | None:
    """The one-line error for a CSV table separated by semicolons (a spreadsheet saving in a
    locale whose decimal mark is a comma: its header has semicolons and no comma), for every
    reader of the toolkit's tables; None for any other file, or one that cannot be read."""
    try:
        with open(path, encoding="utf-8-sig", errors="replace") as fh:
            header = fh.readline()
    except OSError:
        return None  # the reader itself says why
    if ";" in header and "," not in header:
        return (f"{path} is separated by semicolons (a spreadsheet saving with decimal commas): save it as CSV with "
                "commas between the columns and points as decimal marks")
    return None


def csv_rows(path) -> list[list[str]]:
    """The rows of a CSV table (header first) as a spreadsheet may have saved it: a byte-order
    mark is dropped and rows with nothing in them (blank lines, the ",,," a spreadsheet leaves
    at the end) are skipped, for every reader of the toolkit's tables. OSError if unreadable."""
    with open(path, newline="", encoding="utf-8-sig") as fh:
        return [row for row in csv.reader(fh) if any(cell.strip() for cell in row)]


def _exif_orientation(data: bytes) -> int:
    """The EXIF orientation tag (1-8) of an encoded photo; 1 (as stored) where it has none.

    Cameras store a photo as the sensor reads it and record in this tag how it is to be
    turned for viewing; every viewer applies it, OpenCV's unchanged-depth decoding does not.
    """
    try:
        from PIL import Image
    except ImportError:  # pragma: no cover - Pillow comes with matplotlib
        return 1
    try:
        with Image.open(io.BytesIO(data)) as im:  # reads the header only
            value = im.getexif().get(0x0112, 1)
    except Exception:  # noqa: BLE001 - an unreadable tag is no tag
        return 1
    return int(value) if value in range(1, 9) else 1


def mirror_roi(roi_px, width_px: int):
    """A region ``x0, y0, x1, y1`` [px] of a photo as stored, in the photo mirrored left-right
    (``read_image(mirror=True)``, ``width_px`` columns wide); None stays None."""
    if roi_px is None:
        return None
    x0, y0, x1, y1 = (float(v) for v in roi_px)
    return [width_px - 1 - x1, y0, width_px - 1 - x0, y1]


def _orient(img: np.ndarray, orientation: int) -> np.ndarray:
    """Turn a decoded photo as its EXIF orientation says (rows down, columns right)."""
    if orientation in (5, 6, 7, 8):
        img = np.swapaxes(img, 0, 1)  # transpose: orientation 5
        if orientation == 6:
            img = img[:, ::-1]  # turned clockwise
        elif orientation == 7:
            img = img[::-1, ::-1]
        elif orientation == 8:
            img = img[::-1]  # turned counter-clockwise
    elif orientation == 2:
        img = img[:, ::-1]
    elif orientation == 3:
        img = img[::-1, ::-1]
    elif orientation == 4:
        img = img[::-1]
    return img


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
    """Scale an image to float32 in [0, 1] (uint8 / 255, float as is).

    uint16 is divided by 2**bits - 1 for the bits its values use (at least 8): cameras of
    10, 12 or 14 bits store their values in 16-bit files, and divided by 65535 a 10-bit photo
    spans 0-0.016, which reads as blank.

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
        bits = max(8, int(img.max()).bit_length()) if img.size else 16
        return img.astype(np.float32) / np.float32(2**bits - 1)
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


def with_filename(exc: OSError, path) -> OSError:
    """``exc`` naming ``path`` if it names no file: a write into an open file that fails (a
    full disk) says only "No space left on device", and the user needs to know where."""
    if exc.filename is not None or exc.errno is None:
        return exc
    return OSError(exc.errno, exc.strerror, str(path))


def write_bytes_atomic(path: str | os.PathLike, data: bytes) -> None:
    """Write ``data`` to ``path`` via a temporary file in the same folder, flushed to disk,
    and ``os.replace``."""
    path = Path(path)
    fd, tmp = _atomic_target(path)
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)  # mkstemp creates 0600; give a normal file's mode
        os.replace(tmp, path)
    except BaseException as exc:
        if os.path.exists(tmp):
            os.unlink(tmp)
        if isinstance(exc, OSError):
            raise with_filename(exc, path) from None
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
