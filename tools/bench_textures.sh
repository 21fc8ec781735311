#!/usr/bin/env bash
# Peak memory of `meshlight run` on a scene whose textures are far larger than --memory-limit, side by side
# with gltf-transform `copy` (the peer: it holds every buffer and image in memory) on the same scene.
#
# Usage: tools/bench_textures.sh [WORK_DIR] [IMAGES] [MIB_EACH] [KIND]   (default: temporary folder, 8 x
# 512 MiB, bytes)
#
# The scene is a .gltf with one small textured quad per image and IMAGES external image files of MIB_EACH
# MiB. KIND `bytes`: incompressible bytes behind a PNG signature, which meshlight keeps as bytes (the
# tracer reads their first chunk, finds no PNG header and says so). KIND `png`: real RGBA8 PNGs of noise
# (stored deflate) whose pixels take MIB_EACH MiB, which the tracer decodes one at a time and keeps at the
# level the camera needs. Reports peak resident memory (GNU time) of the whole job under --memory-limit 1GiB, that every
# image comes out byte-identical, and the peer's peak. Needs a release build; installs gltf-transform
# into $MESHLIGHT_NODE_CACHE (else tools/.node) once.
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
ml="$here/../target/release/meshlight"
[ -x "$ml" ] || { echo "error: build first: cargo build --release" >&2; exit 2; }
work="${1:-$(mktemp -d)}"
n="${2:-8}"
mib="${3:-512}"
kind="${4:-bytes}"
node_cache="${MESHLIGHT_NODE_CACHE:-$here/.node}"
mkdir -p "$work"
python3 - "$work" "$n" "$mib" "$kind" <<'PY'
import json, math, os, struct, sys, zlib
work, n, mib, kind = sys.argv[1], int(sys.argv[2]), int(sys.argv[3]), sys.argv[4]

def chunk(t, d):
    return struct.pack(">I", len(d)) + t + d + struct.pack(">I", zlib.crc32(t + d) & 0xFFFFFFFF)

