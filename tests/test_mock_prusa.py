"""The mock Marlin's Prusa mode (``prusa=1``): every reply Prusa's PrusaLink asks for, in the formats
its own regular expressions parse (copied here from PrusaLink 0.8.1, ``regular_expressions.py``),
each followed by its ``ok``; and the mock without ``prusa=1`` unchanged."""

from __future__ import annotations

import re

import freeshell_fab.hardware_mocks  # noqa: F401 - registers mock://
import pytest
import serial
from freeshell_fab.hardware_mocks.marlin import checksum

# PrusaLink 0.8.1's patterns for the answers it waits for
FW = re.compile(r"^(?P<version>\d+\.\d+\.\d+-.*)$")
PRINTER_TYPE = re.compile(r"^(?P<code>\d{3,5})$")
NOZZLE = re.compile(r"^(?P<size>\d\.\d+)$")
VALID_SN = re.compile(r"^(?P<sn>^CZPX\d{4}X\d{3}X.\d{5})$")
PERCENT = re.compile(r"^(?P<percent>\d{0,3})%$")
PRINT_INFO = re.compile(r"^(?P<mode>(SILENT)|(NORMAL)) MODE: Percent done: (?P<progress>-?\d+); "
                        r"[pP]rint time remaining in mins: (?P<remaining>-?\d+); Change in mins: (?P<change_in>-?\d+)")
M27 = re.compile(r"^(?P<sdn_lfn>/.*\..*)|(?P<no_print>Not SD printing)|(?P<serial_paused>Print saved)|"
                 r"(?P<sd_paused>SD print paused)|(?P<byte_pos>SD printing byte (?P<current>\d+)/(?P<sum>\d+))|"
                 r"(?P<printing_time>(?P<hours>\d+):(?P<minutes>\d{2}))$")
MBL = re.compile(r"^(?P<no_mbl>Mesh bed leveling not active.)|(Num X,Y: (?P<num_x>\d+),(?P<num_y>\d+))|"
                 r"(?P<mbl_row>([ ]*-?\d+\.\d+)+)$")
D3_OUTPUT = re.compile(r"^(?P<address>\w{2,}) {2}(?P<data>([0-9a-fA-F]{2} ?)+)$")
SD_PRESENT = re.compile(r"^(?P<ok>echo:SD card ok)|(?P<fail>(echo:SD init fail)|(Error:volume\.init failed)|"
                        r"(Error:openRoot failed))$")
TEMPERATURE = re.compile(r"^T:(?P<ntemp>-?\d+\.\d+) /(?P<set_ntemp>-?\d+\.\d+) B:(?P<btemp>-?\d+\.\d+) "
                         r"/(?P<set_btemp>-?\d+\.\d+) T0:(-?\d+\.\d+) /(-?\d+\.\d+) @:(?P<tpwm>-?\d+) "
                         r"B@:(?P<bpwm>-?\d+) P:(?P<ptemp>-?\d+\.\d+)( A:(?P<atemp>-?\d+\.\d+))?$")
POSITION = re.compile(r"^X:(?P<x>-?\d+\.\d+) Y:(?P<y>-?\d+\.\d+) Z:(?P<z>-?\d+\.\d+) E:(?P<e>-?\d+\.\d+) "
                      r"Count X: (?P<count_x>-?\d+\.\d+) Y:(?P<count_y>-?\d+\.\d+) Z:(?P<count_z>-?\d+\.\d+) "
                      r"E:(?P<count_e>-?\d+\.\d+)$")
FAN = re.compile(r"E0:(?P<hotend_rpm>\d+) RPM PRN1:(?P<print_rpm>\d+) RPM E0@:(?P<hotend_power>\d+) "
                 r"PRN1@:(?P<print_power>\d+)")
HEATING_HOTEND = re.compile(r"^T:(?P<ntemp>\d+\.\d+) E:([?]|\d+) W:([?]|\d+)$")
HEATING_BED = re.compile(r"^T:(?P<ntemp>\d+\.\d+) E:\d+ B:(?P<btemp>\d+\.\d+)$")
LFN_BEGIN_END = re.compile(r"^(?P<begin>Begin file list)|(?P<end>End file list)$")


