"""Regenerate the bad-input corpus: ``python tests/bad_inputs/make_corpus.py`` (writes tests/bad_inputs/cases/).

Every case starts from one tiny clean synthetic capture (4 cameras, 64 x 64, one frame) and breaks one thing.
``cases.json`` records, per case, the command to run, the exit status it must give and a regular expression the
one-line error must match. The committed folders are the corpus; this script documents how each was made.
"""

from __future__ import annotations

import json
import shutil
import sys
from pathlib import Path

import cv2
import numpy as np

HERE = Path(__file__).resolve().parent
CASES = HERE / "cases"
SIZE, NCAM = 64, 4


def _base(tmp: Path) -> Path:
    from warpfit.synth import synthesize

    base = tmp / "base"
    if base.exists():
        shutil.rmtree(base)
    synthesize(base, cameras=NCAM, size=SIZE, frames=1, seed=7)
    shutil.rmtree(base / "gt")  # ground truth is not input; keep the corpus small
    return base


def _cams(case: Path) -> dict:
    return json.loads((case / "cameras.json").read_text())


def _put(case: Path, doc: dict) -> None:
    (case / "cameras.json").write_text(json.dumps(doc, indent=1))


def _mask(case: Path, cam: str = "cam01") -> Path:
    return case / "masks" / cam / "000000.png"


def _rename_camera(case: Path, old: str, new: str, folder: bool = True) -> None:
    doc = _cams(case)
    doc["cameras"][new] = doc["cameras"].pop(old)
    _put(case, doc)
    if folder and "/" not in new:
        (case / "masks" / old).rename(case / "masks" / new)


def _edit(key):
    def deco(fn):
        def apply(case):
            doc = _cams(case)
            fn(doc["cameras"][key] if key else doc)
            _put(case, doc)
        return apply
    return deco


def _rerender_shifted(case: Path, base_gt_body) -> None:
    """cam00 looks to the side so the person is cut by the image's left border (a legal, partial view)."""
    from warpfit.capture.cameras import Camera
    from warpfit.capture.calibration import load_cameras
    from warpfit.ops import rasterize_masks

    cams, _ = load_cameras(case)
    c = cams[0]
    K = c.K.copy()
    K[0, 2] -= 0.35 * c.width
    c2 = Camera(c.name, c.width, c.height, K, c.R, c.t, c.dist)
    verts, faces = base_gt_body
    m = rasterize_masks(verts, faces, [c2], device="cpu")[0]
    doc = _cams(case)
    doc["cameras"][c.name]["K"] = K.tolist()
    _put(case, doc)
    cv2.imwrite(str(_mask(case, c.name)), (m * 255).astype(np.uint8))


def _turned_at_centre(cam: dict) -> dict:
    """R and t of a camera at ``cam``'s centre, turned 10 degrees about its optical axis."""
    R = np.asarray(cam["R"], np.float64)
    R = R.reshape(3, 3) if R.size == 9 else cv2.Rodrigues(R.reshape(3, 1))[0]
    centre = -R.T @ np.ravel(cam["t"])
    turn = cv2.Rodrigues(np.array([[0.0], [0.0], [np.radians(10.0)]]))[0]
    R2 = turn @ R
    return {"R": R2.tolist(), "t": (-R2 @ centre).tolist()}


