"""Frames: ``--frames`` specs such as ``"0:10"``, ``"3"``, ``"0,2,5"``, ``"10:"``, ``"0:100:10"``, and video
files decoded one frame at a time (:class:`VideoReader`)."""

from __future__ import annotations

import warnings
from pathlib import Path

import cv2
import numpy as np

from ..errors import InputError

VIDEO_EXTS = (".mp4", ".avi", ".mov")
SKIP_MAX = 48  # a forward jump of up to this many frames decodes through them; further ones seek
MAX_VIDEO_PIXELS = 100_000_000  # a video whose header says larger frames is refused before one is decoded
MAX_VIDEO_FRAMES = 2_000_000  # ... or more frames (18 h at 30 fps): a corrupt header, or a video to split


def parse_frames(spec, available) -> list[int]:
    """spec: None/"" (all), "N", "A:B" (B exclusive, either side may be empty), "A:B:S", or a comma list of
    those; available: the capture's frame numbers. Returns the sorted selected frames that exist.

    Raises InputError on a malformed spec or when a named single frame does not exist or nothing is selected.
    """
    available = sorted(int(f) for f in available)
    have = set(available)
    if spec is None or str(spec).strip() in ("", "all", ":"):
        return available
    chosen, beyond = set(), False
    for part in str(spec).split(","):
        part = part.strip()
        try:
            if ":" in part:
                bits = part.split(":")
                if len(bits) > 3:
                    raise ValueError
                start = int(bits[0]) if bits[0] else (available[0] if available else 0)
                stop = int(bits[1]) if bits[1] else (available[-1] + 1 if available else 0)
                step = int(bits[2]) if len(bits) == 3 and bits[2] else 1
                if step <= 0:
                    raise ValueError
                single = None
            else:
                single = int(part)
        except ValueError:
            raise InputError(f"argument '--frames' expects e.g. '3', '0:10', '0,2,5' but got {spec!r}") from None
        if single is not None:
            if single not in have:
                raise InputError(f"argument '--frames': frame {single} is not in this capture (it has "
                                 f"{_span(available)})")
            chosen.add(single)
        else:  # the capture's frames in the range, never the range walked: '0:1000000000000' is as fast as '0:10'
            chosen.update(f for f in available if start <= f < stop and (f - start) % step == 0)
            beyond = beyond or bool(available and bits[1] and stop > available[-1] + 1)
    if not chosen:
        raise InputError(f"argument '--frames' {spec!r} selects no frame of the capture ({_span(available)})")
    if beyond:  # a capture (a video) shorter than the range asked for
        warnings.warn(f"argument '--frames' {spec!r} reaches past the last frame ({available[-1]}): using the "
                      f"{len(chosen)} frame(s) it selects of {_span(available)}", stacklevel=2)
    return sorted(chosen)


def _span(frames) -> str:
    if not frames:
        return "no frames"
    return f"{len(frames)} frame{'s' if len(frames) != 1 else ''}, {frames[0]}..{frames[-1]}"


def _video_file_size(path: Path) -> int:
    """A video must be a regular, non-empty file (a FIFO or a device is refused unread). Returns its size."""
    import stat

    try:
        st = path.stat()
    except OSError as exc:
        what = "does not exist" if isinstance(exc, FileNotFoundError) else f"cannot be read ({exc.strerror or exc})"
        raise InputError(f"{path}: video file {what}") from None
    if not stat.S_ISREG(st.st_mode):
        kind = "a FIFO (named pipe)" if stat.S_ISFIFO(st.st_mode) else "a folder" if stat.S_ISDIR(st.st_mode) else (
            "a device" if stat.S_ISCHR(st.st_mode) or stat.S_ISBLK(st.st_mode) else "not a regular file")
        raise InputError(f"{path}: the video is {kind}, not a regular file: replace it with the file")
    if st.st_size == 0:
        raise InputError(f"{path}: empty video file (0 bytes): rewrite it")
    return int(st.st_size)


class VideoReader:
    """One video file, decoded on demand with OpenCV: frame ``i`` is the ``i``-th decoded frame (from 0).

    Only the last decoded frame is kept. Reading the next frame, or a few ahead, decodes forward; any other
    frame seeks (``CAP_PROP_POS_FRAMES``). ``size`` (width, height), ``count`` and ``fps`` come from the
    container; the size is checked against the first decoded frame when the file is opened.
    """
    def __init__(self, path):

        self.path = Path(path)
        nbytes = _video_file_size(self.path)
        self._cap = cv2.VideoCapture(str(self.path))
        if not self._cap.isOpened():
            raise InputError(f"{self.path}: cannot open the video (unsupported or corrupt; OpenCV reads mp4, avi, "
                             f"mov with FFmpeg)")
        # the container's header, checked before the first frame is decoded
        w, h = (int(self._cap.get(p)) for p in (cv2.CAP_PROP_FRAME_WIDTH, cv2.CAP_PROP_FRAME_HEIGHT))
        if w * h > MAX_VIDEO_PIXELS:
            self._cap.release()
            raise InputError(f"{self.path}: the video's header says {w}x{h} pixels a frame, more than the "
                             f"{MAX_VIDEO_PIXELS // 10**6} megapixels warpfit decodes: check the file (corrupt, or "
                             f"resize it)")
        self.count = int(self._cap.get(cv2.CAP_PROP_FRAME_COUNT))
        if self.count > MAX_VIDEO_FRAMES or self.count > nbytes:
            self._cap.release()
            raise InputError(f"{self.path}: the video's header says {self.count} frames in a {nbytes}-byte file "
                             f"(at most {MAX_VIDEO_FRAMES} and one byte a frame): the file is corrupt, re-encode it "
                             f"(e.g. ffmpeg -i IN OUT.mp4)")
        fps = float(self._cap.get(cv2.CAP_PROP_FPS))
        self.fps = fps if np.isfinite(fps) and fps > 0 else None
        self._next = 0  # the frame the next read() returns
        self._last = None  # (frame, image) of the last decoded frame
        first = self.read(0)
        self.size = (int(first.shape[1]), int(first.shape[0]))
        if self.count <= 0:
            raise InputError(f"{self.path}: the video reports no frame count; re-encode it (e.g. ffmpeg -i IN OUT.mp4)")

    def read(self, frame: int) -> np.ndarray:
        """(H, W, 3) uint8 BGR image of ``frame``."""

        frame = int(frame)
        if self._last is not None and self._last[0] == frame:
            return self._last[1]
        if frame < 0 or (self.count > 0 and frame >= self.count):
            raise InputError(f"{self.path}: frame {frame} is not in the video ({self.count} frames, 0..{self.count - 1})")
        if not (0 <= frame - self._next <= SKIP_MAX):
            self._cap.set(cv2.CAP_PROP_POS_FRAMES, frame)
            self._next = frame
        while self._next < frame:
            if not self._cap.grab():
                break
            self._next += 1
        ok, img = self._cap.read() if self._next == frame else (False, None)
        if not ok or img is None:
            self._next = -SKIP_MAX - 1  # unknown position: the next read seeks
            raise InputError(f"{self.path}: cannot decode frame {frame} (the video says it has {self.count} frames)")
        self._next = frame + 1
        if img.ndim == 2:
            img = np.repeat(img[..., None], 3, axis=2)
        img = np.ascontiguousarray(img[..., :3])
        self._last = (frame, img)
        return img

    def close(self) -> None:
        self._cap.release()
