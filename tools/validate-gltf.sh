#!/usr/bin/env bash
# Validate glTF 2.0 files (.gltf with their external buffers, or .glb) with the Khronos glTF-Validator.
#
# Usage: tools/validate-gltf.sh FILE...
#
# Installs the npm package gltf-validator (pinned version) once into a cache directory:
# $MESHLIGHT_NODE_CACHE, else tools/.node (ignored by git). For each file prints the number of errors,
# warnings, infos and hints, then every error and warning (and, with VERBOSE=1, every info and hint).
# Exits 1 if any file has an error or cannot be validated, 2 on a usage or set-up problem.
set -euo pipefail

VERSION="2.0.0-dev.3.10"
here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
cache="${MESHLIGHT_NODE_CACHE:-$here/.node}"

if [ $# -eq 0 ]; then
    echo "usage: $0 FILE..." >&2
    exit 2
fi
for tool in node npm; do
    if ! command -v "$tool" >/dev/null; then
        echo "error: $tool is not installed (the validator runs on Node.js)" >&2
        exit 2
    fi
done

pkg="$cache/node_modules/gltf-validator"
if [ ! -f "$pkg/package.json" ] || ! grep -q "\"version\": \"$VERSION\"" "$pkg/package.json"; then
    mkdir -p "$cache"
    echo "installing gltf-validator $VERSION into $cache" >&2
    if ! npm install --prefix "$cache" --no-audit --no-fund --no-save --loglevel=error \
        "gltf-validator@$VERSION" >&2; then
        echo "error: could not install gltf-validator from the npm registry" >&2
        exit 2
    fi
fi

script="$cache/validate.js"
cat >"$script" <<'JS'
// Run the Khronos validator on each file named on the command line; external resources (a .gltf's .bin)
// are read relative to the file.
const fs = require('fs');
const path = require('path');
const validator = require(process.env.GLTF_VALIDATOR);
const severity = ['error', 'warning', 'info', 'hint'];
const verbose = process.env.VERBOSE === '1';

async function validate(file) {
    const dir = path.dirname(file);
    const report = await validator.validateBytes(new Uint8Array(fs.readFileSync(file)), {
        uri: path.basename(file),
        maxIssues: 0,
        externalResourceFunction: (uri) =>
            new Promise((resolve, reject) => {
                fs.readFile(path.resolve(dir, decodeURIComponent(uri)), (err, data) =>
                    err ? reject(err.toString()) : resolve(new Uint8Array(data)));
            }),
    });
    const i = report.issues;
    console.log(`${file}: ${i.numErrors} errors, ${i.numWarnings} warnings, ${i.numInfos} infos, ` +
        `${i.numHints} hints`);
    for (const m of i.messages) {
        if (m.severity <= 1 || verbose) {
            console.log(`  ${severity[m.severity]} ${m.code} ${m.pointer || ''}: ${m.message}`);
        }
    }
    return i.numErrors;
}

(async () => {
    let failed = 0;
    for (const file of process.argv.slice(2)) {
        try {
            if ((await validate(file)) > 0) failed++;
        } catch (e) {
            console.log(`${file}: cannot validate: ${e}`);
            failed++;
        }
    }
    process.exit(failed > 0 ? 1 : 0);
})();
JS

GLTF_VALIDATOR="$pkg" exec node "$script" "$@"
