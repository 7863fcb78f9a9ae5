"""How much of the observed motion's size survives a trained DensePhysNet's image encoder.

    .venv/bin/python scripts/motion_size_response.py runs/slide_collide-cpu/densephysnet-e7-s0 [--sequences 200] [--step 3]

Friction and mass show as the size of a motion (how far a pushed object slides, how far a struck one
moves), so the encoder must keep that size. This feeds ``--sequences`` test-split frames at ``--step``
with their observed-flow channels multiplied by 0, 0.5, 1 and 2 (the channels' values only: the
splat that places them on the object is the 1x one) and prints, per layer, the median over frames of
``|F(s) - F(0)| / |F(1) - F(0)|``, ``F`` the layer's output averaged over the object's bounding box.
A layer that keeps the size prints 0.50 / 2.00; one that divides it out prints 1.00 / 1.00. The
run is not changed.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import torch
from omegaconf import OmegaConf

from densephys.analysis.probes import bbox_features
from densephys.data.sequences import load_sequences
from densephys.data.splits import dataset_path
from densephys.training.folders import load_trained_model


def _features(net, depth, obs, seg, scale: float, layer) -> np.ndarray:
    """The object-averaged output of ``layer`` (R_v when None) with the flow channels times ``scale``."""
    original = type(net)._observed_motion
    net._observed_motion = lambda *a, **k: [f * scale for f in original(net, *a, **k)]
    seen = {}
    hook = None if layer is None else layer.register_forward_hook(lambda m, i, o: seen.__setitem__("out", o))
    try:
        with torch.no_grad():
            r_v = net._physical(depth, None, torch.zeros(len(depth), dtype=torch.bool), obs)[0]
    finally:
        del net._observed_motion
        if hook is not None:
            hook.remove()
    return bbox_features(seen.get("out", r_v), seg, torch.zeros(len(depth), dtype=torch.long), pool=1, on_empty="full")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run", help="a trained run folder")
    ap.add_argument("--sequences", type=int, default=200)
    ap.add_argument("--step", type=int, default=3, help="the frame read (>= 1: it needs a previous motion)")
    args = ap.parse_args()
    if args.step < 1:
        raise SystemExit(f"--step must be >= 1 (step 0 has no observed motion), got {args.step}")
    torch.set_num_threads(1)
    net = load_trained_model(args.run).eval()
    if not net.config.observed_flow:
        raise SystemExit(f"{args.run}: model.observed_flow is False, so the encoder reads no observed motion")
    cfg = OmegaConf.create(json.loads((Path(args.run) / "metrics.json").read_text())["config"])
    data = load_sequences(dataset_path(cfg, "test"), args.sequences)
    depth, obs, seg = data.depth[:, args.step], data.flow[:, args.step - 1], data.segmentation[:, args.step]
    enc = net.image_encoder
    layers = [(f"encoder[{i}] {type(m).__name__}", m) for i, m in enumerate(enc) if not isinstance(m, torch.nn.ReLU)]
    print(f"{args.run}: norm={net.config.norm}, {len(data)} test frames at step {args.step}")
    print("| layer | 0.5x | 2x |\n|---|---|---|")
    for name, layer in [*layers, ("R_v", None)]:
        f = {s: _features(net, depth, obs, seg, s, layer) for s in (0.0, 0.5, 1.0, 2.0)}
        one = np.linalg.norm(f[1.0] - f[0.0], axis=1).clip(1e-12)
        ratios = [np.median(np.linalg.norm(f[s] - f[0.0], axis=1) / one) for s in (0.5, 2.0)]
        print(f"| {name} | {ratios[0]:.2f} | {ratios[1]:.2f} |")


if __name__ == "__main__":
    main()
