"""Capture folders (FORMATS.md): calibration, frames, silhouettes from masks or background subtraction.

::

    CAPTURE/cameras.json | intri.yml + extri.yml | *.qca.txt | calibration.toml ... (warpfit.capture.calibration)
    CAPTURE/masks/<cam>/<frame>.png|jpg    silhouettes (pixel > half range = person)
    CAPTURE/images/<cam>/<frame>.jpg|png   optional colour frames
    CAPTURE/videos/<cam>.mp4|avi|mov       optional colour frames as videos (frame = video frame number, from 0)
    CAPTURE/background/<cam>.jpg|png       optional empty-scene plates (used when masks/ is absent)

Without masks/ the silhouettes are made from the colour frames (``masks=`` / ``--masks``, FORMATS.md "Masks from
colour frames"): ``plate`` (subtract background/), ``segment`` (person segmentation, :mod:`.segmentation`),
``median`` (subtract a per-camera temporal-median plate, :mod:`.plates`); by default plate when background/
exists, else segment when MediaPipe is installed, else median. The world's up comes from ``--up``, the
calibration, or the cameras (:mod:`.up`).

Decisions taken here (documented because a user meets them):

- Frame files are ``NNNNNN.png`` (six digits; ``.jpg`` too). A ``.png`` with another name in a mask folder is
  an error (a different naming scheme would otherwise silently give "no frames"); other files (``.txt``,
  ``.DS_Store``) are ignored.
- Mask pixels: 8-bit > 127, 16-bit > 32767 (half range); a mask whose largest value is 1 is a 0/1 mask (1 =
  person). Colour masks: a pixel is person when its brightest colour channel is above half range. RGBA: the colour
  channels decide; only when they carry no contrast (all equal) is the alpha channel used instead.
- Masks (or images, or videos) must be exactly the size in the calibration, unless the user says how they were
  resized (``resized="letterbox"`` or ``"scale"``): then K is adapted to their size. When cameras differ in size,
  :meth:`Capture.masks` pads each to the largest width and height with 0 at the right/bottom (pixel (0, 0) stays
  pixel (0, 0), so the calibration stays valid); ``Capture.sizes`` tells each camera's own size. Every frame file's
  header is checked at open (:func:`~warpfit.capture.media.prescan_frames`).
- Calibration names and folder/video names are paired by
  :func:`~warpfit.capture.calibration.match_names` (``int_cam01_img`` -> ``cam01``); cameras take the
  folder name.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import CalibrationError, InputError
from .calibration.common import check_distinct_centres
from .frames import VideoReader
from .media import (
    IMAGE_EXTS,
    Media,
    frame_files,
    image_size,
    mask_to_binary,
    prescan_frames,
    read_image_file,
)
from .plates import background_subtract
from .up import find_up

__all__ = ["IMAGE_EXTS", "Capture", "background_subtract", "calibrated_cameras", "mask_to_binary", "read_image_file"]

MASK_METHODS = ("segment", "plate", "median")
SOURCES = {"segment": "segment", "plate": "background", "median": "median"}  # method -> Capture.source


def _warn(msg: str) -> None:
    warnings.warn(msg, stacklevel=3)


def _calibration_file(root: Path, calibration):
    """``--calibration FILE`` as given, else relative to the capture folder; None: search the folder."""
    if calibration is None:
        return root
    p = Path(calibration)
    if not p.exists() and not p.is_absolute() and (root / p).exists():
        p = root / p
    if not p.exists():
        raise CalibrationError(f"argument '--calibration': {p} does not exist")
    return p


def calibrated_cameras(root, *, calibration=None, units=None, resized=None, readers=None):
    """The calibration of a capture folder as its images need it: ``(cameras, meta, media)``.

    Reads the calibration (``calibration``: a file, else found by name), names the cameras after the
    folders/videos they pair with, and checks each camera's image size against its first mask, image or
    video: a different size is a CalibrationError unless ``resized`` ("letterbox" or "scale") says how the
    images were resized, then K is adapted. Cameras without media are returned as calibrated.
    """
    from .calibration import (
        RESIZE_MODES,
        adapt_to_size,
        load_cameras,
        match_names,
        rename,
    )
    from .calibration.common import size_from_capture

    root = Path(root)
    if resized is not None and resized not in RESIZE_MODES:
        raise InputError(f"argument '--resized' must be letterbox or scale but got {resized!r}")
    readers = {} if readers is None else readers
    cams, meta = load_cameras(_calibration_file(root, calibration), image_size=size_from_capture(root), units=units)
    media = Media.scan(root)
    mapping = match_names([c.name for c in cams], media.names())
    moved = [f"{c} -> {m}" for c, m in mapping.items() if c != m]
    if moved:
        _warn(f"{meta['source'].name}: cameras named after the capture's folders/videos: {', '.join(moved)}")
    cams = sorted((rename(c, mapping.get(c.name, c.name)) for c in cams), key=lambda c: c.name)
    out = []
    for c in cams:
        got = media.first_size(c.name, readers)
        if got is not None and got[2] != (c.width, c.height):
            path, what, (w, h) = got
            if resized is None:
                raise CalibrationError(
                    f"{path}: camera '{c.name}' expects {c.width}x{c.height} (calibration {meta['source'].name}) but "
                    f"the {what} is {w}x{h}: if the images were resized after calibration pass --resized letterbox "
                    f"or --resized scale (FORMATS.md), else use the calibration made for these images")
            new = adapt_to_size(c, w, h, resized)
            _warn(f"camera '{c.name}': calibrated at {c.width}x{c.height}, images {w}x{h}: K adapted ({resized}: "
                  f"f {c.K[0, 0]:.1f} -> {new.K[0, 0]:.1f}, c ({c.K[0, 2]:.1f}, {c.K[1, 2]:.1f}) -> "
                  f"({new.K[0, 2]:.1f}, {new.K[1, 2]:.1f}))")
            c = new
        out.append(c)
    return out, meta, media


def _mask_source(root: Path, masks, has_masks: bool, has_colour: bool, has_plates: bool, media) -> tuple[str, str]:
    """(Capture.source, a note saying how the masks are made, "" for mask files) for ``masks=`` (a method or
    None/"auto") and what the folder holds."""
    from . import segmentation

    method = None if masks is None or str(masks).lower() == "auto" else str(masks).lower()
    if method is not None and method not in MASK_METHODS:
        raise InputError(f"argument '--masks' expects segment, plate, median or auto but got {masks!r}")
    what = "videos" if media.videos and not media.images else "images"
    if method is None:
        if has_masks:
            return "masks", ""
        if not has_colour:
            raise InputError(f"{root}: no masks/ folder (and no images/ or videos/ to make masks from)")
        if has_plates:
            return "background", ""
        ok, why = segmentation.available()
        if ok:
            return "segment", (f"no masks/: masks made from the {what} by segment ({why}); --masks "
                               f"plate|median|segment chooses another")
        return "median", (f"no masks/ and no background/ plates: masks made from the {what} by median (a "
                          f"temporal-median plate per camera; segment is not available: {why})")
    if not has_colour:
        raise InputError(f"{root}: argument '--masks {method}' makes masks from colour frames but the capture has "
                         f"no images/ or videos/")
    if method == "plate" and not has_plates:
        raise InputError(f"{root / 'background'}: argument '--masks plate' needs an empty-scene plate per camera "
                         f"(background/<cam>.png); without one use --masks segment or --masks median")
    if method == "segment":
        segmentation._solutions()  # MediaPipe installed and with its bundled model, else one line saying how
    note = f"masks made from the {what} by {method}" + (" (mask files in masks/ not used)" if has_masks else "")
    return SOURCES[method], note


def _bgr8(img) -> np.ndarray:
    """A colour frame as read -> (H, W, 3) uint8 (16-bit scaled down, grey repeated, alpha dropped)."""
    if img.dtype == np.uint16:
        img = (img >> 8).astype(np.uint8)
    if img.ndim == 2:
        img = np.repeat(img[..., None], 3, axis=2)
    return img[..., :3]


@dataclass
class Capture:
    """An opened capture folder. Build with :meth:`Capture.open`.

    root: the folder; cameras: list of Camera sorted by name; frames: sorted list of int (present for every
    camera; video frame numbers for videos); up: (3,) unit world up the fit uses (:func:`warpfit.capture.up.
    find_up`), up_source: where it came from, in words; source: where the silhouettes come from, "masks"
    (files), "background" (plate subtraction), "segment" or "median" (``mask_method`` names the method,
    ``masks_note`` says why it was chosen); fps: frames per second of the videos (None without videos);
    calibration: the file read; open_options: the keywords it was opened with (``Capture.open(root,
    cameras=..., **cap.open_options)`` opens the same capture with other cameras).
    """

    root: Path
    cameras: list
    frames: list
    up: np.ndarray | None
    source: str
    _files: dict = field(repr=False)  # cam -> {frame: path} of masks (or images when source == "background")
    _images: dict = field(repr=False)  # cam -> {frame: path} of colour images ({} if none)
    _backgrounds: dict = field(repr=False)  # cam -> path of the plate
    _videos: dict = field(default_factory=dict, repr=False)  # cam -> VideoReader of its colour frames
    fps: float | None = None
    calibration: Path | None = None
    open_options: dict = field(default_factory=dict, repr=False)
    _plates: dict = field(default_factory=dict, repr=False)  # cam -> plate image, read (or made) once
    up_source: str = ""
    masks_note: str = ""
    camera_frames: dict = field(default_factory=dict, repr=False)  # cam -> every frame it has (median plates)
    plate_frames: dict = field(default_factory=dict, repr=False)  # cam -> frames its median plate is made of
    _made: dict = field(default_factory=dict, repr=False)  # (frame, cam) -> mask made from colour, last frame
    _segmenter: object = field(default=None, repr=False)

    @classmethod
    def open(cls, path, cameras=None, frames=None, *, calibration=None, units=None, resized=None, up=None,
             masks=None) -> Capture:
        """Open ``path`` (a capture folder). cameras: optional subset of camera names; frames: optional
        iterable of frame numbers to use (each must exist for every camera); calibration: a calibration file
        (default: found in the folder by name, FORMATS.md); units: "m", "cm" or "mm" for a calibration that
        does not say its unit (default: detected); resized: "letterbox" or "scale" when the images were
        resized after calibration (K is adapted); up: the world's up axis ("+z", "-y", ... or 3 numbers;
        default: the calibration's, else found from the cameras, :mod:`warpfit.capture.up`); masks: how the
        silhouettes are made from colour frames, "segment", "plate" or "median" (default "auto": masks/ when
        present, else plate with background/, else segment when available, else median). Raises InputError /
        CalibrationError naming the file or folder at fault."""
        root = Path(path)
        if not root.exists():
            raise InputError(f"{root}: capture folder does not exist")
        if not root.is_dir():
            raise InputError(f"{root}: is a file, expected a capture folder (with cameras.json and masks/)")
        readers = {}
        cams, meta, media = calibrated_cameras(root, calibration=calibration, units=units, resized=resized,
                                               readers=readers)
        masks_dir, images_dir, bg_dir = root / "masks", root / "images", root / "background"
        has_colour = bool(media.images) or bool(media.videos)
        source, note = _mask_source(root, masks, masks_dir.is_dir(), has_colour, bg_dir.is_dir(), media)
        kind = "mask" if source == "masks" else "image"

        # which calibrated cameras have the media this source needs
        def has(n):
            return n in media.masks if source == "masks" else (n in media.images or n in media.videos)

        calibrated, calibrated_all = [c.name for c in cams], list(cams)
        if meta.get("partial"):  # a calibration of a whole studio: the cameras with media
            used = [c for c in cams if has(c.name)]
            if len(used) < len(cams):
                _warn(f"{meta['source'].name}: {len(used)} of its {len(cams)} cameras have "
                      f"{'masks' if source == 'masks' else 'images or videos'} here: using those")
            cams = used or cams
        extra = sorted(set(media.masks if source == "masks" else set(media.images) | set(media.videos))
                       - set(calibrated))
        if extra:
            n = extra[0]
            where = (masks_dir / n if source == "masks" else images_dir / n if n in media.images else media.videos[n])
            what = "mask folder" if source == "masks" else "image folder" if n in media.images else "video"
            raise InputError(f"{where}: {what} of a camera that is not in the calibration "
                             f"(calibrated: {', '.join(calibrated)})")
        if cameras is not None:
            wanted = [cameras] if isinstance(cameras, str) else cameras
            if not (isinstance(wanted, list | tuple) and wanted and all(isinstance(w, str) for w in wanted)):
                got, eg = (repr(cameras) if cameras else "none"), ",".join(calibrated[:2])
                raise InputError(f"argument '--cameras' expects comma-separated camera names, e.g. {eg}, but got "
                                 f"{got} (calibrated: {', '.join(calibrated)})")
            unknown = sorted(set(wanted) - set(calibrated))
            if unknown:
                raise InputError(f"{meta['source']}: no camera named {', '.join(map(repr, unknown))} "
                                 f"(calibrated: {', '.join(calibrated)})")
            cams = [c for c in cams if c.name in set(wanted)]
        names = [c.name for c in cams]
        check_distinct_centres(meta["source"], cams)
        for n in names:
            if not has(n):
                d = masks_dir / n if source == "masks" else images_dir / n
                raise InputError(f"{d}: camera '{n}' has no {kind} folder" + ("" if source == "masks" else
                                                                               f" (nor videos/{n}.mp4)"))
        backgrounds, videos, images, files, frame_sets = {}, {}, {}, {}, {}
        for n in names:
            if source == "masks":
                files[n] = frame_files(media.masks[n], IMAGE_EXTS, "mask")
                frame_sets[n] = set(files[n])
                if n in media.images:  # colour frames are only for overlays: never refuse the capture for them
                    try:
                        images[n] = frame_files(media.images[n], IMAGE_EXTS, "image")
                    except InputError:
                        pass
                elif n in media.videos:
                    try:
                        videos[n] = readers.get(n) or VideoReader(media.videos[n])
                    except InputError as exc:
                        _warn(f"overlays of camera '{n}' without images: {exc}")
            else:
                if n in media.images:
                    images[n] = files[n] = frame_files(media.images[n], IMAGE_EXTS, "image")
                    frame_sets[n] = set(files[n])
                else:
                    videos[n] = readers.get(n) or VideoReader(media.videos[n])
                    files[n] = {}
                    frame_sets[n] = set(range(videos[n].count))
                if source != "background":
                    continue
                plates = [bg_dir / f"{n}{e}" for e in IMAGE_EXTS if (bg_dir / f"{n}{e}").is_file()]
                if not plates:
                    raise InputError(f"{bg_dir}: no background plate for camera '{n}' (expected {n}.png or {n}.jpg)")
                backgrounds[n] = plates[0]
        if source == "masks":  # overlay images of another size than the masks are left out
            for c in cams:
                if images.get(c.name):
                    first = images[c.name][min(images[c.name])]
                    try:
                        size = image_size(first)
                    except InputError:
                        size = None
                elif c.name in videos:
                    first, size = videos[c.name].path, videos[c.name].size
                else:
                    continue
                if size != (c.width, c.height):
                    _warn(f"{first}: camera '{c.name}' images are not the size of its masks "
                          f"({c.width}x{c.height}): overlays without images")
                    images.pop(c.name, None)
                    videos.pop(c.name, None)

        if frames is None:
            sets = [frame_sets[n] for n in names]
            if any(n in videos and source != "masks" for n in names):
                all_frames = sorted(set.intersection(*sets)) if sets else []
                if sets and any(s != sets[0] for s in sets):
                    _warn(f"{root}: the cameras have different numbers of frames: using the "
                          f"{len(all_frames)} they all have")
            else:
                all_frames = sorted(set().union(*sets))
        else:
            all_frames = sorted({int(f) for f in frames})
        for n in names:
            for fr in all_frames:
                if fr not in frame_sets[n]:
                    if source != "masks" and n in videos:
                        raise InputError(f"{videos[n].path}: frame {fr} is not in the video of camera '{n}' "
                                         f"({videos[n].count} frames, 0..{videos[n].count - 1})")
                    base = (masks_dir if source == "masks" else images_dir) / n
                    raise InputError(f"{base / f'{fr:06d}.png'}: missing {kind} of camera '{n}' for frame {fr:06d}")
        if not all_frames:
            raise InputError(f"{masks_dir if source == 'masks' else images_dir}: no frames (files like 000000.png)")
        prescan_frames(cams, files, all_frames, kind)
        rates = sorted({round(v.fps, 3) for v in videos.values() if v.fps})
        if len(rates) > 1:
            _warn(f"{root}: the videos have different frame rates ({', '.join(f'{r:g}' for r in rates)} fps)")
        fps = float(next(v.fps for v in videos.values() if v.fps)) if rates else None
        up_vec, up_source = find_up(calibrated_all, given=up, calibration_up=meta["up"],
                                    calibration_name=meta["source"].name)
        if up is None and meta["up"] is None:
            _warn(f"up axis: {up_source}")
        if note:
            _warn(note)
        options = {"calibration": calibration, "units": units, "resized": resized, "up": up, "masks": masks}
        return cls(root, cams, all_frames, up_vec, source, files, images, backgrounds, videos, fps,
                   meta["source"], options, up_source=up_source, masks_note=note,
                   camera_frames={n: sorted(frame_sets[n]) for n in names})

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
        return bool(self._images) or bool(self._videos)

    def _check_frame(self, frame) -> int:
        if int(frame) not in set(self.frames):
            raise InputError(f"{self.root}: frame {int(frame):06d} is not in this capture "
                             f"(frames {self.frames[0]:06d}..{self.frames[-1]:06d}, {len(self.frames)} in all)")
        return int(frame)

    def _cam(self, cam):
        return self.cameras[cam] if isinstance(cam, int) else self._camera(cam)

    def mask_paths(self, frame) -> list:
        """Paths of the mask files (or colour images, for background subtraction) of ``frame``, .cameras order.

        Cameras whose frames come from a video have no file: InputError."""
        frame = self._check_frame(frame)
        out = []
        for c in self.cameras:
            path = self._files[c.name].get(frame)
            if path is None:
                raise InputError(f"camera '{c.name}': frame {frame} comes from {self._videos[c.name].path}, not a file")
            out.append(path)
        return out

    def background_path(self, cam):
        """Path of the empty-scene plate of camera ``cam`` (name or index), or None without background/."""
        return self._backgrounds.get(self._cam(cam).name)

    def background_image(self, cam) -> np.ndarray | None:
        """The empty-scene plate of camera ``cam`` as read (read once), or None without background/."""
        c = self._cam(cam)
        if c.name not in self._backgrounds:
            return None
        if c.name not in self._plates:
            self._plates[c.name] = read_image_file(self._backgrounds[c.name])
        return self._plates[c.name]

    @property
    def mask_method(self) -> str:
        """How the silhouettes are made: "files" (masks/), "plate", "segment" or "median"."""
        return {"masks": "files", "background": "plate"}.get(self.source, self.source)

    def mask(self, frame, cam) -> np.ndarray:
        """(height, width) uint8 0/1 silhouette of camera ``cam`` (name or index) at ``frame``."""
        frame = self._check_frame(frame)
        c = self._cam(cam)
        if self.source == "masks":
            path = self._files[c.name][frame]
            m = mask_to_binary(read_image_file(path, png_only=path.suffix.lower() == ".png"), str(path))
        elif self.source in ("segment", "median"):
            m = self._made_mask(frame, c)
            path = self._files[c.name].get(frame) or self._videos[c.name].path
        else:
            path = self._files[c.name].get(frame) or self._videos[c.name].path
            img = self._colour(c.name, frame)
            bg = self.background_image(c.name)
            if bg.shape[:2] != img.shape[:2]:
                raise InputError(f"{self._backgrounds[c.name]}: plate is {bg.shape[1]}x{bg.shape[0]} "
                                 f"but camera '{c.name}' images are {img.shape[1]}x{img.shape[0]}")
            m = background_subtract(img, bg)
        if m.shape != (c.height, c.width):
            raise InputError(f"{path}: camera '{c.name}' expects {c.width}x{c.height} "
                             f"but the {'mask' if self.source == 'masks' else 'image'} is {m.shape[1]}x{m.shape[0]}"
                             f" (all of a camera's images must have one size)")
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

    def _made_mask(self, frame: int, c) -> np.ndarray:
        """A mask made from the colour frame by segment or median, cleaned (:func:`~warpfit.capture.masks.
        clean_person`); the last frame's are kept (the fit and the hull read a frame's masks more than once)."""
        from .masks import clean_person
        from .plates import subtract_plate

        key = (frame, c.name)
        if key in self._made:
            return self._made[key]
        img = self.image(frame, c.name)
        if self.source == "segment":
            from .segmentation import EXTREMITY_BONES, PersonSegmenter

            if self._segmenter is None:
                self._segmenter = PersonSegmenter()
            raw, marks = self._segmenter(img)
            m = clean_person(raw, marks, bones=EXTREMITY_BONES)
        else:
            plate = self.median_plate(c.name)
            if plate.shape[:2] != img.shape[:2]:
                raise InputError(f"camera '{c.name}': frame {frame} is {img.shape[1]}x{img.shape[0]} but its "
                                 f"other frames are {plate.shape[1]}x{plate.shape[0]}")
            m = subtract_plate(img, plate)
        if any(k[0] != frame for k in self._made):
            self._made.clear()
        self._made[key] = m
        return m

    def median_plate(self, cam) -> np.ndarray:
        """(H, W, 3) uint8 BGR temporal-median plate of camera ``cam`` (name or index) from the frames where the
        person moved most (:mod:`warpfit.capture.plates`), made once; ``plate_frames[name]`` lists them."""
        from .plates import plate_for_camera

        c = self._cam(cam)
        if c.name not in self._plates:
            frames = self.camera_frames.get(c.name) or self.frames
            where = str(self._videos[c.name].path if c.name in self._videos else self.root / "images" / c.name)
            plate, used = plate_for_camera(lambda f: _bgr8(self._colour(c.name, f)), frames, where=where)
            self._plates[c.name], self.plate_frames[c.name] = plate, used
        return self._plates[c.name]

    def _colour(self, name: str, frame: int):
        """The colour frame of camera ``name`` as read (file or video), or None."""
        path = self._images.get(name, {}).get(frame)
        if path is not None:
            return read_image_file(path)
        video = self._videos.get(name)
        if video is not None and 0 <= frame < video.count:
            return video.read(frame)
        return None

    def image(self, frame, cam) -> np.ndarray | None:
        """(H, W, 3) uint8 BGR colour frame of camera ``cam`` (name or index), or None without images/videos."""
        if not self.has_images:
            return None
        frame = self._check_frame(frame)
        img = self._colour(self._cam(cam).name, frame)
        return None if img is None else _bgr8(img)

    def _camera(self, name):
        for c in self.cameras:
            if c.name == name:
                return c
        raise InputError(f"{self.root}: no camera named {name!r} in this capture")
