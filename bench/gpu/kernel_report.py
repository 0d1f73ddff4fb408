"""Static report of warpfit's CUDA kernels, built here without a GPU: registers, local-memory frame, static and
dynamic shared memory per kernel, and (with ``cuobjdump``) the SASS size of each loop.

Warp's CPU wheel carries NVRTC, so ``wp.compile_aot_module`` builds a kernel module for an sm_XX target on a
machine with no CUDA driver. This compiles one module (``--module``: a warpfit.kernels module) with the
overloads named in ``--overload``, reads each kernel's register count, frame and shared memory from the cubin's
ELF (``.nv.info`` attributes) and the module's metadata, and, where ``cuobjdump`` is found (``$CUOBJDUMP``,
PATH, or the ``nvidia-cuda-cuobjdump`` wheel unpacked anywhere), lists the loops (backward branches) of the
kernels named in ``--loops``, their instruction counts and barriers. Counts are static (one pass over a loop
body), not a profile.

    python bench/gpu/kernel_report.py --module distance --block-dim 32 \\
        --overload edt_line_pba:sq_in=int16 --loops edt_line_pba
"""

from __future__ import annotations

import argparse
import glob
import json
import os
import re
import shutil
import struct
import subprocess
import sys
import tempfile

_ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
if _ROOT not in sys.path:
    sys.path.insert(0, _ROOT)

# .nv.info attribute codes (per-kernel entries: symbol index, value)
_EIATTR_REGCOUNT = 0x2F
_EIATTR_FRAME_SIZE = 0x11


def _sections(b: bytes):
    shoff = struct.unpack_from("<Q", b, 0x28)[0]
    entsize, num, strndx = struct.unpack_from("<HHH", b, 0x3A)
    out = []
    for i in range(num):
        name, typ, _, _, off, size, _, info, _, _ = struct.unpack_from("<IIQQQQIIQQ", b, shoff + i * entsize)
        out.append({"name": name, "type": typ, "off": off, "size": size, "info": info})
    strtab = out[strndx]["off"]
    for s in out:
        s["name"] = b[strtab + s["name"]:b.index(b"\0", strtab + s["name"])].decode()
    return out


