#!/usr/bin/env bash
# Rebuild and rerun the libFuzzer targets of fuzz/ (the readers of retrofit-io).
#
#   scripts/fuzz.sh [-t SECONDS] [-r RUNS] [-j JOBS] [TARGET...]
#
#   -t SECONDS  wall-time limit per target (default 1800)
#   -r RUNS     execution limit per target (default 10000000); a target stops at whichever
#               limit comes first
#   -j JOBS     targets run at once, one process each (default 1)
#   -s          only (re)generate the seed corpora
#   TARGET      any of: ply colmap_text colmap_binary mlp depth_raw pfm text_lines
#               kdtree_duplicates (default: all)
#
# Needs a nightly toolchain and cargo-fuzz (`cargo install cargo-fuzz --locked`). Fuzzers run
# under `nice -n 19`, so they only take idle CPU. Seed corpora are generated into fuzz/corpus/
# (not tracked) from the real data in ../shared (ETH3D-style calibrations, the ETH3D reference
# clouds and .mlp), from the malformed-input corpus in tests/corpus/, and from the saved crash
# inputs in crates/io/tests/data/fuzz-regressions/. Every crash, timeout or out-of-memory input
# is minimised and copied into crates/io/tests/data/fuzz-regressions/<target>/, where a test of
# crates/io must then read it. Logs go to fuzz/artifacts/<target>/; the figures of every target
# are printed at the end as a Markdown table (executions, wall time, exec/s, corpus, coverage).
set -euo pipefail

cd "$(dirname "$0")/.."
root=$(pwd)
shared="${RETROFIT_SHARED:-$root/../shared}"

time_s=1800
runs=10000000
jobs=1
seeds_only=0
while getopts "t:r:j:sh" opt; do
    case $opt in
    t) time_s=$OPTARG ;;
    r) runs=$OPTARG ;;
    j) jobs=$OPTARG ;;
    s) seeds_only=1 ;;
    *) sed -n '2,22p' "$0"; exit 2 ;;
    esac
done
shift $((OPTIND - 1))
all=(ply colmap_text colmap_binary mlp depth_raw pfm text_lines kdtree_duplicates)
targets=("$@")
[ ${#targets[@]} -eq 0 ] && targets=("${all[@]}")

# the longest input each target is given (a few times the largest seed)
max_len() {
    case $1 in
    ply) echo 65536 ;;
    colmap_text | colmap_binary) echo 32768 ;;
    *) echo 8192 ;;
    esac
}

echo "== seeds"
python3 - "$root" "$shared" "${targets[@]}" <<'PY'
import os, re, struct, sys, glob, shutil

root, shared, targets = sys.argv[1], sys.argv[2], sys.argv[3:]
corpus = os.path.join(root, "fuzz", "corpus")
regress = os.path.join(root, "crates", "io", "tests", "data", "fuzz-regressions")
counts = {}

def put(target, name, data):
    d = os.path.join(corpus, target)
    os.makedirs(d, exist_ok=True)
    with open(os.path.join(d, "seed-" + re.sub(r"[^A-Za-z0-9_.-]", "_", name)), "wb") as f:
        f.write(data)
    counts[target] = counts.get(target, 0) + 1

def read(p):
    with open(p, "rb") as f:
        return f.read()

# ---- PLY: the real clouds cut to a few KB (header count fixed to match), re-encoded in the
# three formats, with extra attributes and a face element; plus tests/corpus/ply
def ply_header(data):
    end = data.index(b"end_header\n") + len(b"end_header\n")
    return data[:end].decode(), data[end:]

