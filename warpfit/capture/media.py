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

def read_image_file(path, *, png_only: bool = False) -> np.ndarray:
    """Read an image with ``cv2.IMREAD_UNCHANGED``; unreadable, truncated or mislabelled files raise InputError.

    png_only: the file must really be a complete PNG (signature and IEND chunk), as masks must be lossless.
    """
    import cv2

    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise InputError(f"{path}: cannot read ({exc.strerror or exc})") from None
    if png_only or path.suffix.lower() == ".png":
        if not data.startswith(PNG_SIGNATURE):
            raise InputError(f"{path}: not a PNG file (named .png but its content is something else)")
        if PNG_END not in data[-64:]:
            raise InputError(f"{path}: truncated PNG (no IEND chunk at the end): rewrite the file")
    img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED) if data else None
    if img is None:
        raise InputError(f"{path}: unreadable image (corrupt or unsupported format)")
    return img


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
                if f.is_file() and f.suffix.lower() in VIDEO_EXTS and not f.name.startswith("."):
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
                    img = read_image_file(f, png_only=kind == "mask" and f.suffix.lower() == ".png")
                    return f, kind, (int(img.shape[1]), int(img.shape[0]))
        if name in self.videos:
            if name not in readers:
                readers[name] = VideoReader(self.videos[name])
            return readers[name].path, "video", readers[name].size
        return None
