#!/usr/bin/env python3
"""Write the hand-made seeds of fuzz/corpus/{glb,gltf,obj,ply} (small files, each exercising a feature of
its importer). The container seeds are real store files (see fuzz/README.md). Run from fuzz/:
`python3 make_seeds.py`; it only (re)writes files named seed-*."""

import base64
import json
import os
import struct

HERE = os.path.dirname(os.path.abspath(__file__))
CORPUS = os.path.join(HERE, "corpus")


def put(target, name, data):
    d = os.path.join(CORPUS, target)
    os.makedirs(d, exist_ok=True)
    if isinstance(data, str):
        data = data.encode()
    with open(os.path.join(d, "seed-" + name), "wb") as f:
        f.write(data)


# --- glTF -------------------------------------------------------------------------------------------------

def f32s(xs):
    return struct.pack("<%df" % len(xs), *xs)


CUBE_P = [float((i >> a) & 1) for i in range(8) for a in range(3)]
QUADS = [[0, 1, 3, 2], [4, 6, 7, 5], [0, 4, 5, 1], [2, 3, 7, 6], [0, 2, 6, 4], [1, 5, 7, 3]]
CUBE_I = [i for q in QUADS for i in (q[0], q[1], q[2], q[0], q[2], q[3])]
CUBE_N = [(((i >> a) & 1) * 2.0 - 1.0) / 3 ** 0.5 for i in range(8) for a in range(3)]
CUBE_T = [float(x) for i in range(8) for x in (i & 1, (i >> 1) & 1)]


def pad4(b, fill=b"\0"):
    return b + fill * (-len(b) % 4)


class Gltf:
    """A glTF document and its one binary buffer, built view by view."""

    def __init__(self):
        self.bin = b""
        self.doc = {"asset": {"version": "2.0"}, "buffers": [], "bufferViews": [], "accessors": []}

    def view(self, data, stride=None, target=None):
        self.bin = pad4(self.bin)
        v = {"buffer": 0, "byteOffset": len(self.bin), "byteLength": len(data)}
        if stride:
            v["byteStride"] = stride
        if target:
            v["target"] = target
        self.bin += data
        self.doc["bufferViews"].append(v)
        return len(self.doc["bufferViews"]) - 1

    def accessor(self, view, comp, count, ty, offset=0, normalized=False, minmax=None, sparse=None):
        a = {"bufferView": view, "componentType": comp, "count": count, "type": ty}
        if offset:
            a["byteOffset"] = offset
        if normalized:
            a["normalized"] = True
        if minmax:
            a["min"], a["max"] = minmax
        if sparse:
            a["sparse"] = sparse
        if view is None:
            del a["bufferView"]
        self.doc["accessors"].append(a)
        return len(self.doc["accessors"]) - 1

    def cube_accessors(self, index_comp=5123):
        p = self.accessor(self.view(f32s(CUBE_P), target=34962), 5126, 8, "VEC3",
                          minmax=([0, 0, 0], [1, 1, 1]))
        n = self.accessor(self.view(f32s(CUBE_N)), 5126, 8, "VEC3")
        t = self.accessor(self.view(f32s(CUBE_T)), 5126, 8, "VEC2")
        fmt = {5121: "B", 5123: "H", 5125: "I"}[index_comp]
        i = self.accessor(self.view(struct.pack("<%d%s" % (36, fmt), *CUBE_I), target=34963), index_comp, 36,
                          "SCALAR")
        return p, n, t, i

    def finish_buffer(self, uri=None):
        b = {"byteLength": len(self.bin)}
        if uri == "data":
            b["uri"] = "data:application/octet-stream;base64," + base64.b64encode(self.bin).decode()
        elif uri:
            b["uri"] = uri
        self.doc["buffers"] = [b]

    def glb(self):
        self.finish_buffer()
        j = pad4(json.dumps(self.doc, separators=(",", ":")).encode(), b" ")
        b = pad4(self.bin)
        body = struct.pack("<II", len(j), 0x4E4F534A) + j + struct.pack("<II", len(b), 0x004E4942) + b
        return struct.pack("<4sII", b"glTF", 2, 12 + len(body)) + body

    def gltf(self):
        self.finish_buffer("data")
        return json.dumps(self.doc, separators=(",", ":"))


