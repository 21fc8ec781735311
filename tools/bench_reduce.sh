#!/usr/bin/env bash
# Out-of-core benchmark (issue #5): the whole reduction pipeline on a scene several times larger than
# the memory limit, with the wall time and peak RSS of every stage, and the cost of the
# importance-driven reduction relative to plain decimation (the paper reports 11-30% overhead).
#
# usage: tools/bench_reduce.sh [WORKDIR]          (default WORKDIR: ${TMPDIR:-/tmp}/meshlight-bench)
# env:   BENCH_SIZE=2.2GB          raw geometry of the generated `many` scene (GLB size is about this)
#        BENCH_MEMORY_LIMIT=512MiB --memory-limit of every stage
#        BENCH_SEED=1              seed of the scene
#        BENCH_REDUCTION=0.9       --reduction of predecimate and reduce
#        BENCH_ITERATIONS=4        importance iterations; BENCH_WIDTH=320, BENCH_HEIGHT=240 their image
#        BENCH_REGEN=1             regenerate the scene even if WORKDIR already holds one of this size
#        BENCH_REPORT_ONLY=1       run nothing; print the table again from the files of the last run
#        BENCH_NO_BUILD=1          do not build; use the binaries already copied into WORKDIR/bin
#
# Steps: build release once and copy meshlight and meshlight-gen to WORKDIR/bin (every stage runs those
# copies, so a tree that others edit during the run cannot mix binaries; the commit is kept in
# WORKDIR/bin/commit); generate WORKDIR/many-SIZE-sSEED.glb with meshlight-gen (shared with
# bench_import.sh, reused when present); then, each under /usr/bin/time -v and with --memory-limit:
# import into WORKDIR/reduce/store, predecimate (to the proxy target the main job would pick: the
# reduction, or fewer vertices where that proxy would not fit in memory), importance (on the proxy),
# reduce (from the originals, at the reduction); and last the whole main job, `meshlight run` from the
# scene file into WORKDIR/reduce/run.glb with its job in WORKDIR/reduce/job. Prints a markdown table
# and keeps it in WORKDIR/reduce/table.md; every stage's stdout, stderr and GNU time output are kept
# next to it (STAGE.out, STAGE.err, STAGE.time).
set -euo pipefail

root=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
work=${1:-${TMPDIR:-/tmp}/meshlight-bench}
size=${BENCH_SIZE:-2.2GB}
limit=${BENCH_MEMORY_LIMIT:-512MiB}
seed=${BENCH_SEED:-1}
reduction=${BENCH_REDUCTION:-0.9}
iterations=${BENCH_ITERATIONS:-4}
width=${BENCH_WIDTH:-320}
height=${BENCH_HEIGHT:-240}

[[ -x /usr/bin/time ]] || { echo "bench_reduce: /usr/bin/time (GNU time) is required" >&2; exit 2; }
command -v jq >/dev/null || { echo "bench_reduce: jq is required" >&2; exit 2; }

# The limit in bytes, with parse_size's units.
limit_bytes=$(awk -v s="$limit" 'BEGIN {
    n = s + 0; u = tolower(s); sub(/^[0-9.]+[ ]*/, "", u)
    m["b"] = 1; m[""] = 1; m["k"] = m["kb"] = 1e3; m["kib"] = 1024; m["m"] = m["mb"] = 1e6
    m["mib"] = 1048576; m["g"] = m["gb"] = 1e9; m["gib"] = 1073741824
    if (!(u in m)) { print "bad"; exit } printf "%.0f", n * m[u] }')
[[ $limit_bytes == bad ]] && { echo "bench_reduce: cannot read BENCH_MEMORY_LIMIT=$limit" >&2; exit 2; }

bin="$work/bin"
gen="$bin/meshlight-gen"
ml="$bin/meshlight"
file="$work/many-$size-s$seed.glb"
out="$work/reduce"
store="$out/store"
report_only=${BENCH_REPORT_ONLY:-}
if [[ -n $report_only ]]; then
    [[ -f $out/run.time && -x $ml ]] || { echo "bench_reduce: no finished run in $out" >&2; exit 2; }
elif [[ -n ${BENCH_NO_BUILD:-} ]]; then
    [[ -x $ml && -x $gen ]] || { echo "bench_reduce: BENCH_NO_BUILD: no binaries in $bin" >&2; exit 2; }
    echo "== using the binaries in $bin ($(cat "$bin/commit" 2>/dev/null || echo 'commit unknown'))" >&2
    mkdir -p "$out"
