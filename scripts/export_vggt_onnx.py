#!/usr/bin/env python3
"""Export VGGT (facebookresearch/vggt) to ONNX for retrofit's ONNX backbone.

Needs: the `vggt` package (pip install -e a clone of https://github.com/facebookresearch/vggt),
torch, onnx (and onnxruntime for --verify), and the checkpoint (e.g. `model.pt` of
facebook/VGGT-1B, about 4.8 GB in fp32).

    python3 scripts/export_vggt_onnx.py --checkpoint model.pt --out vggt.onnx \
        --height 350 --width 518 [--fp16] [--verify]

What it writes (the contract retrofit-onnx checks when it loads a model):

    input   images               [S, 3, H, W]      float32, RGB in [0, 1] (VGGT normalises itself)
    outputs depth                [1, S, H, W, 1]   float32
            depth_conf           [1, S, H, W]      float32
            world_points         [1, S, H, W, 3]   float32
            world_points_conf    [1, S, H, W]      float32
            pose_enc             [1, S, 9]         float32 [tx,ty,tz, qx,qy,qz,qw, fov_h, fov_w]
            depth_head_features  [1, S, 32, H, W]  float32

* S (the number of views) is dynamic; H and W are frozen at export time (multiples of 14;
  518x350 for 3:2 images, which is what VGGT's "crop" preprocessing gives them).
* `depth_head_features` is the depth head's last hidden map: VGGT's DPT head ends with
  `output_conv2 = Conv3x3(128->32) -> ReLU -> Conv1x1(32->2)`; the export splits it after the
  ReLU and returns the 32-channel post-ReLU tensor at full resolution. retrofit computes the
  normalised softmax entropy over its 32 channels (the paper's H(p)).
* `torch.cartesian_prod` (used by the 2D RoPE position grid) has no ONNX symbolic; during the
  export it is replaced by an equivalent repeat_interleave/repeat stack.
* The weights exceed protobuf's 2 GB limit, so the model is saved with external data:
  `<out>` plus `<out>_data` (e.g. vggt.onnx + vggt.onnx_data), which must stay side by side.
* --fp16: the weights are cast to half precision; q and k are cast to the QK-norm weights' dtype
  before the norm (otherwise fp32 activations meet fp16 LayerNorm weights and the export or the
  run fails); inputs and outputs stay float32 so the contract is unchanged.
* Memory at run time: global attention materialises [16, S*P, S*P] scores, P = (H/14)(W/14)+5
  tokens per view (930 at 518x350): about 3.5 GB for S = 8 in fp32. retrofit runs many views in
  overlapping windows (OnnxOptions::chunk_size / overlap).

This script cannot be run in retrofit's CI (no weights, no torch); it was written against
VGGT's public source layout (vggt.models.vggt.VGGT, heads/dpt_head.DPTHead.scratch.output_conv2,
layers/attention.Attention.{q_norm,k_norm}).
"""

import argparse
import os
import sys
import tempfile

OUTPUT_NAMES = [
    "depth",
    "depth_conf",
    "world_points",
    "world_points_conf",
    "pose_enc",
    "depth_head_features",
]

# (name, rank, fixed trailing dim or None); must match crates/onnx/src/contract.rs
CONTRACT = {
    "depth": (5, 1),
    "depth_conf": (4, None),
    "world_points": (5, 3),
    "world_points_conf": (4, None),
    "pose_enc": (3, 9),
    "depth_head_features": (5, None),
}


def parse_args():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--checkpoint", required=True, help="VGGT state dict (.pt/.pth) or a folder for VGGT.from_pretrained")
    ap.add_argument("--out", required=True, help="output .onnx path; weights go to <out>_data next to it")
    ap.add_argument("--height", type=int, default=350, help="model input height (multiple of 14), default 350")
    ap.add_argument("--width", type=int, default=518, help="model input width (multiple of 14), default 518")
    ap.add_argument("--views", type=int, default=2, help="number of views in the example input used for tracing")
    ap.add_argument("--opset", type=int, default=17)
    ap.add_argument("--fp16", action="store_true", help="export half-precision weights (float32 inputs/outputs)")
    ap.add_argument("--device", default="cpu", help="device for tracing (cpu or cuda)")
    ap.add_argument("--verify", action="store_true", help="run the exported model with onnxruntime and compare with torch")
    args = ap.parse_args()
    for name in ("height", "width"):
        v = getattr(args, name)
        if v <= 0 or v % 14 != 0:
            ap.error(f"--{name} must be a positive multiple of 14 (VGGT's patch size), got {v}")
    if args.views < 2:
        ap.error("--views must be >= 2 so that the view axis is traced as dynamic")
    return args


