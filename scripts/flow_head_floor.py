"""The error a flow head at the feature resolution cannot go below, whatever the network (issue 33).

The cpu model predicts its flow on ``H / d x W / d`` cells and upsamples it bilinearly to the input
(``model.flow_head=bilinear``). Even a perfect network then keeps the part of the exact flow that no
bilinear upsampling of a coarse field can draw: the sharp step at every object's outline. This script
measures that floor on a collected split, as a fraction of zero flow's squared error (the ratio the
trainer's log prints), three ways:

- ``cell mean``: each cell's mean flow, upsampled bilinearly;
- ``cell corner``: each cell's top-left pixel's flow, upsampled bilinearly;
- ``best coarse``: the coarse field that minimises the squared error after bilinear upsampling
  (least squares by gradient descent, ``--iters`` Adam steps), the floor itself.

The sub-pixel head (``model.flow_head=subpixel``) has no such floor: it gives each input pixel its own flow.

    .venv/bin/python scripts/flow_head_floor.py --data data/slide_collide-cpu/test --sequences 200
"""

from __future__ import annotations

import argparse

import torch
import torch.nn.functional as F


def floors(flow: torch.Tensor, downsample: int, iters: int = 300, seg: torch.Tensor | None = None) -> dict[str, float]:
    """Squared error of the three coarse fields over zero flow's, for ``flow`` ``[N, 2, H, W]``; with
    ``seg`` ``[N, H, W]`` also the best field's error share in each object's interior, the 2-px ring
    about its outline and the background (``densephys.analysis.diagnostics.region_masks``)."""
    if flow.ndim != 4 or flow.shape[1] != 2:
        raise ValueError(f"flow must be [N, 2, H, W], got shape {tuple(flow.shape)}")
    if not isinstance(downsample, int) or downsample < 2:
        raise ValueError(f"downsample must be an int >= 2, got {downsample!r}")
    size = flow.shape[-2:]
    zero = (flow**2).sum(1).mean()

    def error(coarse: torch.Tensor) -> torch.Tensor:
        up = F.interpolate(coarse, size=size, mode="bilinear", align_corners=False)
        return ((up - flow) ** 2).sum(1).mean()

    out = {"cell mean": float(error(F.avg_pool2d(flow, downsample, ceil_mode=True)) / zero),
           "cell corner": float(error(flow[..., ::downsample, ::downsample]) / zero)}
    coarse = F.avg_pool2d(flow, downsample, ceil_mode=True).clone().requires_grad_(True)
    opt = torch.optim.Adam([coarse], lr=0.05)
    for _ in range(iters):
        loss = error(coarse)
        opt.zero_grad()
        loss.backward()
        opt.step()
    with torch.no_grad():
        out["best coarse"] = float(error(coarse) / zero)
        if seg is not None:
            from densephys.analysis.diagnostics import region_masks

            up = F.interpolate(coarse, size=size, mode="bilinear", align_corners=False)
            err = ((up - flow) ** 2).sum(1)
            for name, m in region_masks(seg).items():
                out[f"best coarse share, {name}"] = float(err[m].sum() / err.sum().clamp_min(1e-30))
    return out


def main(argv: list[str] | None = None) -> int:
    from densephys.data.reader import load_dataset

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", default="data/slide_collide-cpu/test", help="a collected split")
    parser.add_argument("--sequences", type=int, default=200, help="its first N sequences")
    parser.add_argument("--downsample", type=int, default=2, help="input pixels per feature cell, per side")
    parser.add_argument("--iters", type=int, default=300, help="Adam steps of the least-squares coarse field")
    args = parser.parse_args(argv)
    if args.sequences < 1:
        parser.error(f"--sequences must be >= 1, got {args.sequences}")
    td = load_dataset(args.data)
    flow = td["next", "flow"][: args.sequences].float().flatten(0, 1)
    seg = td["segmentation"][: args.sequences].flatten(0, 1)  # the frame the flow starts from
    result = floors(flow, args.downsample, args.iters, seg=seg)
    print(f"{args.data}: {flow.shape[0]} flows of {tuple(flow.shape[-2:])}, cells of {args.downsample}x{args.downsample}")
    for name, value in result.items():
        what = "of the floor" if "share" in name else "of zero flow's squared error"
        print(f"  {name:30s} {value:.4f} {what}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
