#!/usr/bin/env bash
# What textures cost the importance stage: `meshlight importance` on the generated production scene
# (textured floor with a REPEAT sampler and normal map, alpha-masked foliage, emissive-free PBR
# materials), side by side with the same scene with every texture reference removed (the peer: the
# tracer as it was before it read textures). Same proxy, iterations, resolution and seed; best of three
# runs each, alternating. Reports gather seconds of both and the ratio, and the texture memory the
# tracer reported.
#
# Usage: tools/bench_texture_importance.sh [WORK_DIR] [DETAIL] [ITERATIONS]   (default: temp dir, 4, 32)
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
ml="$here/../target/release/meshlight"
gen="$here/../target/release/meshlight-gen"
[ -x "$ml" ] && [ -x "$gen" ] || { echo "error: build first: cargo build --release" >&2; exit 2; }
work="${1:-$(mktemp -d)}"
detail="${2:-4}"
iters="${3:-32}"
mkdir -p "$work"
"$gen" production "$work/textured.glb" --detail "$detail" --force >/dev/null
python3 - "$work/textured.glb" "$work/plain.glb" <<'PY'
import json, struct, sys
src, dst = sys.argv[1], sys.argv[2]
b = open(src, "rb").read()
jlen = struct.unpack_from("<I", b, 12)[0]
doc = json.loads(b[20:20 + jlen])
rest = b[20 + jlen:]
for m in doc.get("materials", []):
    for k in ("baseColorTexture", "metallicRoughnessTexture"):
        m.get("pbrMetallicRoughness", {}).pop(k, None)
    for k in ("normalTexture", "occlusionTexture", "emissiveTexture"):
        m.pop(k, None)
j = json.dumps(doc).encode()
j += b" " * (-len(j) % 4)
out = struct.pack("<III", 0x46546C67, 2, 12 + 8 + len(j) + len(rest)) + struct.pack("<II", len(j), 0x4E4F534A) + j + rest
open(dst, "wb").write(out)
PY
for s in textured plain; do
  rm -rf "$work/$s.store"
  "$ml" -q import "$work/$s.glb" "$work/$s.store" >/dev/null
  "$ml" -q predecimate "$work/$s.store" --reduction 0.7 >/dev/null
done
best() { sort -g | head -1; }
declare -A t
for s in textured plain; do : > "$work/$s.times"; done
for round in 1 2 3; do
  for s in textured plain; do
    "$ml" -q --json importance "$work/$s.store" --generation 1 --iterations "$iters" > "$work/$s.json"
    python3 -c 'import json,sys; print(json.load(open(sys.argv[1]))["timings"]["gather"])' "$work/$s.json" >> "$work/$s.times"
  done
done
tt=$(best < "$work/textured.times"); tp=$(best < "$work/plain.times")
mem=$(python3 -c 'import json,sys; t=json.load(open(sys.argv[1]))["textures"]; print(len(t["images"]), "images,", t["bytes"], "bytes")' "$work/textured.json")
echo "importance gather, $iters iterations at 800x600, production scene detail $detail:"
echo "  textured: ${tt} s   without textures: ${tp} s   ratio $(python3 -c "print(round($tt/$tp, 3))")x"
echo "  textures traced: $mem"
