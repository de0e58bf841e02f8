"""Compare two clouds' completeness per thin primitive, GT point by GT point.

usage: python3 benchmarks/paired_completeness.py SCENE A B [TOLERANCE ...]

SCENE is a `retrofit synth` scene (its `dslr_scan_eval/scan_labels.txt` labels every GT scan
point with its primitive). A and B are the `--completeness_cloud_output_path` bases of two runs of

    retrofit eval --reconstruction_ply_path X.ply \
        --ground_truth_mlp_path SCENE/dslr_scan_eval/scan_alignment.mlp \
        --tolerances 0.01,0.02,0.05 --completeness_cloud_output_path A

(the evaluator writes `A.tolerance_0.01.ply` and so on: the GT points in scan order, green where
complete). Per thin primitive and tolerance it prints both completenesses, how many GT points
only A covers and only B covers, and the exact two-sided sign test (McNemar's) of those two
counts: the probability of a split at least that uneven if A and B were equally likely to
cover a disputed GT point. The test treats GT points as independent; neighbouring scan points
are not, so a real p-value is larger, and a small one is an upper bound on the evidence.
Standard library only.
"""
import math
import struct
import sys

PLY_TYPES = {'float': 'f', 'float32': 'f', 'double': 'd', 'uchar': 'B', 'uint8': 'B'}


def read_complete(path):
    """The per-point completeness (green > 0) of an evaluator completeness cloud."""
    with open(path, 'rb') as f:
        props, n, fmt = [], None, None
        while True:
            line = f.readline()
            if not line:
                sys.exit(f'{path}: no end_header')
            t = line.decode('ascii', 'replace').split()
            if t[:1] == ['format']:
                fmt = t[1]
            elif t[:2] == ['element', 'vertex']:
                n = int(t[2])
            elif t[:1] == ['property']:
                if t[1] not in PLY_TYPES:
                    sys.exit(f'{path}: property type {t[1]} is not supported')
                props.append((PLY_TYPES[t[1]], t[2]))
            elif t == ['end_header']:
                break
        if fmt != 'binary_little_endian' or n is None:
            sys.exit(f'{path}: expected a binary_little_endian PLY with a vertex count')
        names = [p for _, p in props]
        if 'green' not in names:
            sys.exit(f'{path}: no green property')
        rec = '<' + ''.join(t for t, _ in props)
        data = f.read(n * struct.calcsize(rec))
        if len(data) != n * struct.calcsize(rec):
            sys.exit(f'{path}: truncated ({len(data)} bytes for {n} points)')
        g = names.index('green')
        return [row[g] > 0 for row in struct.iter_unpack(rec, data)]


def read_labels(path):
    """The primitives (id -> (name, thin)) and each GT point's primitive id, in scan order."""
    prims, labels = {}, []
    with open(path) as f:
        lines = [(k + 1, l.split()) for k, l in enumerate(f) if l.strip() and not l.startswith('#')]
    it = iter(lines)
    for k, t in it:
        if t[0] == 'primitives':
            for _ in range(int(t[1])):
                k, p = next(it)
                prims[int(p[0])] = (p[1], p[3] == '1')
        elif t[0] == 'scan':
            for _ in range(int(t[2])):
                k, p = next(it)
                labels.append(int(p[0]))
        else:
            sys.exit(f'{path}:{k}: unexpected line')
    return prims, labels


def sign_test(a, b):
    """Exact two-sided sign test of a split a : b."""
    n = a + b
    if n == 0:
        return 1.0
    k = max(a, b)
    return min(1.0, 2 * sum(math.comb(n, i) for i in range(k, n + 1)) / 2**n)


def main():
    if len(sys.argv) < 4:
        sys.exit(__doc__)
    scene, pa, pb = sys.argv[1:4]
    tolerances = sys.argv[4:] or ['0.01', '0.02', '0.05']
    prims, labels = read_labels(f'{scene}/dslr_scan_eval/scan_labels.txt')
    # each thin primitive's GT points, once for every tolerance
    points = {pid: [] for pid, (_, thin) in prims.items() if thin}
    for i, l in enumerate(labels):
        if l in points:
            points[l].append(i)
    print('tolerance | primitive | GT points | A | B | only A | only B | sign test p')
    for tol in tolerances:
        a = read_complete(f'{pa}.tolerance_{tol}.ply')
        b = read_complete(f'{pb}.tolerance_{tol}.ply')
        if not len(a) == len(b) == len(labels):
            sys.exit(f'{len(a)} / {len(b)} GT points in the clouds, {len(labels)} labels')
        for pid, idx in sorted(points.items()):
            if not idx:
                continue
            name = prims[pid][0]
            only_a = sum(a[i] and not b[i] for i in idx)
            only_b = sum(b[i] and not a[i] for i in idx)
            ca = sum(a[i] for i in idx) / len(idx)
            cb = sum(b[i] for i in idx) / len(idx)
            print(f'{tol} | {name} | {len(idx)} | {ca:.3f} | {cb:.3f} | {only_a} | {only_b} | '
                  f'{sign_test(only_a, only_b):.3f}')


if __name__ == '__main__':
    try:
        main()
    except OSError as e:
        sys.exit(f'{e.filename}: {e.strerror}')
