"""Frame selection: ``--frames`` specs such as ``"0:10"``, ``"3"``, ``"0,2,5"``, ``"10:"``, ``"0:100:10"``."""

from __future__ import annotations

from ..errors import InputError


def parse_frames(spec, available) -> list[int]:
    """spec: None/"" (all), "N", "A:B" (B exclusive, either side may be empty), "A:B:S", or a comma list of
    those; available: the capture's frame numbers. Returns the sorted selected frames that exist.

    Raises InputError on a malformed spec or when a named single frame does not exist or nothing is selected.
    """
    available = sorted(int(f) for f in available)
    if spec is None or str(spec).strip() in ("", "all", ":"):
        return available
    have = set(available)
    chosen = set()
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
                chosen.update(f for f in range(start, stop, step) if f in have)
            else:
                f = int(part)
                if f not in have:
                    raise InputError(f"argument '--frames': frame {f} is not in the capture (it has {_span(available)})")
                chosen.add(f)
        except ValueError:
            raise InputError(f"argument '--frames' expects e.g. '3', '0:10', '0,2,5' but got {spec!r}") from None
    if not chosen:
        raise InputError(f"argument '--frames' {spec!r} selects no frame of the capture ({_span(available)})")
    return sorted(chosen)


def _span(frames) -> str:
    if not frames:
        return "no frames"
    return f"{len(frames)} frames, {frames[0]}..{frames[-1]}"
