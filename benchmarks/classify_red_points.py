"""Classify the ETH3D evaluator's inaccurate (red) points of a fused cloud by where they came from.

usage: python3 benchmarks/classify_red_points.py SCENE DUMP ACC_CLOUD.ply [max_points]
For each point of the coloured accuracy cloud (red inaccurate, green accurate, blue unobserved):
the views whose final depth map agrees with it (|z - d| <= 1 % d at its pixel) -> consistent
views; the first of them is the seed view (fusion seeds views in order). There: refined
(selected) or polished pixel, distance (px) to the nearest GT depth edge (a 4-neighbour jump
> 3 %), the angle between ray and GT normal, signed depth error (point - GT) along the ray.
"""
import sys, re, numpy as np
from PIL import Image

scene, dump, cloud = sys.argv[1], sys.argv[2], sys.argv[3]

def read_ply(path):
    with open(path, 'rb') as f:
        header = b''
        while not header.endswith(b'end_header\n'):
            header += f.readline()
        h = header.decode()
        n = int(re.search(r'element vertex (\d+)', h).group(1))
        props = re.findall(r'property (\w+) (\w+)', h)
        tmap = {'float': 'f4', 'float32': 'f4', 'uchar': 'u1', 'uint8': 'u1', 'double': 'f8', 'int': 'i4', 'ushort': 'u2', 'uint16':'u2'}
        dt = np.dtype([(name, '<' + tmap[t]) for t, name in props])
        assert 'binary_little_endian' in h, h
        return np.frombuffer(f.read(n * dt.itemsize), dtype=dt, count=n)

def read_pfm(path):
    with open(path, 'rb') as f:
        kind = f.readline().strip()
        w, h = map(int, f.readline().split())
        scale = float(f.readline())
        d = np.frombuffer(f.read(), dtype='<f4' if scale < 0 else '>f4').reshape(h, w)
        return np.flipud(d).astype(np.float32)

def quat_to_r(qw, qx, qy, qz):
    return np.array([
        [1 - 2*(qy*qy + qz*qz), 2*(qx*qy - qz*qw), 2*(qx*qz + qy*qw)],
        [2*(qx*qy + qz*qw), 1 - 2*(qx*qx + qz*qz), 2*(qy*qz - qx*qw)],
        [2*(qx*qz - qy*qw), 2*(qy*qz + qx*qw), 1 - 2*(qx*qx + qy*qy)]])

cams = {}
for line in open(f'{scene}/dslr_calibration_undistorted/cameras.txt'):
    if line.startswith('#') or not line.strip():
        continue
    p = line.split()
    cams[p[0]] = (int(p[2]), int(p[3]), *map(float, p[4:8]))
views = []
lines = [l for l in open(f'{scene}/dslr_calibration_undistorted/images.txt') if not l.startswith('#')]
for i in range(0, len(lines), 2):
    p = lines[i].split()
    if not p:
        continue
    r = quat_to_r(*map(float, p[1:5]))
    t = np.array(list(map(float, p[5:8])))
    views.append((p[9], r, t, cams[p[8]]))
views.sort(key=lambda v: v[0])

ply = read_ply(cloud)
pts = np.stack([ply['x'], ply['y'], ply['z']], 1).astype(np.float64)
col = np.stack([ply['red'], ply['green'], ply['blue']], 1)
red = (col[:, 0] > 200) & (col[:, 1] < 100)
green = (col[:, 1] > 200) & (col[:, 0] < 100)
sel_pts = red | green
max_points = int(sys.argv[4]) if len(sys.argv) > 4 else 400000
idx = np.nonzero(sel_pts)[0]
rng = np.random.default_rng(1)
if len(idx) > max_points:
    idx = np.sort(rng.choice(idx, max_points, replace=False))
P = pts[idx]
is_red = red[idx]
N = len(P)
nviews = np.zeros(N, int)
good_views = np.zeros(N, int)
seed = np.full(N, -1)
seed_px = np.zeros((N, 2), int)
seed_z = np.zeros(N)
info = {}

def edge_distance(gt, maxd=12):
    ok = np.isfinite(gt) & (gt > 0)
    e = np.zeros_like(ok)
    for dy, dx in [(0, 1), (1, 0)]:
        a = gt[:gt.shape[0]-dy, :gt.shape[1]-dx]; b = gt[dy:, dx:]
        oa = ok[:gt.shape[0]-dy, :gt.shape[1]-dx]; ob = ok[dy:, dx:]
        j = (oa != ob) | (oa & ob & (np.abs(a - b) > 0.03 * np.minimum(a, b)))
        e[:gt.shape[0]-dy, :gt.shape[1]-dx] |= j; e[dy:, dx:] |= j
    dist = np.full(gt.shape, maxd + 1, np.int32)
    cur = e.copy(); d = 0
    dist[cur] = 0
    while d < maxd:
        d += 1
        nb = cur.copy()
        nb[1:] |= cur[:-1]; nb[:-1] |= cur[1:]; nb[:, 1:] |= cur[:, :-1]; nb[:, :-1] |= cur[:, 1:]
        dist[nb & ~cur] = d
        cur = nb
    return dist

