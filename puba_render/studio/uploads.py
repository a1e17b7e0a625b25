"""Checking what a browser uploads to the studio: a photo, its keypoints and an optional
person mask, in memory.

Nothing uploaded touches the file system: the bytes are checked for a known image signature,
decoded by OpenCV from memory, bounded in size, and the keypoints are parsed from JSON text
with `puba_render.pose_io.parse_pose`. A mask is any 8-bit image of the photo's size, grey or
colour, whose pixels brighter than 127 are the person. Every refusal is an `UploadError` whose
message the page shows as it is.
"""

from __future__ import annotations

import json

import cv2
import numpy as np

from puba_render.pose_io import PoseFileError, parse_pose
from puba_env.skeleton import KEYPOINT_NAMES, NUM_KEYPOINTS

MAX_UPLOAD_BYTES = 20 * 1024 * 1024
MAX_KEYPOINT_BYTES = 1024 * 1024
MAX_PIXELS = 40_000_000  # a 40-megapixel photo; larger ones are refused, not decoded
DISPLAY_SIDE = 512  # the studio animates the photo scaled to this long side
#: File signatures of the photo formats accepted (the first bytes of the file).
SIGNATURES = {b"\x89PNG\r\n\x1a\n": "PNG", b"\xff\xd8\xff": "JPEG", b"BM": "BMP"}


class UploadError(ValueError):
    """An upload the studio refuses; the message is shown in the page."""


def image_kind(data: bytes) -> str | None:
    """"PNG", "JPEG", "BMP" or "WebP" from the file's first bytes; None for anything else."""
    for sig, kind in SIGNATURES.items():
        if data.startswith(sig):
            return kind
    if len(data) >= 12 and data[:4] == b"RIFF" and data[8:12] == b"WEBP":
        return "WebP"
    return None


def _check_image_upload(data: bytes, name: str, expected: str) -> str:
    """The image kind of an upload, after the checks every uploaded image gets; `UploadError`
    naming ``name`` (and what was ``expected``) otherwise."""
    if not data:
        raise UploadError(f"{name}: the file is empty")
    if len(data) > MAX_UPLOAD_BYTES:
        raise UploadError(f"{name}: larger than {MAX_UPLOAD_BYTES // (1024 * 1024)} MB")
    kind = image_kind(data)
    if kind is None:
        raise UploadError(f"{name}: not an image ({expected})")
    # The header's size is checked before the pixels are decoded: a small file can claim a
    # huge image.
    if _header_pixels(data, kind) > MAX_PIXELS:
        raise UploadError(f"{name}: more than {MAX_PIXELS // 1_000_000} megapixels")
    return kind


def decode_photo(data: bytes, name: str = "photo") -> np.ndarray:
    """An RGB uint8 image from uploaded bytes; `UploadError` for anything that is not one."""
    kind = _check_image_upload(data, name, "PNG, JPEG, BMP or WebP expected")
    try:
        bgr = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
    except cv2.error:
        bgr = None
    if bgr is None or bgr.ndim != 3 or min(bgr.shape[:2]) < 32 or bgr.shape[0] * bgr.shape[1] > MAX_PIXELS:
        raise UploadError(f"{name}: a broken or unreadable {kind} file (or under 32x32 px)")
    return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)


