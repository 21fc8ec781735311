#!/usr/bin/env bash
# The tests, with what they need installed first: Slurm and munge for the scale-out tests, which start
# a private single-node cluster of their own (tools/slurm-cluster.sh; root, as in CI). Arguments go to
# `cargo test`.
set -euo pipefail
cd "$(dirname "$0")/.."

if ! command -v slurmctld >/dev/null || ! command -v munged >/dev/null; then
    if [ "$(id -u)" != 0 ]; then
        echo "tools/test.sh: the Slurm tests need slurm-wlm and munge, and root to start a cluster:" >&2
        echo "  sudo apt-get install -y slurm-wlm munge, then run this as root" >&2
        exit 1
    fi
    export DEBIAN_FRONTEND=noninteractive
    apt-get install -y -q slurm-wlm munge >/dev/null 2>&1 || {
        apt-get update -q >/dev/null
        apt-get install -y -q slurm-wlm munge >/dev/null
    }
fi

exec cargo test --release "$@"
