#!/usr/bin/env bash
# Rebuild the editor's front end: kabuki_jax/edit/static/kabuki_edit.js from
# kabuki_jax/edit/frontend/, bundled with three.js from npm at the pinned version below, and
# three.js's licence copied beside it. The outputs are committed, so installing kabuki_jax
# needs no build step and the editor needs no network (no CDN) at run time.
#
#   tools/vendor_frontend.sh            # needs node + npm (the npm registry)
#
# tests/test_edit_frontend.py checks that the committed bundle was built from the current
# sources (the banner records their SHA-256) and with this three.js version.
set -euo pipefail
THREE_VERSION=0.187.0
ESBUILD_VERSION=0.28.2
here="$(cd "$(dirname "$0")/.." && pwd)"
src="$here/kabuki_jax/edit/frontend"
out="$here/kabuki_jax/edit/static"
scratch="$(mktemp -d)"
trap 'rm -rf "$scratch"' EXIT
cd "$scratch"
npm init -y >/dev/null
npm install --no-audit --no-fund --silent "three@$THREE_VERSION" "esbuild@$ESBUILD_VERSION"
digest="$(cd "$src" && cat $(ls *.js *.css | sort) | sha256sum | cut -d' ' -f1)"
NODE_PATH="$scratch/node_modules" ./node_modules/.bin/esbuild "$src/index.js" --bundle --format=esm --minify \
  --target=es2020 --legal-comments=eof --outfile="$out/kabuki_edit.js" \
  "--banner:js=// kabuki_jax edit front end, built by tools/vendor_frontend.sh; three@$THREE_VERSION; sources sha256 $digest"
mkdir -p "$out/vendor/three"
cp node_modules/three/LICENSE "$out/vendor/three/LICENSE"
printf 'three.js %s from npm (https://www.npmjs.com/package/three), MIT licence (LICENSE).\nBundled into ../../kabuki_edit.js by tools/vendor_frontend.sh.\n' \
  "$THREE_VERSION" > "$out/vendor/three/README.txt"
ls -l "$out/kabuki_edit.js" "$out/vendor/three"
