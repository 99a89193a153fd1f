"""Camera images as message payload bytes: JPEG/PNG encode, decode and the header check."""

from __future__ import annotations

import numpy as np

from service.messages.enums import ImageFormat
from service.messages.validate import MessageError, check_nonneg_int

MAX_IMAGE_SIDE_PX = 8192

_MAGIC = {ImageFormat.JPEG: b"\xff\xd8", ImageFormat.PNG: b"\x89PNG"}


def check_image(name: str, fmt: ImageFormat, width_px: int, height_px: int, data: bytes) -> None:
    """Refuse a bad header (format, sides) or bytes that do not start like the named format."""
    if not isinstance(fmt, ImageFormat):
        raise MessageError("bad_field", f"{name}.format must be an ImageFormat, got {fmt!r}")
    for n, v in (("width_px", width_px), ("height_px", height_px)):
        check_nonneg_int(f"{name}.{n}", v)
        if not 0 < v <= MAX_IMAGE_SIDE_PX:
            raise MessageError("bad_field", f"{name}.{n} must be in 1..{MAX_IMAGE_SIDE_PX}, got {v}")
    if not isinstance(data, bytes) or not data:
        raise MessageError("bad_field", f"{name}.data must be non-empty bytes")
    if not data.startswith(_MAGIC[fmt]):
        raise MessageError("bad_image", f"{name}.data does not start like a {fmt.value} file")


def encode_image(gray: np.ndarray, fmt: ImageFormat = ImageFormat.PNG, jpeg_quality: int = 90) -> bytes:
    """(H, W) uint8 grayscale (or (H, W, 3) BGR) -> JPEG/PNG bytes.

    PNG uses Huffman-only deflate: smaller and faster than zlib level 1 on noisy camera images
    (docs/decisions/0022-png-huffman-only.md); captures are on the mission's critical path.
    OpenCV is imported on first use, so importing the messages does not load it."""
    import cv2

    params = [cv2.IMWRITE_JPEG_QUALITY, int(jpeg_quality)] if fmt is ImageFormat.JPEG else \
        [cv2.IMWRITE_PNG_COMPRESSION, 1, cv2.IMWRITE_PNG_STRATEGY, cv2.IMWRITE_PNG_STRATEGY_HUFFMAN_ONLY]
    ok, buf = cv2.imencode("." + ("jpg" if fmt is ImageFormat.JPEG else "png"), np.ascontiguousarray(gray), params)
    if not ok:
        raise MessageError("bad_image", f"OpenCV could not encode a {gray.shape} image as {fmt.value}")
    return buf.tobytes()


def decode_image(data: bytes) -> np.ndarray:
    """JPEG/PNG bytes -> (H, W) uint8 grayscale; raises MessageError('bad_image') if undecodable."""
    import cv2

    img = cv2.imdecode(np.frombuffer(data, dtype=np.uint8), cv2.IMREAD_GRAYSCALE)
    if img is None:
        raise MessageError("bad_image", f"{len(data)} bytes are not a decodable image")
    return img
