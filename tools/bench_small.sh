#!/usr/bin/env bash
# Many small meshes (issue 15, item 5): a GLB of N one-triangle meshes through `meshlight import` and the
# whole `meshlight run`, beside the I/O floor (cp + sync of the file) and gltfpack 1.3.0 -si 0.1 on the
# same file. Reports wall time and peak RSS of each, and the store's bytes against the GLB's.
#
# usage: tools/bench_small.sh [WORKDIR]       (default: /tmp/meshlight-bench/small)
# env:   BENCH_MESHES=100000      meshes in the scene
#        BENCH_NO_BUILD=1         use target/release as it is
#        MESHLIGHT_NODE_CACHE     where gltfpack is installed once from npm (default tools/.node)
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
root="$here/.."
work="${1:-/tmp/meshlight-bench/small}"
n="${BENCH_MESHES:-100000}"
node_cache="${MESHLIGHT_NODE_CACHE:-$here/.node}"
[[ -x /usr/bin/time ]] || { echo "bench_small: /usr/bin/time (GNU time) is required" >&2; exit 2; }
if [[ -z ${BENCH_NO_BUILD:-} ]]; then
    (cd "$root" && cargo build --release --bins --quiet)
fi
ml="$root/target/release/meshlight"
mkdir -p "$work" "$node_cache"
gltfpack=$("$here/gltfpack.sh" "$node_cache")

glb="$work/small-$n.glb"
[[ -f $glb ]] || python3 "$here/gen_small_meshes.py" "$glb" "$n"
glb_bytes=$(stat -c %s "$glb")

# measure NAME CMD...: wall seconds and peak RSS (KiB) into $work/NAME.time
measure() {
    local name=$1
    shift
    /usr/bin/time -f "%e %M" -o "$work/$name.time" "$@" >"$work/$name.out" 2>"$work/$name.err" || {
        echo "bench_small: $name failed:" >&2
        cat "$work/$name.err" >&2
        exit 1
    }
}

cat "$glb" >/dev/null
rm -f "$work/copy.tmp"
measure cp bash -c "cp '$glb' '$work/copy.tmp' && sync '$work/copy.tmp'"
rm -f "$work/copy.tmp"
rm -rf "$work/store"
measure import "$ml" import "$glb" "$work/store" -q
store_bytes=$(du -sb "$work/store" | cut -f1)
store_disk=$(du -sB1 "$work/store" | cut -f1)
rm -rf "$work/out.glb" "$work/job"
measure run "$ml" run "$glb" "$work/out.glb" --job "$work/job" -q
rm -f "$work/gltfpack.glb"
measure gltfpack "$gltfpack" -i "$glb" -o "$work/gltfpack.glb" -si 0.1

read -r cp_s _ <"$work/cp.time"
read -r imp_s imp_kb <"$work/import.time"
read -r run_s run_kb <"$work/run.time"
read -r gp_s gp_kb <"$work/gltfpack.time"
awk -v n="$n" -v glb="$glb_bytes" -v sb="$store_bytes" -v sd="$store_disk" -v cp="$cp_s" \
    -v is="$imp_s" -v ik="$imp_kb" -v rs="$run_s" -v rk="$run_kb" -v gs="$gp_s" -v gk="$gp_kb" 'BEGIN {
    printf "%d one-triangle meshes, GLB %.1f MB\n", n, glb / 1e6
    printf "| step | wall s | peak RSS MiB | against |\n|---|---|---|---|\n"
    printf "| cp + sync of the GLB | %.2f | | |\n", cp
    printf "| meshlight import | %.2f | %.0f | %.1fx cp + sync |\n", is, ik / 1024, is / (cp > 0 ? cp : 0.01)
    printf "| meshlight run (defaults) | %.2f | %.0f | %.2fx gltfpack |\n", rs, rk / 1024, rs / gs
    printf "| gltfpack -si 0.1 | %.2f | %.0f | |\n", gs, gk / 1024
    printf "store after import: %.1f MB (%.2fx the GLB), %.1f MB of disk\n", sb / 1e6, sb / glb, sd / 1e6
}'
