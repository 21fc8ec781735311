#!/usr/bin/env bash
# Check meshlight on production-scene cases with tools no one here wrote (issue 13): Blender (bpy from
# PyPI), gltfpack and gltf-transform (npm). Not part of CI; prints what it measured.
#
# Usage: tools/check_production.sh [WORK_DIR]     (default: a fresh temporary folder)
#
# Installs once, into a cache ($MESHLIGHT_NODE_CACHE, else tools/.node; $MESHLIGHT_PY_CACHE, else
# tools/.py, both ignored by git): gltfpack, @gltf-transform/cli and bpy. Needs a release build
# (`cargo build --release`). Cases:
#   1. a flat-shaded UV sphere made and exported by Blender, reduced with --keep 0.1: vertices against the
#      budget, Blender's re-import (flat?), and gltfpack -si 0.1 on the same file;
#   2. the demo scene through gltf-transform quantize/meshopt/draco and gltfpack default/-cc: each imports,
#      worst vertex distance to the source against the 14-bit quantization step;
#   3. an OBJ export with roughness 0.5, metallic 0.3, transmission 0.8 and a mesh without material, read
#      by Blender's OBJ importer;
#   4. a PLY export with --up y and --up z, read by Blender's PLY importer (extent per axis);
#   5. the production scene (`meshlight-gen production`: textures, normal map, vertex colours, a second UV
#      set, morph target, skin, animation, alpha-masked foliage, extras) through `meshlight run`: the
#      Khronos validator on source and output, Blender's import of each (images, textured materials,
#      colour attributes, armature, actions), and Cycles renders of the source, the reduction and
#      gltfpack's reduction at the same vertex fraction, compared with NVlabs' FLIP (pip flip-evaluator)
#      against the source, with the noise floor (two renders of the source with different seeds).
set -euo pipefail

here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
root="$here/.."
ml="$root/target/release/meshlight"
[ -x "$ml" ] || { echo "error: build first: cargo build --release" >&2; exit 2; }
node_cache="${MESHLIGHT_NODE_CACHE:-$here/.node}"
py_cache="${MESHLIGHT_PY_CACHE:-$here/.py}"
work="${1:-$(mktemp -d)}"
mkdir -p "$work" "$node_cache" "$py_cache"

if [ ! -x "$node_cache/node_modules/.bin/gltfpack" ] || [ ! -x "$node_cache/node_modules/.bin/gltf-transform" ]; then
    echo "installing gltfpack and @gltf-transform/cli into $node_cache" >&2
    (cd "$node_cache" && npm install --no-audit --no-fund gltfpack@1.3.0 @gltf-transform/cli@4.5.1 >/dev/null)
fi
if ! PYTHONPATH="$py_cache" python3 -c "import bpy" 2>/dev/null; then
    echo "installing bpy into $py_cache (about 400 MB)" >&2
    python3 -m pip install --quiet --target "$py_cache" bpy
fi
bin="$node_cache/node_modules/.bin"
py() { PYTHONPATH="$py_cache" python3 - "$@"; }

echo "## 1. Blender's flat-shaded UV sphere, --keep 0.1"
py "$work" <<'EOF'
import sys, bpy
work = sys.argv[1]
bpy.ops.wm.read_factory_settings(use_empty=True)
bpy.ops.mesh.primitive_uv_sphere_add(segments=64, ring_count=32)
bpy.ops.object.shade_flat()
bpy.ops.export_scene.gltf(filepath=f"{work}/sphere.glb")
EOF
rm -rf "$work/sphere.job"
"$ml" --json run "$work/sphere.glb" "$work/sphere-out.glb" --job "$work/sphere.job" --keep 0.1 \
    --iterations 8 --width 200 --height 150 -q 2>/dev/null >"$work/sphere.json"
python3 - "$work/sphere.json" <<'EOF'
import json, sys
m = json.load(open(sys.argv[1]))["reduce"]["meshes"][0]
print(f"meshlight: {m['vertices_before']} -> {m['vertices_after']} vertices (budget {m['budget']}), "
      f"{m['triangles_before']} -> {m['triangles_after']} triangles, stop {m['stop']}")
EOF
py "$work" <<'EOF'
import sys, bpy
work = sys.argv[1]
bpy.ops.wm.read_factory_settings(use_empty=True)
bpy.ops.import_scene.gltf(filepath=f"{work}/sphere-out.glb")
for o in bpy.data.objects:
    if o.type == "MESH":
        smooth = sum(p.use_smooth for p in o.data.polygons)
        print(f"Blender re-import: {len(o.data.vertices)} vertices, {len(o.data.polygons)} faces, {smooth} smooth")
