#!/usr/bin/env python3
"""Build small ONNX models that follow retrofit's VGGT-style backbone contract.

The contract (checked by retrofit-onnx when it loads a model):

    input   images               [S, 3, H, W]     float32, RGB in [0, 1]
    outputs depth                [1, S, H, W, 1]  float32
            depth_conf           [1, S, H, W]     float32
            world_points         [1, S, H, W, 3]  float32
            world_points_conf    [1, S, H, W]     float32
            pose_enc             [1, S, 9]        float32 [tx,ty,tz, qx,qy,qz,qw, fov_h, fov_w]
            depth_head_features  [1, S, C, H, W]  float32 (optional)

Models written here:

* ``tiny`` (default, committed as crates/onnx/tests/data/tiny_backbone.onnx): dynamic S, H and W,
  every output a closed-form function of the input, so the Rust tests can check the decoded
  cameras, points and entropy exactly.  With ``I = mean over RGB`` per pixel, ``r`` the red
  channel and ``v_s = mean of the blue channel of view s`` (the "view code"):

    d_raw        = A + B * I                                    (per pixel)
    m            = mean of d_raw over view 0                    (scene normalisation, like VGGT)
    depth        = d_raw / m
    theta_s      = KT * v_s,   t_s = (KX, KY, KZ) * v_s         (absolute pose, rotation about y)
    pose of view s relative to view 0 (view 0 is the world):
        R_s = Ry(theta_s - theta_0),  t'_s = (t_s - R_s t_0) / m
        quaternion (qx,qy,qz,qw) = QS * (0, sin(dtheta/2), 0, cos(dtheta/2))   (QS != 1: not unit)
    fov_h = FOV_H, fov_w = FOV_W  ->  fx = (W/2)/tan(FOV_W/2), fy = (H/2)/tan(FOV_H/2)
    camera point at integer pixel (u, v) (VGGT's convention, principal point (W/2, H/2)):
        X = (u - W/2)/fx * depth,  Y = (v - H/2)/fy * depth,  Z = depth
    world_points = R_s^T ((X, Y, Z) - t'_s)
    depth_conf        = 1 + exp(KC * (I - 0.5))
    world_points_conf = 1 + exp(KP * (r - 0.5))
    depth_head_features: C = 8 channels [KF * I, 0, 0, 0, 0, 0, 0, 0]

  Because the pose depends on the image content (v_s) and is expressed relative to the first
  view given, running overlapping windows of views gives predictions that differ by an exact
  Sim(3) per window, like a real multi-view model.

* ``--no-features``: the same without ``depth_head_features`` (confidence fallback).
* ``--bad``: ``depth`` has rank 4 (the loader must reject it).
* ``--fixed HxW``: the tiny model with fixed H and W.
* ``--medium``: a ~10-layer 32-64 channel conv net with the same output contract (random
  seeded weights), for the overhead benchmark. Not committed (it is > 1 MB).

Usage:
    python3 scripts/make_tiny_backbone.py                       # writes the committed test models
    python3 scripts/make_tiny_backbone.py --medium --out target/onnx-bench/medium.onnx
"""

import argparse
import math
import os
import sys

import numpy as np
import onnx
from onnx import TensorProto, helper, numpy_helper

OPSET = 17
IR_VERSION = 8

# Constants of the tiny model (mirrored in crates/onnx/tests/common/mod.rs).
A = 1.0
B = 2.0
KT = 0.8
KX, KY, KZ = 0.5, -0.2, 0.3
QS = 1.7
FOV_H = 0.9
FOV_W = 1.2
KC = 3.0
KP = 2.0
KF = 4.0
C_FEAT = 8

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
DATA = os.path.join(REPO, "crates", "onnx", "tests", "data")


