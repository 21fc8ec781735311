#!/usr/bin/env bash
# The whole job against what users would pick instead (issue 15, item 6): `meshlight run --reduction 0.9`
# (defaults, --memory-limit 512MiB) on the 2.2 GB scene of tools/bench_reduce.sh, next to gltfpack 1.3.0
# `-si 0.1` on the same file. Wall time and peak RSS of both, one after the other on an idle machine.
#
# usage: tools/bench_job.sh [WORKDIR]        (default: /tmp/meshlight-bench)
# env:   BENCH_SIZE=2.2GB  BENCH_SEED=1     the generated `many` scene (reused when present)
#        BENCH_MEMORY_LIMIT=512MiB          meshlight's --memory-limit
#        BENCH_NO_BUILD=1                   use target/release as it is
#        MESHLIGHT_NODE_CACHE               where gltfpack is installed once from npm (default tools/.node)
#        GLTFPACK_NATIVE=PATH               also run a native gltfpack build (the npm one is WebAssembly under
#                                           Node: it cannot read a file over 2 GiB nor use more than 4 GiB)
#
# A native gltfpack: `make gltfpack config=release` in a checkout of github.com/zeux/meshoptimizer (needs
# g++ and make only; build/release/gltfpack).
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
root="$here/.."
work="${1:-/tmp/meshlight-bench}"
size="${BENCH_SIZE:-2.2GB}"
seed="${BENCH_SEED:-1}"
limit="${BENCH_MEMORY_LIMIT:-512MiB}"
node_cache="${MESHLIGHT_NODE_CACHE:-$here/.node}"
[[ -x /usr/bin/time ]] || { echo "bench_job: /usr/bin/time (GNU time) is required" >&2; exit 2; }
[[ -n ${BENCH_NO_BUILD:-} ]] || (cd "$root" && cargo build --release --bins --quiet)
ml="$root/target/release/meshlight"
mkdir -p "$work" "$node_cache"
gltfpack=$("$here/gltfpack.sh" "$node_cache")
glb="$work/many-$size-s$seed.glb"
[[ -f $glb ]] || "$root/target/release/meshlight-gen" many "$glb" --size "$size" --seed "$seed" --force --quiet

# measure NAME CMD...: wall seconds and peak RSS (KiB) into job-NAME.time; a failure is reported, not fatal.
measure() {
    local name=$1
    shift
    if ! /usr/bin/time -f "%e %M" -o "$work/job-$name.time" "$@" >"$work/job-$name.out" 2>"$work/job-$name.err"; then
        echo "failed: $(tail -c 300 "$work/job-$name.err" | tr '\n' ' ')" >"$work/job-$name.time"
    fi
}
# row NAME LABEL OUTFILE: a table row from job-NAME.time
row() {
    local t
    t=$(head -c 400 "$work/job-$1.time")
    case $t in
    failed*) printf '| %s | %s | | |\n' "$2" "$t" ;;
    *) read -r s k <<<"$t"; awk -v s="$s" -v k="$k" -v o="$(stat -c %s "$3")" -v l="$2" \
        'BEGIN { printf "| %s | %.1f | %.0f | %.1f |\n", l, s, k / 1024, o / 1e6 }' ;;
    esac
}
cat "$glb" >/dev/null
rm -rf "$work/job-out.glb" "$work/job-out.job"
measure meshlight "$ml" run "$glb" "$work/job-out.glb" --job "$work/job-out.job" --reduction 0.9 \
    --memory-limit "$limit" -q
rm -rf "$work/job-out.job"
rm -f "$work/job-gltfpack.glb" "$work/job-native.glb"
measure gltfpack "$gltfpack" -i "$glb" -o "$work/job-gltfpack.glb" -si 0.1
[[ -z ${GLTFPACK_NATIVE:-} ]] || measure native "$GLTFPACK_NATIVE" -i "$glb" -o "$work/job-native.glb" -si 0.1
printf 'scene %s (%s bytes)\n| tool | wall s | peak RSS MiB | output MB |\n|---|---|---|---|\n' "$glb" "$(stat -c %s "$glb")"
row meshlight "meshlight run --reduction 0.9 --memory-limit $limit" "$work/job-out.glb"
row gltfpack "gltfpack -si 0.1 (npm 1.3.0)" "$work/job-gltfpack.glb"
[[ -z ${GLTFPACK_NATIVE:-} ]] || row native "gltfpack -si 0.1 (native)" "$work/job-native.glb"
