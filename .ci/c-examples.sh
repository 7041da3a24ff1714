#!/usr/bin/env bash
# Builds every C/C++ example of examples-c/ against the installed header and library (shared via
# pkg-config, and static; the C++ host and mesh_tool also through the CMake package), runs each
# under valgrind memcheck (zero errors, zero definite leaks), runs the Python ctypes macro
# natively (CPython under valgrind is all noise), and runs the macro's headless entry inside
# FreeCAD (`freecadcmd`, where installed) with FreeCAD's own mesh checks, and the MeshLab script
# through pymeshlab (from PyPI, where it can be installed) with MeshLab's own topology checks.
#
#   .ci/c-examples.sh [MODEL.smm]
#
# Assumes `cargo build --release --lib --bin shapemend` ran. Without MODEL.smm it trains a tiny
# one with target/release/shapemend. Settings are small (grid 33, a few iterations) so the whole
# script takes a few minutes on 2 cores; shared and static builds of each example run side by
# side. Logs go to target/ci/c-examples/.
set -euo pipefail
cd "$(dirname "$0")/.."
start=$(date +%s)
step() { echo; echo "=== c-examples: $* ($(( $(date +%s) - start )) s)"; }

ci=target/ci/c-examples
bin=target/examples-c
cli=target/release/shapemend
mkdir -p "$ci"
for tool in valgrind make cc c++ pkg-config python3 cmake; do
  command -v "$tool" >/dev/null || { echo "c-examples: $tool is missing"; exit 1; }
done
[ -x "$cli" ] && [ -f target/release/libshapemend.so ] && [ -f target/release/libshapemend.a ] \
  || { echo "c-examples: run 'cargo build --release --lib --bin shapemend' first"; exit 1; }

step "install into a temporary prefix and build the examples (pkg-config only)"
prefix=$(mktemp -d /tmp/shapemend-prefix.XXXXXX)
trap 'rm -rf "$prefix"' EXIT
make -C examples-c install PREFIX="$prefix"
# The install is complete and only the library's files are in it.
for file in include/shapemend.h lib/libshapemend.so lib/libshapemend.so.0 lib/libshapemend.a \
  lib/pkgconfig/shapemend.pc lib/cmake/shapemend/shapemendConfig.cmake \
  lib/cmake/shapemend/shapemendConfigVersion.cmake; do
  [ -e "$prefix/$file" ] || { echo "c-examples: the install lacks $file"; exit 1; }
done
[ "$(readlink "$prefix/lib/libshapemend.so.0")" = "libshapemend.so.$(sed -n 's/^version = "\(.*\)"/\1/p' Cargo.toml | head -n 1)" ]
make -C examples-c all check-pc PREFIX="$prefix"
stage_lib=$(PKG_CONFIG_PATH=$prefix/lib/pkgconfig pkg-config --variable=libdir shapemend)

step "the C++ host and mesh_tool through CMake's find_package(shapemend)"
cmake -S examples-c/cmake -B "$bin/cmake" -DCMAKE_PREFIX_PATH="$prefix" -DCMAKE_BUILD_TYPE=Release \
  >"$ci/cmake-configure.log" 2>&1 || { cat "$ci/cmake-configure.log"; exit 1; }
