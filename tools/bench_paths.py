#!/usr/bin/env python3
"""What a camera path costs: meshlight's path tracer beside Mitsuba 3's on the demo's proxy (issue 15,
item 3).

Importance gathering is path tracing plus bookkeeping, so its time is paths times the cost of a path. This
prints, on the demo scene's 10% proxy (the geometry the gathering traces) at 800x600 and the same samples
per pixel, one after the other on the same cores:
- `meshlight render` (paths only) and `meshlight importance --iterations N` (paths and importance), the
  trace time each reports (without the store's load, the BVH build and the writing), best of `--reps`;
- Mitsuba 3's `path` integrator (max depth 17 vertices = meshlight's 16 bounces; Russian roulette from
  the same vertex) in `scalar_rgb` (one path at a time) and `llvm_ad_rgb` (a wavefront of paths, shading
  and tracing 8 lanes at a time, JIT-compiled; the compile excluded by a first render), each the best of
  `--reps` renders after the scene is loaded.
The scene is the same: the proxy exported by meshlight (world-space OBJ, split per object), the glTF
camera and point light, each material as Mitsuba's `principled` with the glTF base colour and roughness.
The images are written beside (ml.exr, mitsuba-*.exr): the same pixels are empty sky in all three, the
shading differs (glTF's BRDF as meshlight evaluates it against Mitsuba's principled, and the light's units).
The reports are times and their ratios.

Mitsuba's LLVM variant needs an LLVM newer than 15 (Debian 12: `apt-get install libllvm19`, then
`DRJIT_LIBLLVM_PATH=/usr/lib/x86_64-linux-gnu/libLLVM-19.so`); without one it is skipped.

usage: tools/bench_paths.sh [--spp 4] [--reps 3] [--threads 2] [WORKDIR]   (installs Mitsuba in a venv)
"""
import argparse
import json
import math
import os
import re
import struct
import subprocess
import sys
import tempfile
import time

here = os.path.dirname(os.path.abspath(__file__))
ml = os.path.join(here, "..", "target", "release", "meshlight")
gen = os.path.join(here, "..", "target", "release", "meshlight-gen")


def run(*args):
    return subprocess.run(args, check=True, capture_output=True, text=True)


def glb_json(path):
    b = open(path, "rb").read()
    n = struct.unpack("<I", b[12:16])[0]
    return json.loads(b[20:20 + n])


def quat_matrix(q, t):
    x, y, z, w = q
    r = [
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ]
    return [r[0] + [t[0]], r[1] + [t[1]], r[2] + [t[2]], [0, 0, 0, 1]]


def split_obj(path, outdir):
    """One OBJ per `o` of a meshlight OBJ (whose indices are global): name -> file."""
    objs, cur, base = {}, None, {"v": 0, "vt": 0, "vn": 0}
    body = {}
    for line in open(path):
        k = line.split(" ", 1)[0]
        if k == "o":
            cur = line.split()[1]
            body[cur] = {"v": [], "vt": [], "vn": [], "f": [], "base": dict(base)}
        elif k in ("v", "vt", "vn") and cur is not None:
            body[cur][k].append(line)
            base[k] += 1
        elif k == "f" and cur is not None:
            body[cur]["f"].append(line)
    for name, b in body.items():
        out = []
        out += b["v"] + b["vt"] + b["vn"]
        for f in b["f"]:
            corners = []
            for c in f.split()[1:]:
                parts = c.split("/")
                keys = ["v", "vt", "vn"]
                corners.append("/".join(
                    str(int(p) - b["base"][keys[i]]) if p else "" for i, p in enumerate(parts)))
            out.append("f " + " ".join(corners) + "\n")
        file = os.path.join(outdir, name + ".obj")
        open(file, "w").writelines(out)
        objs[name] = file
    return objs


