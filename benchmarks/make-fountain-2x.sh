#!/usr/bin/env bash
# Make fountain-P11 upsampled 2x (issue 14's memory benchmark): 11 views at 6144x4096 instead of
# 3072x2048, the PINHOLE intrinsics (fx, fy, cx, cy) and every POINTS2D coordinate scaled by 2
# (continuous pixel coordinates with the top-left pixel's centre at (0.5, 0.5) scale exactly),
# points3D unchanged. Images are upsampled with ImageMagick's `convert` when it is installed
# (`apt-get install imagemagick`), else with Pillow from the repo's venv (.venv/bin/python).
#
#   bash benchmarks/make-fountain-2x.sh [SRC] [DST]
#
# SRC defaults to ../shared/data/fountain-P11, DST to benchmarks/data/fountain-P11-2x (git-ignored).
# Idempotent: an upsampled image newer than its source is kept (each is written to a temporary
# name, then renamed).
set -euo pipefail
cd "$(dirname "$0")/.."
src="${1:-../shared/data/fountain-P11}"
dst="${2:-benchmarks/data/fountain-P11-2x}"
calib="dslr_calibration_undistorted"
[[ -f "$src/$calib/cameras.txt" ]] || { echo "error: $src/$calib/cameras.txt not found" >&2; exit 1; }
mkdir -p "$dst/$calib" "$dst/images"

python3 - "$src/$calib" "$dst/$calib" <<'PY'
import os, sys
src, dst = sys.argv[1], sys.argv[2]

def scale_cameras(lines):
    out = []
    for line in lines:
        t = line.split()
        if not t or t[0].startswith('#'):
            out.append(line)
            continue
        cam_id, model, w, h, params = t[0], t[1], int(t[2]), int(t[3]), [float(p) for p in t[4:]]
        if model == 'PINHOLE':
            params = [2 * p for p in params]          # fx fy cx cy
        elif model == 'SIMPLE_PINHOLE':
            params = [2 * p for p in params]          # f cx cy
        else:
            sys.exit(f'error: {src}/cameras.txt: camera model {model} is not PINHOLE/SIMPLE_PINHOLE')
        out.append(' '.join([cam_id, model, str(2 * w), str(2 * h)] + [repr(p) for p in params]) + '\n')
    return out

def scale_images(lines):
    out, data_line = [], 0
    for line in lines:
        if line.startswith('#'):
            out.append(line)
            continue
        data_line += 1
        if data_line % 2 == 1:                          # pose line: unchanged
            out.append(line)
            continue
        t = line.split()                                 # POINTS2D: x y id triples
        for k in range(0, len(t) - 2, 3):
            t[k], t[k + 1] = repr(2 * float(t[k])), repr(2 * float(t[k + 1]))
        out.append(' '.join(t) + '\n')
    return out

def atomic_write(path, lines):
    tmp = path + '.tmp'
    with open(tmp, 'w') as f:
        f.writelines(lines)
    os.replace(tmp, path)

with open(os.path.join(src, 'cameras.txt')) as f:
    atomic_write(os.path.join(dst, 'cameras.txt'), scale_cameras(f.readlines()))
with open(os.path.join(src, 'images.txt')) as f:
    atomic_write(os.path.join(dst, 'images.txt'), scale_images(f.readlines()))
with open(os.path.join(src, 'points3D.txt')) as f:
    atomic_write(os.path.join(dst, 'points3D.txt'), f.readlines())
PY

if command -v convert >/dev/null 2>&1 && convert -version 2>/dev/null | grep -q ImageMagick; then
  tool=convert
elif [[ -x .venv/bin/python ]] && .venv/bin/python -c 'import PIL' 2>/dev/null; then
  tool=pillow
else
  echo "error: neither ImageMagick's convert nor Pillow in .venv is available" >&2
  echo "       (apt-get install imagemagick, or .venv/bin/pip install pillow)" >&2
  exit 1
fi
for img in "$src"/images/*; do
  name="$(basename "$img")"
  out="$dst/images/$name"
  if [[ -f "$out" && "$out" -nt "$img" ]]; then
    echo "kept $out"
    continue
  fi
  tmp="$dst/images/.tmp.$name"
  if [[ $tool == convert ]]; then
    convert "$img" -filter Lanczos -resize 200% -quality 95 "$tmp"
  else
    .venv/bin/python -c 'import sys
from PIL import Image
im = Image.open(sys.argv[1]); im.resize((2 * im.width, 2 * im.height), Image.LANCZOS).save(sys.argv[2], "JPEG", quality=95)' "$img" "$tmp"
  fi
  mv "$tmp" "$out"
  echo "wrote $out"
done
echo "done: $dst (11 views at 2x; reconstruct with: retrofit reconstruct $dst --out cloud.ply)"