def load_model(torch, checkpoint, device):
    from vggt.models.vggt import VGGT

    if os.path.isdir(checkpoint):
        model = VGGT.from_pretrained(checkpoint)
    else:
        model = VGGT()
        state = torch.load(checkpoint, map_location="cpu")
        if isinstance(state, dict) and "model" in state and isinstance(state["model"], dict):
            state = state["model"]
        missing, unexpected = model.load_state_dict(state, strict=False)
        # the tracking head is not exported; anything else missing is an error
        missing = [k for k in missing if not k.startswith("track_head.")]
        if missing:
            sys.exit(f"checkpoint lacks {len(missing)} weights, e.g. {missing[:5]}")
        if unexpected:
            print(f"warning: ignoring {len(unexpected)} unexpected checkpoint entries, e.g. {unexpected[:3]}", file=sys.stderr)
    model.track_head = None
    return model.eval().to(device)


def make_modules(torch):
    nn = torch.nn

    class SplitAfterRelu(nn.Module):
        """output_conv2 (Conv3x3 -> ReLU -> Conv1x1) that also hands out the post-ReLU map."""

        def __init__(self, seq, sink):
            super().__init__()
            if len(seq) != 3 or not isinstance(seq[1], nn.ReLU):
                raise SystemExit(f"unexpected depth_head.scratch.output_conv2 layout: {seq}")
            self.conv_a, self.relu, self.conv_b = seq[0], nn.ReLU(inplace=False), seq[2]
            self.sink = sink

        def forward(self, x):
            feat = self.relu(self.conv_a(x))
            self.sink.append(feat)
            return self.conv_b(feat)

    class CastToNormDtype(nn.Module):
        """QK-norm that first casts its input to the norm's weight dtype (needed for fp16)."""

        def __init__(self, norm):
            super().__init__()
            self.norm = norm

        def forward(self, x):
            w = getattr(self.norm, "weight", None)
            return self.norm(x.to(w.dtype)) if w is not None else self.norm(x)

    class ExportWrapper(nn.Module):
        def __init__(self, model, sink, half):
            super().__init__()
            self.model = model
            self.sink = sink
            self.half = half

        def forward(self, images):
            self.sink.clear()
            x = images.half() if self.half else images
            p = self.model(x)
            if len(self.sink) != 1:
                raise RuntimeError(f"expected one depth-head feature map, got {len(self.sink)}")
            feat = self.sink[0]  # [B*S, 32, H, W]
            feat = feat.reshape(1, -1, feat.shape[1], feat.shape[2], feat.shape[3])
            outs = [p["depth"], p["depth_conf"], p["world_points"], p["world_points_conf"], p["pose_enc"], feat]
            return tuple(o.float() for o in outs)

    return SplitAfterRelu, CastToNormDtype, ExportWrapper


class CartesianProdPatch:
    """Replace torch.cartesian_prod(a, b) by an exportable equivalent while exporting."""

    def __init__(self, torch):
        self.torch = torch
        self.orig = torch.cartesian_prod

    def __enter__(self):
        torch, orig = self.torch, self.orig

        def cartesian_prod(*tensors):
            if len(tensors) != 2:
                return orig(*tensors)
            a, b = tensors
            return torch.stack([a.repeat_interleave(b.shape[0]), b.repeat(a.shape[0])], dim=-1)

        torch.cartesian_prod = cartesian_prod
        return self

    def __exit__(self, *exc):
        self.torch.cartesian_prod = self.orig
        return False


def prepare(torch, model, half):
    SplitAfterRelu, CastToNormDtype, ExportWrapper = make_modules(torch)
    sink = []
    head = model.depth_head
    head.scratch.output_conv2 = SplitAfterRelu(head.scratch.output_conv2, sink)
    # one pass over all frames: no Python loop over frame chunks frozen into the trace
    orig_forward = head.forward

    def forward_all_frames(*a, **k):
        k["frames_chunk_size"] = None
        return orig_forward(*a, **k)

    head.forward = forward_all_frames
    if half:
        model.half()
        targets = []
        for m in model.modules():
            for attr in ("q_norm", "k_norm"):
                norm = getattr(m, attr, None)
                if isinstance(norm, torch.nn.Module) and not isinstance(norm, torch.nn.Identity):
                    targets.append((m, attr, norm))
        for m, attr, norm in targets:
            setattr(m, attr, CastToNormDtype(norm))
        print(f"fp16: wrapped {len(targets)} QK norms", file=sys.stderr)
    return ExportWrapper(model, sink, half)


