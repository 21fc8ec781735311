#!/usr/bin/env bash
# Resumable-export benchmark (issue #12): what the job's resumable export (a `.NAME.partial` synced and
# recorded every sixteenth of the meshes) costs against a plain `meshlight export` of the same generation
# (the peer), and what a job killed in its export saves when it runs again; side by side in one run,
# with whether all of them write the same bytes.
#
# usage: tools/bench_export.sh [WORKDIR]          (default WORKDIR: ${TMPDIR:-/tmp}/meshlight-export)
# env:   BENCH_SIZE=600MB       raw geometry of the generated `many` scene
#        BENCH_FORMATS="glb obj" the output formats measured
#        BENCH_NO_BUILD=1       use the binaries already in WORKDIR/bin
#
# Steps: generate the scene; run the job once (geometric mode at reduction 0.5: the export is what is
# measured, and it is then half the scene); then per format, each timed with GNU time:
#   plain    `meshlight export STORE plain.EXT --generation G` (scratch file, no progress records);
#   job      `meshlight run` of the same job to job.EXT: only its export task runs, resumable;
#   resumed  a run to killed.EXT killed at its first progress commit (1/16), then run again: the time of
#            that second run (it writes 15/16 of the meshes).
set -euo pipefail

root=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
work=${1:-${TMPDIR:-/tmp}/meshlight-export}
size=${BENCH_SIZE:-600MB}
read -r -a formats <<< "${BENCH_FORMATS:-glb obj}"
[[ -x /usr/bin/time ]] || { echo "bench_export: /usr/bin/time (GNU time) is required" >&2; exit 2; }

mkdir -p "$work/bin"
if [[ -z "${BENCH_NO_BUILD:-}" ]]; then
    (cd "$root" && cargo build --release --quiet)
    cp "$root/target/release/meshlight" "$root/target/release/meshlight-gen" "$work/bin/"
fi
ml="$work/bin/meshlight"
scene="$work/many-$size.glb"
[[ -f "$scene" ]] || "$work/bin/meshlight-gen" many "$scene" --size "$size" --quiet
r="$work/runs"
rm -rf "$r" && mkdir -p "$r"
job="$r/job"
common=(--job "$job" --mode geometric --reduction 0.5 --quiet)
"$ml" run "$scene" "$r/first.glb" "${common[@]}" > /dev/null
generation=$("$ml" info "$job/store" --json | jq '[.generations[].id] | max')

t() { /usr/bin/time -f "%e" -o "$r/$1.s" "${@:2}" > /dev/null 2> "$r/$1.err"; }
s() { cat "$r/$1.s"; }
ratio() { awk -v a="$(s "$1")" -v b="$(s "$2")" 'BEGIN { printf "%.3f", a / b }'; }
rows=()
for ext in "${formats[@]}"; do
    t "plain-$ext" "$ml" export "$job/store" "$r/plain.$ext" --generation "$generation" --quiet
    t "job-$ext" "$ml" run "$scene" "$r/job.$ext" "${common[@]}"
    # Killed at its first progress commit (the job waits there), then run again.
    MESHLIGHT_TEST_PAUSE_AT=export-batch "$ml" run "$scene" "$r/killed.$ext" "${common[@]}" 2> "$r/kill-$ext.err" &
    pid=$!
    until grep -q "paused at" "$r/kill-$ext.err" 2>/dev/null; do sleep 0.1; done
    kill -9 "$pid"; wait "$pid" 2>/dev/null || true
    t "resumed-$ext" "$ml" run "$scene" "$r/killed.$ext" "${common[@]}"
    # A .obj names its .mtl: compare the OBJ without its mtllib line.
    same() { cmp -s <(grep -av '^mtllib' "$1") <(grep -av '^mtllib' "$2"); }
    same "$r/plain.$ext" "$r/job.$ext" && s1=yes || s1=NO
    same "$r/job.$ext" "$r/killed.$ext" && s2=yes || s2=NO
    bytes=$(stat -c %s "$r/plain.$ext")
    rows+=("| $ext | $((bytes / 1048576)) MiB | $(s "plain-$ext") | $(s "job-$ext") | $(ratio "job-$ext" "plain-$ext") | $s1 | $(s "resumed-$ext") | $(ratio "resumed-$ext" "job-$ext") | $s2 |")
done
{
    echo "scene $(basename "$scene"), generation $generation, commit $(cd "$root" && git rev-parse --short HEAD)"
    echo
    echo "| format | output | plain export (s) | job's resumable export (s) | job / plain | same bytes | resumed after 1/16 (s) | resumed / job | same bytes |"
    echo "|---|---|---|---|---|---|---|---|---|"
    printf '%s\n' "${rows[@]}"
} | tee "$work/table.md"
