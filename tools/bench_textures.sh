#!/usr/bin/env bash
# Peak memory of `meshlight run` on a scene whose textures are far larger than --memory-limit, side by side
# with gltf-transform `copy` (the peer: it holds every buffer and image in memory) on the same scene.
#
# Usage: tools/bench_textures.sh [WORK_DIR] [IMAGES] [MIB_EACH]   (default: a temporary folder, 8 x 512 MiB)
#
# The scene is a .gltf with one small textured quad per image and IMAGES external image files of MIB_EACH
# MiB (incompressible bytes behind a PNG signature: meshlight keeps images as bytes and never decodes them
# here). Reports peak resident memory (GNU time) of the whole job under --memory-limit 1GiB, that every
# image comes out byte-identical, and the peer's peak. Needs a release build; installs gltf-transform
# into $MESHLIGHT_NODE_CACHE (else tools/.node) once.
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
ml="$here/../target/release/meshlight"
[ -x "$ml" ] || { echo "error: build first: cargo build --release" >&2; exit 2; }
work="${1:-$(mktemp -d)}"
n="${2:-8}"
mib="${3:-512}"
node_cache="${MESHLIGHT_NODE_CACHE:-$here/.node}"
mkdir -p "$work"
python3 - "$work" "$n" "$mib" <<'PY'
import json, os, struct, sys
work, n, mib = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
bin_ = b""
views, accessors, meshes, nodes, materials, textures, images = [], [], [], [], [], [], []
for i in range(n):
    name = f"tex{i}.png"
    with open(os.path.join(work, name), "wb") as f:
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
echo "scene: $n images of $mib MiB ($((n * mib)) MiB of textures)"
rm -rf "$work/job" "$work/out.gltf" "$work/out.bin"
/usr/bin/time -f "%M %e" -o "$work/ml.time" "$ml" run "$work/scene.gltf" "$work/out.gltf" --job "$work/job" \
    --memory-limit 1GiB --reduction 0.5 --iterations 2 --width 64 --height 48 -q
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