def build(tmp: Path) -> dict:
    from warpfit.synth import make_capture

    base = _base(tmp)
    gt = make_capture(seed=7, cameras=NCAM, size=SIZE, frames=1).gt[0]
    cases: dict[str, dict] = {}

    def case(name, expect, *, exit=2, command="fit", mutate=None, out=None, args=None):
        d = CASES / name
        if d.exists():
            shutil.rmtree(d)
        shutil.copytree(base, d)
        if mutate:
            mutate(d)
        cases[name] = {"command": command, "exit": exit, "expect": expect, **({"out": out} if out is not None else {}),
                       **({"args": args} if args else {})}

    def rm(rel):
        return lambda d: (shutil.rmtree(d / rel) if (d / rel).is_dir() else (d / rel).unlink())

    def write(rel, data: bytes):
        return lambda d: (d / rel).write_bytes(data)

    def both(*fs):
        return lambda d: [f(d) for f in fs]

    def swap_to_yml(d):
        (d / "cameras.json").unlink()

    # --- calibration files ----------------------------------------------------------------------------------
    case("no_calibration", r"no (calibration|cameras\.json)", mutate=both(rm("cameras.json"), rm("intri.yml"), rm("extri.yml")))
    case("empty_cameras_json", r"cameras\.json.*(empty|invalid JSON|not valid JSON)", mutate=write("cameras.json", b""))
    case("invalid_json", r"cameras\.json.*(invalid|not valid) JSON", mutate=write("cameras.json", b'{"cameras": {"cam00": '))
    case("cameras_not_object", r"cameras\.json", mutate=write("cameras.json", b'{"cameras": [1, 2, 3]}'))
    case("no_cameras_listed", r"cameras\.json.*(no camera|empty)", mutate=write("cameras.json", b'{"units": "m", "cameras": {}}'))
    case("missing_K", r"cameras\.json.*cam00.*\bK\b", mutate=_edit("cam00")(lambda c: c.pop("K")))
    case("missing_R", r"cameras\.json.*cam01.*\bR\b", mutate=_edit("cam01")(lambda c: c.pop("R")))
    case("missing_t", r"cameras\.json.*cam02.*\bt\b", mutate=_edit("cam02")(lambda c: c.pop("t")))
    case("K_wrong_shape", r"cameras\.json.*cam00.*K", mutate=_edit("cam00")(lambda c: c.__setitem__("K", [[1, 0], [0, 1]])))
    case("R_reflection", r"cameras\.json.*cam03.*R is not a rotation \(det = -1",
         mutate=_edit("cam03")(lambda c: c.__setitem__("R", (-np.asarray(c["R"])).tolist())))
    case("R_scaled", r"cameras\.json.*cam01.*R is not a rotation",
         mutate=_edit("cam01")(lambda c: c.__setitem__("R", (1.01 * np.asarray(c["R"])).tolist())))
    case("zero_focal", r"cameras\.json.*cam00.*focal", mutate=_edit("cam00")(lambda c: c["K"][0].__setitem__(0, 0.0)))
    case("negative_focal", r"cameras\.json.*cam02.*focal", mutate=_edit("cam02")(lambda c: c["K"][1].__setitem__(1, -500.0)))
    case("nan_in_K", r"cameras\.json.*cam01.*(NaN|finite)", mutate=write_nonfinite("cam01", "K", "NaN"))
    case("inf_in_t", r"cameras\.json.*cam02.*(inf|finite)", mutate=write_nonfinite("cam02", "t", "Infinity"))
    case("mm_labelled_m", r"cameras\.json.*(km|mm)", mutate=_edit(None)(lambda doc: [
        c.__setitem__("t", (1000 * np.asarray(c["t"])).tolist()) for c in doc["cameras"].values()]))
    case("bad_units", r"cameras\.json.*units", mutate=_edit(None)(lambda doc: doc.__setitem__("units", "cm")))
    case("dist_wrong_length", r"cameras\.json.*cam00.*dist", mutate=_edit("cam00")(lambda c: c.__setitem__("dist", [0.1, 0.2])))
    case("identical_extrinsics", r"cameras\.json.*'cam01' and 'cam02' have identical extrinsics",
         mutate=_edit(None)(lambda doc: doc["cameras"]["cam02"].update(R=doc["cameras"]["cam01"]["R"],
                                                                       t=doc["cameras"]["cam01"]["t"])))
    case("same_camera_centre", r"cameras\.json.*'cam00' and 'cam03' have the same centre",
         mutate=_edit(None)(lambda doc: doc["cameras"]["cam03"].update(_turned_at_centre(doc["cameras"]["cam00"]))))
    # --- EasyMocap yml --------------------------------------------------------------------------------------
    case("intri_without_extri", r"extri\.yml", mutate=both(rm("cameras.json"), rm("extri.yml")))
    case("yml_names_not_matching_masks", r"(cam9|masks)", mutate=both(swap_to_yml, lambda d: _sub_yml(d, "cam03", "cam9x")))
    case("yml_unquoted_numeric_names", r"(quote|numeric)", mutate=both(swap_to_yml, _unquote_yml_names))
    # --- masks ----------------------------------------------------------------------------------------------
    case("mask_folder_without_camera", r"cam07", mutate=lambda d: shutil.copytree(d / "masks" / "cam00", d / "masks" / "cam07"))
    case("camera_without_masks", r"cam02.*(no mask|masks)", mutate=rm("masks/cam02"))
    case("no_masks_folder", r"no masks/ folder", mutate=rm("masks"))
    case("frame_missing_in_one_camera", r"cam03.*000001|000001.*cam03",
         mutate=lambda d: [shutil.copy(_mask(d, c), d / "masks" / c / "000001.png") for c in ("cam00", "cam01", "cam02")])
    case("mis_sized_mask", r"cam01.*64x64|64x64.*cam01|expects 64x64",
         mutate=lambda d: cv2.imwrite(str(_mask(d)), np.zeros((40, 64), np.uint8)))
    case("truncated_png", r"000000\.png.*truncated", mutate=lambda d: _mask(d).write_bytes(_mask(d).read_bytes()[:60]))
    case("jpeg_named_png", r"000000\.png.*not a PNG",
         mutate=lambda d: _mask(d).write_bytes(cv2.imencode(".jpg", cv2.imread(str(_mask(d))))[1].tobytes()))
    case("text_named_png", r"000000\.png.*not a PNG", mutate=lambda d: _mask(d).write_bytes(b"hello, I am not an image\n"))
    case("badly_named_mask", r"frame_1\.png", mutate=lambda d: shutil.copy(_mask(d), d / "masks" / "cam01" / "frame_1.png"))
    case("all_white_mask", r"cam01.*all foreground", mutate=lambda d: cv2.imwrite(str(_mask(d)), np.full((SIZE, SIZE), 255, np.uint8)))
    case("too_few_usable_cameras", r"only 2 usable camera",
         mutate=lambda d: [cv2.imwrite(str(_mask(d, c)), np.zeros((SIZE, SIZE), np.uint8)) for c in ("cam00", "cam01")])
    # --- names and paths ------------------------------------------------------------------------------------
    case("camera_name_dotdot", r"'\.\.'.*not allowed|not allowed.*\.\.", mutate=lambda d: _rename_camera(d, "cam00", "..", folder=False))
    case("camera_name_slash", r"not allowed", mutate=lambda d: _rename_camera(d, "cam00", "a/b", folder=False))
    case("camera_name_space", r"not allowed", mutate=lambda d: _rename_camera(d, "cam00", "cam 00"))
    case("camera_name_unicode", r"not allowed", mutate=lambda d: _rename_camera(d, "cam00", "kamera\u00e9"))
    case("out_inside_masks", r"inside.*masks", out="masks/out")
    # --- parse failures, decode bombs, files checked before reading ------------------------------------------
    case("deep_json", r"cameras\.json.*nested too deeply", mutate=write("cameras.json", b"[" * 100000 + b"]" * 100000))
    case("camera_key_twice", r"cameras\.json.*'cam01' appears twice", mutate=_camera_twice)
    case("K_as_strings", r"cameras\.json.*cam02.*K must be numbers.*'\d",
         mutate=_edit("cam02")(lambda c: c.__setitem__("K", [[str(x) for x in row] for row in c["K"]])))
    case("camera_name_newline", r"'cam00\\n'.*not allowed", mutate=lambda d: _rename_camera(d, "cam00", "cam00\n", folder=False))
    case("png_header_60000", r"000000\.png.*header says 60000x60000", mutate=lambda d: _png_size(_mask(d), 60000, 60000))
    case("png_header_larger_than_calibration", r"cam01.*000000\.png.*expects 64x64.*9000x9000",
         mutate=lambda d: _png_size(_mask(d), 9000, 9000))
    case("mask_size_change_frame1", r"cam02.*000001\.png.*expects 64x64.*64x48", mutate=_size_change_at_frame1)
    case("jpeg_header_huge", r"cam01.*000000\.jpg.*header says 40000x40000", mutate=_huge_jpeg)
    case("empty_png", r"000000\.png.*not a PNG.*empty", mutate=lambda d: _mask(d).write_bytes(b""))
    # --- arguments ------------------------------------------------------------------------------------------
    case("frames_absent", r"frame 7 is not in this capture", args=["--frames", "7"])
    case("frames_huge_range_empty", r"--frames.*selects no frame", args=["--frames", "1:1000000000000"])
    case("frames_huge_range", "", exit=0, command="hull", args=["--frames", "0:1000000000000"])
    case("cameras_comma", r"--cameras.*comma-separated camera names", args=["--cameras", ","])
    case("cameras_unknown", r"no camera named 'cam9'", args=["--cameras", "cam00,cam9"])
    # --- the output folder, before any work -----------------------------------------------------------------
    case("out_empty", r"--out is an empty path", out="")
    case("out_is_file", r"--out .*cameras\.json is a file", out="cameras.json")
    case("out_under_file", r"--out .*lies under the file .*cameras\.json", out="cameras.json/out")
    case("out_in_proc", r"--out /proc/.* system folder /proc", out="/proc/warpfit-out")
    # --- accepted inputs (exit 0): the loaders must take these ------------------------------------------------
    case("png_bytes_after_iend", "", exit=0, command="hull", mutate=lambda d: _mask(d).write_bytes(
        _mask(d).read_bytes() + bytes(range(100))))
    case("mask_zero_one", "", exit=0, command="hull", mutate=lambda d: [
        cv2.imwrite(str(_mask(d, c)), (cv2.imread(str(_mask(d, c)), 0) > 127).astype(np.uint8)) for c in ("cam00", "cam01")])
    case("mask_16bit", "", exit=0, command="hull",
         mutate=lambda d: cv2.imwrite(str(_mask(d)), cv2.imread(str(_mask(d)), 0).astype(np.uint16) * 257))
    case("mask_rgba", "", exit=0, command="hull", mutate=lambda d: cv2.imwrite(
        str(_mask(d)), cv2.cvtColor(cv2.imread(str(_mask(d)), 0), cv2.COLOR_GRAY2BGRA)))
    case("mask_colour", "", exit=0, command="hull", mutate=lambda d: cv2.imwrite(
        str(_mask(d)), cv2.cvtColor(cv2.imread(str(_mask(d)), 0), cv2.COLOR_GRAY2BGR)))
    case("all_black_mask_one_camera", "", exit=0, command="hull",
         mutate=lambda d: cv2.imwrite(str(_mask(d, "cam03")), np.zeros((SIZE, SIZE), np.uint8)))
    case("person_cut_by_border", "", exit=0, command="hull", mutate=lambda d: _rerender_shifted(d, (gt.vertices, gt.faces)))
    return cases


