"""Capture folders (FORMATS.md): calibration, frames, silhouettes from masks or background subtraction.

::

    CAPTURE/cameras.json | intri.yml + extri.yml
    CAPTURE/masks/<cam>/<frame>.png        silhouettes (pixel > half range = person)
    CAPTURE/images/<cam>/<frame>.jpg|png   optional colour frames
    CAPTURE/background/<cam>.jpg|png       optional empty-scene plates (used when masks/ is absent)

Decisions taken here (documented because a user meets them):

- Frame files are ``NNNNNN.png`` (six digits). A ``.png`` with another name in a mask folder is an error
  (a different naming scheme would otherwise silently give "no frames"); other files (``.txt``, ``.DS_Store``)
  are ignored.
- Mask pixels: 8-bit > 127, 16-bit > 32767 (half range). Colour masks: a pixel is person when its brightest
  colour channel is above half range. RGBA: the colour channels decide; only when they carry no contrast
  (all equal) is the alpha channel used instead.
- Masks must be exactly the size in the calibration. When cameras differ in size, :meth:`Capture.masks`
  pads each to the largest width and height with 0 at the right/bottom (pixel (0, 0) stays pixel (0, 0), so
  the calibration stays valid); ``Capture.sizes`` tells each camera's own size.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..validate import CAMERA_NAME_RE
from ..errors import InputError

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


def _background_maps(image: np.ndarray, background: np.ndarray):
    img = image.astype(np.float32)
    bg = background.astype(np.float32)
    # brightness-normalised chromaticity: a shadow scales r, g, b alike, so chromaticity barely moves;
    # the offset keeps dark, noisy pixels from producing large chroma differences.
    offset = 24.0
    s_img = img.sum(axis=2, keepdims=True) + offset
    s_bg = bg.sum(axis=2, keepdims=True) + offset
    chroma = np.abs(img / s_img - bg / s_bg).sum(axis=2) * 255.0
    ratio = (s_img / s_bg)[..., 0]
    return chroma, ratio


def background_subtract(image, background, *, chroma_threshold: float = 24.0, shadow_min: float = 0.35,
                        bright_max: float = 1.4, kernel: int | None = None, largest_component: bool = True,
                        fill_holes: bool = True) -> np.ndarray:
    """Silhouette of what is in ``image`` but not in the empty-scene ``background`` plate.

    image, background: (H, W, 3) uint8 BGR (grey (H, W) accepted). Returns (H, W) uint8 0/1.

    A pixel is foreground when its chromaticity (rgb / (r + g + b)) differs from the plate's by more than
    ``chroma_threshold`` (x 255), or when its brightness ratio to the plate is below ``shadow_min`` (darker than
    a cast shadow gets) or above ``bright_max``. Shadows and soft lighting changes only scale brightness, so
    they stay background. Then: median filter, morphological open + close (``kernel`` px, default ~1/200
    of the image size), the largest connected component, holes filled.
    """
    import cv2

    image = np.asarray(image)
    background = np.asarray(background)
    if image.ndim == 2:
        image = np.repeat(image[..., None], 3, axis=2)
    if background.ndim == 2:
        background = np.repeat(background[..., None], 3, axis=2)
    if image.shape[:2] != background.shape[:2]:
        raise InputError(
            f"background plate is {background.shape[1]}x{background.shape[0]} but the image is "
            f"{image.shape[1]}x{image.shape[0]}"
        )
    image, background = image[..., :3], background[..., :3]
    if image.dtype == np.uint16:
        image = (image >> 8).astype(np.uint8)
    if background.dtype == np.uint16:
        background = (background >> 8).astype(np.uint8)
    chroma, ratio = _background_maps(image, background)
    fg = ((chroma > chroma_threshold) | (ratio < shadow_min) | (ratio > bright_max)).astype(np.uint8)
    h, w = fg.shape
    k = kernel if kernel is not None else max(3, int(round(min(h, w) / 200)) | 1)
    if min(h, w) >= 5:  # speckle noise of the sensor
        fg = (cv2.medianBlur(fg * 255, 5) > 127).astype(np.uint8)
    se = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (k, k))
    fg = cv2.morphologyEx(fg, cv2.MORPH_OPEN, se)
    fg = cv2.morphologyEx(fg, cv2.MORPH_CLOSE, se)
    if largest_component:
        n, labels, stats, _ = cv2.connectedComponentsWithStats(fg, connectivity=8)
        if n > 1:
            best = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
            fg = (labels == best).astype(np.uint8)
    if fill_holes and fg.any():
        contours, _ = cv2.findContours(fg, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
        filled = np.zeros_like(fg)
        cv2.drawContours(filled, contours, -1, 1, thickness=cv2.FILLED)
        fg = filled
    return fg.astype(np.uint8)


def _frame_files(folder: Path, exts, what: str) -> dict[int, Path]:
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


@dataclass
class Capture:
    """An opened capture folder. Build with :meth:`Capture.open`.

    root: the folder; cameras: list of Camera sorted by name; frames: sorted list of int (present for every
    camera); up: (3,) world up from cameras.json or None; source: "masks" or "background".
    """

    root: Path
    cameras: list
    frames: list
    up: np.ndarray | None
    source: str
    _files: dict = field(repr=False)  # cam -> {frame: path} of masks (or images when source == "background")
    _images: dict = field(repr=False)  # cam -> {frame: path} of colour images ({} if none)
    _backgrounds: dict = field(repr=False)  # cam -> path of the plate

    @classmethod
    def open(cls, path, cameras=None, frames=None) -> "Capture":
        """Open ``path`` (a capture folder). cameras: optional subset of camera names; frames: optional
        iterable of frame numbers to use (each must exist for every camera). Raises InputError naming the
        file or folder at fault."""
        from .cameras import load_cameras

        root = Path(path)
        if not root.exists():
            raise InputError(f"{root}: capture folder does not exist")
        if not root.is_dir():
            raise InputError(f"{root}: is a file, expected a capture folder (with cameras.json and masks/)")
        cams, meta = load_cameras(root)
        calibrated = {c.name for c in cams}
        if cameras is not None:
            wanted = [cameras] if isinstance(cameras, str) else list(cameras)
            unknown = sorted(set(wanted) - calibrated)
            if unknown:
                raise InputError(f"{meta['source']}: no camera named {', '.join(map(repr, unknown))} "
                                 f"(calibrated: {', '.join(sorted(calibrated))})")
            cams = [c for c in cams if c.name in set(wanted)]
        names = [c.name for c in cams]

        masks_dir, images_dir, bg_dir = root / "masks", root / "images", root / "background"
        backgrounds = {}
        if masks_dir.is_dir():
            source = "masks"
            files = cls._scan(masks_dir, names, calibrated, "mask", (".png",))
            # colour frames are only for overlays here: take what is there, never refuse the capture for it
            images = {}
            for n in names:
                if (images_dir / n).is_dir():
                    try:
                        images[n] = _frame_files(images_dir / n, IMAGE_EXTS, "image")
                    except InputError:
                        pass
        elif images_dir.is_dir() and bg_dir.is_dir():
            images = cls._scan(images_dir, names, calibrated, "image", IMAGE_EXTS)
            source = "background"
            files = images
            for n in names:
                plates = [bg_dir / f"{n}{e}" for e in IMAGE_EXTS if (bg_dir / f"{n}{e}").is_file()]
                if not plates:
                    raise InputError(f"{bg_dir}: no background plate for camera '{n}' (expected {n}.png or {n}.jpg)")
                backgrounds[n] = plates[0]
        else:
            raise InputError(f"{root}: no masks/ folder (and no images/ + background/ to subtract the background)")

        # frames: every camera must have each frame used
        if frames is None:
            all_frames = sorted(set().union(*(set(f) for f in files.values())))
        else:
            all_frames = sorted({int(f) for f in frames})
        kind = "mask" if source == "masks" else "image"
        for n in names:
            for fr in all_frames:
                if fr not in files[n]:
                    base = (masks_dir if source == "masks" else images_dir) / n
                    raise InputError(f"{base / f'{fr:06d}.png'}: missing {kind} of camera '{n}' for frame {fr:06d}")
        if not all_frames:
            raise InputError(f"{masks_dir if source == 'masks' else images_dir}: no frames (files like 000000.png)")
        cap = cls(root, cams, all_frames, meta["up"], source, files, images, backgrounds)
        return cap

    @staticmethod
    def _scan(folder: Path, names, calibrated, what, exts):
        """Camera folders under ``folder``: every camera needs one; a folder without a camera is an error."""
        present = {d.name for d in folder.iterdir() if d.is_dir() and not d.name.startswith(".")}
        extra = sorted(present - set(calibrated))
        if extra:
            raise InputError(
                f"{folder / extra[0]}: {what} folder of a camera that is not in the calibration "
                f"(calibrated: {', '.join(sorted(calibrated))})"
            )
        out = {}
        for n in names:
            d = folder / n
            if not d.is_dir():
                raise InputError(f"{d}: camera '{n}' has no {what} folder")
            out[n] = _frame_files(d, exts, what)
        return out

    # --- access -----------------------------------------------------------------------------------
    @property
    def names(self) -> list:
        return [c.name for c in self.cameras]

    @property
    def sizes(self) -> list:
        """[(width, height)] per camera, in ``.cameras`` order."""
        return [(c.width, c.height) for c in self.cameras]

    @property
    def has_images(self) -> bool:
        return bool(self._images)

    def _check_frame(self, frame) -> int:
        if int(frame) not in set(self.frames):
            raise InputError(f"{self.root}: frame {int(frame):06d} is not in this capture "
                             f"(frames {self.frames[0]:06d}..{self.frames[-1]:06d}, {len(self.frames)} in all)")
        return int(frame)

    def mask_paths(self, frame) -> list:
        """Paths of the mask files (or colour images, for background subtraction) of ``frame``, .cameras order."""
        frame = self._check_frame(frame)
        return [self._files[c.name][frame] for c in self.cameras]

    def background_path(self, cam):
        """Path of the empty-scene plate of camera ``cam`` (name or index), or None without background/."""
        c = self.cameras[cam] if isinstance(cam, int) else self._camera(cam)
        return self._backgrounds.get(c.name)

    def mask(self, frame, cam) -> np.ndarray:
        """(height, width) uint8 0/1 silhouette of camera ``cam`` (name or index) at ``frame``."""
        frame = self._check_frame(frame)
        c = self.cameras[cam] if isinstance(cam, int) else self._camera(cam)
        path = self._files[c.name][frame]
        if self.source == "masks":
            m = mask_to_binary(read_image_file(path, png_only=True), str(path))
        else:
            img = read_image_file(path)
            bg = read_image_file(self._backgrounds[c.name])
            if bg.shape[:2] != img.shape[:2]:
                raise InputError(f"{self._backgrounds[c.name]}: plate is {bg.shape[1]}x{bg.shape[0]} "
                                 f"but camera '{c.name}' images are {img.shape[1]}x{img.shape[0]}")
            m = background_subtract(img, bg)
        if m.shape != (c.height, c.width):
            raise InputError(f"{path}: camera '{c.name}' expects {c.width}x{c.height} "
                             f"but the {'mask' if self.source == 'masks' else 'image'} is {m.shape[1]}x{m.shape[0]}")
        return m

    def masks(self, frame) -> np.ndarray:
        """(K, H, W) uint8 0/1 silhouettes of ``frame`` in ``.cameras`` order (padded with 0 when sizes differ)."""
        H = max(c.height for c in self.cameras)
        W = max(c.width for c in self.cameras)
        out = np.zeros((len(self.cameras), H, W), np.uint8)
        for k, c in enumerate(self.cameras):
            m = self.mask(frame, k)
            out[k, : m.shape[0], : m.shape[1]] = m
        return out

    def image(self, frame, cam) -> np.ndarray | None:
        """(H, W, 3) uint8 BGR colour frame of camera ``cam`` (name or index), or None without images/."""
        if not self._images:
            return None
        frame = self._check_frame(frame)
        c = self.cameras[cam] if isinstance(cam, int) else self._camera(cam)
        path = self._images.get(c.name, {}).get(frame)
        if path is None:
            return None
        img = read_image_file(path)
        if img.dtype == np.uint16:
            img = (img >> 8).astype(np.uint8)
        if img.ndim == 2:
            img = np.repeat(img[..., None], 3, axis=2)
        return img[..., :3]

    def _camera(self, name):
        for c in self.cameras:
            if c.name == name:
                return c
        raise InputError(f"{self.root}: no camera named {name!r} in this capture")
