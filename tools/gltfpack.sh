#!/usr/bin/env bash
# Print the path of gltfpack 1.3.0 from npm, installing it into NODE_CACHE (default tools/.node) the first
# time: the peer of the benchmarks that compare the whole job (bench_auto.sh, bench_rounds.sh, bench_small.sh,
# bench_job.sh).
#
# usage: gltfpack=$(tools/gltfpack.sh [NODE_CACHE])
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
node_cache="${1:-${MESHLIGHT_NODE_CACHE:-$here/.node}}"
mkdir -p "$node_cache"
if [ ! -x "$node_cache/node_modules/.bin/gltfpack" ]; then
    echo "installing gltfpack into $node_cache" >&2
    (cd "$node_cache" && npm install --no-audit --no-fund gltfpack@1.3.0 >/dev/null)
fi
echo "$node_cache/node_modules/.bin/gltfpack"
