#!/usr/bin/env bash
# The reduction's second round (issue 13, item 4): what it costs and what it buys, beside gltfpack.
#
# usage: tools/bench_rounds.sh [WORKDIR]      (default: a new temporary directory)
# env:   MESHLIGHT_NODE_CACHE   where gltfpack is installed once from npm (default tools/.node)
#
# The scene (written by the Python below, deterministic): 12 smooth balls of 8,066 vertices in view, and
# one "rivets" mesh of 400 small closed spheres (34 vertices each, 13,600 in all) in a corner, which legal
# collapses can take no lower than 4 vertices a part (1,600). At --reduction 0.8 the proxy (20%, 2,720)
# reaches its target, so the pre-decimation knows only a lower bound of the rivets' floor, and their
# importance budget is below 1,600: round 1 leaves them above it, and round 2 takes the difference from
# the balls. Prints the target, what round 1 left (what a single round gives), the result, the time of
# each round and of the whole job; and gltfpack 1.3.0 `-si 0.2` (its per-mesh ratio, the same fraction)
# on the same OBJ, counted from its GLB.
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
ml="$here/../target/release/meshlight"
[ -x "$ml" ] || { echo "error: build first: cargo build --release" >&2; exit 2; }
node_cache="${MESHLIGHT_NODE_CACHE:-$here/.node}"
work="${1:-$(mktemp -d)}"
mkdir -p "$work" "$node_cache"
gltfpack=$("$here/gltfpack.sh" "$node_cache")

python3 - "$work/scene.obj" <<'PY'
import math, sys
out, base = [], 0
def sphere(c, r, seg, rings):
    p = [(0, 0, 1)] + [(math.sin(math.pi*i/rings)*math.cos(2*math.pi*j/seg),
                        math.sin(math.pi*i/rings)*math.sin(2*math.pi*j/seg),
                        math.cos(math.pi*i/rings)) for i in range(1, rings) for j in range(seg)] + [(0, 0, -1)]
    s = len(p) - 1
    idx = lambda i, j: 1 + (i - 1)*seg + j % seg
    f = [(0, idx(1, j), idx(1, j + 1)) for j in range(seg)] + [(s, idx(rings-1, j+1), idx(rings-1, j)) for j in range(seg)]
    for i in range(1, rings - 1):
        for j in range(seg):
            a, b, cc, d = idx(i, j), idx(i+1, j), idx(i+1, j+1), idx(i, j+1)
            f += [(a, b, cc), (a, cc, d)]
    return [tuple(c[k] + r*q[k] for k in range(3)) for q in p], f
def emit(parts):
    global base
    for p, f in parts:
        out.extend("v %.6f %.6f %.6f" % q for q in p)
        out.extend("f %d %d %d" % tuple(base + 1 + k for k in t) for t in f)
        base += len(p)
for k in range(12):
    out.append(f"o ball{k}")
    emit([sphere((2.5*(k % 4), 2.5*(k // 4), 1.0), 1.0, 128, 64)])
out.append("o rivets")
emit([sphere((9 + 0.06*(k % 20), -1.5 + 0.06*(k // 20), 0.02), 0.02, 8, 5) for k in range(400)])
out.append("o ground")
out += ["v -3 -3 0", "v 12 -3 0", "v 12 8 0", "v -3 8 0", f"f {base+1} {base+2} {base+3}", f"f {base+1} {base+3} {base+4}"]
open(sys.argv[1], "w").write("\n".join(out) + "\n")
PY

rm -rf "$work/job"
/usr/bin/time -f "%e" -o "$work/job.time" "$ml" --json run "$work/scene.obj" "$work/out.glb" --job "$work/job" \
    --reduction 0.8 --iterations 16 --width 320 --height 240 -q >"$work/run.json"
"$gltfpack" -i "$work/scene.obj" -o "$work/gltfpack.glb" -si 0.2 >/dev/null
python3 - "$work" <<'PY'
import json, struct, sys
work = sys.argv[1]
r = json.load(open(f"{work}/run.json"))["reduce"]
rows = {m["name"]: m for m in r["meshes"]}
rounds = r.get("rounds") or [{"vertices_after": r["vertices_after"], "seconds": r["seconds"], "reduced": r["reduced"]}]
job = float(open(f"{work}/job.time").read().split()[-1])
print(f"target {r['target']} vertices (reducible meshes)")
print(f"meshlight round 1: {rounds[0]['vertices_after']} vertices ({rounds[0]['vertices_after'] / r['target']:.3f}x the target), {rounds[0]['seconds']:.2f} s")
for k, x in enumerate(rounds[1:], 2):
    print(f"meshlight round {k}: {x['vertices_after']} vertices, reduced {x['reduced']} meshes again, {x['seconds']:.2f} s")
print(f"meshlight rivets: budget {rows['rivets']['budget']}, kept {rows['rivets']['vertices_after']} of {rows['rivets']['vertices_before']}")
print(f"meshlight whole job {job:.2f} s; the later rounds {sum(x['seconds'] for x in rounds[1:]):.2f} s of it")
# gltfpack: POSITION counts per mesh of its GLB.
b = open(f"{work}/gltfpack.glb", "rb").read()
n = struct.unpack_from("<I", b, 12)[0]
g = json.loads(b[20:20 + n])
total = 0
for m in g["meshes"]:
    c = sum(g["accessors"][p["attributes"]["POSITION"]]["count"] for p in m["primitives"])
    total += c
print(f"gltfpack -si 0.2: {total} vertices in {len(g['meshes'])} meshes ({total / r['target']:.3f}x the target; "
      "its counts include the 4 of the ground and split vertices at seams)")
PY