else
    echo "== building release" >&2
    (cd "$root" && cargo build --release --bins --quiet)
    mkdir -p "$bin" "$out"
    cp "$root/target/release/meshlight" "$root/target/release/meshlight-gen" "$bin/"
    # The commit, and whether the tree had changes beside it when the binaries were built.
    { git -C "$root" log -1 --oneline 2>/dev/null || echo 'not a git tree'
      # (an `if`: a bare `[[ ]] && echo` made the group fail on a clean tree, and set -e stop the run)
      if [[ -n $(git -C "$root" status --porcelain --untracked-files=no 2>/dev/null) ]]; then
          echo '(plus uncommitted changes)'
      fi
    } | paste -sd' ' >"$bin/commit"
fi
if [[ -n $report_only ]]; then
    :
elif [[ ! -f $file || -n ${BENCH_REGEN:-} ]]; then
    echo "== generating $file" >&2
    "$gen" many "$file" --size "$size" --seed "$seed" --force
else
    echo "== reusing $file (BENCH_REGEN=1 to regenerate)" >&2
fi

# stage NAME ARGS...: run meshlight ARGS under GNU time; keeps NAME.{out,err,time} in $out.
# Exit 1 (some meshes failed, the rest done) is reported and the run goes on; anything else stops it.
failed_stages=""
stage() {
    local name=$1
    shift
    echo "== meshlight $* --memory-limit $limit" >&2
    local rc
    set +e
    /usr/bin/time -v -o "$out/$name.time" "$ml" "$@" --memory-limit "$limit" \
        >"$out/$name.out" 2>"$out/$name.err"
    rc=$?
    set -e
    if [[ $rc -eq 1 ]]; then
        echo "bench_reduce: warning: $name: some meshes failed (see $out/$name.out)" >&2
        failed_stages="$failed_stages $name"
    elif [[ $rc -ne 0 ]]; then
        echo "bench_reduce: $name failed (exit $rc):" >&2
        tail -n 20 "$out/$name.err" >&2
        exit 2
    fi
}

# The proxy target of the main job (src/job/run.rs, proxy_target; src/budget/memory.rs,
# estimate::proxy_vertices_fitting): importance is gathered on the whole proxy at once, so the proxy must
# fit in the limit (less 1 MiB) at 800 B a vertex (32 B for the vertex, and two triangles of 64 B kept and
# 320 B of BVH-building scratch); where the reduction leaves more vertices than that over the reducible
# meshes (above the vertex threshold, 100), pre-decimate to that many vertices instead.
proxy_args() {
    local reducible
    reducible=$("$ml" info "$store" --json | jq '[.generations[] | select(.id == 0) | .per_mesh[]
        | select(.status == "ok" and .vertices > 100) | .vertices] | add // 0')
    awk -v lb="$limit_bytes" -v r="$reduction" -v n="$reducible" 'BEGIN {
        fits = int((lb - 1048576) / 800); w = (1 - r) * n; wanted = (w == int(w)) ? w : int(w) + 1
        if (wanted > fits) printf "--target-vertices %d\n", fits; else printf "--reduction %s\n", r }'
}

if [[ -z $report_only ]]; then
    stage import import "$file" "$store" --force
    proxy=$(proxy_args)
    echo "$proxy" >"$out/proxy-args"
    # shellcheck disable=SC2086 # two words, on purpose
    stage predecimate predecimate "$store" $proxy
    stage importance importance "$store" --iterations "$iterations" --width "$width" --height "$height"
    stage reduce reduce "$store" --reduction "$reduction"
    # The whole job from scratch: a job directory left from an earlier run would be resumed.
    rm -rf "$out/job" "$out/run.glb"
    stage run run "$file" "$out/run.glb" --reduction "$reduction" --iterations "$iterations" \
        --width "$width" --height "$height" --job "$out/job"
    cut -d' ' -f1-3 /proc/loadavg >"$out/loadavg"
fi

# GNU time prints "Elapsed (wall clock) time (h:mm:ss or m:ss): 1:02.33".
wall() {
    awk -F': ' '/Elapsed \(wall clock\)/ {
        n = split($2, p, ":"); s = 0; for (i = 1; i <= n; i++) s = s * 60 + p[i]; printf "%.2f", s }' "$1"
}
cpu() { awk -F': ' '/User time|System time/ { s += $2 } END { printf "%.2f", s }' "$1"; }
rss() { awk -F': ' '/Maximum resident set size/ { print $2 * 1024 }' "$1"; }

