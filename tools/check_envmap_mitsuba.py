#!/usr/bin/env python3
"""Check meshlight's environment-map orientation against Mitsuba 3's `envmap` (issue 14).

An empty scene (one tiny triangle far below the camera) is lit only by an equirectangular map of
distinct coloured blocks; a pinhole camera looks in six directions (the axes) and both renderers
draw what it sees. The map must look the same in both: the mean relative difference of the images
is reported per direction, next to that of a mirrored map (what a wrong convention would give).

Usage: tools/check_envmap_mitsuba.py MESHLIGHT_BINARY WORKDIR   (needs `pip install mitsuba numpy`)
"""
import json
import math
import os
import struct
import subprocess
import sys

import mitsuba as mi
import numpy as np

mi.set_variant("scalar_rgb")

W, H = 64, 32          # map size
BW, BH = 8, 8          # block size in texels: large flat blocks, so bilinear (Mitsuba) = nearest (meshlight)
IW, IH = 48, 36        # image size
YFOV = 50.0            # degrees


def env_map():
    rng = np.random.default_rng(7)
    colours = rng.uniform(0.05, 1.0, size=(H // BH, W // BW, 3)).astype(np.float32)
    return np.repeat(np.repeat(colours, BH, axis=0), BW, axis=1)


def look_rotation(forward, up):
    """The camera-to-world rotation of a glTF camera (looking along -Z, +Y up) facing `forward`."""
    f = np.asarray(forward, float) / np.linalg.norm(forward)
    z = -f
    x = np.cross(up, z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    m = np.stack([x, y, z], axis=1)  # columns
    # quaternion from rotation matrix (x, y, z, w)
    t = np.trace(m)
    if t > 0:
        s = math.sqrt(t + 1.0) * 2
        return [(m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s, 0.25 * s]
    i = int(np.argmax(np.diag(m)))
    j, k = (i + 1) % 3, (i + 2) % 3
    s = math.sqrt(1.0 + m[i, i] - m[j, j] - m[k, k]) * 2
    q = [0.0, 0.0, 0.0, 0.0]
    q[i] = 0.25 * s
    q[j] = (m[j, i] + m[i, j]) / s
    q[k] = (m[k, i] + m[i, k]) / s
    q[3] = (m[k, j] - m[j, k]) / s
    return q


def write_gltf(path, forward, up):
    # One tiny triangle 1 km below the camera, facing up: a scene needs a mesh, this one shows in no view.
    pos = np.array([[0, -1000, 0], [0.01, -1000, 0], [0, -1000, -0.01]], np.float32)
    buf = pos.tobytes()
    doc = {
        "asset": {"version": "2.0"},
        "scene": 0,
        "scenes": [{"nodes": [0, 1]}],
        "nodes": [
            {"mesh": 0},
            {"camera": 0, "rotation": look_rotation(forward, up)},
        ],
        "cameras": [{"type": "perspective", "perspective": {
            "yfov": math.radians(YFOV), "aspectRatio": IW / IH, "znear": 0.01}}],
        "meshes": [{"primitives": [{"attributes": {"POSITION": 0}}]}],
        "accessors": [{"bufferView": 0, "componentType": 5126, "count": 3, "type": "VEC3",
                       "min": pos.min(0).tolist(), "max": pos.max(0).tolist()}],
        "bufferViews": [{"buffer": 0, "byteLength": len(buf)}],
        "buffers": [{"byteLength": len(buf), "uri": "tri.bin"}],
    }
    with open(os.path.join(os.path.dirname(path), "tri.bin"), "wb") as f:
        f.write(buf)
    with open(path, "w") as f:
        json.dump(doc, f)


def mitsuba_render(map_path, forward, up):
    scene = mi.load_dict({
        "type": "scene",
        "integrator": {"type": "path", "max_depth": 2},
        "sensor": {
            "type": "perspective", "fov": YFOV, "fov_axis": "y",
            "to_world": mi.ScalarTransform4f().look_at(origin=[0, 0, 0], target=list(forward), up=list(up)),
            "film": {"type": "hdrfilm", "width": IW, "height": IH, "rfilter": {"type": "box"}},
            "sampler": {"type": "independent", "sample_count": 64},
        },
        "env": {"type": "envmap", "filename": map_path},
    })
    return np.array(mi.render(scene))[:, :, :3]


def meshlight_render(binary, work, map_path, forward, up, name):
    gltf = os.path.join(work, f"{name}.gltf")
    write_gltf(gltf, forward, up)
    store = os.path.join(work, f"{name}.store")
    subprocess.run(["rm", "-rf", store], check=True, capture_output=True)
    subprocess.run([binary, "-q", "import", gltf, store], check=True, capture_output=True)
    out = os.path.join(work, f"{name}.exr")
    subprocess.run([binary, "-q", "render", store, "--out", out, "--spp", "64", "--width", str(IW),
                    "--height", str(IH), "--environment", map_path, "--max-depth", "2"], check=True, capture_output=True)
    return np.array(mi.Bitmap(out))[:, :, :3]


def rel(a, b):
    return float(np.mean(np.abs(a - b)) / np.mean(np.abs(b)))


def main():
    binary, work = sys.argv[1], sys.argv[2]
    os.makedirs(work, exist_ok=True)
    env = env_map()
    map_path = os.path.join(work, "map.exr")
    mi.Bitmap(env).write(map_path)
    mirrored_path = os.path.join(work, "mirrored.exr")
    mi.Bitmap(np.ascontiguousarray(env[:, ::-1, :])).write(mirrored_path)
    views = {"+x": ([1, 0, 0], [0, 1, 0]), "-x": ([-1, 0, 0], [0, 1, 0]), "+z": ([0, 0, 1], [0, 1, 0]),
             "-z": ([0, 0, -1], [0, 1, 0]), "+y": ([0, 1, 0], [0, 0, -1]), "-y": ([0, -1, 0], [0, 0, 1])}
    worst = 0.0
    print("| view | meshlight vs Mitsuba | mirrored map vs Mitsuba |\n|---|---|---|")
    for name, (forward, up) in views.items():
        ref = mitsuba_render(map_path, forward, up)
        ours = meshlight_render(binary, work, map_path, forward, up, "v" + name[0].replace("+", "p").replace("-", "m") + name[1])
        wrong = mitsuba_render(mirrored_path, forward, up)
        e, w = rel(ours, ref), rel(wrong, ref)
        worst = max(worst, e)
        print(f"| {name} | {e:.4f} | {w:.4f} |")
    print(f"\nworst relative difference {worst:.4f}")
    sys.exit(0 if worst < 0.05 else 1)


if __name__ == "__main__":
    main()
