#!/usr/bin/env bash
# The scheduler's overhead (issue 16): `meshlight run --reduction 0.9 --memory-limit 512MiB` on the 2.2 GB
# scene of tools/bench_reduce.sh, with `--executor slurm --tasks 2` on a private single-node Slurm cluster
# (tools/slurm-cluster.sh: root, slurm-wlm and munge) against `--executor local`, one after the other,
# the same binary. Prints wall times, their ratio, whether the outputs are the same bytes, and the times
# of every step the coordinator submitted (serial tasks, arrays, commits), which the README's model of
# wall time against node count is made from.
#
# usage: tools/bench_slurm.sh [WORKDIR]      (default: /tmp/meshlight-bench)
# env:   BENCH_SIZE=2.2GB  BENCH_SEED=1     the generated `many` scene (reused when present)
#        BENCH_MEMORY_LIMIT=512MiB          --memory-limit
#        BENCH_TASKS=2                      --tasks
#        BENCH_ARGS="..."                   more `run` options for both (e.g. "--iterations 4")
#        BENCH_NO_BUILD=1                   use target/release as it is
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
root="$here/.."
work="${1:-/tmp/meshlight-bench}"
size="${BENCH_SIZE:-2.2GB}"
seed="${BENCH_SEED:-1}"
limit="${BENCH_MEMORY_LIMIT:-512MiB}"
tasks="${BENCH_TASKS:-2}"
read -r -a extra <<<"${BENCH_ARGS:-}"
[[ -x /usr/bin/time ]] || { echo "bench_slurm: /usr/bin/time (GNU time) is required" >&2; exit 2; }
[[ -n ${BENCH_NO_BUILD:-} ]] || (cd "$root" && cargo build --release --bins --quiet)
mkdir -p "$work/bin" "$work/slurm-bench"
# Copies, so that a tree edited during the run cannot mix binaries.
cp "$root/target/release/meshlight" "$root/target/release/meshlight-gen" "$work/bin/"
ml="$work/bin/meshlight"
glb="$work/many-$size-s$seed.glb"
[[ -f $glb ]] || "$work/bin/meshlight-gen" many "$glb" --size "$size" --seed "$seed" --force --quiet
out="$work/slurm-bench"
cluster="$out/cluster"
eval "$("$here/slurm-cluster.sh" start "$cluster")"
trap '"$here/slurm-cluster.sh" stop "$cluster"' EXIT

cat "$glb" >/dev/null
for run in local slurm; do
    rm -rf "$out/$run.glb" "$out/$run.job"
    args=(run "$glb" "$out/$run.glb" --job "$out/$run.job" --reduction 0.9 --memory-limit "$limit" "${extra[@]}")
    [[ $run == slurm ]] && args+=(--executor slurm --tasks "$tasks")
    /usr/bin/time -f "%e %M" -o "$out/$run.time" "$ml" "${args[@]}" >"$out/$run.out" 2>"$out/$run.err"
done

read -r t_local rss_local <"$out/local.time"
read -r t_slurm rss_slurm <"$out/slurm.time"
same=no
cmp -s "$out/local.glb" "$out/slurm.glb" && same=yes
printf 'scene %s (%s bytes), %s, --tasks %s, %s\n' "$glb" "$(stat -c %s "$glb")" "$limit" "$tasks" "${BENCH_ARGS:-defaults}"
printf '| executor | wall s | peak RSS MiB (this process) |\n|---|---|---|\n'
awk -v t="$t_local" -v k="$rss_local" 'BEGIN { printf "| local | %.1f | %.0f |\n", t, k / 1024 }'
awk -v t="$t_slurm" -v k="$rss_slurm" 'BEGIN { printf "| slurm (coordinator) | %.1f | %.0f |\n", t, k / 1024 }'
awk -v a="$t_slurm" -v b="$t_local" 'BEGIN { printf "slurm / local: %.3f\n", a / b }'
echo "same output bytes: $same"
echo "steps of the slurm run:"
grep 'meshlight: slurm:' "$out/slurm.err" || true
echo "per-shard seconds (the tasks' reports):"
for f in "$out/slurm.job/slurm/"*_*.out; do
    printf '%s %s\n' "$(basename "$f")" "$(grep -o '"seconds": [0-9.]*' "$f" | tail -1)"
done