def scene_graph(g, meshes):
    d = g.doc
    d["materials"] = [
        {"name": "red", "pbrMetallicRoughness": {"baseColorFactor": [1, 0, 0, 1], "metallicFactor": 0.1,
                                                 "roughnessFactor": 0.7},
         "emissiveFactor": [0.5, 0.5, 0], "alphaMode": "MASK", "alphaCutoff": 0.3, "doubleSided": True,
         "extensions": {"KHR_materials_emissive_strength": {"emissiveStrength": 4},
                        "KHR_materials_ior": {"ior": 1.4},
                        "KHR_materials_transmission": {"transmissionFactor": 0.5}}},
        {"name": "glass", "alphaMode": "BLEND"},
    ]
    d["extensionsUsed"] = ["KHR_lights_punctual", "KHR_materials_emissive_strength", "KHR_materials_ior",
                           "KHR_materials_transmission"]
    d["extensions"] = {"KHR_lights_punctual": {"lights": [
        {"type": "point", "color": [1, 1, 1], "intensity": 10, "range": 20},
        {"type": "spot", "intensity": 5, "spot": {"innerConeAngle": 0.2, "outerConeAngle": 0.6}},
        {"type": "directional", "intensity": 2}]}}
    d["cameras"] = [{"type": "perspective", "perspective": {"yfov": 0.8, "znear": 0.1, "zfar": 100,
                                                            "aspectRatio": 1.5}},
                    {"type": "orthographic", "orthographic": {"xmag": 1, "ymag": 1, "znear": 0.1, "zfar": 10}}]
    d["nodes"] = [
        {"name": "root", "children": [1, 2, 3, 4, 5], "translation": [0, 1, 0], "rotation": [0, 0.7071, 0, 0.7071],
         "scale": [2, 2, 2]},
        {"name": "a", "mesh": 0},
        {"name": "b", "mesh": meshes - 1, "matrix": [1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0, 3, 0, 0, 1]},
        {"name": "cam", "camera": 0, "translation": [0, 0, 5]},
        {"name": "light", "extensions": {"KHR_lights_punctual": {"light": 0}}, "translation": [0, 4, 0]},
        {"name": "spot", "extensions": {"KHR_lights_punctual": {"light": 1}}},
        {"name": "sun", "extensions": {"KHR_lights_punctual": {"light": 2}}, "camera": 1},
    ]
    d["scenes"] = [{"name": "main", "nodes": [0, 6]}, {"nodes": [1]}]
    d["scene"] = 0


def cube(index_comp=5123, material=0):
    g = Gltf()
    p, n, t, i = g.cube_accessors(index_comp)
    g.doc["meshes"] = [{"name": "cube", "primitives": [
        {"attributes": {"POSITION": p, "NORMAL": n, "TEXCOORD_0": t}, "indices": i, "material": material}]}]
    g.doc["materials"] = [{"name": "grey"}]
    g.doc["nodes"] = [{"mesh": 0}]
    g.doc["scenes"] = [{"nodes": [0]}]
    return g


def rich():
    """Two meshes; shared and own attributes, strip, fan, points, lines, no indices, morph target, sparse,
    interleaved normalized texture coordinates, u8 and u32 indices."""
    g = Gltf()
    p, n, t, i = g.cube_accessors()
    i8 = g.accessor(g.view(bytes(CUBE_I)), 5121, 36, "SCALAR")
    # Interleaved: position (12 B) + normalized u16 uv (4 B), stride 16.
    inter = b"".join(f32s(CUBE_P[3 * k:3 * k + 3]) + struct.pack("<HH", 65535 * (k & 1), 65535 * (k >> 1 & 1))
                     for k in range(8))
    iv = g.view(inter, stride=16)
    ip = g.accessor(iv, 5126, 8, "VEC3", minmax=([0, 0, 0], [1, 1, 1]))
    it = g.accessor(iv, 5123, 8, "VEC2", offset=12, normalized=True)
    strip = g.accessor(g.view(struct.pack("<6I", 0, 1, 2, 3, 6, 7)), 5125, 6, "SCALAR")
    sparse = g.accessor(None, 5126, 8, "VEC3", sparse={
        "count": 2, "indices": {"bufferView": g.view(struct.pack("<2H", 1, 5)), "componentType": 5123},
        "values": {"bufferView": g.view(f32s([2, 0, 0, 2, 2, 2]))}})
    u8uv = g.accessor(g.view(bytes([0, 0, 255, 0, 0, 255, 255, 255] * 2)), 5121, 8, "VEC2", normalized=True)
    g.doc["meshes"] = [
        {"name": "shared", "primitives": [
            {"attributes": {"POSITION": p, "NORMAL": n, "TEXCOORD_0": t}, "indices": i, "material": 0},
            {"attributes": {"POSITION": p, "NORMAL": n, "TEXCOORD_0": t}, "indices": i8, "material": 1},
            {"attributes": {"POSITION": p}, "indices": strip, "mode": 5},
            {"attributes": {"POSITION": p}, "indices": strip, "mode": 6},
            {"attributes": {"POSITION": p}, "mode": 0},
            {"attributes": {"POSITION": p}, "indices": strip, "mode": 1},
            {"attributes": {"POSITION": p}, "indices": strip, "mode": 3},
            {"attributes": {"POSITION": p}, "mode": 4},
        ], "weights": [0.5]},
        {"name": "own", "primitives": [
            {"attributes": {"POSITION": ip, "TEXCOORD_0": it}, "indices": i, "targets": [{"POSITION": p}]},
            {"attributes": {"POSITION": sparse, "TEXCOORD_0": u8uv}, "indices": i},
        ]},
    ]
    g.doc["skins"] = [{"joints": [1]}]
    scene_graph(g, 2)
    return g


