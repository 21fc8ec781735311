#!/usr/bin/env bash
# One mesh larger than memory (issue 15, item 4): a noisy sphere of about 40M triangles (meshlight-gen
# many: one blob and a floor) through `meshlight run --memory-limit 512MiB`, in geometric and in full
# mode, with the wall time and the peak RSS of each run (/usr/bin/time); then the Hausdorff distance of
# the reduced blob to the original against meshoptimizer's simplify in memory at the same triangle count
# (tools/bench_cells.rs; add --in-memory for meshlight's own engine in memory, about 12 GB).
#
# Usage: tools/bench_cells.sh [VERTICES] [-- bench_cells options]   (default 20500000 vertices)
set -euo pipefail
cd "$(dirname "$0")/.."
vertices=${1:-20500000}
shift || true
[ "${1:-}" = "--" ] && shift
work=${TMPDIR:-/tmp}/meshlight-bench/cells
mkdir -p "$work"
cargo build --release --bin meshlight --bin meshlight-gen --example bench_cells
# The runs use copies, so that edits to the tree while they run do not mix builds.
mkdir -p "$work/bin"
cp target/release/meshlight target/release/meshlight-gen target/release/examples/bench_cells "$work/bin/"
bin="$work/bin"
scene="$work/blob-$vertices.glb"
if [ ! -s "$scene" ]; then
    # 56 B of raw geometry a vertex (32 B of attributes, two triangles of 12 B), a little under for one blob.
    "$bin/meshlight-gen" many "$scene" --size $((vertices * 55)) --mesh-vertices "$vertices"
fi
for mode in geometric full; do
    rm -rf "$work/job-$mode"
    /usr/bin/time -v "$bin/meshlight" run "$scene" "$work/out-$mode.glb" --job "$work/job-$mode" \
        --memory-limit 512MiB --mode "$mode" --quiet 2>"$work/time-$mode.txt" >"$work/run-$mode.txt"
    echo "$mode: $(grep -E 'Elapsed' "$work/time-$mode.txt" | sed 's/.*): //') wall," \
        "peak RSS $(($(grep -E 'Maximum resident' "$work/time-$mode.txt" | awk '{print $6}') / 1024)) MiB (limit 512 MiB)"
done
"$bin/bench_cells" "$scene" blob-000000 "$work/out-geometric.glb" "$work/out-full.glb" "$@"