def decode_mask(data: bytes, photo_size: tuple[int, int], name: str = "mask") -> np.ndarray:
    """The person mask (H, W) bool of an uploaded 8-bit image: grey, or colour taken as its
    grey level, transparent pixels (an alpha channel) as black; brighter than 127 is the
    person. ``photo_size`` = (width, height) of the photo it belongs to, which it must match."""
    kind = _check_image_upload(data, name, "a PNG or JPEG, white where the person is")
    # A JPEG has no alpha: read as grey, which also turns it as its EXIF orientation says (as
    # the photo is read). Other formats keep their channels, alpha included.
    flags = cv2.IMREAD_GRAYSCALE if kind == "JPEG" else cv2.IMREAD_UNCHANGED
    try:
        img = cv2.imdecode(np.frombuffer(data, np.uint8), flags)
    except cv2.error:
        img = None
    if img is None or img.ndim not in (2, 3) or img.size == 0:
        raise UploadError(f"{name}: a broken or unreadable {kind} file")
    if img.dtype != np.uint8:
        raise UploadError(f"{name}: a {img.dtype.itemsize * 8}-bit image; save the mask with 8 bits "
                          "per channel")
    h, w = img.shape[:2]
    if (w, h) != tuple(photo_size):
        raise UploadError(f"{name}: {w}x{h} px, but the photo is {photo_size[0]}x{photo_size[1]}; "
                          "the mask must have the photo's size")
    # (OpenCV reads 1-bit PNGs as 0 and 255, grey with alpha as BGRA.)
    if img.ndim == 2:
        grey = img
    else:
        grey = cv2.cvtColor(img[:, :, :3], cv2.COLOR_BGR2GRAY)
        if img.shape[2] == 4:  # a person cut out on a transparent background
            grey = (grey.astype(np.uint16) * img[:, :, 3] // 255).astype(np.uint8)
    mask = grey > 127
    if not mask.any():
        raise UploadError(f"{name}: no pixel is brighter than 127; the mask is white where the "
                          "person is")
    return mask


def _header_pixels(data: bytes, kind: str) -> int:
    """Width x height as the header states it (0 when it cannot be read: the decoder then
    decides)."""
    try:
        if kind == "PNG" and len(data) >= 24:
            return int.from_bytes(data[16:20], "big") * int.from_bytes(data[20:24], "big")
        if kind == "BMP" and len(data) >= 26:
            return abs(int.from_bytes(data[18:22], "little", signed=True)
                       * int.from_bytes(data[22:26], "little", signed=True))
        if kind == "JPEG":
            i = 2
            while i + 9 < len(data):
                if data[i] != 0xFF:
                    return 0
                marker = data[i + 1]
                length = int.from_bytes(data[i + 2:i + 4], "big")
                if 0xC0 <= marker <= 0xCF and marker not in (0xC4, 0xC8, 0xCC):
                    h = int.from_bytes(data[i + 5:i + 7], "big")
                    w = int.from_bytes(data[i + 7:i + 9], "big")
                    return w * h
                i += 2 + length
    except (IndexError, ValueError):
        return 0
    return 0


def parse_keypoints_upload(data: bytes, image_size: tuple[int, int],
                           name: str = "keypoints file") -> tuple[np.ndarray, np.ndarray]:
    """(keypoints (13, 2) NaN where missing, confidence (13,)) from an uploaded JSON file in any
    layout `puba-animate --keypoints` reads; points far outside the photo are refused."""
    if not data:
        raise UploadError(f"{name}: the file is empty")
    if len(data) > MAX_KEYPOINT_BYTES:
        raise UploadError(f"{name}: larger than 1 MB; a keypoints file is a few kB")
    try:
        parsed = json.loads(data.decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise UploadError(f"{name}: not JSON ({exc})") from None
    try:
        kp, conf = parse_pose(parsed, name)
    except PoseFileError as exc:  # its message already starts with the name
        raise UploadError(str(exc)) from None
    except (ValueError, TypeError, KeyError, IndexError) as exc:
        raise UploadError(f"{name}: {exc}") from None
    if kp.shape != (NUM_KEYPOINTS, 2) or not np.any(conf > 0):
        raise UploadError(f"{name}: no usable keypoints")
    w, h = image_size
    far = [KEYPOINT_NAMES[i] for i in range(NUM_KEYPOINTS)
           if np.all(np.isfinite(kp[i])) and not (-w <= kp[i, 0] <= 2 * w and -h <= kp[i, 1] <= 2 * h)]
    if far:
        raise UploadError(f"{name}: keypoints far outside the {w}x{h} photo: {', '.join(far)} "
                          "(is it the keypoints file of another photo?)")
    return kp, conf


def fit_display(photo: np.ndarray, keypoints: np.ndarray,
                side: int = DISPLAY_SIDE) -> tuple[np.ndarray, np.ndarray]:
    """The photo scaled so its long side is ``side`` px, and its keypoints with it."""
    h, w = photo.shape[:2]
    k = side / max(h, w)
    if abs(k - 1.0) < 1e-9:
        return photo, keypoints
    new = (max(32, round(w * k)), max(32, round(h * k)))
    interp = cv2.INTER_AREA if k < 1 else cv2.INTER_CUBIC
    out = cv2.resize(photo, new, interpolation=interp)
    return out, np.asarray(keypoints, np.float64) * np.array([new[0] / w, new[1] / h])


def fit_display_mask(mask: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """A person mask (H, W) bool scaled to ``shape`` = (height, width) of the displayed photo
    (`fit_display`): a pixel is the person where most of what it covers is."""
    if mask.shape == tuple(shape):
        return mask
    scaled = cv2.resize(mask.astype(np.float32), (shape[1], shape[0]), interpolation=cv2.INTER_AREA
                        if shape[0] < mask.shape[0] else cv2.INTER_LINEAR)
    return scaled >= 0.5
