"""What a capture folder holds, read file by file: frame files by number, images and masks checked as they are read,
the mask and image folders and videos per camera (:class:`Media`). The rules are in :mod:`warpfit.capture.folder`."""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import InputError
from .frames import VIDEO_EXTS, VideoReader

FRAME_RE = re.compile(r"^(\d{6})$")
PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
PNG_END = b"IEND\xaeB`\x82"
IMAGE_EXTS = (".png", ".jpg", ".jpeg")

MAX_IMAGE_BYTES = 512 * 2**20  # an image file larger than this is refused before it is read
MAX_IMAGE_PIXELS = 100_000_000  # ... and one whose header says more pixels (10000 x 10000) before it is decoded
HEADER_BYTES = 64 * 1024  # read to find a JPEG's frame header (after its EXIF / APP segments)
_JPEG_SOF = {0xC0, 0xC1, 0xC2, 0xC3, 0xC5, 0xC6, 0xC7, 0xC9, 0xCA, 0xCB, 0xCD, 0xCE, 0xCF}


def _empty(path: Path, png_only: bool, what: str) -> str:
    if png_only or path.suffix.lower() == ".png":
        return f"{path}: not a PNG file (empty, 0 bytes): rewrite the {what}"
    return f"{path}: empty file (0 bytes): rewrite the {what}"


def check_regular_file(path, what: str = "image", limit: int = MAX_IMAGE_BYTES) -> int:
    """A capture file must be a regular file (a FIFO, a device, ``/dev/zero`` behind a link are refused without
    reading them) of at most ``limit`` bytes. Returns its size."""
    import stat

    path = path if isinstance(path, Path) else Path(path)
    try:
        st = path.stat()
    except OSError as exc:
        raise InputError(f"{path}: cannot read the {what} ({exc.strerror or exc})") from None
    if not stat.S_ISREG(st.st_mode):
        kind = ("a FIFO (named pipe)" if stat.S_ISFIFO(st.st_mode) else "a device" if
                stat.S_ISCHR(st.st_mode) or stat.S_ISBLK(st.st_mode) else "a socket" if stat.S_ISSOCK(st.st_mode)
                else "a folder" if stat.S_ISDIR(st.st_mode) else "not a regular file")
        target = f" (a link to {path.resolve()})" if path.is_symlink() else ""
        raise InputError(f"{path}: the {what} is {kind}{target}, not a regular file: replace it with the file")
    if st.st_size > limit:
        raise InputError(f"{path}: the {what} is {st.st_size / 2**20:.0f} MiB, more than the {limit / 2**20:.0f} "
                         f"MiB warpfit reads: check the file")
    return int(st.st_size)


def image_header(path, data: bytes | None = None):
    """``(format, width, height)`` of a PNG or JPEG from its header, without decoding (the first bytes only,
    unless ``data`` holds the file); ``(None, None, None)`` for another format or a header not understood."""
    if data is None:
        with open(path, "rb") as f:
            data = f.read(HEADER_BYTES)
    if data.startswith(PNG_SIGNATURE):
        if len(data) >= 24 and data[12:16] == b"IHDR":
            return "png", int.from_bytes(data[16:20], "big"), int.from_bytes(data[20:24], "big")
        return "png", None, None
    if data[:2] == b"\xff\xd8":
        i = 2
        while i + 9 < len(data):
            if data[i] != 0xFF:
                break
            marker = data[i + 1]
            if marker == 0xFF:  # fill byte
                i += 1
                continue
            if marker in (0x01,) or 0xD0 <= marker <= 0xD9:  # markers without a length
                i += 2
                continue
            seg = int.from_bytes(data[i + 2:i + 4], "big")
            if marker in _JPEG_SOF:
                return "jpeg", int.from_bytes(data[i + 7:i + 9], "big"), int.from_bytes(data[i + 5:i + 7], "big")
            i += 2 + seg
        return "jpeg", None, None
    return None, None, None