EOF
"$bin/gltfpack" -i "$work/sphere.glb" -o "$work/sphere-gltfpack.glb" -si 0.1 -noq >/dev/null 2>&1
node -e '
const b = require("fs").readFileSync(process.argv[1]); const j = JSON.parse(b.slice(20, 20 + b.readUInt32LE(12)));
for (const m of j.meshes) for (const p of m.primitives)
  console.log(`gltfpack -si 0.1: ${j.accessors[p.attributes.POSITION].count} vertices, ${j.accessors[p.indices].count / 3} triangles`);
' "$work/sphere-gltfpack.glb"

echo
echo "## 2. compressed glTF of the demo scene"
"$ml" demo "$work/demo" -q >/dev/null
src="$work/demo/scene.glb"
"$bin/gltf-transform" quantize "$src" "$work/c-quantize.glb" >/dev/null 2>&1
"$bin/gltf-transform" meshopt "$src" "$work/c-meshopt.glb" >/dev/null 2>&1
"$bin/gltf-transform" draco "$src" "$work/c-draco.glb" >/dev/null 2>&1
"$bin/gltfpack" -i "$src" -o "$work/c-gltfpack.glb" >/dev/null 2>&1
"$bin/gltfpack" -i "$src" -o "$work/c-gltfpack-cc.glb" -cc >/dev/null 2>&1
for f in source quantize meshopt draco gltfpack gltfpack-cc; do
    in="$work/c-$f.glb"; [ "$f" = source ] && in="$src"
    rm -rf "$work/c-$f.store"
    "$ml" import "$in" "$work/c-$f.store" -q >/dev/null
    "$ml" export "$work/c-$f.store" "$work/c-$f.obj" -q >/dev/null