def _camera_twice(d: Path) -> None:
    """cameras.json with camera cam01 written twice (JSON keeps the last one silently)."""
    doc = _cams(d)
    text = json.dumps(doc, indent=1)
    again = json.dumps({"cam01": doc["cameras"]["cam00"]})[1:-1]
    (d / "cameras.json").write_text(text.replace('"cameras": {', '"cameras": {' + again + ",", 1))


def _png_size(p: Path, w: int, h: int) -> None:
    """Rewrite a PNG's IHDR to say w x h (its CRC fixed): a small file whose header promises a huge image."""
    import struct
    import zlib

    data = bytearray(p.read_bytes())
    ihdr = bytes(data[12:16]) + struct.pack(">II", w, h) + bytes(data[24:29])
    data[12:29] = ihdr
    data[29:33] = struct.pack(">I", zlib.crc32(ihdr) & 0xFFFFFFFF)
    p.write_bytes(bytes(data))


def _size_change_at_frame1(d: Path) -> None:
    """A second frame for every camera; cam02's is 64 x 48 (found at open, before frame 0 is fitted)."""
    for c in (f"cam{i:02d}" for i in range(NCAM)):
        shutil.copy(_mask(d, c), d / "masks" / c / "000001.png")
    cv2.imwrite(str(d / "masks" / "cam02" / "000001.png"), np.zeros((48, SIZE), np.uint8))


