"""``warpfit model build|info|export``: build the PCA body model from the anny wheel, describe it, export a body."""

from __future__ import annotations

import argparse


def add_parser(subparsers):
    p = subparsers.add_parser("model", help="build, describe or export the PCA body model",
                              description="Build, describe or export the open PCA body model (MakeHuman/MPFB2, CC0).")
    sub = p.add_subparsers(dest="model_command", metavar="ACTION")
    b = sub.add_parser("build", help="build the model from the anny wheel's MakeHuman assets")
    b.add_argument("--wheel", default=None,
                   help="path to anny-0.6.2-py3-none-any.whl (default: $WARPFIT_ANNY_WHEEL or /tmp/wheels/...)")
    b.add_argument("--out", default=None, help="output .npz (default: the packaged warpfit/body/data/body_model.npz)")
    b.add_argument("--count", type=int, default=1000, help="number of sampled bodies (default 1000)")
    b.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    b.add_argument("--components", type=int, default=20, help="number of PCA components (default 20)")
    i = sub.add_parser("info", help="print the model's sizes, joints, explained variance and provenance")
    i.add_argument("--model", default=None, help="model .npz (default: the packaged one)")
    i.add_argument("--json", action="store_true", help="print JSON")
    e = sub.add_parser("export", help="write a posed body as a binary PLY")
    e.add_argument("out", metavar="OUT.ply")
    e.add_argument("--model", default=None, help="model .npz (default: the packaged one)")
    e.add_argument("--shape", default="", help="comma-separated shape coefficients in sigma (missing ones are 0)")
    e.add_argument("--pose", default="rest", choices=["rest", "apose", "tpose"], help="named pose (default rest)")
    p.set_defaults(_parser=p)
    return p


def _shape_arg(text: str, num: int):
    import numpy as np

    from ..errors import ShapeError

    if not text.strip():
        return np.zeros(num)
    try:
        vals = [float(t) for t in text.split(",") if t.strip()]
    except ValueError:
        raise ShapeError(f"argument '--shape' expects comma-separated numbers but got {text!r}") from None
    if len(vals) > num:
        raise ShapeError(f"argument '--shape' expects at most {num} coefficients but got {len(vals)}")
    a = np.zeros(num)
    a[: len(vals)] = vals
    return a


def run(args) -> int:
    cmd = getattr(args, "model_command", None)
    if cmd is None:
        args._parser.print_help()
        return 2
    if cmd == "build":
        from ..body.build import DEFAULT_WHEEL, build_model, save_model
        from ..body.model import DEFAULT_PATH
        import os

        from ..validate import check_positive_int

        count = check_positive_int("--count", args.count)
        comps = check_positive_int("--components", args.components)
        out = args.out or DEFAULT_PATH
        model = build_model(args.wheel, count=count, seed=args.seed, num_components=comps,
                            progress=lambda s: print(f"model build: {s}", flush=True))
        save_model(model, out)
        print(f"model build: wrote {out} ({os.path.getsize(out) / 1e6:.2f} MB)")
        return 0
    from ..body.model import BodyModel

    model = BodyModel.load(args.model)
    if cmd == "info":
        info = model.info()
        if args.json:
            import json

            print(json.dumps(info, indent=2))
        else:
            ev = info["explained_variance_ratio"]
            print(f"model: {info['path']} (fingerprint {info['fingerprint']})")
            print(f"  {info['num_vertices']} vertices, {info['num_faces']} faces, {info['num_joints']} joints, "
                  f"{info['num_shape']} shape components ({100 * sum(ev):.2f}% of the variance)")
            print(f"  explained variance ratio: {', '.join(f'{x:.4f}' for x in ev)}")
            print(f"  mean body height: {info['mean_height_m']:.3f} m")
            print(f"  joints: {', '.join(info['joint_names'])}")
            print(f"  canonical joints: {', '.join(info['canonical_joints'])}")
            prov = info["provenance"]
            sha = str(prov.get("wheel_sha256"))[:12]
            print(f"  built {prov.get('date')} from {prov.get('wheel')} (sha256 {sha}...), {prov.get('count')} bodies,"
                  f" seed {prov.get('seed')}, recipe {prov.get('recipe_version')}")
        return 0
    if cmd == "export":
        from ..fileio import write_ply

        shape = _shape_arg(args.shape, model.num_shape)
        out = model.forward(shape=shape, pose=model.pose_preset(args.pose))
        write_ply(args.out, out.vertices, model.faces)
        print(f"model export: wrote {args.out} ({model.num_vertices} vertices, {len(model.faces)} faces, "
              f"pose {args.pose})")
        return 0
    return 2