def noise_png(f, side):
    f.write(b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", side, side, 8, 6, 0, 0, 0)))
    comp = zlib.compressobj(0)
    rows = max(1, (8 << 20) // (side * 4 + 1))
    for y in range(0, side, rows):
        d = comp.compress(b"".join(b"\0" + os.urandom(side * 4) for _ in range(min(rows, side - y))))
        if d:
            f.write(chunk(b"IDAT", d))
    f.write(chunk(b"IDAT", comp.flush()) + chunk(b"IEND", b""))

bin_ = b""
views, accessors, meshes, nodes, materials, textures, images = [], [], [], [], [], [], []
for i in range(n):
    name = f"tex{i}.png"
    with open(os.path.join(work, name), "wb") as f:
        if kind == "png":
            noise_png(f, int(math.sqrt(mib * (1 << 20) / 4)))
        else:
            f.write(b"\x89PNG\r\n\x1a\n")
            for _ in range(mib):
                f.write(os.urandom(1 << 20))
    x = 2.0 * i
    pos = [x, 0, 0, x + 1, 0, 0, x + 1, 1, 0, x, 1, 0]
    uv = [0, 1, 1, 1, 1, 0, 0, 0]
    idx = [0, 1, 2, 0, 2, 3]
    for data, fmt, comp, ty, count, extra in [
        (pos, "12f", 5126, "VEC3", 4, {"min": [x, 0, 0], "max": [x + 1, 1, 0]}),
        (uv, "8f", 5126, "VEC2", 4, {}),
        (idx, "6H", 5123, "SCALAR", 6, {}),
    ]:
        b = struct.pack("<" + fmt, *data)
        views.append({"buffer": 0, "byteOffset": len(bin_), "byteLength": len(b)})
        bin_ += b + b"\0" * (-len(b) % 4)
        accessors.append({"bufferView": len(views) - 1, "componentType": comp, "type": ty, "count": count, **extra})
    a = 3 * i
    meshes.append({"primitives": [{"attributes": {"POSITION": a, "TEXCOORD_0": a + 1}, "indices": a + 2, "material": i}]})
    nodes.append({"mesh": i})
    materials.append({"pbrMetallicRoughness": {"baseColorTexture": {"index": i}}})
    textures.append({"source": i})
    images.append({"uri": name})
nodes.append({"camera": 0, "translation": [n - 1.0, 0.5, n * 1.5]})
open(os.path.join(work, "scene.bin"), "wb").write(bin_)
doc = {"asset": {"version": "2.0"}, "scene": 0, "scenes": [{"nodes": list(range(n + 1))}], "nodes": nodes,
       "meshes": meshes, "materials": materials, "textures": textures, "images": images,
       "cameras": [{"type": "perspective", "perspective": {"yfov": 0.8, "znear": 0.1}}],
       "accessors": accessors, "bufferViews": views, "buffers": [{"uri": "scene.bin", "byteLength": len(bin_)}]}
json.dump(doc, open(os.path.join(work, "scene.gltf"), "w"))
PY
echo "scene: $n $kind images of $mib MiB ($((n * mib)) MiB of textures)"
rm -rf "$work/job" "$work/out.gltf" "$work/out.bin"
/usr/bin/time -f "%M %e" -o "$work/ml.time" "$ml" run "$work/scene.gltf" "$work/out.gltf" --job "$work/job" \
    --memory-limit 1GiB --reduction 0.5 --iterations 2 --width 64 --height 48 -q --json >"$work/ml.json"
python3 -c 'import json,sys; r=json.load(open(sys.argv[1])); t=(r.get("importance") or [{}])[-1].get("textures") or {}; print("tracer textures:", len(t.get("images",[])), "images kept in", t.get("bytes",0), "bytes;", len(t.get("notes",[])), "not decoded")' "$work/ml.json"
read -r ml_kib ml_s <"$work/ml.time"
python3 - "$work" "$n" <<'PY'
import hashlib, json, os, sys
work, n = sys.argv[1], int(sys.argv[2])
doc = json.load(open(os.path.join(work, "out.gltf")))
with open(os.path.join(work, "out.bin"), "rb") as b:
    same = 0
    for i, im in enumerate(doc["images"]):
        v = doc["bufferViews"][im["bufferView"]]
        b.seek(v.get("byteOffset", 0))
        h1 = hashlib.sha256()
        left = v["byteLength"]
        while left:
            c = b.read(min(left, 1 << 24)); h1.update(c); left -= len(c)
        h2 = hashlib.sha256(open(os.path.join(work, f"tex{i}.png"), "rb").read())
        same += h1.digest() == h2.digest()
print(f"images byte-identical in the output: {same} of {n}")
PY
if [ ! -x "$node_cache/node_modules/.bin/gltf-transform" ]; then
    (mkdir -p "$node_cache" && cd "$node_cache" && npm install --no-audit --no-fund @gltf-transform/cli@4.5.1 >/dev/null)
fi
rm -f "$work/peer.gltf" "$work/peer.bin"
if /usr/bin/time -f "%M %e" -o "$work/peer.time" "$node_cache/node_modules/.bin/gltf-transform" copy \
    "$work/scene.gltf" "$work/peer.gltf" >/dev/null 2>"$work/peer.err"; then
    read -r peer_kib peer_s <"$work/peer.time"
    peer="$((peer_kib / 1024)) MiB in ${peer_s} s"
    ratio=$(python3 -c "print(f'{$ml_kib / $peer_kib:.3f}')")
else
    peer="failed ($(tail -1 "$work/peer.err"))"
    ratio="n/a"
fi
echo "meshlight run (import, predecimate, importance, reduce, export) --memory-limit 1GiB: peak $((ml_kib / 1024)) MiB in ${ml_s} s"
echo "gltf-transform copy: peak $peer"
echo "ratio (meshlight / gltf-transform): $ratio"
