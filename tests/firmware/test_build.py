"""The firmware builds with Debian's Arduino core alone, for both converters, and fits the Uno."""

from __future__ import annotations

import subprocess
from pathlib import Path

UNO_FLASH_BYTES = 32256  # ATmega328P 32 KiB minus the 512-byte optiboot bootloader
UNO_RAM_BYTES = 2048


def test_onchip_build_fits_the_uno(firmware_onchip):
    assert firmware_onchip.elf.is_file()
    assert firmware_onchip.flash_max == UNO_FLASH_BYTES and firmware_onchip.ram_max == UNO_RAM_BYTES
    assert 0 < firmware_onchip.flash_bytes < UNO_FLASH_BYTES
    # leave the stack room: the sketch's static RAM stays under half of the 2 KiB
    assert 0 < firmware_onchip.ram_bytes < UNO_RAM_BYTES // 2


def test_mcp3208_build_fits_the_uno_and_differs(firmware_onchip, firmware_mcp3208):
    assert 0 < firmware_mcp3208.flash_bytes < UNO_FLASH_BYTES
    assert 0 < firmware_mcp3208.ram_bytes < UNO_RAM_BYTES // 2
    assert firmware_mcp3208.elf.read_bytes() != firmware_onchip.elf.read_bytes()


def test_sizes_agree_with_avr_size(firmware_onchip):
    """build.sh's flash figure is .text + .data of the ELF, as avr-size (Berkeley format) counts them."""
    out = subprocess.run(["avr-size", str(firmware_onchip.elf)], capture_output=True, text=True, check=True).stdout
    text, data, bss = (int(v) for v in out.splitlines()[1].split()[:3])
    assert firmware_onchip.flash_bytes == text + data
    assert firmware_onchip.ram_bytes == data + bss


def test_unknown_converter_is_refused(tmp_path):
    script = Path(__file__).resolve().parents[2] / "firmware" / "build.sh"
    result = subprocess.run(["bash", str(script), "--adc", "ads1115", str(tmp_path)], capture_output=True, text=True)
    assert result.returncode == 2
    assert "--adc must be onchip or mcp3208" in result.stderr
