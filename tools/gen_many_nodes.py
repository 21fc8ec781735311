#!/usr/bin/env python3
"""Write a glTF whose scene graph is large and whose geometry is one triangle, for measuring the
importer's scene-graph memory against --memory-limit (issue 11).

    tools/gen_many_nodes.py OUT.gltf [N=1000000] [SHAPE=flat]
    /usr/bin/time -v target/release/meshlight --memory-limit 64MiB import OUT.gltf /tmp/st

Shapes: flat (N root nodes, each instancing the mesh with a translation), matrix (the same with a
named node and a 4x4 matrix each), chain (a chain N deep, every node a child of the one before),
materials (N materials used by N primitives of the one mesh), accessors (N accessors and buffer views,
one primitive each), primitives (N primitives of the one mesh, all of the one accessor).
"""
import base64
import struct
import sys

out = sys.argv[1]
n = int(sys.argv[2]) if len(sys.argv) > 2 else 1_000_000
shape = sys.argv[3] if len(sys.argv) > 3 else "flat"
tri = base64.b64encode(struct.pack("<9f", 0, 0, 0, 1, 0, 0, 0, 1, 0)).decode()
acc = '{"bufferView":%d,"componentType":5126,"count":3,"type":"VEC3","min":[0,0,0],"max":[1,1,0]}'
with open(out, "w") as f:
    w = f.write
    w('{"asset":{"version":"2.0"},')
    w(f'"buffers":[{{"uri":"data:application/octet-stream;base64,{tri}","byteLength":36}}],')
    views = n if shape == "accessors" else 1
    w('"bufferViews":[' + ",".join('{"buffer":0,"byteLength":36}' for _ in range(views)) + "],")
    w('"accessors":[' + ",".join(acc % i for i in range(views)) + "],")
    if shape == "materials":
        w('"materials":[' + ",".join(f'{{"name":"m{i}","pbrMetallicRoughness":{{"baseColorFactor":[1,0.5,0.5,1]}}}}'
                                     for i in range(n)) + "],")
        prims = ",".join(f'{{"attributes":{{"POSITION":0}},"material":{i}}}' for i in range(n))
    elif shape == "accessors":
        prims = ",".join(f'{{"attributes":{{"POSITION":{i}}}}}' for i in range(n))
    elif shape == "primitives":
        prims = ",".join('{"attributes":{"POSITION":0}}' for i in range(n))
    else:
        prims = '{"attributes":{"POSITION":0}}'
    w(f'"meshes":[{{"primitives":[{prims}]}}],')
    if shape == "flat":
        nodes = (f'{{"mesh":0,"translation":[{i % 1000},{i // 1000},0]}}' for i in range(n))
        roots = range(n)
    elif shape == "matrix":
        nodes = (f'{{"name":"node{i}","mesh":0,"matrix":[1,0,0,0,0,1,0,0,0,0,1,0,{i % 1000},{i // 1000},0,1]}}'
                 for i in range(n))
        roots = range(n)
    elif shape == "chain":
        nodes = (f'{{"mesh":0,"translation":[0,0,0.001],"children":[{i + 1}]}}' if i + 1 < n else '{"mesh":0}'
                 for i in range(n))
        roots = [0]
    else:
        nodes = iter(['{"mesh":0}'])
        roots = [0]
    w('"nodes":[' + ",".join(nodes) + "],")
    w('"scenes":[{"nodes":[' + ",".join(str(i) for i in roots) + ']}],"scene":0}\n')
