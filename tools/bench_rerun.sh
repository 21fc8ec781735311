#!/usr/bin/env bash
# "Try another ratio" benchmark (issue #12): the time of `meshlight run` on a job that already ran with
# other options, against a fresh job with the new options (the peer), side by side in one run, and
# whether the two write the same bytes.
#
# usage: tools/bench_rerun.sh SCENE [WORKDIR]        (default WORKDIR: ${TMPDIR:-/tmp}/meshlight-rerun)
# env:   RERUN_FROM=0.9 RERUN_TO=0.8   the first and the changed --reduction
#        RERUN_ARGS="..."              more options of every run (default: none, the CLI's defaults)
#        BENCH_NO_BUILD=1              use the binary already in WORKDIR/bin
#
# Runs, each timed with GNU time: (1) a fresh job at FROM; (2) that job again at TO; (3) a fresh job at
# TO; (4) the job again at TO with --mode illumination; (5) a fresh job at TO with --mode illumination.
# Prints a markdown table of wall times and the ratio of each rerun to its fresh peer.
set -euo pipefail

root=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
scene=$(realpath "${1:?usage: tools/bench_rerun.sh SCENE [WORKDIR]}")
work=${2:-${TMPDIR:-/tmp}/meshlight-rerun}
from=${RERUN_FROM:-0.9}
to=${RERUN_TO:-0.8}
read -r -a extra <<< "${RERUN_ARGS:-}"
ext=${scene##*.}

mkdir -p "$work/bin"
if [[ -z "${BENCH_NO_BUILD:-}" ]]; then
    (cd "$root" && cargo build --release --quiet)
    cp "$root/target/release/meshlight" "$work/bin/meshlight"
fi
ml="$work/bin/meshlight"
rm -rf "$work/runs" && mkdir -p "$work/runs"

# run NAME JOB OUT ARGS...: one timed run; its wall seconds go to runs/NAME.s
run() {
    local name=$1 job=$2 out=$3; shift 3
    /usr/bin/time -f "%e" -o "$work/runs/$name.s" "$ml" run "$scene" "$out" --job "$job" --quiet "${extra[@]}" "$@" \
        > "$work/runs/$name.out" 2> "$work/runs/$name.err"
}
r="$work/runs"
run fresh-from "$r/a.job" "$r/a.$ext" --reduction "$from"
run rerun-to "$r/a.job" "$r/a.$ext" --reduction "$to"
run fresh-to "$r/b.job" "$r/b.$ext" --reduction "$to"
cmp -s "$r/a.$ext" "$r/b.$ext" && same_to=yes || same_to=NO
run rerun-mode "$r/a.job" "$r/a.$ext" --reduction "$to" --mode illumination
run fresh-mode "$r/c.job" "$r/c.$ext" --reduction "$to" --mode illumination
cmp -s "$r/a.$ext" "$r/c.$ext" && same_mode=yes || same_mode=NO

s() { cat "$r/$1.s"; }
ratio() { awk -v a="$(s "$1")" -v b="$(s "$2")" 'BEGIN { printf "%.3f", a / b }'; }
{
    echo "scene $(basename "$scene"), commit $(cd "$root" && git rev-parse --short HEAD), options: ${extra[*]:-defaults}"
    echo
    echo "| change | rerun (s) | fresh job (s) | rerun / fresh | same bytes |"
    echo "|---|---|---|---|---|"
    echo "| --reduction $from -> $to | $(s rerun-to) | $(s fresh-to) | $(ratio rerun-to fresh-to) | $same_to |"
    echo "| --mode full -> illumination | $(s rerun-mode) | $(s fresh-mode) | $(ratio rerun-mode fresh-mode) | $same_mode |"
    echo
    echo "first run at $from: $(s fresh-from) s"
} | tee "$work/table.md"