file_bytes=$(stat -c %s "$file")
store_bytes=$(du -sb "$store" | cut -f1)
info=$("$ml" info "$store" --json)
raw_bytes=$(jq '.generations[] | select(.id == 0) | .bytes_in_memory' <<<"$info")
gen_line() {
    jq -r --argjson g "$1" '.generations[] | select(.id == $g) |
        "\(.vertices) vertices, \(.triangles) triangles, \(.failed_meshes) failed meshes"' <<<"$info"
}

table="$out/table.md"
{
    printf '## meshlight out-of-core benchmark (%s)\n\n' "$(date -u +%Y-%m-%dT%H:%MZ)"
    awk -v fb="$file_bytes" -v sb="$store_bytes" -v rb="$raw_bytes" -v lb="$limit_bytes" -v lim="$limit" \
        -v f="$file" 'BEGIN {
        printf "| quantity | value |\n|---|---|\n"
        printf "| scene file | `%s`, %.1f MB |\n", f, fb / 1e6
        printf "| store size (all generations, after reduce) | %.1f MB |\n", sb / 1e6
        printf "| raw geometry (generation 0, in memory) | %.1f MB |\n", rb / 1e6
        printf "| memory limit | %s (%.1f MB) |\n", lim, lb / 1e6
        printf "| raw geometry / limit | %.2fx |\n\n", rb / lb
    }'
    printf '| stage | wall (s) | cpu (s) | peak RSS (MiB) | peak < limit |\n|---|---:|---:|---:|---|\n'
    for s in import predecimate importance reduce run; do
        awk -v s="$s" -v w="$(wall "$out/$s.time")" -v c="$(cpu "$out/$s.time")" \
            -v r="$(rss "$out/$s.time")" -v lb="$limit_bytes" 'BEGIN {
            printf "| %s | %.2f | %.2f | %.1f | %s (%.0f%%) |\n", s, w, c, r / 1048576,
                (r < lb ? "yes" : "**NO**"), 100 * r / lb }'
    done
    awk -v r="$(wall "$out/reduce.time")" -v p="$(wall "$out/predecimate.time")" 'BEGIN {
        printf "\nreduce / predecimate wall time: %.2f (%+.0f%%; the paper: +11 to +30%%)\n", r / p, 100 * (r / p - 1) }'
    # CPU time too: other processes may share the cores, and the stages may run different numbers of
    # meshes at once under the limit, so wall time alone can mislead.
    awk -v r="$(cpu "$out/reduce.time")" -v p="$(cpu "$out/predecimate.time")" 'BEGIN {
        printf "reduce / predecimate cpu time: %.2f (%+.0f%%)\n", r / p, 100 * (r / p - 1) }'
    printf '\n- generation 0 (import): %s\n' "$(gen_line 0)"
    printf -- '- proxy (predecimate %s): %s\n' "$(cat "$out/proxy-args" 2>/dev/null || echo '?')" "$(gen_line 1)"
    printf -- '- importance: %s iterations at %sx%s on the proxy\n' "$iterations" "$width" "$height"
    printf -- '- reduced (reduce --reduction %s): %s\n' "$reduction" "$(gen_line 2)"
    total=$(grep -i '^ *total' "$out/reduce.out" | tail -n 1 || true)
    printf -- '- `meshlight reduce` total line: `%s`\n' "${total:-<none>}"
    printf -- '- run (the whole job `run --reduction %s`, import to export, one process): output %s\n' \
        "$reduction" "$(du -b "$out/run.glb" 2>/dev/null | awk '{ printf "%.1f MB", $1 / 1e6 }' || echo '<none>')"
    [[ -f $out/job/store/store.json || -d $out/job/store ]] && "$ml" info "$out/job/store" --json 2>/dev/null |
        jq -r '.generations[] | "  - job generation \(.id) (\(.stage)): \(.vertices) vertices, \(.triangles) triangles, \(.failed_meshes) failed meshes"' || true
    [[ -n $failed_stages ]] && printf -- '- stages with failed meshes:%s (see %s/STAGE.out)\n' "$failed_stages" "$out"
    printf -- '- binaries: %s\n' "$(cat "$bin/commit" 2>/dev/null || echo '?')"
    printf -- '- machine: %s cores, load average %s at the end of the run\n' "$(nproc)" "$(cat "$out/loadavg" 2>/dev/null || echo '?')"
} >"$table"
cat "$table"