done
python3 - "$work" <<'EOF'
import math, sys
work = sys.argv[1]
def vs(f): return [tuple(map(float, l.split()[1:4])) for l in open(f) if l.startswith("v ")]
a = vs(f"{work}/c-source.obj")
ext = max(max(p[k] for p in a) - min(p[k] for p in a) for k in range(3))
step = ext / 16383
cell = 8 * step; g = {}
for p in a: g.setdefault(tuple(math.floor(x / cell) for x in p), []).append(p)
for f in ["quantize", "meshopt", "draco", "gltfpack", "gltfpack-cc"]:
    worst = 0.0
    for q in vs(f"{work}/c-{f}.obj"):
        c = tuple(math.floor(x / cell) for x in q); best = math.inf
        for d in range(27):
            k = (c[0] + d % 3 - 1, c[1] + d // 3 % 3 - 1, c[2] + d // 9 - 1)
            for p in g.get(k, []): best = min(best, max(abs(x - y) for x, y in zip(p, q)))
        worst = max(worst, best)
    print(f"{f:12} worst vertex distance {worst:.3e} (14-bit step {step:.3e}): {'ok' if worst <= step else 'OVER'}")
EOF

echo
echo "## 3. OBJ materials in Blender"
python3 - "$src" "$work/mat.glb" <<'EOF'
import json, struct, sys
b = open(sys.argv[1], "rb").read(); n = struct.unpack("<I", b[12:16])[0]
j = json.loads(b[20:20 + n]); rest = b[20 + n:]
j["materials"][0]["pbrMetallicRoughness"].update(roughnessFactor=0.5, metallicFactor=0.3)
j["materials"][1]["extensions"] = {"KHR_materials_transmission": {"transmissionFactor": 0.8}}
j["extensionsUsed"].append("KHR_materials_transmission")
for p in j["meshes"][2]["primitives"]: p.pop("material", None)
s = json.dumps(j).encode(); s += b" " * (-len(s) % 4)
open(sys.argv[2], "wb").write(b"glTF" + struct.pack("<II", 2, 20 + len(s) + len(rest)) + struct.pack("<I", len(s)) + b"JSON" + s + rest)
EOF
rm -rf "$work/mat.store"
"$ml" import "$work/mat.glb" "$work/mat.store" -q >/dev/null
"$ml" export "$work/mat.store" "$work/mat.obj" -q >/dev/null
py "$work" <<'EOF'
import sys, bpy
work = sys.argv[1]
bpy.ops.wm.read_factory_settings(use_empty=True)
bpy.ops.wm.obj_import(filepath=f"{work}/mat.obj")
for m in bpy.data.materials:
    p = [x for x in m.node_tree.nodes if x.type == "BSDF_PRINCIPLED"][0]
    v = lambda k: round(p.inputs[k].default_value, 3)
    print(f"{m.name:18} roughness {v('Roughness')}, metallic {v('Metallic')}, transmission {v('Transmission Weight')}")
print("(written: floor roughness 0.5 metallic 0.3; visible transmission 0.8; caster no material)")
EOF

echo
echo "## 4. PLY up axis in Blender (the scene is 16 wide, 5.4 high)"
for up in y z; do "$ml" export "$work/mat.store" "$work/up-$up.ply" --up "$up" -q >/dev/null 2>&1; done
py "$work" <<'EOF'
import sys, bpy, mathutils
work = sys.argv[1]
for up in "yz":
    bpy.ops.wm.read_factory_settings(use_empty=True)
    bpy.ops.wm.ply_import(filepath=f"{work}/up-{up}.ply")
    o = bpy.data.objects[0]
    bb = [o.matrix_world @ mathutils.Vector(c) for c in o.bound_box]
    e = [round(max(v[k] for v in bb) - min(v[k] for v in bb), 2) for k in range(3)]
    print(f"--up {up}: extent x {e[0]}, y {e[1]}, z {e[2]} ({'standing' if e[2] < e[1] else 'on its side'})")
EOF
echo
echo "## 5. the production scene through meshlight run, Blender and Cycles, against gltfpack"
gen="$root/target/release/meshlight-gen"
"$gen" production "$work/prod.glb" --detail 2 --force >/dev/null
rm -rf "$work/prod.job"
"$ml" --json run "$work/prod.glb" "$work/prod-ml.glb" --job "$work/prod.job" --reduction 0.7 \
    --iterations 32 --width 320 --height 240 -q 2>/dev/null >"$work/prod.json"
keep=$(python3 -c "import json,sys; r=json.load(open(sys.argv[1])); print(r['vertices_after']/r['vertices_before'])" "$work/prod.json")
"$bin/gltfpack" -i "$work/prod.glb" -o "$work/prod-gp.glb" -si "$keep" -noq >/dev/null
MESHLIGHT_NODE_CACHE="$node_cache" "$here/validate-gltf.sh" "$work/prod.glb" "$work/prod-ml.glb" | grep -v "^  [ih]"
if ! PYTHONPATH="$py_cache" python3 -c "import flip_evaluator" 2>/dev/null; then
    python3 -m pip install --quiet --target "$py_cache" flip-evaluator numpy
fi
py "$work" <<'EOF'
import sys, bpy
work = sys.argv[1]
for name in ["prod", "prod-ml", "prod-gp"]:
    bpy.ops.wm.read_factory_settings(use_empty=True)
    bpy.ops.import_scene.gltf(filepath=f"{work}/{name}.glb")
    meshes = [o for o in bpy.data.objects if o.type == "MESH"]
    verts = sum(len(o.data.vertices) for o in meshes)
    textured = [m.name for m in bpy.data.materials if m.node_tree and any(n.type == "TEX_IMAGE" and n.image for n in m.node_tree.nodes)]
    colours = [o.name for o in meshes if len(o.data.color_attributes) > 0]
    uv2 = [o.name for o in meshes if len(o.data.uv_layers) > 1]
    keys = [o.name for o in meshes if o.data.shape_keys]
    arm = [o.name for o in bpy.data.objects if o.type == "ARMATURE"]
    print(f"{name}: {verts} vertices; {len(bpy.data.images)} images {sorted(tuple(i.size) for i in bpy.data.images)}; "
          f"textured {sorted(textured)}; colours {colours}; 2nd UV {uv2}; shape keys {keys}; armatures {arm}; "
          f"{len(bpy.data.actions)} action(s)")
    scene = bpy.context.scene
    scene.camera = [o for o in bpy.data.objects if o.type == "CAMERA"][0]
    scene.render.engine = "CYCLES"
    scene.cycles.device = "CPU"
    scene.cycles.samples = 64
    scene.cycles.use_denoising = False
    scene.render.resolution_x, scene.render.resolution_y = 320, 240
    scene.render.image_settings.file_format = "PNG"
    for seed in ([1, 2] if name == "prod" else [1]):
        scene.cycles.seed = seed
        scene.render.filepath = f"{work}/{name}-{seed}.png"
        bpy.ops.render.render(write_still=True)
EOF
PYTHONPATH="$py_cache" python3 - "$work" <<'EOF'
import sys, flip_evaluator as fl
work = sys.argv[1]
ref = f"{work}/prod-1.png"
for name, what in [("prod-2", "noise floor (the source, another seed)"), ("prod-ml-1", "meshlight"), ("prod-gp-1", "gltfpack -si")]:
    _, mean, _ = fl.evaluate(ref, f"{work}/{name}.png", "LDR")
    print(f"mean FLIP against the source: {mean:.4f}  {what}")
EOF
echo
echo "work files in $work"