def _symbols(b: bytes, sections):
    symtab = next(s for s in sections if s["type"] == 2)
    strtab = next(s for s in sections if s["name"] == ".strtab")
    names = {}
    for i in range(symtab["size"] // 24):
        name = struct.unpack_from("<I", b, symtab["off"] + 24 * i)[0]
        names[i] = b[strtab["off"] + name:b.index(b"\0", strtab["off"] + name)].decode()
    return names


def _nv_info(data: bytes):
    """Attributes of an .nv.info section: code -> list of values (bytes for sized entries)."""
    i, out = 0, {}
    while i + 2 <= len(data):
        fmt, attr = data[i], data[i + 1]
        i += 2
        if fmt == 1:
            val = None
        elif fmt == 2:
            val, i = data[i], i + 1
        elif fmt == 3:
            val, i = struct.unpack_from("<H", data, i)[0], i + 2
        elif fmt == 4:
            size = struct.unpack_from("<H", data, i)[0]
            val, i = data[i + 2:i + 2 + size], i + 2 + size
        else:
            break
        out.setdefault(attr, []).append(val)
    return out


def cubin_kernels(path: str) -> dict:
    """Forward kernels of a cubin -> {"registers", "frame_bytes", "static_shared_bytes"}."""
    b = open(path, "rb").read()
    sections = _sections(b)
    syms = _symbols(b, sections)
    info = _nv_info(next((b[s["off"]:s["off"] + s["size"]] for s in sections if s["name"] == ".nv.info"), b""))

    def per_kernel(code):
        return {syms[struct.unpack_from("<I", v)[0]]: struct.unpack_from("<I", v, 4)[0] for v in info.get(code, [])}

    regs, frame = per_kernel(_EIATTR_REGCOUNT), per_kernel(_EIATTR_FRAME_SIZE)
    out = {}
    for name in regs:
        if name.endswith("_cuda_kernel_forward"):
            shared = next((s["size"] for s in sections if s["name"] == ".nv.shared." + name), 0)
            out[name] = {"registers": regs[name], "frame_bytes": frame.get(name, 0), "static_shared_bytes": shared}
    return out


def find_cuobjdump():
    for cand in [os.environ.get("CUOBJDUMP"), shutil.which("cuobjdump")]:
        if cand and os.path.exists(cand):
            return cand
    hits = glob.glob("/tmp/**/nvidia/cu*/bin/cuobjdump", recursive=True)
    return hits[0] if hits else None


def sass_loops(sass: str, kernel: str):
    """Loops of one kernel in ``cuobjdump -sass`` text: (start, end, instructions, barriers, LDS, STS, LDG, STG)."""
    lines = sass.splitlines()
    i0 = next(i for i, l in enumerate(lines) if "Function : " in l and kernel in l)
    ins = []
    for line in lines[i0 + 1:]:
        if "Function : " in line:
            break
        m = re.match(r"\s*/\*([0-9a-f]{4,})\*/\s*(.*?);", line)
        if m:
            ins.append((int(m.group(1), 16), m.group(2)))
    at = {a: k for k, (a, _) in enumerate(ins)}
    loops = []
    for k, (a, text) in enumerate(ins):
        m = re.search(r"BRA\s.*?0x([0-9a-f]+)", text)
        if m and int(m.group(1), 16) <= a and int(m.group(1), 16) in at:
            body = [t for _, t in ins[at[int(m.group(1), 16)]:k + 1]]
            count = lambda op: sum(re.search(rf"\b{op}\b", t) is not None for t in body)  # noqa: E731
            loops.append((int(m.group(1), 16), a, len(body), count("BAR.SYNC(.DEFER_BLOCKING)?"),
                          sum("LDS" in t for t in body), sum("STS" in t for t in body),
                          sum("LDG" in t for t in body), sum("STG" in t for t in body)))
    return loops, len(ins)


def _import_warpfit():
    """warpfit with warpfit.kernels: an install maps kernels/ there; a bare checkout gets an alias."""
    try:
        import warpfit.kernels  # noqa: F401
    except ImportError:
        import kernels

        sys.modules["warpfit.kernels"] = kernels
        import warpfit

        warpfit.kernels = kernels


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--module", default="distance", help="warpfit.kernels module")
    ap.add_argument("--arch", type=int, default=90)
    ap.add_argument("--block-dim", type=int, default=256, help="the module's block_dim (tile kernels: launch_tiled's)")
    ap.add_argument("--overload", action="append", default=[],
                    help="KERNEL:ARG=DTYPE[+ARG=DTYPE...] for a generic kernel (1D arrays), "
                         "e.g. edt_line_pba:sq_in=int16")
    ap.add_argument("--loops", action="append", default=[], help="kernel name prefix whose SASS loops to list")
    ap.add_argument("--json", default=None)
    ap.add_argument("--sass", default=None, help="also write the module's full SASS listing here")
    a = ap.parse_args(argv)

    _import_warpfit()
    import importlib

    import warp as wp

    wp.config.quiet = True
    mod = importlib.import_module("warpfit.kernels." + a.module)
    wp.set_module_options({"block_dim": a.block_dim}, module=mod)
    for spec in a.overload:
        name, _, args = spec.partition(":")
        types = {}
        for item in filter(None, args.split("+")):
            arg, _, dtype = item.partition("=")
            types[arg] = wp.array(dtype=getattr(wp, dtype))
        wp.overload(getattr(mod, name), types)
    out_dir = tempfile.mkdtemp(prefix="kernel_report_")
    cubin = [str(p) for p in wp.compile_aot_module(mod, arch=a.arch, module_dir=out_dir, use_ptx=False)][0]
    meta = json.load(open(glob.glob(os.path.join(out_dir, "*.meta"))[0]))
    report = cubin_kernels(cubin)
    for name, row in report.items():
        row["dynamic_shared_bytes"] = meta.get(name + "_smem_bytes", 0)
    print(f"sm_{a.arch}, block_dim {a.block_dim}, warp {wp.config.version}")
    print(f"{'kernel':58s} {'regs':>4s} {'frame':>5s} {'smem':>6s}")
    for name, row in sorted(report.items()):
        smem = row["static_shared_bytes"] + row["dynamic_shared_bytes"]
        print(f"{name[:-len('_cuda_kernel_forward')]:58s} {row['registers']:4d} {row['frame_bytes']:5d} {smem:6d}")
    if a.loops:
        tool = find_cuobjdump()
        if tool is None:
            print("no cuobjdump (set $CUOBJDUMP, or unpack the nvidia-cuda-cuobjdump wheel under /tmp): loops skipped")
        else:
            run = subprocess.run([tool, "-sass", cubin], capture_output=True, text=True)
            if run.returncode != 0:
                raise SystemExit(f"kernel_report: {tool} -sass failed: {(run.stderr or run.stdout).strip()[:300]}")
            sass = run.stdout
            if a.sass:
                with open(a.sass, "w") as f:
                    f.write(sass)
            for prefix in a.loops:
                for name in sorted(k for k in report if k.startswith(prefix + "_")):
                    loops, total = sass_loops(sass, name)
                    report[name]["sass_instructions"] = total
                    report[name]["loops"] = loops
                    print(f"\n{name}: {total} SASS instructions; loops "
                          "(start-end: instructions, BAR, LDS, STS, LDG, STG)")
                    for lo, hi, n, bars, lds, sts, ldg, stg in loops:
                        print(f"  {lo:05x}-{hi:05x}: {n:4d}  {bars} BAR  {lds} LDS  {sts} STS  {ldg} LDG  {stg} STG")
    if a.json:
        with open(a.json, "w") as f:
            json.dump(report, f, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
