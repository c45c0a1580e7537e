#!/usr/bin/env bash
# Build the page's WebAssembly: b3d-web for wasm32 (release), then wasm-bindgen's JS glue into
# web/www/pkg. Installs the wasm32 target and the wasm-bindgen CLI matching Cargo.lock if absent.
set -euo pipefail
cd "$(dirname "$0")/.."

# The CLI must be the exact version of the wasm-bindgen crate the build links.
want=$(awk '/^name = "wasm-bindgen"$/ { getline; gsub(/version = |"/, ""); print; exit }' Cargo.lock)
if [ -z "$want" ]; then
    echo "web/build.sh: no wasm-bindgen in Cargo.lock" >&2
    exit 1
fi
if ! command -v wasm-bindgen >/dev/null || [ "$(wasm-bindgen --version | awk '{print $2}')" != "$want" ]; then
    echo "installing wasm-bindgen-cli $want" >&2
    # Only the wasm-bindgen binary, without the TLS stack the test runner needs (faster build).
    cargo install wasm-bindgen-cli --version "$want" --no-default-features --bin wasm-bindgen
fi
rustup target add wasm32-unknown-unknown >/dev/null 2>&1 || true

cargo build --release --target wasm32-unknown-unknown -p b3d-web
# Wherever cargo puts its output (CARGO_TARGET_DIR, a .cargo/config.toml `target-dir`).
target=$(cargo metadata --format-version 1 --no-deps | sed -n 's/.*"target_directory":"\([^"]*\)".*/\1/p')
rm -rf web/www/pkg.tmp
wasm-bindgen --target web --no-typescript --out-dir web/www/pkg.tmp "${target:-target}/wasm32-unknown-unknown/release/b3d_web.wasm"
rm -rf web/www/pkg
mv web/www/pkg.tmp web/www/pkg
ls -l web/www/pkg >&2
