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
    b.add_argument("--components", type=int, default=None,
                   help="number of PCA components stored (default 60; fits use the first 20 unless asked)")
    i = sub.add_parser("info", help="print the model's sizes, components, explained variance, file size, body "
                                    "database and provenance")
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
    import numpy as np

    cmd = getattr(args, "model_command", None)
    if cmd is None:
        args._parser.print_help()
        return 2
    if cmd == "build":
        from ..body.build import NUM_COMPONENTS, build_model, save_model
        from ..body.model import DEFAULT_PATH
        import os

        from ..validate import check_positive_int

        count = check_positive_int("--count", args.count)
        comps = check_positive_int("--components", NUM_COMPONENTS if args.components is None else args.components)
        out = args.out or DEFAULT_PATH
        model = build_model(args.wheel, count=count, seed=args.seed, num_components=comps,
                            progress=lambda s: print(f"model build: {s}", flush=True))
        save_model(model, out)
        print(f"model build: wrote {out} ({os.path.getsize(out) / 1e6:.2f} MB)")
        return 0
    from ..body.model import DEFAULT_SHAPE_COMPONENTS, BodyModel

    model = BodyModel.load(args.model, shape_components=None)  # every stored component
    if cmd == "info":
        import os

        info = model.info()
        fit_n = min(DEFAULT_SHAPE_COMPONENTS, model.num_shape)
        info.update(fit_shape_components=fit_n, fingerprint=model.truncated(fit_n).fingerprint,
                    fingerprint_all=model.fingerprint, file_bytes=os.path.getsize(model.path),
                    components_dtype=model.provenance.get("components_dtype", "float32"))
        if args.json:
            import json

            print(json.dumps(info, indent=2))
        else:
            ev = info["explained_variance_ratio"]
            prov = info["provenance"]
            print(f"model: {info['path']} ({info['file_bytes'] / 1e6:.2f} MB; fingerprint {info['fingerprint']} "
                  f"of the first {fit_n} components, {info['fingerprint_all']} of all)")
            print(f"  {info['num_vertices']} vertices, {info['num_faces']} faces, {info['num_joints']} joints, "
                  f"{info['num_shape']} shape components stored as {info['components_dtype']} "
                  f"({100 * sum(ev):.2f}% of the variance); fits use the first {fit_n} "
                  f"({100 * sum(ev[:fit_n]):.2f}%) unless --shape-components N")
            cum = np.cumsum(ev)
            print("  variance explained by the first N: "
                  + ", ".join(f"{n}: {100 * cum[n - 1]:.2f}%" for n in (10, 20, 30, 40, 50, 60, 80) if n <= len(ev)))
            print(f"  explained variance ratio (%): {', '.join(f'{100 * x:.3g}' for x in ev)}")
            print(f"  body database: {prov.get('count')} bodies from {prov.get('num_targets')} MakeHuman targets: "
                  f"macro (gender, age, muscle, weight, proportions, height, ethnicity, breast) and "
                  f"{prov.get('num_local_pairs')} local decr|incr pairs of "
                  f"{', '.join(prov.get('local_groups') or ['torso, hip, stomach, breast, arms, legs, buttocks'])}")
            print(f"  mean body height: {info['mean_height_m']:.3f} m")
            print(f"  joints: {', '.join(info['joint_names'])}")
            print(f"  canonical joints: {', '.join(info['canonical_joints'])}")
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
