"""rodshear imaging package: photos of a rod specimen -> rods (and synthetic photos).

The detection API is imported lazily so that ``import imaging`` stays cheap and the
renderer's modules (``imaging.render``, ``imaging.packing``, ``imaging.lens``) are
imported only when asked for.
"""

from __future__ import annotations

import importlib

_LAZY = {
    "detect": ("imaging.detect", "detect"),
    "DetectionResult": ("imaging.detect", "DetectionResult"),
    "read_image": ("imaging.io", "read_image"),
    "PixelFrame": ("imaging.calibrate", "PixelFrame"),
    "calibrate_lens_checkerboard": ("imaging.calibrate", "calibrate_lens_checkerboard"),
    "ImagingError": ("imaging.errors", "ImagingError"),
}

__all__ = sorted(_LAZY)


def __getattr__(name: str):
    try:
        module, attr = _LAZY[name]
    except KeyError:
        raise AttributeError(f"module 'imaging' has no attribute {name!r}") from None
    return getattr(importlib.import_module(module), attr)