def check_contract(onnx, path, height, width):
    m = onnx.load(path, load_external_data=False)
    g = m.graph
    f32 = onnx.TensorProto.FLOAT

    def dims(vi):
        return [d.dim_value if d.HasField("dim_value") else -1 for d in vi.type.tensor_type.shape.dim]

    inputs = [i for i in g.input if i.name not in {t.name for t in g.initializer}]
    if [i.name for i in inputs] != ["images"]:
        sys.exit(f"exported inputs are {[i.name for i in inputs]}, expected ['images']")
    d = dims(inputs[0])
    if inputs[0].type.tensor_type.elem_type != f32 or len(d) != 4 or d[1:] != [3, height, width] or d[0] != -1:
        sys.exit(f"input images has shape {d}, expected [S, 3, {height}, {width}] float32 with dynamic S")
    outs = {o.name: o for o in g.output}
    for name, (rank, last) in CONTRACT.items():
        if name not in outs:
            sys.exit(f"exported model lacks output {name}")
        o = outs[name]
        d = dims(o)
        ok = o.type.tensor_type.elem_type == f32 and len(d) == rank and d[0] in (1, -1)
        if last is not None:
            ok = ok and d[-1] in (last, -1)
        if not ok:
            sys.exit(f"output {name} has shape {d}, expected rank {rank} float32 with B = 1")
    print("contract: ok", file=sys.stderr)


def main():
    args = parse_args()
    import torch
    import onnx

    model = load_model(torch, args.checkpoint, args.device)
    wrapper = prepare(torch, model, args.fp16).eval()
    example = torch.rand(args.views, 3, args.height, args.width, device=args.device)
    dynamic_axes = {"images": {0: "S"}}
    for name in OUTPUT_NAMES:
        dynamic_axes[name] = {1: "S"}

    out = os.path.abspath(args.out)
    os.makedirs(os.path.dirname(out), exist_ok=True)
    data_name = os.path.basename(out) + "_data"
    with torch.no_grad(), CartesianProdPatch(torch), tempfile.TemporaryDirectory(dir=os.path.dirname(out)) as tmp:
        reference = wrapper(example) if args.verify else None
        raw = os.path.join(tmp, "raw.onnx")
        kwargs = dict(
            input_names=["images"],
            output_names=OUTPUT_NAMES,
            dynamic_axes=dynamic_axes,
            opset_version=args.opset,
            do_constant_folding=True,
        )
        try:
            torch.onnx.export(wrapper, (example,), raw, dynamo=False, **kwargs)
        except TypeError:  # torch < 2.5 has no `dynamo` argument
            torch.onnx.export(wrapper, (example,), raw, **kwargs)
        print("exported; re-saving with external data", file=sys.stderr)
        m = onnx.load(raw, load_external_data=True)
        for p in (out, os.path.join(os.path.dirname(out), data_name)):
            if os.path.exists(p):
                os.remove(p)
        onnx.save_model(
            m,
            out,
            save_as_external_data=True,
            all_tensors_to_one_file=True,
            location=data_name,
            size_threshold=1024,
        )
    del m
    onnx.checker.check_model(out)
    check_contract(onnx, out, args.height, args.width)
    print(f"wrote {out} and {data_name}", file=sys.stderr)

    if args.verify:
        import numpy as np
        import onnxruntime as ort

        sess = ort.InferenceSession(out, providers=["CPUExecutionProvider"])
        got = sess.run(OUTPUT_NAMES, {"images": example.cpu().numpy()})
        for name, g, r in zip(OUTPUT_NAMES, got, reference):
            r = r.cpu().numpy()
            if g.shape != r.shape:
                sys.exit(f"{name}: onnxruntime shape {g.shape} vs torch {r.shape}")
            err = float(np.max(np.abs(g - r)) / (np.max(np.abs(r)) + 1e-12))
            print(f"verify {name}: shape {g.shape}, max relative difference {err:.2e}", file=sys.stderr)
        # the view axis really is dynamic
        three = np.random.default_rng(0).random((args.views + 1, 3, args.height, args.width), dtype=np.float32)
        d = sess.run(["depth"], {"images": three})[0]
        if d.shape[1] != args.views + 1:
            sys.exit(f"the view axis is not dynamic: {d.shape}")
        print("verify: ok", file=sys.stderr)


if __name__ == "__main__":
    main()
