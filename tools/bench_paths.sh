#!/usr/bin/env bash
# What a camera path costs, meshlight beside Mitsuba 3 (issue 15, item 3): see tools/bench_paths.py.
#
# usage: tools/bench_paths.sh [--spp 4] [--reps 3] [--threads 2] [WORKDIR]
# env:   MESHLIGHT_PY_CACHE   where Mitsuba is installed once (default tools/.py, as check_production.sh)
#
# Installs Mitsuba 3.9.1 from PyPI into that cache (pip --target). Its LLVM variant needs libLLVM 16 or newer:
# the script uses the newest /usr/lib/*/libLLVM-NN.so it finds, and when there is none it installs libllvmNN
# from apt (the newest of 16-19, 19 being what it was measured with; else the oldest newer); without one only
# the scalar variant runs.
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
(cd "$here/.." && cargo build --release -q)
py_cache="${MESHLIGHT_PY_CACHE:-$here/.py}"
mkdir -p "$py_cache"
export PYTHONPATH="$py_cache"
if ! python3 -c "import mitsuba" 2>/dev/null; then
    echo "installing mitsuba into $py_cache" >&2
    python3 -m pip install --quiet --target "$py_cache" mitsuba==3.9.1 numpy
fi
find_llvm() {
    for v in 25 24 23 22 21 20 19 18 17 16; do
        lib=$(ls /usr/lib/*/libLLVM-$v.so /usr/lib/*/libLLVM.so.$v* 2>/dev/null | head -1 || true)
        if [ -n "$lib" ]; then export DRJIT_LIBLLVM_PATH="$lib"; return 0; fi
    done
    return 1
}
if [ -z "${DRJIT_LIBLLVM_PATH:-}" ] && ! find_llvm && command -v apt-get >/dev/null; then
    sudo=""
    [ "$(id -u)" -eq 0 ] || sudo=sudo
    $sudo apt-get update -qq
    # 19 is the version Mitsuba 3.9.1 was measured with (README); the newest of 16-19, else the oldest above.
    versions=$(apt-cache search --names-only '^libllvm[0-9]+$' | awk '{print $1}' | sed 's/libllvm//' | sort -n)
    pkg=$(echo "$versions" | awk '$1 >= 16 && $1 <= 19' | tail -1)
    [ -n "$pkg" ] || pkg=$(echo "$versions" | awk '$1 > 19' | head -1)
    if [ -n "$pkg" ]; then
        echo "installing libllvm$pkg for Mitsuba's LLVM variant" >&2
        DEBIAN_FRONTEND=noninteractive $sudo apt-get install -y -qq "libllvm$pkg" >/dev/null
        find_llvm || true
    fi
fi
exec python3 "$here/bench_paths.py" "$@"
