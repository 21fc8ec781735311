#!/usr/bin/env bash
# Import benchmark: how close `meshlight import` of a big GLB comes to just reading the file, and whether
# it stays inside its memory limit.
#
# usage: tools/bench_import.sh [WORKDIR]          (default WORKDIR: /tmp/meshlight-bench)
# env:   BENCH_SIZE=2.2GB          raw geometry of the generated `many` scene (GLB size is about this)
#        BENCH_MEMORY_LIMIT=512MiB --memory-limit of the import
#        BENCH_SEED=1              seed of the scene
#        BENCH_FORMAT=glb          scene format: glb (default), ply or obj (single-file formats)
#        BENCH_REGEN=1             regenerate the scene even if WORKDIR already holds one of this size
#
# Steps: build release; generate WORKDIR/many-SIZE-sSEED.glb with meshlight-gen (reused when present);
# time `cat FILE > /dev/null` twice and keep the second (warm page cache) run; import with
# /usr/bin/time -v right after, so both read from the page cache; print a table.
set -euo pipefail

root=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
work=${1:-/tmp/meshlight-bench}
size=${BENCH_SIZE:-2.2GB}
limit=${BENCH_MEMORY_LIMIT:-512MiB}
seed=${BENCH_SEED:-1}
format=${BENCH_FORMAT:-glb}
case $format in glb | ply | obj) ;; *) echo "bench_import: BENCH_FORMAT must be glb, ply or obj" >&2; exit 2 ;; esac

[[ -x /usr/bin/time ]] || { echo "bench_import: /usr/bin/time (GNU time) is required" >&2; exit 2; }

echo "== building release" >&2
(cd "$root" && cargo build --release --bins --quiet)
gen="$root/target/release/meshlight-gen"
ml="$root/target/release/meshlight"

mkdir -p "$work"
file="$work/many-$size-s$seed.$format"
store="$work/store"
if [[ ! -f $file || -n ${BENCH_REGEN:-} ]]; then
    echo "== generating $file" >&2
    "$gen" many "$file" --size "$size" --seed "$seed" --force
else
    echo "== reusing $file (BENCH_REGEN=1 to regenerate)" >&2
fi

now() { date +%s.%N; }

echo "== cat (twice; the second, warm run counts)" >&2
cat_s=0
for _ in 1 2; do
    t0=$(now)
    cat "$file" >/dev/null
    t1=$(now)
    cat_s=$(awk -v a="$t0" -v b="$t1" 'BEGIN { printf "%.3f", b - a }')
done

# A second peer that also writes: copy the file into the work dir and fsync it, the I/O floor of any
# tool that reads the scene and writes as many bytes back.
echo "== cp + sync (read and write the same bytes)" >&2
t0=$(now)
cp "$file" "$work/copy.tmp" && sync "$work/copy.tmp"
t1=$(now)
cp_s=$(awk -v a="$t0" -v b="$t1" 'BEGIN { printf "%.3f", b - a }')
rm -f "$work/copy.tmp"

echo "== meshlight import --memory-limit $limit" >&2
timing="$work/import.time"
set +e
/usr/bin/time -v -o "$timing" "$ml" import "$file" "$store" --memory-limit "$limit" --force --quiet \
    >"$work/import.out" 2>"$work/import.err"
rc=$?
set -e
if [[ $rc -ne 0 && $rc -ne 1 ]]; then
    echo "bench_import: import failed (exit $rc):" >&2
    cat "$work/import.err" >&2
    exit 2
fi
[[ $rc -eq 1 ]] && echo "bench_import: warning: some meshes failed (see $work/import.out)" >&2

# GNU time prints "Elapsed (wall clock) time (h:mm:ss or m:ss): 1:02.33".
import_s=$(awk -F': ' '/Elapsed \(wall clock\)/ {
    n = split($2, p, ":"); s = 0; for (i = 1; i <= n; i++) s = s * 60 + p[i]; printf "%.3f", s }' "$timing")
cpu_s=$(awk -F': ' '/User time|System time/ { s += $2 } END { printf "%.2f", s }' "$timing")
rss_kib=$(awk -F': ' '/Maximum resident set size/ { print $2 }' "$timing")
file_bytes=$(stat -c %s "$file")
store_bytes=$(du -sb "$store" | cut -f1)
# The limit in bytes, with parse_size's units.
limit_bytes=$(awk -v s="$limit" 'BEGIN {
    n = s + 0; u = tolower(s); sub(/^[0-9.]+[ ]*/, "", u)
    m["b"] = 1; m[""] = 1; m["k"] = m["kb"] = 1e3; m["kib"] = 1024; m["m"] = m["mb"] = 1e6
    m["mib"] = 1048576; m["g"] = m["gb"] = 1e9; m["gib"] = 1073741824
    if (!(u in m)) { print "bad"; exit } printf "%.0f", n * m[u] }')
[[ $limit_bytes == bad ]] && { echo "bench_import: cannot read BENCH_MEMORY_LIMIT=$limit" >&2; exit 2; }

awk -v fb="$file_bytes" -v cs="$cat_s" -v cps="$cp_s" -v is="$import_s" -v cpu="$cpu_s" -v rss="$rss_kib" \
    -v lb="$limit_bytes" -v lim="$limit" -v sb="$store_bytes" -v f="$file" 'BEGIN {
    mb = 1e6; mib = 1048576
    cat_rate = fb / mb / cs; imp_rate = fb / mb / is; rss_b = rss * 1024
    printf "\nimport benchmark: %s\n", f
    printf "  %-22s %12.1f MB\n", "file size", fb / mb
    printf "  %-22s %12.3f s   %8.0f MB/s\n", "cat (warm)", cs, cat_rate
    printf "  %-22s %12.3f s   %8.0f MB/s\n", "cp + sync", cps, fb / mb / cps
    printf "  %-22s %12.3f s   %8.0f MB/s   (cpu %.2f s)\n", "meshlight import", is, imp_rate, cpu
    printf "  %-22s %12.2f     (import / cat)\n", "throughput ratio", imp_rate / cat_rate
    printf "  %-22s %12.2f     (import / cp + sync)\n", "throughput ratio", imp_rate / (fb / mb / cps)
    printf "  %-22s %12.1f MiB  of %s limit (%.0f%%) %s\n", "peak RSS", rss_b / mib, lim, 100 * rss_b / lb, \
        (rss_b <= lb ? "ok" : "OVER THE LIMIT")
    printf "  %-22s %12.1f MB   (%.2f of the file)\n", "store size", sb / mb, sb / fb
}'