def llvm_ok():
    """Whether Dr.Jit's LLVM backend compiles here: tried in a child process, since an LLVM too old for
    its intrinsics aborts the process (\"Cannot select: fminimum\")."""
    probe = ("import mitsuba as mi, drjit as dr; mi.set_variant('llvm_ad_rgb'); "
             "x = dr.minimum(mi.Float(1.0), mi.Float(2.0)); dr.eval(x)")
    return subprocess.run([sys.executable, "-c", probe], capture_output=True).returncode == 0


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("work", nargs="?")
    ap.add_argument("--spp", type=int, default=4)
    ap.add_argument("--reps", type=int, default=3)
    ap.add_argument("--threads", type=int, default=2)
    a = ap.parse_args()
    if a.threads < 2:
        # Mitsuba 3.9.1's scalar renderer hangs here on its second render with one worker thread.
        sys.exit("error: --threads must be at least 2")
    # A directory of its own inside WORKDIR, so nothing already there is replaced.
    if a.work:
        os.makedirs(a.work, exist_ok=True)
    work = tempfile.mkdtemp(prefix="bench-paths-", dir=a.work)
    for exe in (ml, gen):
        if not os.access(exe, os.X_OK):
            sys.exit("error: build first: cargo build --release")
    import mitsuba as mi

    scene_glb = os.path.join(work, "scene.glb")
    run(gen, "figure1", scene_glb)
    job = os.path.join(work, "job")
    run(ml, "-q", "run", scene_glb, os.path.join(work, "geo.glb"), "--mode", "geometric", "--job", job)
    store = os.path.join(job, "store")
    proxy = os.path.join(work, "proxy.obj")
    run(ml, "-q", "export", store, "--generation", "1", proxy)
    objs = split_obj(proxy, work)

    j = glb_json(scene_glb)
    cam = next(n for n in j["nodes"] if "camera" in n)
    light = next(n for n in j["nodes"] if "KHR_lights_punctual" in n.get("extensions", {}))
    yfov = j["cameras"][cam["camera"]]["perspective"]["yfov"]
    intensity = j["extensions"]["KHR_lights_punctual"]["lights"][0]["intensity"]
    mats = {m["name"]: m["pbrMetallicRoughness"] for m in j["materials"]}
    w, h = 800, 600

    def scene_dict():
        cam_m = quat_matrix(cam.get("rotation", [0, 0, 0, 1]), cam.get("translation", [0, 0, 0]))
        # glTF cameras look along -Z with +Y up; Mitsuba's along +Z: turn by 180 degrees about Y.
        flip = mi.ScalarTransform4f([[-1, 0, 0, 0], [0, 1, 0, 0], [0, 0, -1, 0], [0, 0, 0, 1]])
        d = {
            "type": "scene",
            "integrator": {"type": "path", "max_depth": 17, "rr_depth": 4},
            "sensor": {
                "type": "perspective",
                "fov": math.degrees(yfov),
                "fov_axis": "y",
                "to_world": mi.ScalarTransform4f(cam_m) @ flip,
                "film": {"type": "hdrfilm", "width": w, "height": h, "rfilter": {"type": "box"}},
                "sampler": {"type": "independent", "sample_count": a.spp},
            },
            "light": {
                "type": "point",
                "position": light["translation"],
                "intensity": {"type": "rgb", "value": [intensity / 683.0] * 3},
            },
        }
        for name, file in objs.items():
            m = mats.get(name, {})
            d[name] = {
                "type": "obj",
                "filename": file,
                "bsdf": {
                    "type": "principled",
                    "base_color": {"type": "rgb", "value": m.get("baseColorFactor", [0.8] * 4)[:3]},
                    "roughness": m.get("roughnessFactor", 0.5),
                    "metallic": m.get("metallicFactor", 0.0),
                },
            }
        return d

    rows = []

    def best(f):
        times = []
        for _ in range(a.reps):
            t = time.perf_counter()
            f()
            times.append(time.perf_counter() - t)
        return min(times)

    # meshlight: the trace time each command reports (`render_seconds`; the importance's "gather"),
    # without the process, the store's load and the BVH build, as Mitsuba's is timed without its load.
    exr = os.path.join(work, "ml.exr")

    def ml_render():
        out = run(ml, "--json", "--threads", str(a.threads), "render", store, "--generation", "1", "--spp",
                  str(a.spp), "--width", str(w), "--height", str(h), "--out", exr, "--exposure", "0").stdout
        return json.loads(out)["timings"]["render_seconds"]

    def ml_importance():
        out = run(ml, "--threads", str(a.threads), "importance", store, "--generation", "1", "--iterations",
                  str(a.spp), "--width", str(w), "--height", str(h), "--exposure", "0").stdout
        return float(re.search(r"gather ([0-9.]+) s", out).group(1))

    t_render = min(ml_render() for _ in range(a.reps))
    t_imp = min(ml_importance() for _ in range(a.reps))
    results = {"meshlight render": t_render, "meshlight importance": t_imp}
    for variant in ("scalar_rgb", "llvm_ad_rgb"):
        if variant not in mi.variants() or (variant.startswith("llvm") and not llvm_ok()):
            print(f"note: skipping mitsuba {variant} (no usable LLVM; see the docstring)", file=sys.stderr)
            continue
        mi.set_variant(variant)
        mi.set_log_level(mi.LogLevel.Error)
        import drjit as dr
        dr.set_thread_count(a.threads)
        scene = mi.load_dict(scene_dict())

        def render():
            img = mi.render(scene, spp=a.spp, seed=1)
            dr.eval(img)
            dr.sync_thread()

        print(f"mitsuba {variant} ...", file=sys.stderr, flush=True)
        render()  # the JIT's compile (llvm) and the first touch of everything
        mi.util.write_bitmap(os.path.join(work, f"mitsuba-{variant}.exr"), mi.render(scene, spp=a.spp, seed=1))
        results[f"mitsuba {variant}"] = best(render)
    print(f"demo proxy ({sum(1 for _ in open(proxy) if _.startswith('f '))} triangles), {w}x{h}, "
          f"{a.spp} samples per pixel, {a.threads} threads, best of {a.reps}; seconds, and the ratio to each "
          "Mitsuba variant (above 1: slower)")
    peers = [k for k in results if k.startswith("mitsuba")]
    print(f"{'renderer':<24} {'seconds':>8}" + "".join(f" {'/ ' + p.split()[1]:>14}" for p in peers))
    for k, v in results.items():
        print(f"{k:<24} {v:8.3f}" + "".join(f" {v / results[p]:14.2f}" for p in peers))

if __name__ == "__main__":
    main()
