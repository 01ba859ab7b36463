#!/usr/bin/env bash
# Builds the arm firmware with Debian's Arduino core (packages gcc-avr avr-libc binutils-avr
# arduino-core-avr arduino-builder) and prints its flash and RAM use.
#
#   firmware/build.sh [--adc onchip|mcp3208] [BUILD_DIR]
#
# BUILD_DIR (default: a fresh temporary directory) receives planner3d_arm.ino.{elf,hex}.
set -euo pipefail
here="$(cd "$(dirname "$0")" && pwd)"
adc=onchip
if [ "${1:-}" = "--adc" ]; then
  adc="$2"
  shift 2
fi
case "$adc" in
  onchip) defines="" ;;
  mcp3208) defines="-DPLANNER3D_ADC_MCP3208" ;;
  *) echo "build.sh: --adc must be onchip or mcp3208, not '$adc'" >&2; exit 2 ;;
esac
build="${1:-$(mktemp -d)}"
mkdir -p "$build"
libraries="$build/no-libraries"  # the sketch needs no library beyond the core
mkdir -p "$libraries"
# Debian's Arduino core does not compile without DECIMAL_DIG defined.
arduino-builder -compile -warnings all \
  -hardware /usr/share/arduino-builder -hardware /usr/share/arduino/hardware \
  -tools /usr/share/arduino-builder -libraries "$libraries" \
  -fqbn arduino:avr:uno -build-path "$build" \
  "-prefs=compiler.cpp.extra_flags=-DDECIMAL_DIG=__DECIMAL_DIG__ $defines" \
  "$here/planner3d_arm/planner3d_arm.ino" >"$build/build.log" 2>&1 || { cat "$build/build.log" >&2; exit 1; }
grep -i "warning" "$build/build.log" | grep -v "^$" | grep "planner3d_arm" >&2 || true
elf="$build/planner3d_arm.ino.elf"
# flash = .text + .data (the initialised data is stored in flash too); RAM = .data + .bss.
avr-size -A "$elf" | awk -v adc="$adc" -v elf="$elf" '
  $1 == ".text" { text = $2 } $1 == ".data" { data = $2 } $1 == ".bss" { bss = $2 }
  END {
    printf "firmware (%s ADC): flash %d of 32256 bytes (%.1f%%), RAM %d of 2048 bytes (%.1f%%)\n",
      adc, text + data, 100 * (text + data) / 32256, data + bss, 100 * (data + bss) / 2048
    print "elf: " elf
  }'
