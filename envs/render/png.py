"""Write images to PNG with the standard library (zlib + struct) and numpy only.

Why: `make render TASK=...` shows a person what a policy sees without adding an imaging package.
"""

from __future__ import annotations

import struct
import zlib
from pathlib import Path

import numpy as np

from envs.atomic import atomic_path


def to_uint8(image, lo: float | None = None, hi: float | None = None) -> np.ndarray:
    """float (H, W) or (H, W, 3) -> uint8: RGB clipped from [0, 1]; a depth map scaled from
    [lo, hi] (default its own min / max) with near = bright."""
    img = np.asarray(image, dtype=np.float64)
    if img.ndim == 2:
        lo = float(np.min(img)) if lo is None else lo
        hi = float(np.max(img)) if hi is None else hi
        img = 1.0 - (img - lo) / max(hi - lo, 1e-12)
    return (np.clip(np.nan_to_num(img), 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8)


def encode_png(pixels: np.ndarray) -> bytes:
    """PNG bytes of a uint8 (H, W) grey or (H, W, 3) RGB array (8 bits, no filtering)."""
    pixels = np.ascontiguousarray(pixels, dtype=np.uint8)
    if pixels.ndim not in (2, 3) or (pixels.ndim == 3 and pixels.shape[2] != 3):
        raise ValueError(f"need (H, W) or (H, W, 3), got {pixels.shape}")
    height, width = pixels.shape[:2]
    color_type = 0 if pixels.ndim == 2 else 2
    rows = pixels.reshape(height, -1)
    raw = b"".join(b"\x00" + rows[i].tobytes() for i in range(height))

    def chunk(tag: bytes, data: bytes) -> bytes:
        return (struct.pack(">I", len(data)) + tag + data
                + struct.pack(">I", zlib.crc32(tag + data) & 0xFFFFFFFF))

    header = struct.pack(">IIBBBBB", width, height, 8, color_type, 0, 0, 0)
    return (b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", header)
            + chunk(b"IDAT", zlib.compress(raw, 9)) + chunk(b"IEND", b""))


def write_png(path, image, lo: float | None = None, hi: float | None = None,
              scale: int = 1) -> Path:
    """Write a float image (see to_uint8) or uint8 array to `path`, each pixel repeated `scale`
    times per axis (tiny 32x32 observations are easier to look at enlarged)."""
    arr = np.asarray(image)
    pixels = arr if arr.dtype == np.uint8 else to_uint8(arr, lo, hi)
    if scale > 1:
        pixels = pixels.repeat(scale, axis=0).repeat(scale, axis=1)
    # atomic: a reader never sees half a PNG, and two `make render` at once never share a file
    with atomic_path(path) as tmp:
        tmp.write_bytes(encode_png(pixels))
    return path