def pass_through():
    """A cube with what store version 2 keeps without reading: a vertex colour, a second UV set, skin
    joints and weights, a morph target, an embedded image with a texture transform, a skin with inverse
    bind matrices, an animation, an unknown material extension and extras."""
    g = cube()
    d = g.doc
    a = d["meshes"][0]["primitives"][0]["attributes"]
    a["COLOR_0"] = g.accessor(g.view(bytes([255, 128, 0, 255] * 8)), 5121, 8, "VEC4", normalized=True)
    a["TEXCOORD_1"] = g.accessor(g.view(f32s(CUBE_T)), 5126, 8, "VEC2")
    a["JOINTS_0"] = g.accessor(g.view(bytes([0, 0, 0, 0] * 8)), 5121, 8, "VEC4")
    a["WEIGHTS_0"] = g.accessor(g.view(f32s([1, 0, 0, 0] * 8)), 5126, 8, "VEC4")
    d["meshes"][0]["primitives"][0]["targets"] = [
        {"POSITION": g.accessor(g.view(f32s([0, 0.1, 0] * 8)), 5126, 8, "VEC3",
                                minmax=([0, 0.1, 0], [0, 0.1, 0]))}]
    d["meshes"][0]["weights"] = [0.5]
    d["meshes"][0]["extras"] = {"targetNames": ["up"]}
    image = b"\x89PNG\r\n\x1a\n" + bytes(range(24))
    d["images"] = [{"bufferView": g.view(image), "mimeType": "image/png", "name": "img"}]
    d["samplers"] = [{"wrapS": 33648}]
    d["textures"] = [{"source": 0, "sampler": 0}]
    d["materials"][0].setdefault("pbrMetallicRoughness", {})["baseColorTexture"] = {
        "index": 0, "texCoord": 1, "extensions": {"KHR_texture_transform": {"scale": [2, 2]}}}
    d["materials"][0].setdefault("extensions", {})["KHR_materials_clearcoat"] = {"clearcoatFactor": 1}
    d["materials"][0]["extras"] = {"id": 7}
    d["nodes"].append({"name": "joint"})
    d["nodes"][0]["children"] = [1]
    ibm = g.accessor(g.view(f32s([1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1])), 5126, 1, "MAT4")
    d["skins"] = [{"joints": [1], "inverseBindMatrices": ibm}]
    d["nodes"][0]["skin"] = 0
    t = g.accessor(g.view(f32s([0, 1])), 5126, 2, "SCALAR", minmax=([0], [1]))
    v = g.accessor(g.view(f32s([0, 0, 0, 0, 1, 0])), 5126, 2, "VEC3")
    d["animations"] = [{"channels": [{"sampler": 0, "target": {"node": 1, "path": "translation"}}],
                        "samplers": [{"input": t, "output": v}]}]
    d["extensionsUsed"] = sorted(set(d.get("extensionsUsed", []) + ["KHR_texture_transform",
                                                                    "KHR_materials_clearcoat"]))
    d["extras"] = {"root": True}
    return g


