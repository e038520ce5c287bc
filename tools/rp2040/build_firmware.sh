#!/usr/bin/env bash
# Rebuild the stock MicroPython image for the Raspberry Pi Pico (board RPI_PICO, RP2040)
# that is committed as tools/rp2040/firmware/micropython-v1.23.0-RPI_PICO.uf2.
#
# No network access is assumed. Point the script at git repositories you already have
# (bare mirrors or ordinary clones; any that contain the pinned commits below):
#
#   MP_GIT        micropython/micropython        (tag v1.23.0)
#   PICO_SDK_GIT  raspberrypi/pico-sdk           (lib/pico-sdk)
#   TINYUSB_GIT   hathach/tinyusb                (lib/tinyusb)
#   MPLIB_GIT     micropython/micropython-lib    (lib/micropython-lib, used by the frozen manifest)
#   MBEDTLS_GIT   Mbed-TLS/mbedtls               (lib/mbedtls, linked on rp2 for every board)
#
# either as environment variables or as five positional arguments in that order:
#
#   tools/rp2040/build_firmware.sh MP_GIT PICO_SDK_GIT TINYUSB_GIT MPLIB_GIT MBEDTLS_GIT
#
# Optional environment: OUT_DIR (default: tools/rp2040/firmware next to this script),
# JOBS (default: nproc), KEEP_BUILD=1 (keep the temporary tree and print its path),
# BUILD_ROOT (parent of the temporary tree, default: $TMPDIR or /tmp).
#
# cyw43-driver, lwip and btstack are not needed for RPI_PICO (cmake only warns about them).
# Toolchain (Debian 12): gcc-arm-none-eabi libnewlib-arm-none-eabi libstdc++-arm-none-eabi-newlib
# cmake, plus a host gcc/g++, make, python3 and git (pico-sdk 1.5.1 builds its own elf2uf2 and
# pioasm with the host compiler; no picotool is needed).
#
# Repeatability: py/makeversionhdr.py takes the build date from SOURCE_DATE_EPOCH and the
# version from MICROPY_GIT_TAG/MICROPY_GIT_HASH; both are set below to the release commit's
# values (so the banner reads "MicroPython v1.23.0 on 2024-05-31"); PYTHONHASHSEED=0 fixes the
# order of the pin aliases that tools/boardgen.py writes from a set() (without it, two builds
# differ in 4 bytes of machine_pin_board_pins_locals_dict_table, GP25 and LED swapped); and
# source paths are mapped to a fixed prefix (-ffile-prefix-map) as a precaution (no build path
# was found in the image without it either). With these, builds with the same toolchain give
# byte-identical UF2 files (checked: builds in different temporary directories had the same
# sha256; see firmware/PROVENANCE.md).
set -euo pipefail

MP_TAG=v1.23.0
MP_COMMIT=a61c446c0b34e82aeb54b9770250d267656f2b7f
PICO_SDK_COMMIT=6a7db34ff63345a7badec79ebea3aaef1712f374      # pico-sdk 1.5.1
TINYUSB_COMMIT=1fdf29075d4e613eacfa881166015263797db0f6
MPLIB_COMMIT=50ed36fbeb919753bcc26ce13a8cffd7691d06ef
MBEDTLS_COMMIT=edb8fec9882084344a314368ac7fd957a187519c
BOARD=RPI_PICO
# Committer date of $MP_COMMIT (2024-05-31 04:19:55 UTC).
export SOURCE_DATE_EPOCH=1717129195
export MICROPY_GIT_TAG=$MP_TAG
export MICROPY_GIT_HASH=${MP_COMMIT:0:10}
# tools/boardgen.py keeps each pin's board names in a set(), so the order of aliases in
# machine.Pin.board (GP25/LED) follows Python's string hash randomisation: fix the seed.
export PYTHONHASHSEED=0
export TZ=UTC LC_ALL=C