def xyz_records(path, limit):
    head, body = ply_header(read(path)[: 1 << 16])
    assert "binary_little_endian" in head and head.count("property float") == 3, path
    n = min(limit, len(body) // 12)
    return [struct.unpack_from("<3f", body, 12 * i) for i in range(n)]

def encode(fmt, pts, attrs, faces):
    props = ["float x", "float y", "float z"]
    if "rgb" in attrs: props += ["uchar red", "uchar green", "uchar blue"]
    if "conf" in attrs: props += ["float confidence"]
    if "normal" in attrs: props += ["float nx", "float ny", "float nz"]
    if "double" in attrs: props = ["double x", "double y", "double z"] + props[3:]
    h = "ply\nformat %s 1.0\ncomment seed\nelement vertex %d\n" % (fmt, len(pts))
    h += "".join("property %s\n" % p for p in props)
    if faces:
        h += "element face %d\nproperty list uchar int vertex_indices\n" % len(faces)
    h += "end_header\n"
    out = bytearray(h.encode())
    e = "<" if fmt == "binary_little_endian" else ">"
    for i, p in enumerate(pts):
        vals = list(p)
        types = ["d" if "double" in attrs else "f"] * 3
        if "rgb" in attrs: vals += [i % 256, (7 * i) % 256, 255 - i % 256]; types += ["B"] * 3
        if "conf" in attrs: vals += [0.5 + (i % 5) / 10]; types += ["f"]
        if "normal" in attrs: vals += [0.0, 0.0, 1.0]; types += ["f"] * 3
        if fmt == "ascii":
            out += (" ".join(repr(v) if isinstance(v, float) else str(v) for v in vals) + "\n").encode()
        else:
            out += struct.pack(e + "".join(types), *vals)
    for f in faces:
        if fmt == "ascii":
            out += ("%d %s\n" % (len(f), " ".join(map(str, f)))).encode()
        else:
            out += struct.pack(e + "B%di" % len(f), len(f), *f)
    return bytes(out)

if "ply" in targets:
    clouds = sorted(glob.glob(os.path.join(shared, "eth3d-reference", "**", "*.ply"), recursive=True))
    for p in clouds:
        data = read(p)
        name = os.path.relpath(p, shared)
        if len(data) <= 4096:
            put("ply", name, data)
            continue
        head, body = ply_header(data[: 1 << 16])
        rec = 12
        n = (4096 - len(head)) // rec
        put("ply", name + ".head", re.sub(r"element vertex \d+", "element vertex %d" % n, head).encode() + body[: n * rec])
        # the true header over a cut body: a truncated file
        put("ply", name + ".cut", data[:4096])
    if clouds:
        pts = xyz_records(clouds[0], 40)
        for fmt in ("ascii", "binary_little_endian", "binary_big_endian"):
            put("ply", "xyz." + fmt, encode(fmt, pts, (), []))
            put("ply", "all." + fmt, encode(fmt, pts[:20], ("rgb", "conf", "normal"), [[0, 1, 2], [2, 3, 4, 5]]))
            put("ply", "double." + fmt, encode(fmt, pts[:10], ("double", "rgb"), []))
    for p in sorted(glob.glob(os.path.join(root, "tests", "corpus", "**", "*.ply"), recursive=True)):
        put("ply", "corpus-" + os.path.relpath(p, root), read(p))

# ---- COLMAP text and binary: the real calibrations cut to a few images and points
def cut_images_txt(text, images=4, obs=40):
    out, data = [], [l for l in text.splitlines()]
    i = 0
    kept = 0
    while i < len(data) and kept < images:
        l = data[i]
        if not l.strip() or l.startswith("#"):
            out.append(l); i += 1; continue
        out.append(l)
        pts = data[i + 1].split() if i + 1 < len(data) else []
        out.append(" ".join(pts[: 3 * obs]))
        i += 2; kept += 1
    return "\n".join(out) + "\n"

def cut_lines(text, n):
    lines = text.splitlines()
    return "\n".join(lines[:n]) + "\n"

def cams_bin(text):
    rows = [l.split() for l in text.splitlines() if l.strip() and not l.startswith("#")]
    out = bytearray(struct.pack("<Q", len(rows)))
    for r in rows:
        model = {"SIMPLE_PINHOLE": 0, "PINHOLE": 1}[r[1]]
        out += struct.pack("<iiQQ", int(r[0]), model, int(r[2]), int(r[3]))
        out += struct.pack("<%dd" % (len(r) - 4), *map(float, r[4:]))
    return bytes(out)

def images_bin(text):
    lines = [l for l in text.splitlines() if not l.startswith("#")]
    recs = []
    for k in range(0, len(lines) - 1, 2):
        h, p = lines[k].split(maxsplit=9), lines[k + 1].split()
        if len(h) < 10: continue
        rec = struct.pack("<I7dI", int(h[0]), *map(float, h[1:8]), int(h[8])) + h[9].encode() + b"\0"
        trip = [p[j:j + 3] for j in range(0, len(p) - 2, 3)]
        rec += struct.pack("<Q", len(trip))
        for x, y, i in trip:
            rec += struct.pack("<ddq", float(x), float(y), int(i))
        recs.append(rec)
    return struct.pack("<Q", len(recs)) + b"".join(recs)

def points_bin(text):
    rows = [l.split() for l in text.splitlines() if l.strip() and not l.startswith("#")]
    out = bytearray(struct.pack("<Q", len(rows)))
    for r in rows:
        out += struct.pack("<Q3d3Bd", int(r[0]), *map(float, r[1:4]), *map(int, r[4:7]), float(r[7]))
        track = r[8:]
        out += struct.pack("<Q", len(track) // 2)
        out += struct.pack("<%dI" % len(track), *map(int, track))
    return bytes(out)

which = {"cameras": 0, "images": 1, "points3D": 2}
if "colmap_text" in targets or "colmap_binary" in targets:
    for d in sorted(glob.glob(os.path.join(shared, "data", "*", "dslr_calibration_undistorted"))):
        scene = os.path.basename(os.path.dirname(d))
        cams = read(os.path.join(d, "cameras.txt")).decode()
        imgs = cut_images_txt(read(os.path.join(d, "images.txt")).decode())
        pts = cut_lines(read(os.path.join(d, "points3D.txt")).decode(), 40)
        for kind, text in (("cameras", cams), ("images", imgs), ("points3D", pts)):
            if "colmap_text" in targets:
                put("colmap_text", "%s-%s.txt" % (scene, kind), bytes([which[kind]]) + text.encode())
        if "colmap_binary" in targets:
            put("colmap_binary", scene + "-cameras.bin", b"\0" + cams_bin(cams))
            put("colmap_binary", scene + "-images.bin", b"\1" + images_bin(imgs))
            put("colmap_binary", scene + "-points3D.bin", b"\2" + points_bin(pts))
    for p in sorted(glob.glob(os.path.join(root, "tests", "corpus", "**", "*"), recursive=True)):
        base, ext = os.path.splitext(os.path.basename(p))
        if base not in which or not os.path.isfile(p): continue
        target = {".txt": "colmap_text", ".bin": "colmap_binary"}.get(ext)
        if target in targets:
            put(target, "corpus-" + os.path.relpath(p, root), bytes([which[base]]) + read(p))

# ---- .mlp
if "mlp" in targets:
    for p in sorted(glob.glob(os.path.join(shared, "**", "*.mlp"), recursive=True)):
        put("mlp", os.path.relpath(p, shared), read(p))
    for p in sorted(glob.glob(os.path.join(root, "tests", "corpus", "**", "*.mlp"), recursive=True)):
        put("mlp", "corpus-" + os.path.relpath(p, root), read(p))

# ---- depth maps: raw (4-byte size prefix, then the floats) and PFM
if "depth_raw" in targets:
    inf = float("inf")
    vals = [1.5, 2.25, inf, 3.0, 0.0, 7.75, inf, 1.0, 2.0, 4.0, 8.0, 16.0]
    put("depth_raw", "4x3.raw", struct.pack("<HH", 4, 3) + struct.pack("<12f", *vals))
    put("depth_raw", "1x1.raw", struct.pack("<HH1f", 1, 1, inf))
    for p in sorted(glob.glob(os.path.join(root, "tests", "corpus", "**", "*.raw"), recursive=True)):
        put("depth_raw", "corpus-" + os.path.relpath(p, root), struct.pack("<HH", 4, 3) + read(p))
if "pfm" in targets:
    vals = [1.5, 2.25, float("inf"), 3.0, 0.0, 7.75]
    put("pfm", "3x2-le.pfm", b"Pf\n3 2\n-1\n" + struct.pack("<6f", *vals))
    put("pfm", "3x2-be.pfm", b"Pf\n3 2\n1.0\n" + struct.pack(">6f", *vals))
    for p in sorted(glob.glob(os.path.join(root, "tests", "corpus", "**", "*.pfm"), recursive=True)):
        put("pfm", "corpus-" + os.path.relpath(p, root), read(p))

if "text_lines" in targets:
    # first byte: the line cap - 1
    put("text_lines", "short-lines", b"\x07# a\n1 2 3\n\n")
    put("text_lines", "long-line", b"\x03ab\n" + b"x" * 40 + b"\nz")
if "kdtree_duplicates" in targets:
    # first byte: points / 16; then points on the lattice, queries from the tail
    put("kdtree_duplicates", "one-spot", b"\x01" + b"\x00\x00\x00" * 30 + b"\x01\x02\x03")
    put("kdtree_duplicates", "clusters", b"\x02" + bytes(range(96)))

# ---- earlier crashes
for t in targets:
    for p in sorted(glob.glob(os.path.join(regress, t, "*"))):
        put(t, "regression-" + os.path.basename(p), read(p))

for t in targets:
    print("%-14s %3d seeds" % (t, counts.get(t, 0)))
PY
[ "$seeds_only" -eq 1 ] && exit 0

echo "== build"
# release with debug assertions: integer overflow and slice bounds panic like in tests
for t in "${targets[@]}"; do
    cargo +nightly fuzz build --release --debug-assertions "$t"
done
bin_dir="$root/fuzz/target/x86_64-unknown-linux-gnu/release"

run_one() {
    local t=$1
    local art="$root/fuzz/artifacts/$t"
    mkdir -p "$art"
    rm -f "$art"/crash-* "$art"/timeout-* "$art"/oom-* "$art"/leak-* "$art"/slow-unit-*
    local start end rc=0
    start=$(date +%s)
    # -malloc_limit_mb: no single allocation over 128 MiB for inputs of at most 64 KiB;
    # -timeout is wall time, generous because a nice-19 process may wait long for a core
    RUST_BACKTRACE=0 nice -n 19 "$bin_dir/$t" -runs="$runs" -max_total_time="$time_s" -max_len="$(max_len "$t")" \
        -rss_limit_mb=2048 -malloc_limit_mb=128 -timeout=60 -print_final_stats=1 \
        -artifact_prefix="$art/" "$root/fuzz/corpus/$t" >"$art/log.txt" 2>&1 || rc=$?
    end=$(date +%s)
    echo "$rc $((end - start))" >"$art/status"
}

echo "== fuzz (${targets[*]}; at most $runs runs or $time_s s each, $jobs at once; load: $(uptime))"
active=0
for t in "${targets[@]}"; do
    run_one "$t" &
    active=$((active + 1))
    if [ "$active" -ge "$jobs" ]; then
        wait -n || true
        active=$((active - 1))
    fi
done
wait || true

echo "== crashes"
regress="$root/crates/io/tests/data/fuzz-regressions"
found=0
for t in "${targets[@]}"; do
    art="$root/fuzz/artifacts/$t"
    for c in "$art"/crash-* "$art"/timeout-* "$art"/oom-*; do
        [ -e "$c" ] || continue
        found=$((found + 1))
        name=$(basename "$c")
        min="$art/min-$name"
        # minimise (crashes only; a timeout or OOM input is kept as it is)
        if [[ $name == crash-* ]]; then
            RUST_BACKTRACE=0 nice -n 19 "$bin_dir/$t" -minimize_crash=1 -runs=20000 -max_total_time=120 \
                -exact_artifact_path="$min" "$c" >"$art/minimize-$name.log" 2>&1 || true
        fi
        [ -s "$min" ] || cp "$c" "$min"
        mkdir -p "$regress/$t"
        cp "$min" "$regress/$t/$name"
        echo "$t: $name ($(stat -c %s "$min") bytes) -> crates/io/tests/data/fuzz-regressions/$t/$name"
        grep -m1 -E "panicked|ERROR: libFuzzer|Timeout|out-of-memory" "$art/log.txt" || true
    done
done
[ "$found" -eq 0 ] && echo "none"

echo "== figures ($(date -u +%Y-%m-%dT%H:%MZ), $(uptime | sed 's/.*load/load/'))"
echo "| target | executions | wall s | exec/s | corpus (files) | cov | ft | crashes | exit |"
echo "|---|---:|---:|---:|---:|---:|---:|---:|---:|"
for t in "${targets[@]}"; do
    art="$root/fuzz/artifacts/$t"
    read -r rc wall <"$art/status"
    log="$art/log.txt"
    execs=$(grep -oP 'stat::number_of_executed_units: \K\d+' "$log" | tail -1 || true)
    eps=$(grep -oP 'stat::average_exec_per_sec: +\K\d+' "$log" | tail -1 || true)
    last=$(grep -E '^#[0-9]+' "$log" | tail -1 || true)
    cov=$(grep -oP 'cov: \K\d+' <<<"$last" || true)
    ft=$(grep -oP 'ft: \K\d+' <<<"$last" || true)
    files=$(find "$root/fuzz/corpus/$t" -type f | wc -l)
    ncrash=$(find "$art" -maxdepth 1 \( -name 'crash-*' -o -name 'timeout-*' -o -name 'oom-*' \) | wc -l)
    echo "| $t | ${execs:-?} | $wall | ${eps:-?} | $files | ${cov:-?} | ${ft:-?} | $ncrash | $rc |"
done