def check_image_header(path, *, png_only: bool = False, data: bytes | None = None, expect=None,
                       what: str = "image"):
    """The header of an image file before it is decoded: a ``.png`` must be a PNG, the size at most
    MAX_IMAGE_PIXELS, and ``expect`` = ``(width, height, message)``: the size it must have (else InputError with
    the message). Returns ``(width, height)`` or None where the header does not say."""
    path = path if isinstance(path, Path) else Path(path)
    try:
        fmt, w, h = image_header(path, data)
    except OSError as exc:
        raise InputError(f"{path}: cannot read the {what} ({exc.strerror or exc})") from None
    if (png_only or path.suffix.lower() == ".png") and fmt != "png":
        raise InputError(f"{path}: not a PNG file (named .png but its content is something else)")
    if w is None:
        return None
    if w == 0 or h == 0:
        raise InputError(f"{path}: the {what}'s header says {w}x{h} pixels: the file is corrupt, rewrite it")
    if w * h > MAX_IMAGE_PIXELS:
        raise InputError(f"{path}: the {what}'s header says {w}x{h} pixels, more than the {MAX_IMAGE_PIXELS // 10**6}"
                         f" megapixels warpfit decodes: check the file (corrupt, or resize it)")
    if expect is not None and (w, h) != tuple(expect[:2]):
        raise InputError(expect[2](w, h))
    return w, h


def read_image_file(path, *, png_only: bool = False, expect=None) -> np.ndarray:
    """Read an image with ``cv2.IMREAD_UNCHANGED``; unreadable, truncated or mislabelled files raise InputError.

    The file must be a regular file within MAX_IMAGE_BYTES whose header (PNG or JPEG) is within
    MAX_IMAGE_PIXELS, checked before it is decoded; expect: ``(width, height, message(w, h))`` its header must
    say. png_only: the file must really be a complete PNG (signature and IEND chunk), as masks must be lossless;
    bytes after the IEND chunk are ignored (the image is complete).
    """
    import cv2

    path = path if isinstance(path, Path) else Path(path)
    check_regular_file(path)
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise InputError(f"{path}: cannot read ({exc.strerror or exc})") from None
    if not data:
        raise InputError(_empty(path, png_only, "image"))
    check_image_header(path, png_only=png_only, data=data[:HEADER_BYTES], expect=expect)
    if (png_only or path.suffix.lower() == ".png") and data.rfind(PNG_END) < 0:
        raise InputError(f"{path}: truncated PNG (no IEND chunk at the end): rewrite the file")
    try:
        img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
    except cv2.error as exc:
        raise InputError(f"{path}: OpenCV cannot decode the image ({' '.join(str(exc.err).split())}): rewrite "
                         f"the file") from None
    if img is None:
        raise InputError(f"{path}: unreadable image (corrupt or unsupported format)")
    return img


def prescan_image(path, *, png_only: bool = False, expect=None, what: str = "image"):
    """Everything about an image file that can be known without decoding it, in well under a millisecond: a
    regular file within MAX_IMAGE_BYTES, a PNG when named so (and complete: an IEND chunk), its header's size
    within MAX_IMAGE_PIXELS and equal to ``expect`` (see :func:`check_image_header`). Returns ``(w, h)`` or None."""
    path = path if isinstance(path, Path) else Path(path)
    n = check_regular_file(path, what)
    if n == 0:
        raise InputError(_empty(path, png_only, what))
    try:
        with open(path, "rb") as f:
            head = f.read(HEADER_BYTES)
            f.seek(max(0, n - 64))
            tail = f.read(64)
            size = check_image_header(path, png_only=png_only, data=head, expect=expect, what=what)
            if (png_only or path.suffix.lower() == ".png") and PNG_END not in tail:
                f.seek(0)
                if f.read().rfind(PNG_END) < 0:  # bytes after IEND are allowed; no IEND at all is not
                    raise InputError(f"{path}: truncated PNG (no IEND chunk at the end): rewrite the file")
    except OSError as exc:
        raise InputError(f"{path}: cannot read the {what} ({exc.strerror or exc})") from None
    return size


def prescan_frames(cams, files, frames, kind: str) -> None:
    """Every frame file (``files``: camera name -> {frame: path}) of every camera checked without decoding, in
    well under a millisecond each (:func:`prescan_image`): a regular file (a FIFO, a device or a link to one is
    refused unread) of at most MAX_IMAGE_BYTES, a complete PNG when named ``.png`` (bytes after its IEND chunk
    are ignored), a header of at most MAX_IMAGE_PIXELS and of the camera's calibrated size."""
    for c in cams:
        per_frame = files.get(c.name) or {}
        for fr in frames:
            path = per_frame.get(fr)
            if path is None:
                continue

            def wrong(w, h, path=path, c=c):
                return (f"{path}: camera '{c.name}' expects {c.width}x{c.height} but the {kind} is {w}x{h} (all of "
                        f"a camera's images must have one size)")
            prescan_image(path, png_only=kind == "mask" and path.suffix.lower() == ".png",
                          expect=(c.width, c.height, wrong), what=kind)