def write_gltf_seeds():
    put("glb", "cube.glb", cube().glb())
    put("glb", "pass-through.glb", pass_through().glb())
    put("glb", "cube-u8.glb", cube(5121).glb())
    put("glb", "cube-u32.glb", cube(5125).glb())
    put("glb", "rich.glb", rich().glb())
    # A GLB whose JSON chunk is padded with zeros and that has no BIN chunk (the buffer is a data URI).
    g = cube()
    g.finish_buffer("data")
    j = pad4(json.dumps(g.doc).encode(), b"\0")
    put("glb", "no-bin-chunk.glb", struct.pack("<4sII", b"glTF", 2, 20 + len(j)) + struct.pack("<II", len(j),
                                                                                              0x4E4F534A) + j)
    put("gltf", "cube.gltf", cube().gltf())
    put("gltf", "rich.gltf", rich().gltf())
    # The companion buffer the harness puts beside every input (fuzz/harness.rs, companion_bin).
    d = {"asset": {"version": "2.0", "minVersion": "2.0"}, "buffers": [{"uri": "b.bin", "byteLength": 328}],
         "bufferViews": [{"buffer": 0, "byteLength": 96}, {"buffer": 0, "byteOffset": 96, "byteLength": 72},
                         {"buffer": 0, "byteOffset": 168, "byteLength": 96},
                         {"buffer": 0, "byteOffset": 264, "byteLength": 64}],
         "accessors": [{"bufferView": 0, "componentType": 5126, "count": 8, "type": "VEC3",
                        "min": [0, 0, 0], "max": [1, 1, 1]},
                       {"bufferView": 1, "componentType": 5123, "count": 36, "type": "SCALAR"},
                       {"bufferView": 2, "componentType": 5126, "count": 8, "type": "VEC3"},
                       {"bufferView": 3, "componentType": 5126, "count": 8, "type": "VEC2"}],
         "meshes": [{"primitives": [{"attributes": {"POSITION": 0, "NORMAL": 2, "TEXCOORD_0": 3}, "indices": 1}]}],
         "nodes": [{"mesh": 0, "children": [1]}, {"mesh": 0, "translation": [2, 0, 0]}],
         "scenes": [{"nodes": [0]}], "scene": 0, "extensionsRequired": ["KHR_lights_punctual"],
         "extensionsUsed": ["KHR_lights_punctual"]}
    put("gltf", "external-buffer.gltf", json.dumps(d, indent=1))


# --- OBJ --------------------------------------------------------------------------------------------------

MTL_SPLIT = "\n#%%MTL%%\n"

OBJ_RICH = """# objects, groups, all face forms, negative indices, materials
mtllib m.mtl
o first
v 0 0 0
v 1 0 0
v 1 1 0
v 0 1 0 1.0
vt 0 0
vt 1 0
vt 1 1 0
vt 0 1
vn 0 0 1
usemtl red
f 1/1/1 2/2/1 3/3/1 4/4/1
g second part
usemtl glass
v 0 0 1 0.5 0.5 0.5
v 1 0 1
v 1 1 1
f -3//-1 -2//-1 -1//-1
f 5/1 6/2 7/3
s 1
p 1 2
l 1 2 3
curv 0 1 1 2
f 1 2 \\
  6
usemtl missing
o empty
o last
f 1 3 4
"""

MTL = """newmtl red
Kd 1 0 0
Ks 0 0 0
Ns 10
Ke 0.5 0 0
d 0.5
Ni 1.5
map_Kd -s 1 1 1 red.png
newmtl glass
Kd 0.9 0.9 0.9
Tr 0.8
illum 7
"""