class G:
    """A tiny graph builder over onnx.helper."""

    def __init__(self):
        self.nodes = []
        self.inits = []
        self.n = 0

    def name(self, base):
        self.n += 1
        return f"{base}_{self.n}"

    def const(self, value, dtype=np.float32, base="c"):
        arr = np.asarray(value, dtype=dtype)
        nm = self.name(base)
        self.inits.append(numpy_helper.from_array(arr, nm))
        return nm

    def op(self, op_type, inputs, out=None, **attrs):
        out = out or self.name(op_type.lower())
        self.nodes.append(helper.make_node(op_type, inputs, [out], **attrs))
        return out

    def ints(self, values):
        return self.const(values, np.int64, "i")


def tiny_graph(with_features=True, bad=False, fixed=None, runtime_bad=False):
    g = G()
    if fixed is None:
        in_shape = ["S", 3, "H", "W"]
        h_dim, w_dim = "H", "W"
    else:
        h_dim, w_dim = fixed
        in_shape = ["S", 3, h_dim, w_dim]
    images = helper.make_tensor_value_info("images", TensorProto.FLOAT, in_shape)

    shape = g.op("Shape", ["images"])
    h_i = g.op("Gather", [shape, g.ints(2)], axis=0)  # scalar int64
    w_i = g.op("Gather", [shape, g.ints(3)], axis=0)
    h_f = g.op("Cast", [h_i], to=TensorProto.FLOAT)
    w_f = g.op("Cast", [w_i], to=TensorProto.FLOAT)
    half = g.const(0.5)
    cx = g.op("Mul", [w_f, half])  # W/2
    cy = g.op("Mul", [h_f, half])  # H/2
    fx = g.op("Div", [cx, g.const(math.tan(FOV_W / 2))])
    fy = g.op("Div", [cy, g.const(math.tan(FOV_H / 2))])

    # per-pixel intensity I [S,1,H,W], red channel r [S,1,H,W], view code v [S,1,1,1]
    inten = g.op("ReduceMean", ["images"], axes=[1], keepdims=1)
    red = g.op("Slice", ["images", g.ints([0]), g.ints([1]), g.ints([1])])
    blue = g.op("Slice", ["images", g.ints([2]), g.ints([3]), g.ints([1])])
    v = g.op("ReduceMean", [blue], axes=[1, 2, 3], keepdims=1)

    d_raw = g.op("Add", [g.const(A), g.op("Mul", [inten, g.const(B)])])
    d0 = g.op("Slice", [d_raw, g.ints([0]), g.ints([1]), g.ints([0])])
    m = g.op("ReduceMean", [d0], axes=[0, 1, 2, 3], keepdims=1)  # [1,1,1,1]
    depth4 = g.op("Div", [d_raw, m])  # [S,1,H,W]
    depth3 = g.op("Squeeze", [depth4, g.ints([1])])  # [S,H,W]

    # poses
    theta = g.op("Mul", [v, g.const(KT)])  # [S,1,1,1]
    theta0 = g.op("Slice", [theta, g.ints([0]), g.ints([1]), g.ints([0])])
    dth = g.op("Sub", [theta, theta0])
    c = g.op("Cos", [dth])
    s = g.op("Sin", [dth])
    tx = g.op("Mul", [v, g.const(KX)])
    ty = g.op("Mul", [v, g.const(KY)])
    tz = g.op("Mul", [v, g.const(KZ)])
    tx0 = g.op("Slice", [tx, g.ints([0]), g.ints([1]), g.ints([0])])
    ty0 = g.op("Slice", [ty, g.ints([0]), g.ints([1]), g.ints([0])])
    tz0 = g.op("Slice", [tz, g.ints([0]), g.ints([1]), g.ints([0])])
    # R t0 with R = Ry(dth) = [[c,0,s],[0,1,0],[-s,0,c]]
    rt0x = g.op("Add", [g.op("Mul", [c, tx0]), g.op("Mul", [s, tz0])])
    rt0z = g.op("Sub", [g.op("Mul", [c, tz0]), g.op("Mul", [s, tx0])])
    tpx = g.op("Div", [g.op("Sub", [tx, rt0x]), m])
    tpy = g.op("Div", [g.op("Sub", [ty, ty0]), m])
    tpz = g.op("Div", [g.op("Sub", [tz, rt0z]), m])
    hh = g.op("Mul", [dth, half])
    qs = g.const(QS)
    qy = g.op("Mul", [g.op("Sin", [hh]), qs])
    qw = g.op("Mul", [g.op("Cos", [hh]), qs])
    zero4 = g.op("Mul", [v, g.const(0.0)])
    fovh = g.op("Add", [zero4, g.const(FOV_H)])
    fovw = g.op("Add", [zero4, g.const(FOV_W)])
    comps = [tpx, tpy, tpz, zero4, qy, zero4, qw, fovh, fovw]
    comps2 = [g.op("Reshape", [x, g.ints([-1, 1])]) for x in comps]  # [S,1]
    pose = g.op("Concat", comps2, axis=1)  # [S,9]
    g.op("Unsqueeze", [pose, g.ints([0])], out="pose_enc")

    # camera points at integer pixel coordinates
    zero_i = g.const(0, np.int64)
    one_i = g.const(1, np.int64)
    u = g.op("Cast", [g.op("Range", [zero_i, w_i, one_i])], to=TensorProto.FLOAT)  # [W]
    vv = g.op("Cast", [g.op("Range", [zero_i, h_i, one_i])], to=TensorProto.FLOAT)  # [H]
    xn = g.op("Div", [g.op("Sub", [u, cx]), fx])  # [W]
    yn = g.op("Div", [g.op("Sub", [vv, cy]), fy])  # [H]
    yn = g.op("Reshape", [yn, g.ints([-1, 1])])  # [H,1]
    xc = g.op("Mul", [depth3, xn])  # [S,H,W]
    yc = g.op("Mul", [depth3, yn])
    zc = depth3
    c3 = g.op("Reshape", [c, g.ints([-1, 1, 1])])
    s3 = g.op("Reshape", [s, g.ints([-1, 1, 1])])
    tpx3 = g.op("Reshape", [tpx, g.ints([-1, 1, 1])])
    tpy3 = g.op("Reshape", [tpy, g.ints([-1, 1, 1])])
    tpz3 = g.op("Reshape", [tpz, g.ints([-1, 1, 1])])
    dx = g.op("Sub", [xc, tpx3])
    dy = g.op("Sub", [yc, tpy3])
    dz = g.op("Sub", [zc, tpz3])
    # R^T = [[c,0,-s],[0,1,0],[s,0,c]]
    xw = g.op("Sub", [g.op("Mul", [c3, dx]), g.op("Mul", [s3, dz])])
    zw = g.op("Add", [g.op("Mul", [s3, dx]), g.op("Mul", [c3, dz])])
    last = g.ints([-1])
    pts = g.op(
        "Concat",
        [g.op("Unsqueeze", [xw, last]), g.op("Unsqueeze", [dy, last]), g.op("Unsqueeze", [zw, last])],
        axis=-1,
    )  # [S,H,W,3]
    g.op("Unsqueeze", [pts, g.ints([0])], out="world_points")
    if bad:
        g.op("Identity", [depth3], out="depth")  # rank 3: violates the contract
    elif runtime_bad:
        # declared [1,S,H,W,1] (passes the load-time check) but one column short at run time
        short = g.op("Slice", [depth3, g.ints([0]), g.ints([-1]), g.ints([2])])
        g.op("Unsqueeze", [short, g.ints([0, 4])], out="depth")
    else:
        g.op("Unsqueeze", [depth3, g.ints([0, 4])], out="depth")

    one = g.const(1.0)
    inten3 = g.op("Squeeze", [inten, g.ints([1])])
    red3 = g.op("Squeeze", [red, g.ints([1])])
    dconf = g.op("Add", [one, g.op("Exp", [g.op("Mul", [g.op("Sub", [inten3, half]), g.const(KC)])])])
    pconf = g.op("Add", [one, g.op("Exp", [g.op("Mul", [g.op("Sub", [red3, half]), g.const(KP)])])])
    g.op("Unsqueeze", [dconf, g.ints([0])], out="depth_conf")
    g.op("Unsqueeze", [pconf, g.ints([0])], out="world_points_conf")

    outputs = [
        helper.make_tensor_value_info("depth", TensorProto.FLOAT, [1, "S", h_dim, w_dim] if bad else [1, "S", h_dim, w_dim, 1]),
        helper.make_tensor_value_info("depth_conf", TensorProto.FLOAT, [1, "S", h_dim, w_dim]),
        helper.make_tensor_value_info("world_points", TensorProto.FLOAT, [1, "S", h_dim, w_dim, 3]),
        helper.make_tensor_value_info("world_points_conf", TensorProto.FLOAT, [1, "S", h_dim, w_dim]),
        helper.make_tensor_value_info("pose_enc", TensorProto.FLOAT, [1, "S", 9]),
    ]
    if bad:
        # the rank-3 tensor is declared as rank 4 above; make the graph honest about it
        outputs[0] = helper.make_tensor_value_info("depth", TensorProto.FLOAT, ["S", h_dim, w_dim])
    if with_features:
        x = g.op("Mul", [inten, g.const(KF)])  # [S,1,H,W]
        zeros = g.op("Mul", [g.op("Tile", [inten, g.ints([1, C_FEAT - 1, 1, 1])]), g.const(0.0)])
        feat = g.op("Concat", [x, zeros], axis=1)  # [S,C,H,W]
        g.op("Unsqueeze", [feat, g.ints([0])], out="depth_head_features")
        outputs.append(
            helper.make_tensor_value_info("depth_head_features", TensorProto.FLOAT, [1, "S", C_FEAT, h_dim, w_dim])
        )
    graph = helper.make_graph(g.nodes, "retrofit_tiny_backbone", [images], outputs, g.inits)
    return graph


