#!/usr/bin/env bash
# The main job's cost with converged importance (issue 15, item 3): the demo scene through `meshlight run`
# at its defaults (`--iterations auto`) beside `meshlight run --mode geometric` (the same job without
# importance) and gltfpack 1.3.0 `-si 0.1` (what users would pick instead) on the same GLB, taking turns,
# each from a fresh job. The target is the default run at most 4x the geometric one. Prints each round's
# wall times and ratio, then the medians and the best times; --base BIN runs another meshlight binary (a
# build before a change) in the same rounds, so that the two are compared in the same hour of the machine.
#
# usage: tools/bench_auto.sh [--rounds 8] [--base BIN] [WORKDIR]   (default: a new temporary directory)
# env:   BENCH_NO_BUILD=1        use target/release as it is
#        MESHLIGHT_NODE_CACHE    where gltfpack is installed once from npm (default tools/.node)
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
root="$here/.."
rounds=8
base=""
work=""
while [[ $# -gt 0 ]]; do
    case "$1" in
        --rounds) rounds="$2"; shift 2 ;;
        --base) base="$(realpath "$2")"; shift 2 ;;
        -h|--help) sed -n '2,11p' "$0"; exit 0 ;;
        -*) echo "bench_auto: unknown option $1" >&2; exit 2 ;;
        *) work="$1"; shift ;;
    esac
done
[[ $rounds =~ ^[1-9][0-9]*$ ]] || { echo "bench_auto: --rounds must be a positive count" >&2; exit 2; }
if [[ -z ${BENCH_NO_BUILD:-} ]]; then
    (cd "$root" && cargo build --release --bins --quiet)
fi
ml="$root/target/release/meshlight"
work="${work:-$(mktemp -d)}"
mkdir -p "$work"
work="$(realpath "$work")"
gltfpack=$("$here/gltfpack.sh" "${MESHLIGHT_NODE_CACHE:-$here/.node}")
scene="$work/demo.glb"
[[ -f $scene ]] || "$root/target/release/meshlight-gen" figure1 "$scene" >/dev/null

# Wall seconds of one command, its output thrown away.
seconds() {
    local s e
    s=$(date +%s%N)
    "$@" >/dev/null 2>&1
    e=$(date +%s%N)
    awk -v a="$s" -v b="$e" 'BEGIN { printf "%.3f", (b - a) / 1e9 }'
}
# One round of a binary, each run from a fresh job: geometric, then default.
round() {
    local bin="$1" tag="$2" g d
    rm -rf "$work/$tag-g.glb" "$work/$tag-g.glb.job" "$work/$tag-d.glb" "$work/$tag-d.glb.job"
    g=$(seconds "$bin" run "$scene" "$work/$tag-g.glb" --mode geometric --quiet)
    d=$(seconds "$bin" run "$scene" "$work/$tag-d.glb" --quiet)
    echo "$g $d"
}

results="$work/rounds.txt"
: >"$results"
echo "| round | build | geometric s | default s | default / geometric | gltfpack -si 0.1 s |"
echo "|---|---|---|---|---|---|"
for r in $(seq "$rounds"); do
    for pair in "head:$ml" ${base:+"base:$base"}; do
        tag="${pair%%:*}"
        read -r g d < <(round "${pair#*:}" "$tag")
        p=$(seconds "$gltfpack" -i "$scene" -o "$work/gltfpack.glb" -si 0.1)
        echo "$tag $g $d $p" >>"$results"
        echo "| $r | $tag | $g | $d | $(awk -v a="$d" -v b="$g" 'BEGIN { printf "%.2f", a / b }') | $p |"
    done
done
echo
python3 - "$results" <<'PY'
import statistics as st, sys
rows = [l.split() for l in open(sys.argv[1]) if l.strip()]
print("| build | rounds | geometric (median, best) | default (median, best) | default / geometric (median of the rounds, range; of the bests) | gltfpack (median) | default / gltfpack |")
print("|---|---|---|---|---|---|---|")
for tag in ("head", "base"):
    r = [(float(g), float(d), float(p)) for t, g, d, p in rows if t == tag]
    if not r:
        continue
    ratio = [d / g for g, d, _ in r]
    g, d, p = (st.median(x[i] for x in r) for i in range(3))
    gb, db = min(x[0] for x in r), min(x[1] for x in r)
    print(f"| {tag} | {len(r)} | {g:.3f} s, {gb:.3f} s | {d:.3f} s, {db:.3f} s | {st.median(ratio):.2f}x ({min(ratio):.2f}-{max(ratio):.2f}); {db / gb:.2f}x | {p:.3f} s | {d / p:.1f}x |")
PY