def write_obj_seeds():
    put("obj", "rich.obj", OBJ_RICH + MTL_SPLIT + MTL)
    put("obj", "tri.obj", "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    put("obj", "crlf-quad.obj", "v 0 0 0\r\nv 1 0 0\r\nv 1 1 0\r\nv 0 1 0\r\nvn 0 0 1\r\nf 1//1 2//1 3//1 4//1\r\n")
    # The first faces of tests/data/obj-spot.obj with the vertices they use, renumbered.
    with open(os.path.join(HERE, "..", "tests", "data", "obj-spot.obj")) as f:
        lines = f.read().splitlines()
    vs = [l for l in lines if l.startswith("v ")]
    vts = [l for l in lines if l.startswith("vt ")]
    fs = [l for l in lines if l.startswith("f ")][:120]
    vmap, tmap, out_f = {}, {}, []
    for l in fs:
        corners = []
        for c in l.split()[1:]:
            v, t = (c.split("/") + [""])[:2]
            nv = vmap.setdefault(int(v), len(vmap) + 1)
            corners.append("%d/%d" % (nv, tmap.setdefault(int(t), len(tmap) + 1)) if t else str(nv))
        out_f.append("f " + " ".join(corners))
    out = ["o spot"] + [vs[k - 1] for k in vmap] + [vts[k - 1] for k in tmap] + out_f
    put("obj", "spot-cut.obj", "\n".join(out) + "\n")


# --- PLY --------------------------------------------------------------------------------------------------

def write_ply_seeds():
    ascii_ply = (
        "ply\r\nformat ascii 1.0\ncomment a quad, a triangle, a two-corner face\n"
        "obj_info hand made\n"
        "element vertex 5\nproperty float x\nproperty float y\nproperty float z\nproperty uchar red\n"
        "property list uchar int junk\nproperty float nx\nproperty float ny\nproperty float nz\n"
        "property float s\nproperty float t\n"
        "element edge 2\nproperty int vertex1\nproperty int vertex2\n"
        "element face 3\nproperty uchar flags\nproperty list uchar int vertex_indices\n"
        "property list uchar float texcoord\n"
        "end_header\n"
        "0 0 0 255 2 7 8 0 0 1 0 0\n"
        "1 0 0 255 0 0 0 1 1 0\n"
        "1 1 0 255 1 9 0 0 2 1 1\n"
        "0 1 0 255 0 0 0 1 0 1\n"
        "0.5 0.5 1 255 0 0 0 1 0.5 0.5\n"
        "0 1\n1 2\n"
        "0 4 0 1 2 3 0\n"
        "1 3 0 1 4 6 0 0 1 0 0.5 0.5\n"
        "0 2 0 1 0\n")
    put("ply", "ascii.ply", ascii_ply)

    def binary(be):
        e = ">" if be else "<"
        head = ("ply\nformat binary_%s_endian 1.0\nelement vertex 4\nproperty float x\nproperty float y\n"
                "property float z\nproperty double nx\nproperty double ny\nproperty double nz\n"
                "property ushort u\nproperty ushort v\n"
                "element face 2\nproperty list uchar uint vertex_indices\nproperty short flags\n"
                "element extra 1\nproperty list ushort char bytes\nend_header\n"
                % ("big" if be else "little"))
        body = b""
        for (x, y) in [(0, 0), (1, 0), (1, 1), (0, 1)]:
            body += struct.pack(e + "fffdddHH", x, y, 0, 0, 0, 1, x, y)
        body += struct.pack(e + "B3Ih", 3, 0, 1, 2, -1) + struct.pack(e + "B4Ih", 4, 0, 2, 3, 1, 7)
        body += struct.pack(e + "H3b", 3, 1, -2, 3)
        return head.encode() + body

    put("ply", "binary-le.ply", binary(False))
    put("ply", "binary-be.ply", binary(True))
    with open(os.path.join(HERE, "..", "tests", "data", "ply-horse.ply"), "rb") as f:
        horse = f.read()
    end = horse.index(b"end_header\n") + len(b"end_header\n")
    head = horse[:end].decode()
    nv, nf = 40, 20
    head = head.replace("element vertex 48485", "element vertex %d" % nv).replace("element face 96966",
                                                                                 "element face %d" % nf)
    verts = horse[end:end + 24 * nv]
    faces = b"".join(struct.pack("<B3i", 3, k, (k + 1) % nv, (k + 7) % nv) for k in range(nf))
    put("ply", "horse-cut.ply", head.encode() + verts + faces)


# --- store files ------------------------------------------------------------------------------------------

# fuzz/harness.rs, CONTAINER_READERS: the first byte picks the reader, bit 0 of the second recomputes the
# checksums.
READERS = {"MANIFEST": 0, "mls": 1, "geom": 2, "hist": 3, "imp": 4}


def write_container_seeds(stores):
    for st in stores:
        tag = os.path.basename(os.path.normpath(st))
        # The whole store (fuzz/harness.rs, store_files): records NAME \0 LEN(u32 LE) BYTES, folders NAME/.
        whole = b""
        for root, dirs, files in sorted(os.walk(st)):
            rel_dir = os.path.relpath(root, st)
            if rel_dir != ".":
                whole += rel_dir.encode() + b"/\0"
            for name in sorted(files):
                if name == "LOCK":
                    continue
                with open(os.path.join(root, name), "rb") as f:
                    data = f.read()
                rel = name if rel_dir == "." else rel_dir + "/" + name
                whole += rel.encode() + b"\0" + struct.pack("<I", len(data)) + data
        for fix in (0, 1):
            put("container", "%s-store-%d" % (tag, fix), bytes([5, fix]) + whole)
        for root, _, files in os.walk(st):
            for name in sorted(files):
                kind = READERS.get(name) if name == "MANIFEST" else READERS.get(name.rsplit(".", 1)[-1])
                if kind is None:
                    continue
                with open(os.path.join(root, name), "rb") as f:
                    data = f.read()
                rel = os.path.relpath(os.path.join(root, name), st).replace("/", "-")
                for fix in (0, 1):
                    put("container", "%s-%s-%d" % (tag, rel, fix), bytes([kind, fix]) + data)


if __name__ == "__main__":
    import sys
    # Container seeds from stores made with the meshlight binary (fuzz/README.md says how).
    write_container_seeds(sys.argv[1:])
    write_gltf_seeds()
    write_obj_seeds()
    write_ply_seeds()
