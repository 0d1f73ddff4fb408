"""``warpfit demo``: a random body of the model (seeded), in the A-pose, written as a PLY (first version)."""

from __future__ import annotations

import argparse


def add_parser(subparsers):
    p = subparsers.add_parser("demo", help="write a random posed body of the model as a PLY",
                              description="Sample a random body from the PCA model (seeded), pose it, write a PLY.")
    p.add_argument("--out", default="warpfit-demo", help="output folder (default ./warpfit-demo)")
    p.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    p.add_argument("--pose", default="apose", choices=["rest", "apose", "tpose"], help="named pose (default apose)")
    return p


def run(args) -> int:
    import os

    import numpy as np

    from ..model import BodyModel
    from ..outputs import write_json, write_ply

    model = BodyModel.load()
    rng = np.random.default_rng(args.seed)
    shape = np.clip(rng.normal(size=model.num_shape), -2.0, 2.0)  # a plausible body: within +-2 sigma
    out = model.forward(shape=shape, pose=model.pose_preset(args.pose))
    os.makedirs(args.out, exist_ok=True)
    ply = os.path.join(args.out, "body.ply")
    write_ply(ply, out.vertices, model.faces)
    write_json(os.path.join(args.out, "joints.json"), {k: v.tolist() for k, v in out.canonical_joints.items()})
    write_json(os.path.join(args.out, "params.json"),
               {"shape": shape.tolist(), "pose": model.pose_to_dict(model.pose_preset(args.pose)),
                "pose_name": args.pose, "translation": [0.0, 0.0, 0.0], "seed": args.seed})
    height = out.vertices[:, 2].max() - out.vertices[:, 2].min()
    print(f"demo: wrote {ply} ({model.num_vertices} vertices, {height:.2f} m tall, pose {args.pose}) "
          f"and joints.json, params.json in {os.path.abspath(args.out)}")
    return 0