def prusa_port(query: str = ""):
    port = serial.serial_for_url(f"mock://?prusa=1&start=0&{query}", timeout=2)
    return port, port.device


def ask(port, command: str) -> list[str]:
    """Send one plain command; every line up to and including its ok."""
    port.write(command.encode() + b"\n")
    lines = []
    while not lines or not lines[-1].startswith("ok"):
        line = port.readline()
        assert line, f"{command}: no ok after {lines}"
        lines.append(line.decode().rstrip("\n"))
    return lines


@pytest.mark.parametrize("command, pattern, value", [
    ("PRUSA Fir", FW, "3.14.1-8237"),
    ("M862.2 Q", PRINTER_TYPE, "302"),
    ("M862.1 Q", NOZZLE, "0.40"),
    ("PRUSA SN", VALID_SN, "CZPX4720X004XC12345"),
    ("M27 P", M27, "Not SD printing"),
    ("M220", PERCENT, "100%"),
    ("M221", PERCENT, "100%"),
    ("M21", SD_PRESENT, "echo:SD card ok"),
])
def test_each_query_gets_its_answer_line_then_ok(command, pattern, value):
    port, _ = prusa_port()
    answer, ok = ask(port, command)
    assert (answer, ok) == (value, "ok") and pattern.match(answer)


def test_version_is_one_prusalink_supports_and_m115_names_it():
    port, _ = prusa_port()
    major, minor, patch = (int(v) for v in ask(port, "PRUSA Fir")[0].split("-")[0].split("."))
    assert (major, minor, patch) >= (3, 14, 0)  # PrusaLink's SUPPORTED_FIRMWARE
    assert ask(port, "M115")[0].startswith("FIRMWARE_NAME:Prusa-Firmware 3.14.1-8237 ")


def test_m73_reports_both_modes_and_takes_the_slicers_values():
    port, _ = prusa_port()
    normal, silent, ok = ask(port, "M73")
    assert PRINT_INFO.match(normal).group("mode") == "NORMAL" and PRINT_INFO.match(silent).group("mode") == "SILENT"
    normal, silent, _ = ask(port, "M73 P25 R40 C5 Q24 S44 D6")
    assert PRINT_INFO.match(normal).group("progress", "remaining", "change_in") == ("25", "40", "5")
    assert PRINT_INFO.match(silent).group("progress", "remaining", "change_in") == ("24", "44", "6")


def test_m420_mesh_after_g80_and_an_empty_sd_listing():
    port, _ = prusa_port()
    assert MBL.match(ask(port, "M420")[0]).group("no_mbl")
    ask(port, "G28")
    ask(port, "G80")
    lines = ask(port, "M420")[:-1]
    header = MBL.match(lines[0])
    shape = int(header.group("num_x")), int(header.group("num_y"))
    values = [float(v) for row in lines[1:] for v in MBL.match(row).group("mbl_row").split()]
    assert len(values) == shape[0] * shape[1] == 49
    listing = ask(port, "M20 LT")
    assert [bool(LFN_BEGIN_END.match(line)) for line in listing[:-1]] == [True, True]


def test_d3_reads_the_eeprom_as_the_firmware_prints_it_and_writes_the_job_id():
    port, device = prusa_port()
    line, ok = ask(port, "D3 Ax0D05 C4")  # the job id, as PrusaLink reads it
    assert D3_OUTPUT.match(line) and line == "0d05  00 00 00 00" and ok == "ok"
    assert ask(port, "D3 Ax0D05 X0000002a") == ["0d05  00 00 00 2a", "ok"]  # PrusaLink's job id write
    assert int(D3_OUTPUT.match(ask(port, "D3 AxD05 C4")[0]).group("data").replace(" ", ""), 16) == 42
    assert device.prusa.job_id == 42
    sheets = ask(port, "D3 Ax0D49 C88")[:-1]  # 88 bytes: 16 per line, each line at its own address
    assert [line[:4] for line in sheets] == ["0d49", "0d59", "0d69", "0d79", "0d89", "0d99"]
    data = bytes.fromhex("".join(D3_OUTPUT.match(line).group("data").replace(" ", "") for line in sheets))
    assert len(data) == 88 and data[:7] == b"Smooth1"
    for read in ("D3 Ax0DA1 C1", "D3 AxFFF C1", "D3 AxFBB C1", "D3 AxFF1 C4", "D3 AxFED C4"):
        assert D3_OUTPUT.match(ask(port, read)[0]), read


