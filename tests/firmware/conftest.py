"""Fixtures for the firmware tests: the firmware built with Debian's Arduino core, and the simavr
harness (``arm_harness.c``, compiled here against libsimavr: a GPL-3 test tool, never shipped)."""

from __future__ import annotations

import re
import select
import shutil
import subprocess
import time
from dataclasses import dataclass
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
BUILD_SCRIPT = REPO / "firmware" / "build.sh"
HARNESS_SOURCE = Path(__file__).with_name("arm_harness.c")
SIZE_LINE = re.compile(
    r"firmware \((?P<adc>\w+) ADC\): flash (?P<flash>\d+) of (?P<flash_max>\d+) bytes \([\d.]+%\), "
    r"RAM (?P<ram>\d+) of (?P<ram_max>\d+) bytes"
)
_SIZES: list[str] = []


@dataclass(frozen=True)
class FirmwareBuild:
    elf: Path
    adc: str
    flash_bytes: int
    flash_max: int
    ram_bytes: int
    ram_max: int
    report: str


def _build(adc: str, build_dir: Path) -> FirmwareBuild:
    for tool in ("arduino-builder", "avr-size"):
        if shutil.which(tool) is None:
            pytest.fail(f"{tool} is missing: run .ci/install (Debian packages arduino-builder, binutils-avr)")
    result = subprocess.run(
        ["bash", str(BUILD_SCRIPT), "--adc", adc, str(build_dir)], capture_output=True, text=True, timeout=120
    )
    assert result.returncode == 0, f"firmware build ({adc}) failed:\n{result.stdout}\n{result.stderr}"
    match = SIZE_LINE.search(result.stdout)
    assert match, f"build.sh printed no size line:\n{result.stdout}"
    _SIZES.append(match.group(0))
    return FirmwareBuild(
        elf=build_dir / "planner3d_arm.ino.elf",
        adc=match["adc"],
        flash_bytes=int(match["flash"]),
        flash_max=int(match["flash_max"]),
        ram_bytes=int(match["ram"]),
        ram_max=int(match["ram_max"]),
        report=result.stdout,
    )


@pytest.fixture(scope="session")
def firmware_onchip(tmp_path_factory: pytest.TempPathFactory) -> FirmwareBuild:
    """The sketch built for the Uno's own 10-bit ADC."""
    return _build("onchip", tmp_path_factory.mktemp("firmware-onchip"))


@pytest.fixture(scope="session")
def firmware_mcp3208(tmp_path_factory: pytest.TempPathFactory) -> FirmwareBuild:
    """The sketch built for a 12-bit MCP3208 on SPI."""
    return _build("mcp3208", tmp_path_factory.mktemp("firmware-mcp3208"))


@pytest.fixture(scope="session")
def harness(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The simavr harness binary."""
    binary = tmp_path_factory.mktemp("harness") / "arm_harness"
    flags = subprocess.run(
        ["pkg-config", "--cflags", "--libs", "simavr", "simavrparts"], capture_output=True, text=True
    )
    assert flags.returncode == 0, f"pkg-config finds no simavr (Debian libsimavr-dev): {flags.stderr}"
    result = subprocess.run(
        ["gcc", "-O2", "-Wall", "-Werror", "-o", str(binary), str(HARNESS_SOURCE), *flags.stdout.split()],
        capture_output=True,
        text=True,
    )
    assert result.returncode == 0, f"harness does not compile:\n{result.stderr}"
    return binary


class SimulatedBoard:
    """The firmware running in simavr: its UART on a pty (``.port``), its pots and LCD via the harness."""

    def __init__(self, harness: Path, elf: Path, *, mcp3208: bool = False, eeprom: Path | None = None) -> None:
        command = [str(harness), str(elf)] + (["--mcp3208"] if mcp3208 else [])
        if eeprom is not None:
            command += ["--eeprom", str(eeprom)]
        self._process = subprocess.Popen(
            command, stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, bufsize=1
        )
        self.port = self._reply("@pty").split()[1]

    def _reply(self, prefix: str, timeout_s: float = 5.0) -> str:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            ready, _, _ = select.select([self._process.stdout], [], [], deadline - time.monotonic())
            if not ready:
                break
            line = self._process.stdout.readline()
            if not line:
                raise AssertionError(f"harness exited: {self._process.stderr.read()}")
            if line.startswith(prefix):
                return line.rstrip("\n")
            assert not line.startswith(("@error", "@crashed")), line
        raise AssertionError(f"no {prefix} reply from the harness within {timeout_s} s")

    def _send(self, command: str) -> None:
        self._process.stdin.write(command + "\n")
        self._process.stdin.flush()

    def set_millivolts(self, channel: int, millivolts: int) -> None:
        self._send(f"mv {channel} {millivolts}")
        self._reply("@ok")

    def set_spikes(self, channel: int, millivolts: int, period: int) -> None:
        """Every ``period``-th conversion of ``channel`` reads ``millivolts`` (0: no spikes)."""
        self._send(f"spike {channel} {millivolts} {period}")
        self._reply("@ok")

    def sim_ms(self) -> float:
        self._send("time")
        return float(self._reply("@time").split()[1])

    def run_for_ms(self, ms: float, timeout_s: float = 20.0) -> None:
        """Wait until the simulation has advanced ``ms`` of simulated time (robust to a slow machine)."""
        target = self.sim_ms() + ms
        deadline = time.monotonic() + timeout_s
        while self.sim_ms() < target:
            assert time.monotonic() < deadline, "the simulation does not advance"
            time.sleep(0.02)

    def lcd(self) -> tuple[str, str]:
        self._send("lcd")
        rows = self._reply("@lcd")[len("@lcd ") :]
        row0, row1 = rows.split("|")
        return row0, row1

    def close(self) -> None:
        if self._process.poll() is None:
            try:
                self._send("quit")
                self._reply("@bye")
            except (AssertionError, BrokenPipeError, OSError):
                pass
            try:
                self._process.wait(timeout=5)
            except subprocess.TimeoutExpired:
                self._process.kill()
                self._process.wait()
        for stream in (self._process.stdin, self._process.stdout, self._process.stderr):
            stream.close()

    def __enter__(self) -> SimulatedBoard:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


@pytest.fixture
def simulated_board(harness: Path):
    """Factory: ``simulated_board(build, eeprom=None)`` -> a running SimulatedBoard of that build."""
    boards: list[SimulatedBoard] = []

    def start(build: FirmwareBuild, *, eeprom: Path | None = None) -> SimulatedBoard:
        board = SimulatedBoard(harness, build.elf, mcp3208=build.adc == "mcp3208", eeprom=eeprom)
        boards.append(board)
        return board

    yield start
    for board in boards:
        board.close()


def pytest_terminal_summary(terminalreporter) -> None:
    for line in _SIZES:
        terminalreporter.write_line(line)