def medium_graph(height=350, width=518, seed=7):
    """About ten 3x3 conv layers (32-64 channels) and 1x1 heads with the backbone contract."""
    rng = np.random.default_rng(seed)
    g = G()
    images = helper.make_tensor_value_info("images", TensorProto.FLOAT, ["S", 3, height, width])

    def conv(x, cin, cout, k, relu=True, gain=1.0):
        std = gain * math.sqrt(2.0 / (cin * k * k))
        w = g.const(rng.normal(0.0, std, size=(cout, cin, k, k)).astype(np.float32), base="w")
        b = g.const(np.zeros(cout, np.float32), base="b")
        y = g.op("Conv", [x, w, b], kernel_shape=[k, k], pads=[k // 2] * 4)
        return g.op("Relu", [y]) if relu else y

    chans = [3, 32, 48, 64, 64, 64, 64, 64, 48, 32, 32]  # ten 3x3 convs
    x = "images"
    for cin, cout in zip(chans[:-1], chans[1:]):
        x = conv(x, cin, cout, 3)
    feat = x  # [S,32,H,W], post-ReLU: the "depth_head_features"
    c_last = chans[-1]
    one = g.const(1.0)

    def head(cout, gain=0.05):
        return conv(feat, c_last, cout, 1, relu=False, gain=gain)

    depth = g.op("Exp", [head(1)])  # [S,1,H,W]
    dconf = g.op("Add", [one, g.op("Exp", [head(1)])])
    pts = head(3, gain=0.5)
    pconf = g.op("Add", [one, g.op("Exp", [head(1)])])
    g.op("Unsqueeze", [g.op("Transpose", [depth], perm=[0, 2, 3, 1]), g.ints([0])], out="depth")
    g.op("Unsqueeze", [g.op("Squeeze", [dconf, g.ints([1])]), g.ints([0])], out="depth_conf")
    g.op("Unsqueeze", [g.op("Transpose", [pts], perm=[0, 2, 3, 1]), g.ints([0])], out="world_points")
    g.op("Unsqueeze", [g.op("Squeeze", [pconf, g.ints([1])]), g.ints([0])], out="world_points_conf")
    pooled = g.op("ReduceMean", [feat], axes=[2, 3], keepdims=0)  # [S,32]
    wp = g.const(rng.normal(0.0, 0.05, size=(c_last, 9)).astype(np.float32), base="wp")
    bias = np.zeros(9, np.float32)
    bias[6] = 1.0  # qw: near-identity rotation
    bias[7] = 1.0  # fov_h
    bias[8] = 1.2  # fov_w
    pose = g.op("Add", [g.op("MatMul", [pooled, wp]), g.const(bias)])
    g.op("Unsqueeze", [pose, g.ints([0])], out="pose_enc")
    g.op("Unsqueeze", [feat, g.ints([0])], out="depth_head_features")
    outputs = [
        helper.make_tensor_value_info("depth", TensorProto.FLOAT, [1, "S", height, width, 1]),
        helper.make_tensor_value_info("depth_conf", TensorProto.FLOAT, [1, "S", height, width]),
        helper.make_tensor_value_info("world_points", TensorProto.FLOAT, [1, "S", height, width, 3]),
        helper.make_tensor_value_info("world_points_conf", TensorProto.FLOAT, [1, "S", height, width]),
        helper.make_tensor_value_info("pose_enc", TensorProto.FLOAT, [1, "S", 9]),
        helper.make_tensor_value_info("depth_head_features", TensorProto.FLOAT, [1, "S", c_last, height, width]),
    ]
    return helper.make_graph(g.nodes, "retrofit_medium_backbone", [images], outputs, g.inits)


def save(graph, path):
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", OPSET)], producer_name="retrofit")
    model.ir_version = IR_VERSION
    onnx.checker.check_model(model)
    d = os.path.dirname(os.path.abspath(path))
    os.makedirs(d, exist_ok=True)
    onnx.save(model, path)
    print(f"wrote {path} ({os.path.getsize(path)} bytes)", file=sys.stderr)


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", help="output path (default: the committed test models under crates/onnx/tests/data)")
    ap.add_argument("--medium", action="store_true", help="write the medium conv benchmark model")
    ap.add_argument("--height", type=int, default=350, help="medium model height")
    ap.add_argument("--width", type=int, default=518, help="medium model width")
    ap.add_argument("--no-features", action="store_true", help="tiny model without depth_head_features")
    ap.add_argument("--bad", action="store_true", help="tiny model whose depth output has the wrong rank")
    ap.add_argument("--fixed", help="tiny model with fixed HxW, e.g. 28x42")
    ap.add_argument("--runtime-bad", action="store_true", help="tiny model whose depth output is declared right but is one column short at run time")
    args = ap.parse_args()

    if args.medium:
        save(medium_graph(args.height, args.width), args.out or os.path.join(REPO, "target", "onnx-bench", "medium.onnx"))
        return
    if args.out or args.no_features or args.bad or args.fixed or args.runtime_bad:
        fixed = None
        if args.fixed:
            h, w = args.fixed.lower().split("x")
            fixed = (int(h), int(w))
        out = args.out or os.path.join(DATA, "tiny_backbone_variant.onnx")
        save(tiny_graph(with_features=not args.no_features, bad=args.bad, fixed=fixed, runtime_bad=args.runtime_bad), out)
        return
    # the committed test models
    save(tiny_graph(), os.path.join(DATA, "tiny_backbone.onnx"))
    save(tiny_graph(with_features=False), os.path.join(DATA, "tiny_backbone_nofeat.onnx"))
    save(tiny_graph(bad=True), os.path.join(DATA, "tiny_backbone_bad.onnx"))
    save(tiny_graph(fixed=(28, 42)), os.path.join(DATA, "tiny_backbone_fixed_28x42.onnx"))
    save(tiny_graph(runtime_bad=True), os.path.join(DATA, "tiny_backbone_runtime_bad.onnx"))


if __name__ == "__main__":
    main()