if [ $# -ne 0 ] && [ $# -ne 5 ]; then
    sed -n '2,24p' "$0" >&2
    exit 2
fi
if [ $# -eq 5 ]; then
    MP_GIT=$1 PICO_SDK_GIT=$2 TINYUSB_GIT=$3 MPLIB_GIT=$4 MBEDTLS_GIT=$5
fi
for v in MP_GIT PICO_SDK_GIT TINYUSB_GIT MPLIB_GIT MBEDTLS_GIT; do
    if [ -z "${!v:-}" ]; then
        echo "error: $v is not set (see the header of $0)" >&2
        exit 2
    fi
done

HERE=$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)
OUT_DIR=${OUT_DIR:-$HERE/firmware}
JOBS=${JOBS:-$(nproc)}
IMAGE=micropython-$MP_TAG-$BOARD.uf2

for tool in git python3 make cmake gcc g++ arm-none-eabi-gcc; do
    command -v "$tool" >/dev/null || { echo "error: $tool not found" >&2; exit 1; }
done

echo "== toolchain"
arm-none-eabi-gcc --version | head -n 1
cmake --version | head -n 1
make --version | head -n 1
gcc --version | head -n 1
python3 --version
if command -v dpkg-query >/dev/null; then
    dpkg-query -W -f='${Package} ${Version}\n' gcc-arm-none-eabi libnewlib-arm-none-eabi \
        libstdc++-arm-none-eabi-newlib cmake 2>/dev/null || true
fi
[ -r /etc/debian_version ] && echo "debian $(cat /etc/debian_version)"

# check_commit NAME GITDIR COMMIT
check_commit() {
    if ! git -C "$2" cat-file -e "$3^{commit}" 2>/dev/null; then
        echo "error: $1 ($2) does not contain commit $3" >&2
        exit 1
    fi
    echo "$1: $3 ok"
}
echo "== sources"
check_commit micropython "$MP_GIT" "$MP_COMMIT"
if tag_commit=$(git -C "$MP_GIT" rev-parse -q --verify "refs/tags/$MP_TAG^{commit}"); then
    if [ "$tag_commit" != "$MP_COMMIT" ]; then
        echo "error: $MP_TAG in $MP_GIT is $tag_commit, expected $MP_COMMIT" >&2
        exit 1
    fi
    echo "micropython: tag $MP_TAG = $MP_COMMIT ok"
else
    echo "warning: $MP_GIT has no tag $MP_TAG; building commit $MP_COMMIT" >&2
fi
check_commit pico-sdk "$PICO_SDK_GIT" "$PICO_SDK_COMMIT"
check_commit tinyusb "$TINYUSB_GIT" "$TINYUSB_COMMIT"
check_commit micropython-lib "$MPLIB_GIT" "$MPLIB_COMMIT"
check_commit mbedtls "$MBEDTLS_GIT" "$MBEDTLS_COMMIT"

# The submodule pins recorded in the MicroPython tree must be the ones pinned here.
# check_pin PATH COMMIT
check_pin() {
    local rec
    rec=$(git -C "$MP_GIT" ls-tree "$MP_COMMIT" "$1" | awk '{print $3}')
    if [ "$rec" != "$2" ]; then
        echo "error: $MP_TAG pins $1 at '$rec', this script at $2" >&2
        exit 1
    fi
}
check_pin lib/pico-sdk "$PICO_SDK_COMMIT"
check_pin lib/tinyusb "$TINYUSB_COMMIT"
check_pin lib/micropython-lib "$MPLIB_COMMIT"
check_pin lib/mbedtls "$MBEDTLS_COMMIT"

WORK=$(mktemp -d "${BUILD_ROOT:-${TMPDIR:-/tmp}}/mp-rp2040.XXXXXX")
if [ "${KEEP_BUILD:-0}" = 1 ]; then
    trap 'echo "build tree kept: $WORK"' EXIT
else
    trap 'rm -rf "$WORK"' EXIT
fi
SRC=$WORK/micropython

echo "== extracting into $SRC"
mkdir -p "$SRC"
git -C "$MP_GIT" archive "$MP_COMMIT" | tar -x -C "$SRC"
# extract NAME GITDIR COMMIT [PATHSPEC...]
extract() {
    local name=$1 dir=$2 commit=$3
    shift 3
    rm -rf "${SRC:?}/lib/$name"
    mkdir -p "$SRC/lib/$name"
    git -C "$dir" archive --worktree-attributes "$commit" -- "$@" | tar -x -C "$SRC/lib/$name"
}
extract pico-sdk "$PICO_SDK_GIT" "$PICO_SDK_COMMIT"
extract tinyusb "$TINYUSB_GIT" "$TINYUSB_COMMIT"
extract micropython-lib "$MPLIB_GIT" "$MPLIB_COMMIT"
# mbedtls' tests/ are not used by the build (MicroPython compiles library/ with its own
# config); leaving them out also copes with mirrors that lack its large generated test data
# (tests/suites/*.generated.data). --worktree-attributes (above) keeps git from loading the
# whole tree to read the archived .gitattributes files, which would fail on such a missing
# blob; no submodule uses export-ignore/export-subst, so the files extracted are the same.
extract mbedtls "$MBEDTLS_GIT" "$MBEDTLS_COMMIT" . ':(exclude)tests'


# Keep the temporary path out of __FILE__ strings and debug info.
MAP="-ffile-prefix-map=$SRC=/micropython"

echo "== mpy-cross"
make -C "$SRC/mpy-cross" -j"$JOBS" CFLAGS_EXTRA="$MAP"

echo "== ports/rp2 ($BOARD)"
cd "$SRC/ports/rp2"
# Through the environment: CMake adds CFLAGS/CXXFLAGS/ASMFLAGS to the pico-sdk toolchain's
# -mcpu=cortex-m0plus -mthumb (a -DCMAKE_C_FLAGS=... would replace them).
CFLAGS="$MAP" CXXFLAGS="$MAP" ASMFLAGS="$MAP" \
    cmake -S . -B "build-$BOARD" -DPICO_BUILD_DOCS=0 -DMICROPY_BOARD="$BOARD" \
    -DMICROPY_BOARD_DIR="$PWD/boards/$BOARD"
make -C "build-$BOARD" -j"$JOBS"

UF2=$SRC/ports/rp2/build-$BOARD/firmware.uf2
python3 - "$UF2" <<'PY'
import struct, sys
data = open(sys.argv[1], "rb").read()
assert len(data) % 512 == 0, "size is not a multiple of 512"
n = len(data) // 512
lo = hi = None
for i in range(n):
    b = data[i * 512:(i + 1) * 512]
    m0, m1, flags, addr, size, blk, total, fam = struct.unpack_from("<8I", b)
    (mend,) = struct.unpack_from("<I", b, 508)
    assert (m0, m1, mend) == (0x0A324655, 0x9E5D5157, 0x0AB16F30), "bad magic in block %d" % i
    assert flags & 0x2000 and fam == 0xE48BFF56, "block %d: not the RP2040 family" % i
    assert blk == i and total == n, "block %d: numbering %d/%d" % (i, blk, total)
    assert addr >= 0x10000000 and size == 256, "block %d: address 0x%08x size %d" % (i, addr, size)
    lo = addr if lo is None else min(lo, addr)
    hi = addr + size if hi is None else max(hi, addr + size)
print("uf2 ok: %d blocks of 512 bytes, family 0xe48bff56, flash 0x%08x-0x%08x" % (n, lo, hi))
PY

mkdir -p "$OUT_DIR"
cp "$UF2" "$OUT_DIR/$IMAGE"
cp "$SRC/LICENSE" "$OUT_DIR/LICENSE-micropython"
cp "$SRC/lib/pico-sdk/LICENSE.TXT" "$OUT_DIR/LICENSE-pico-sdk"
cp "$SRC/lib/tinyusb/LICENSE" "$OUT_DIR/LICENSE-tinyusb"
cp "$SRC/lib/mbedtls/LICENSE" "$OUT_DIR/LICENSE-mbedtls"
# onewire, ds18x20, dht and neopixel are frozen into the image from micropython-lib.
cp "$SRC/lib/micropython-lib/LICENSE" "$OUT_DIR/LICENSE-micropython-lib"

echo "== result"
echo "$OUT_DIR/$IMAGE: $(stat -c %s "$OUT_DIR/$IMAGE") bytes"
(cd "$OUT_DIR" && sha256sum "$IMAGE")