def _huge_jpeg(d: Path) -> None:
    """cam01's mask as a JPEG whose frame header says 40000 x 40000."""
    import struct

    img = cv2.imread(str(_mask(d)), 0)
    data = bytearray(cv2.imencode(".jpg", img)[1].tobytes())
    i = 2
    while data[i + 1] not in (0xC0, 0xC1, 0xC2):
        i += 2 + struct.unpack(">H", data[i + 2:i + 4])[0]
    data[i + 5:i + 9] = struct.pack(">HH", 40000, 40000)
    _mask(d).unlink()
    (d / "masks" / "cam01" / "000000.jpg").write_bytes(bytes(data))


def write_nonfinite(cam, key, token):
    """Put a JSON-extension token (NaN, Infinity: Python's json reads them, strict parsers refuse) into a field."""
    def apply(d):
        doc = json.loads((d / "cameras.json").read_text())
        v = doc["cameras"][cam][key]
        doc["cameras"][cam][key] = "__POISON__"
        poisoned = json.dumps(_poison(v, token)).replace(f'"{token}"', token)
        (d / "cameras.json").write_text(json.dumps(doc).replace('"__POISON__"', poisoned))
    return apply


def _poison(v, token):
    """Replace the first number of a nested list by a token string."""
    v = json.loads(json.dumps(v))
    if isinstance(v[0], list):
        v[0][0] = token
    else:
        v[0] = token
    return v


def _sub_yml(d: Path, old: str, new: str) -> None:
    for f in ("intri.yml", "extri.yml"):
        p = d / f
        p.write_text(p.read_text().replace(old, new))


def _unquote_yml_names(d: Path) -> None:
    """Rename cameras to numeric names (folders too) and write the yml names list without quotes."""
    import re

    for i in range(NCAM):
        (d / "masks" / f"cam{i:02d}").rename(d / "masks" / f"{i:02d}")
        _sub_yml(d, f"cam{i:02d}", f"{i:02d}")
    for f in ("intri.yml", "extri.yml"):
        p = d / f
        p.write_text(re.sub(r'"(\d\d)"', r"\1", p.read_text()))


if __name__ == "__main__":
    import tempfile

    with tempfile.TemporaryDirectory() as tmp:
        CASES.mkdir(exist_ok=True)
        cases = build(Path(tmp))
    (HERE / "cases.json").write_text(json.dumps(cases, indent=1, sort_keys=True) + "\n")
    print(f"{len(cases)} cases written to {CASES}", file=sys.stderr)