for vi, (name, R, t, (w, h, fx, fy, cx, cy)) in enumerate(views):
    stem = name.split('/')[-1].rsplit('.', 1)[0]
    depth = read_pfm(f'{dump}/{stem}.depth.pfm')
    H, W = depth.shape
    s = W / w
    fxs, fys, cxs, cys = fx * s, fy * s, cx * s, cy * s
    gt = np.fromfile(f'{scene}/ground_truth_depth/{name}', dtype='<f4').reshape(h, w)
    sel = np.array(Image.open(f'{dump}/{stem}.selected.png').convert('L')) > 127
    info[vi] = (depth, gt, sel, edge_distance(gt), (fxs, fys, cxs, cys))
    pc = P @ R.T + t
    z = pc[:, 2]
    u = fxs * pc[:, 0] / z + cxs; v = fys * pc[:, 1] / z + cys
    c = np.floor(u).astype(int); r = np.floor(v).astype(int)
    inb = (z > 0) & (c >= 0) & (c < W) & (r >= 0) & (r < H)
    d = np.full(N, np.nan)
    d[inb] = depth[r[inb], c[inb]]
    agree = inb & np.isfinite(d) & (np.abs(z - d) <= 0.01 * d)
    nviews += agree
    gtv = np.full(N, np.nan)
    gt_ = np.fromfile(f'{scene}/ground_truth_depth/{name}', dtype='<f4').reshape(h, w)
    gtv[inb] = gt_[r[inb], c[inb]]
    good_views += agree & (np.abs(d - gtv) <= 0.01)
    first = agree & (seed < 0)
    seed[first] = vi
    seed_px[first] = np.stack([c[first], r[first]], 1)
    seed_z[first] = z[first]

has = seed >= 0
refined = np.zeros(N, bool); edist = np.zeros(N, int); angle = np.zeros(N); serr = np.full(N, np.nan)
for vi, (depth, gt, sel, dist, (fx, fy, cx, cy)) in info.items():
    m = seed == vi
    c, r = seed_px[m, 0], seed_px[m, 1]
    refined[m] = sel[r, c]
    edist[m] = dist[r, c]
    g = gt[r, c]
    serr[m] = seed_z[m] - g
    cc = np.clip(c, 0, gt.shape[1] - 2); rr = np.clip(r, 0, gt.shape[0] - 2)
    def ray(c_, r_):
        return np.stack([(c_ + 0.5 - cx) / fx, (r_ + 0.5 - cy) / fy, np.ones(len(c_))], 1)
    p0 = ray(cc, rr) * gt[rr, cc][:, None]
    px = ray(cc + 1, rr) * gt[rr, cc + 1][:, None]
    py = ray(cc, rr + 1) * gt[rr + 1, cc][:, None]
    n = np.cross(px - p0, py - p0)
    cos = np.abs((n * p0).sum(1)) / (np.linalg.norm(n, axis=1) * np.linalg.norm(p0, axis=1) + 1e-30)
    angle[m] = np.degrees(np.arccos(np.clip(cos, 0, 1)))

def table(name, keys):
    print(f'\n{name}: class | share of red | share of green | red rate (red / class)')
    tot_r, tot_g = is_red.sum(), (~is_red).sum()
    for k, mask in keys:
        nr, ng = (mask & is_red).sum(), (mask & ~is_red).sum()
        print(f'  {k:28s} | {nr / max(tot_r,1):6.3f} | {ng / max(tot_g,1):6.3f} | {nr / max(nr + ng, 1):6.3f}')

print(f'points sampled {N} (red {is_red.sum()}, green {(~is_red).sum()}), no agreeing view {(~has).sum()}')
table('origin', [('refined (selected)', has & refined), ('polished', has & ~refined), ('no agreeing view', ~has)])
table('GT depth edge distance (seed view)', [('> 12 px' if a == 13 else (f'{a} px' if a == b else f'{a}-{b} px'), has & (edist >= a) & (edist <= b)) for a, b in [(0, 0), (1, 1), (2, 2), (3, 4), (5, 8), (9, 12), (13, 13)]])
table('angle ray vs GT normal', [(f'{a}-{b} deg', has & (angle >= a) & (angle < b)) for a, b in [(0, 30), (30, 60), (60, 75), (75, 85), (85, 91)]])
table('consistent views (1% depth)', [(f'{k}', nviews == k) for k in range(0, 3)] + [('3-4', (nviews >= 3) & (nviews <= 4)), ('5-6', (nviews >= 5) & (nviews <= 6)), ('7+', nviews >= 7)])
rel = serr / (seed_z - serr)
table('signed depth error of the seed pixel vs GT', [('in front (< -1 cm)', has & (serr < -0.01)), ('within 1 cm', has & (np.abs(serr) <= 0.01)), ('behind (> 1 cm)', has & (serr > 0.01)), ('GT invalid', has & ~np.isfinite(serr))])
# joint: interior (>= 5 px from edge) x angle < 60
inter = has & (edist >= 5)
table('interior (>= 5 px from GT edge) by origin', [('interior refined', inter & refined), ('interior polished, < 60 deg', inter & ~refined & (angle < 60)), ('interior polished, >= 60 deg', inter & ~refined & (angle >= 60)), ('edge (< 5 px)', has & (edist < 5))])

frac = np.where(nviews > 0, good_views / np.maximum(nviews, 1), 0)
table('agreeing views whose own depth is within 1 cm of their GT', [('none', has & (good_views == 0)), ('< half', has & (good_views > 0) & (frac < 0.5)), ('half or more', has & (frac >= 0.5) & (frac < 1)), ('all', has & (frac == 1))])
table('edge (< 5 px) by sign', [('edge, in front', has & (edist < 5) & (serr < -0.01)), ('edge, other', has & (edist < 5) & ~(serr < -0.01)), ('interior, in front', has & (edist >= 5) & (serr < -0.01)), ('interior, other', has & (edist >= 5) & ~(serr < -0.01))])