def test_autoreport_m155_c7_temperatures_fans_position_in_prusas_format():
    port, device = prusa_port()
    assert ask(port, "M155 S2 C7") == ["ok"]
    report = [port.readline().decode().rstrip("\n") for _ in range(3)]
    assert TEMPERATURE.match(report[0]) and FAN.match(report[1]) and POSITION.match(report[2])
    assert device.now == pytest.approx(2.0)  # every S seconds of the simulated clock
    assert ask(port, "M155 S2 C1") == ["ok"]
    assert TEMPERATURE.match(port.readline().decode().rstrip("\n"))
    assert TEMPERATURE.match(port.readline().decode().rstrip("\n"))  # temperatures only now
    assert ask(port, "M105")[-1].startswith("ok T:")


def test_heating_waits_print_prusas_heating_lines():
    port, _ = prusa_port()
    port.write(b"M109 S60\n")
    line = port.readline().decode().rstrip("\n")
    assert HEATING_HOTEND.match(line), line
    while not line.startswith("ok"):
        line = port.readline().decode().rstrip("\n")
    port.write(b"M190 S40\n")
    line = port.readline().decode().rstrip("\n")
    assert HEATING_BED.match(line), line


def test_pause_waits_for_the_moves_then_resume_and_stop_say_so():
    port, device = prusa_port()
    for command in ("G28", "G1 X100 F600"):  # 10 s of moves
        ask(port, command)
    t0 = device.now
    *waiting, ok = ask(port, "M601")  # busy while the moves end; the firmware says ok, then pauses
    assert ok == "ok" and set(waiting) <= {"echo:busy: processing"}
    assert port.readline() == b"// action:paused\n"
    assert device.now >= t0 + 9.0  # after the move had ended
    assert ask(port, "M27 P") == ["Print saved", "ok"]
    assert ask(port, "M602") == ["// action:resumed", "ok"]
    assert ask(port, "M27 P") == ["Not SD printing", "ok"]
    ask(port, "M104 S200")
    assert ask(port, "M603") == ["// action:cancel", "ok"]
    assert device.hotend.target == 0
    assert [text for _, text in device.journal][-3:] == ["M27 P", "M104 S200", "M603"]


def test_numbered_lines_and_host_commands_the_mock_takes_silently():
    port, device = prusa_port()
    payload = b"N1 G1 X5 F3000 "  # PrusaLink puts a space before the checksum
    port.write(payload + f"*{checksum(payload)}\n".encode())
    assert port.readline() == b"ok\n"
    for command in ('M79 S"PL"', "M552 P127.0.0.1", "M72 S0", "M862.3 P \"MK3S\"", "M862.1 P0.4", "M117 Hello"):
        assert ask(port, command) == ["ok"], command
    assert device.journal[0] == (1, "G1 X5 F3000") and device.unknown == []


def test_without_prusa_mode_the_prusa_queries_are_unknown_as_before():
    port = serial.serial_for_url("mock://?start=0", timeout=2)
    assert ask(port, "PRUSA Fir") == ['echo:Unknown command: "PRUSA Fir"', "ok"]
    assert ask(port, "M862.2 Q") == ['echo:Unknown command: "M862.2 Q"', "ok"]
    assert ask(port, "M105")[0].startswith("ok T:") and "T0:" not in ask(port, "M105")[0]
    assert port.device.prusa is None


def test_prusa_option_must_be_a_flag():
    with pytest.raises(ValueError, match="prusa"):
        serial.serial_for_url("mock://?prusa=yes please")
