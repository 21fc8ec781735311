#!/usr/bin/env python3
"""Write a GLB of N distinct one-triangle meshes, one node each (issue 15, item 5: city blocks and
interiors have tens of thousands of small meshes).

    tools/gen_small_meshes.py OUT.glb [N=100000]

Each mesh has its own POSITION accessor (with the min and max the glTF spec requires) and buffer view,
as exporters write them; the triangles lie on a 316-wide grid of 1 m cells facing +Z, seen from a
camera on +Z, lit by a directional light. Deterministic: the same N gives the same bytes.
"""
import json
import struct
import sys

out = sys.argv[1]
n = int(sys.argv[2]) if len(sys.argv) > 2 else 100_000
width = 316
blob = bytearray()
views, accessors, meshes, nodes = [], [], [], []
for i in range(n):
    x, y = i % width, i // width
    p = [(x, y, 0.0), (x + 0.8, y, 0.0), (x, y + 0.8, 0.3)]
    views.append({"buffer": 0, "byteOffset": len(blob), "byteLength": 36})
    for v in p:
        blob += struct.pack("<3f", *v)
    accessors.append({"bufferView": i, "componentType": 5126, "count": 3, "type": "VEC3",
                      "min": [x, y, 0], "max": [x + 0.8, y + 0.8, 0.3]})
    meshes.append({"primitives": [{"attributes": {"POSITION": i}}]})
    nodes.append({"mesh": i})
rows = (n + width - 1) // width
cx, cy = width / 2, rows / 2
nodes.append({"camera": 0, "translation": [cx, cy, 1.2 * max(width, rows)]})
nodes.append({"extensions": {"KHR_lights_punctual": {"light": 0}}, "rotation": [-0.2, 0.1, 0, 0.97]})
doc = {
    "asset": {"version": "2.0", "generator": "meshlight tools/gen_small_meshes.py"},
    "extensionsUsed": ["KHR_lights_punctual"],
    "extensions": {"KHR_lights_punctual": {"lights": [{"type": "directional", "intensity": 3}]}},
    "buffers": [{"byteLength": len(blob)}],
    "bufferViews": views,
    "accessors": accessors,
    "meshes": meshes,
    "cameras": [{"type": "perspective", "perspective": {"yfov": 0.7854, "aspectRatio": 1.3333, "znear": 0.1}}],
    "nodes": nodes,
    "scenes": [{"nodes": list(range(n + 2))}],
    "scene": 0,
}
js = json.dumps(doc, separators=(",", ":")).encode()
js += b" " * (-len(js) % 4)
blob += b"\0" * (-len(blob) % 4)
with open(out, "wb") as f:
    f.write(struct.pack("<III", 0x46546C67, 2, 12 + 8 + len(js) + 8 + len(blob)))
    f.write(struct.pack("<II", len(js), 0x4E4F534A))
    f.write(js)
    f.write(struct.pack("<II", len(blob), 0x004E4942))
    f.write(blob)