cmake --build "$bin/cmake" -j 2 >"$ci/cmake-build.log" 2>&1 || { cat "$ci/cmake-build.log"; exit 1; }
# The version file refuses another minor version of 0.x and accepts this one.
mkdir -p "$bin/cmake-version"
for request in 0.1:1 0.2:0 1.0:0; do
  version=${request%:*} expected=${request#*:}
  printf 'cmake_minimum_required(VERSION 3.16)\nproject(v NONE)\nfind_package(shapemend %s QUIET)\nif(shapemend_FOUND)\n  message(STATUS "found")\nendif()\n' "$version" \
    > "$bin/cmake-version/CMakeLists.txt"
  found=$(cmake -S "$bin/cmake-version" -B "$bin/cmake-version/build-$version" -DCMAKE_PREFIX_PATH="$prefix" 2>&1 | grep -c -- '-- found' || true)
  [ "$found" = "$expected" ] || { echo "c-examples: find_package(shapemend $version) found=$found, expected $expected"; exit 1; }
done

step "test data: model and a fractured mug"
if [ $# -ge 1 ]; then
  model=$1
else
  model=$ci/tiny.smm
  train=(train --class mug --preset tiny --shapes 4 --samples 20000 --out "$model")
  # Without validation the last epoch is kept; at 100 epochs and these rates the tiny model
  # predicts a non-empty restoration.
  train+=(--epochs 100 --validation-shapes 0 --network-lr 3e-3 --code-lr 3e-3)
  "$cli" "${train[@]}"
fi
"$cli" generate --class mug --count 1 --seed 3 --resolution 48 --out "$ci/shapes" >/dev/null
"$cli" fracture "$ci/shapes/mug-0000.stl" --seed 1 --samples 1000 --resolution 32 --out "$ci/broken" >/dev/null
fractured=$ci/broken/fractured.stl

vg=(valgrind --error-exitcode=1 --leak-check=full --errors-for-leak-kinds=definite
    --show-leak-kinds=definite -q)
restore_settings=(--iterations 10 --ttt 2 --points 512 --resolution 33 --samples 3000 --threads 2)

# Runs NAME's shared and static builds side by side under valgrind with the given arguments
# (the token @ becomes the build's name, for per-build output files); both must exit with
# status WANT. Logs: $ci/<build>.log.
pair() {
  local want=$1 name=$2; shift 2
  local pids=() builds=("$name" "${name}_static")
  for build in "${builds[@]}"; do
    local args=("${@//@/$build}")
    "${vg[@]}" "$bin/$build" "${args[@]}" >"$ci/$build.log" 2>&1 &
    pids+=($!)
  done
  local failed=0
  for i in 0 1; do
    local rc=0
    wait "${pids[$i]}" || rc=$?
    if [ "$rc" -ne "$want" ]; then
      echo "c-examples: ${builds[$i]} exited with $rc, expected $want:"
      tail -n 40 "$ci/${builds[$i]}.log"
      failed=1
    else
      grep -v '^\s*$' "$ci/${builds[$i]}.log" | tail -n 2 | sed "s|^|  ${builds[$i]}: |"
    fi
  done
  return "$failed"
}

step "mesh_tool under valgrind"
pair 0 mesh_tool "$fractured" "$ci/@-copy.ply"
for build in mesh_tool mesh_tool_static; do
  "$bin/cmake/$build" "$fractured" "$ci/cmake-$build-copy.ply" >"$ci/cmake-$build.log" 2>&1 \
    || { echo "c-examples: the CMake build of $build failed"; cat "$ci/cmake-$build.log"; exit 1; }
done

step "errors (every error path of C_API.md) under valgrind"
mkdir -p "$ci/scratch-errors" "$ci/scratch-errors_static"
pair 0 errors "$model" "$ci/scratch-@"

step "restore end to end under valgrind"
pair 0 restore "$model" "$fractured" "$ci/@-restoration" "${restore_settings[@]}"
for build in restore restore_static; do
  for ext in stl 3mf; do
    [ -s "$ci/$build-restoration.$ext" ] || { echo "c-examples: $build wrote no .$ext"; exit 1; }
  done
done
# Same library code, settings and thread count: the two builds must agree to the byte.
cmp "$ci/restore-restoration.stl" "$ci/restore_static-restoration.stl" \
  || { echo "c-examples: the shared and static builds restored differently"; exit 1; }

step "restore cancelled by a step limit under valgrind"
pair 3 restore "$model" "$fractured" "$ci/@-cancelled" "${restore_settings[@]}" --max-steps 4
grep -q "cancelled in infer at step 4" "$ci/restore.log"

step "restore cancelled by SIGINT under valgrind"
log=$ci/restore-sigint.log
"${vg[@]}" "$bin/restore" "$model" "$fractured" "$ci/sigint" "${restore_settings[@]}" --iterations 1000000 \
  >"$log" 2>&1 &
pid=$!
# Interrupt once the fit has started, as a user pressing Ctrl-C would.
for _ in $(seq 600); do
  grep -q "infer" "$log" && break
  kill -0 "$pid" 2>/dev/null || break
  sleep 0.5
done
kill -INT "$pid"
rc=0
wait "$pid" || rc=$?
[ "$rc" -eq 130 ] && grep -q "by Ctrl-C" "$log" || { echo "c-examples: SIGINT gave $rc"; tail -n 40 "$log"; exit 1; }
grep -v '^\s*$' "$log" | tail -n 1 | sed 's|^|  restore: |'

step "C++ host (RAII, cancel from the main thread) under valgrind"
pair 0 host "$model" "$fractured" "$ci/@-complete.stl" 5

step "FreeCAD macro as a plain script (ctypes, no valgrind)"
export SHAPEMEND_LIBRARY=$stage_lib/libshapemend.so.0
python3 examples-c/freecad_macro.py "$model" "$fractured" "$ci/macro-restoration.stl" \
  --iterations 15 --ttt 2 --points 512 --resolution 33 --samples 3000 --threads 2
[ -s "$ci/macro-restoration.stl" ] || { echo "c-examples: the macro wrote nothing"; exit 1; }
rc=0
python3 examples-c/freecad_macro.py "$model" "$fractured" "$ci/macro-cancelled.stl" \
  --iterations 15 --ttt 2 --resolution 33 --samples 3000 --max-steps 3 || rc=$?
[ "$rc" -eq 3 ] || { echo "c-examples: the macro's cancel gave $rc, expected 3"; exit 1; }

step "faults (model file damaged while loaded, unwritable save, grid beyond memory) under valgrind"
mkdir -p "$ci/scratch-faults" "$ci/scratch-faults_static"
pair 0 faults "$model" "$fractured" "$ci/scratch-@"

step "soak: 500 jobs on one shared model from 4 threads (cancels, reloads, every part)"
"$bin/soak" "$model" "$fractured" --jobs 500 --workers 4 --reload-every 100 >"$ci/soak.log" 2>&1 \
  || { tail -n 40 "$ci/soak.log"; exit 1; }
sed 's|^|  |' "$ci/soak.log"

step "soak, short, under valgrind and under ASan + UBSan"
"${vg[@]}" "$bin/soak" "$model" "$fractured" --jobs 8 --workers 2 --reload-every 3 \
  >"$ci/soak-valgrind.log" 2>&1 || { tail -n 40 "$ci/soak-valgrind.log"; exit 1; }
tail -n 1 "$ci/soak-valgrind.log" | sed 's|^|  valgrind: |'
cc -std=c11 -Wall -Wextra -Werror -g -O1 -fsanitize=address,undefined -fno-omit-frame-pointer \
  $(PKG_CONFIG_PATH=$prefix/lib/pkgconfig pkg-config --cflags shapemend) examples-c/soak.c \
  -o "$bin/soak_asan" $(PKG_CONFIG_PATH=$prefix/lib/pkgconfig pkg-config --libs shapemend) \
  -Wl,-rpath,"$prefix/lib" -lm -pthread
ASAN_OPTIONS=detect_leaks=1:abort_on_error=1 UBSAN_OPTIONS=halt_on_error=1 \
  "$bin/soak_asan" "$model" "$fractured" --jobs 40 --workers 4 --reload-every 10 \
  >"$ci/soak-asan.log" 2>&1 || { tail -n 60 "$ci/soak-asan.log"; exit 1; }
tail -n 1 "$ci/soak-asan.log" | sed 's|^|  asan: |'

step "the macro's headless entry inside FreeCAD (freecadcmd), checked by FreeCAD"
if command -v freecadcmd >/dev/null; then
  # The shipped mug model at its default settings: what a FreeCAD user gets.
  log=$ci/freecad.log
  SHAPEMEND_MODEL=models/mug.smm SHAPEMEND_MESH=examples/mug/fractured.stl \
    SHAPEMEND_TRUTH=examples/mug/restoration.stl timeout 600 freecadcmd examples-c/freecad_check.py \
    >"$log" 2>&1 || { tr '\r' '\n' <"$log" | grep -v '^\s*(' | tail -n 40; exit 1; }
  tr '\r' '\n' <"$log" | grep -E '^(ok|FAILED)|passed' | sed 's|^|  freecad: |'
else
  echo "c-examples: freecadcmd is not installed: the FreeCAD check is skipped"
fi

step "MeshLab users: pymeshlab loads, the library restores, pymeshlab checks and saves"
# pymeshlab comes from PyPI into a private venv (skipped with a message where it cannot be had).
venv=$ci/venv-meshlab
if [ -x "$venv/bin/python" ] && "$venv/bin/python" -c 'import pymeshlab' 2>/dev/null \
  || { python3 -m venv "$venv" && "$venv/bin/pip" install -q pymeshlab numpy; } >"$ci/pymeshlab-install.log" 2>&1; then
  # The shipped mug model at its default settings, as for FreeCAD.
  "$venv/bin/python" examples-c/meshlab_restore.py models/mug.smm examples/mug/fractured.stl \
    "$ci/meshlab-restoration.ply" --check >"$ci/meshlab.log" 2>&1 \
    || { tr '\r' '\n' <"$ci/meshlab.log" | tail -n 20; exit 1; }
  grep -E '^(ok|restoration|wrote)' "$ci/meshlab.log" | sed 's|^|  meshlab: |'
  "$cli" chamfer "$ci/meshlab-restoration.ply" examples/mug/restoration.stl | sed 's|^|  meshlab: CD to the true piece |'
else
  echo "c-examples: pymeshlab could not be installed (see $ci/pymeshlab-install.log): the MeshLab check is skipped"
fi

step "done"
