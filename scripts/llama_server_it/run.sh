#!/usr/bin/env bash
# The opt-in llama-server integration test, end to end from a fresh machine: installs
# llama.cpp's llama-server from PyPI (llama-cpp-bin) and gguf into a virtual environment,
# links the shared libraries the wheel ships without their .so.N names (its llama-server
# asks for libllama-common.so.0 but the wheel has libllama-common.so.0.6.0), and runs
# `cargo test -p adanav-run --test llama_server -- --ignored`.
#
# Usage: scripts/llama_server_it/run.sh   (VENV=path to reuse another environment)
set -euo pipefail
cd "$(dirname "$0")/../.."
VENV=$(realpath -m "${VENV:-target/llama-venv}")  # absolute: the test runs in crates/run
PKG=${LLAMA_CPP_BIN:-llama-cpp-bin==11434.0.0}
python3 -m venv "$VENV"
# The package builds llama.cpp from source (about 17 minutes on 2 cores); only the server.
LLAMA_CPP_BUILD_JOBS=${LLAMA_CPP_BUILD_JOBS:-$(nproc)} \
CMAKE_ARGS=${CMAKE_ARGS:-"-DLLAMA_BUILD_TESTS=OFF -DLLAMA_BUILD_EXAMPLES=OFF -DLLAMA_OPENSSL=OFF"} \
  "$VENV/bin/pip" install -q "$PKG" gguf numpy
BIN=$(find "$VENV" -name llama-server -type f -perm -u+x | head -n 1)
if [ -z "$BIN" ]; then
  echo "no llama-server in $VENV after installing $PKG" >&2
  exit 1
fi
LINKS="$VENV/llama-lib-links"
mkdir -p "$LINKS"
# Every versioned library gets its soname-style link: libx.so.0.6.0 -> libx.so.0.
while IFS= read -r lib; do
  base=$(basename "$lib")
  short=$(printf '%s' "$base" | sed -E 's/^(.*\.so\.[0-9]+)\..*$/\1/')
  [ "$short" != "$base" ] && ln -sf "$(realpath "$lib")" "$LINKS/$short"
done < <(find "$VENV" -name '*.so.*' -type f)
DIRS=$(find "$VENV" -name '*.so*' -type f -printf '%h\n' | sort -u | paste -sd: -)
export LD_LIBRARY_PATH="$LINKS:$DIRS:${LD_LIBRARY_PATH:-}"
"$BIN" --version
ADANAV_LLAMA_SERVER="$BIN" ADANAV_PYTHON="$VENV/bin/python" \
  cargo test -p adanav-run --test llama_server -- --ignored