def image_size(path, *, png_only: bool = False, what: str = "image"):
    """``(width, height)`` of an image file from its header (checked as :func:`check_image_header`), decoding it
    only when the header does not say."""
    size = prescan_image(path, png_only=png_only, what=what)
    if size is None:
        img = read_image_file(path, png_only=png_only)
        size = (int(img.shape[1]), int(img.shape[0]))
    return size


def mask_to_binary(img: np.ndarray, where: str = "mask") -> np.ndarray:
    """An image from ``cv2.imread(IMREAD_UNCHANGED)`` -> (H, W) uint8 0/1 (see the module notes for the rule)."""
    if img.dtype == np.uint8:
        half = 127
    elif img.dtype == np.uint16:
        half = 32767
    elif img.dtype == np.bool_:
        img, half = img.astype(np.uint8), 0
    else:
        raise InputError(f"{where}: masks must be 8- or 16-bit but got {img.dtype}")
    if img.ndim == 3:
        c = img.shape[2]
        if c == 1:
            img = img[..., 0]
        elif c == 2:  # grey + alpha
            img = img[..., 0] if np.ptp(img[..., 0]) > 0 else img[..., 1]
        else:
            colour = img[..., :3].max(axis=2)
            img = colour if (c == 3 or np.ptp(colour) > 0) else img[..., 3]
    if img.size and int(img.max()) == 1:  # a 0/1 mask (values 0 and 1, not 0 and 255): 1 is person
        half = 0
    return (img > half).astype(np.uint8)


def frame_files(folder: Path, exts, what: str) -> dict[int, Path]:
    """``{frame: path}`` of a camera folder; a ``.png``/``.jpg`` not named ``NNNNNN`` is refused."""
    out: dict[int, Path] = {}
    for f in sorted(folder.iterdir()):
        if f.suffix.lower() not in exts or f.name.startswith("."):
            continue
        m = FRAME_RE.match(f.stem)
        if not m:
            raise InputError(
                f"{f}: {what} files must be named by six-digit frame number, e.g. 000000{f.suffix.lower()}"
            )
        frame = int(m.group(1))
        if frame in out:
            raise InputError(f"{folder}: frame {frame:06d} appears twice ({out[frame].name}, {f.name})")
        out[frame] = f
    return out


def _subdirs(folder: Path) -> dict:
    if not folder.is_dir():
        return {}
    return {d.name: d for d in sorted(folder.iterdir()) if d.is_dir() and not d.name.startswith(".")}


@dataclass
class Media:
    """What a capture folder holds per camera name: mask and image folders, video files."""

    masks: dict  # name -> masks/<name>/
    images: dict  # name -> images/<name>/
    videos: dict  # name -> videos/<name>.<ext>

    @classmethod
    def scan(cls, root: Path) -> Media:
        videos = {}
        vdir = root / "videos"
        if vdir.is_dir():
            for f in sorted(vdir.iterdir()):
                # not only regular files: a FIFO or a device named like a video is refused by VideoReader, unread
                if not f.is_dir() and f.suffix.lower() in VIDEO_EXTS and not f.name.startswith("."):
                    if f.stem in videos:
                        raise InputError(f"{vdir}: camera '{f.stem}' has two videos ({videos[f.stem].name}, {f.name})")
                    videos[f.stem] = f
        return cls(_subdirs(root / "masks"), _subdirs(root / "images"), videos)

    def names(self) -> list:
        return sorted(set(self.masks) | set(self.images) | set(self.videos))

    def first_size(self, name: str, readers: dict):
        """(path, what, (width, height)) of the camera's first silhouette source (mask, else image, else
        video), or None."""
        for kind, exts in (("mask", IMAGE_EXTS), ("image", IMAGE_EXTS)):
            d = (self.masks if kind == "mask" else self.images).get(name)
            if d is not None:
                files = frame_files(d, exts, kind)
                if files:
                    f = files[min(files)]
                    return f, kind, image_size(f, png_only=kind == "mask" and f.suffix.lower() == ".png", what=kind)
        if name in self.videos:
            if name not in readers:
                readers[name] = VideoReader(self.videos[name])
            return readers[name].path, "video", readers[name].size
        return None
