"""The simulated Marlin, driven byte by byte through its pyserial URL: protocol checks and error
strings in Marlin's order, queue and RX buffer, heaters, clock, capabilities, faults, registry."""

from __future__ import annotations

import freeshell_fab.hardware_mocks  # noqa: F401 - registers mock://
import pytest
import serial
from freeshell_fab.hardware_mocks.marlin import (
    DEVICES,
    MSG_BUSY,
    MarlinConfig,
    MarlinDevice,
    checksum,
    device_for,
    forget,
)


def framed(n: int, command: str, bad: bool = False) -> bytes:
    payload = f"N{n} {command}".encode()
    return payload + f"*{(checksum(payload) + bad) % 256}\n".encode()


def open_port(query: str = "", timeout: float = 1.0):
    port = serial.serial_for_url(f"mock://?start=0&{query}", timeout=timeout)
    return port, port.device


def lines(port, count: int) -> list[str]:
    return [port.readline().decode().rstrip("\n") for _ in range(count)]


def test_start_banner_on_connect():
    port = serial.serial_for_url("mock://", timeout=1)
    assert port.readline() == b"start\n"


def test_sequence_is_checked_before_the_checksum_with_marlins_strings():
    port, _ = open_port()
    port.write(framed(5, "M105", bad=True))  # wrong number AND wrong checksum: the number is reported
    assert lines(port, 3) == ["Error:Line Number is not Last Line Number+1, Last Line: 0", "Resend: 1", "ok"]
    port.write(framed(1, "M105", bad=True))
    assert lines(port, 3) == ["Error:checksum mismatch, Last Line: 0", "Resend: 1", "ok"]
    port.write(b"N1 M105\n")
    assert lines(port, 3) == ["Error:No Checksum with line number, Last Line: 0", "Resend: 1", "ok"]
    port.write(b"M105*12\n")  # Marlin 1.1 refuses a checksum without a line number
    assert lines(port, 3) == ["Error:No Line Number with checksum, Last Line: 0", "Resend: 1", "ok"]
    port.write(framed(1, "M105"))
    assert lines(port, 1)[0].startswith("ok T:")


def test_marlin_2_style_sends_no_ok_after_resend():
    port, device = open_port("style=2.0")
    port.write(framed(1, "M105", bad=True))
    assert lines(port, 2) == ["Error:checksum mismatch, Last Line: 0", "Resend: 1"]
    assert port.readline() == b""
    port.write(b"M105*12\n")  # 2.0.x runs a line with a checksum but no number as it is
    assert lines(port, 1)[0].startswith("ok T:")


def test_error_drains_the_rx_buffer():
    port, device = open_port()
    port.write(framed(1, "G90", bad=True) + framed(2, "G91"))
    assert lines(port, 3) == ["Error:checksum mismatch, Last Line: 0", "Resend: 1", "ok"]
    assert port.readline() == b""  # line 2 was thrown away with the RX buffer
    assert device.journal == []


def test_duplicate_of_the_last_line_dropped_when_switched_on():
    port, device = open_port("drop_duplicate=1")
    port.write(framed(1, "G90"))
    assert lines(port, 1) == ["ok"]
    port.write(framed(1, "G90"))
    assert port.readline() == b""
    plain, _ = open_port()
    plain.write(framed(1, "G90") + framed(1, "G90"))  # both read before the first runs, as Marlin does
    assert lines(plain, 4) == ["Error:Line Number is not Last Line Number+1, Last Line: 1", "Resend: 2", "ok", "ok"]
    assert device.journal == [(1, "G90")]


def test_m110_sets_the_counter_negative_included():
    port, device = open_port()
    port.write(framed(-1, "M110 N-1"))
    assert lines(port, 1) == ["ok"]
    port.write(framed(0, "G90"))
    assert lines(port, 1) == ["ok"]
    port.write(framed(100, "M110 N100"))
    port.write(framed(101, "G91"))
    assert lines(port, 2) == ["ok", "ok"]
    assert device.journal == [(-1, "M110 N-1"), (0, "G90"), (100, "M110 N100"), (101, "G91")]
    assert device.last_n == 101


def test_advanced_ok_reports_line_planner_and_queue():
    port, device = open_port("advanced_ok=1")
    port.write(framed(1, "G90"))
    assert lines(port, 1) == ["ok N1 P16 B3"]
    # A homing command holds the queue: the following lines wait in it, B counts down.
    port.write(framed(2, "G28") + framed(3, "G1 X10 F6000") + framed(4, "G1 X20") + framed(5, "G1 X30"))
    replies = [r for r in lines(port, 12) if r.startswith("ok")]
    assert replies[0] == "ok N5 P16 B0"  # G28 done while 3, 4, 5 were queued behind it
    assert replies[1:] == ["ok N5 P15 B1", "ok N5 P14 B2", "ok N5 P13 B3"]


def test_bounded_rx_buffer_accepts_partial_writes():
    port, device = open_port("rx=128")
    port.write(framed(1, "G4 S10"))  # the queue runs a 10 s dwell
    blob = b"".join(framed(n, "G1 X1 F600") for n in range(2, 40))
    taken = port.write(blob)
    assert 0 < taken < len(blob)
    # 3 lines fit in the queue behind the dwell, at most 128 bytes wait in RX: the rest is refused.
    assert taken <= 3 * len(framed(2, "G1 X1 F600")) + 128


def test_m105_m155_autoreport_and_m109_heating_on_the_simulated_clock():
    port, device = open_port("busy=2", timeout=30)
    port.write(b"M105\n")
    assert lines(port, 1) == ["ok T:25.00 /0.00 B:25.00 /0.00 @:0 B@:0"]
    port.write(b"M155 S1\n")
    assert lines(port, 1) == ["ok"]
    t0 = port.clock()
    reports = lines(port, 3)
    assert all(r.startswith(" T:25.00") for r in reports)
    assert port.clock() - t0 == pytest.approx(3.0)
    port.write(b"M155 S0\n")
    assert lines(port, 1) == ["ok"]
    port.write(b"M109 S85\n")  # 60 C at 3 C/s: 20 s of heating
    seen = []
    start = port.clock()
    while not (seen and seen[-1] == "ok"):
        seen.append(port.readline().decode().rstrip("\n"))
    assert port.clock() - start == pytest.approx(20.0)
    assert seen.count("echo:busy: processing") == 9  # every 2 s until 20 s
    temps = [s for s in seen if s.startswith("T:")]
    assert len(temps) == 19 and temps[0].startswith("T:28.00 /85.00")
    assert device.hotend.temp(port.clock()) == pytest.approx(85.0)


def test_m113_changes_the_keepalive_interval():
    port, _ = open_port(timeout=30)
    port.write(b"M113 S5\nG4 S12\n")
    seen = [port.readline().decode().strip() for _ in range(4)]
    assert seen == ["ok", "echo:busy: processing", "echo:busy: processing", "ok"]


def test_moves_take_distance_over_feedrate_and_m400_m114_report_them():
    port, device = open_port(timeout=100)
    port.write(b"G1 X30 Y40 F600\n")  # 50 mm at 10 mm/s
    assert lines(port, 1) == ["ok"] and port.clock() == 0.0  # planned, not yet moved
    port.write(b"M400\n")
    assert lines(port, 3) == ["echo:busy: processing", "echo:busy: processing", "ok"]  # at 2 s and 4 s
    assert port.clock() == pytest.approx(5.0)
    port.write(b"M114\n")
    assert lines(port, 2) == ["X:30.00 Y:40.00 Z:0.00 E:0.00 Count X:2400 Y:3200 Z:0", "ok"]


def test_three_hour_print_streams_in_simulated_time():
    port, device = open_port(timeout=100)
    for i in range(540):  # 540 moves of 200 mm at 10 mm/s: 3 hours
        port.write(f"G1 X{200 * ((i + 1) % 2) + 10} F600\n".encode())
        while port.readline() != b"ok\n":
            pass
    port.write(b"M400\n")
    while port.readline() != b"ok\n":
        pass
    assert port.clock() == pytest.approx(3 * 3600 + 1.0, abs=1.0)  # plus the first 10 mm


def test_simulated_baud_rate_makes_bytes_take_time():
    port, device = open_port("baud=115200")
    line = b"G1 X1 F600 ; " + b"x" * 80 + b"\n"  # 94 bytes: 8.16 ms at 11520 bytes/s
    port.write(line)
    assert lines(port, 1) == ["ok"]
    assert port.clock() == pytest.approx((len(line) + 3) * 10 / 115200)


def test_m115_capabilities_are_configurable():
    port, _ = open_port("caps=AUTOREPORT_TEMP:0,PROMPT_SUPPORT:1")
    port.write(b"M115\n")
    replies = []
    while not replies or replies[-1] != "ok":
        replies.append(port.readline().decode().rstrip("\n"))
    assert replies[0].startswith("FIRMWARE_NAME:Marlin")
    assert "Cap:AUTOREPORT_TEMP:0" in replies and "Cap:PROMPT_SUPPORT:1" in replies and "Cap:EMERGENCY_PARSER:1" in replies
    port.write(b"M155 S2\n")  # no auto-report in this firmware
    assert lines(port, 2) == ['echo:Unknown command: "M155 S2"', "ok"]


def test_m112_halts_and_m108_breaks_a_heating_wait_as_soon_as_it_arrives():
    port, device = open_port(timeout=5)
    port.write(b"M109 S200\n")
    assert port.readline().startswith(b"T:")
    port.write(b"M108\n")  # the emergency parser acts while M109 blocks the queue
    replies = lines(port, 2)
    assert replies == ["ok", "ok"]  # M109 ended, then M108 itself
    t0 = port.clock()
    port.write(b"G4 S100\nM112\n")  # M112 acts on arrival, not after the 100 s dwell
    assert lines(port, 1) == ["Error:Printer halted. kill() called!"] and port.clock() == t0
    port.write(b"M105\n")
    assert port.readline() == b"" and device.halted


def test_m999_requests_a_resend_and_unknown_commands_are_echoed():
    port, device = open_port()
    port.write(framed(1, "G90") + b"M999\n")
    assert lines(port, 3) == ["ok", "Resend: 2", "ok"]
    port.write(b"G999 X1\n")
    assert lines(port, 2) == ['echo:Unknown command: "G999 X1"', "ok"]


def test_soft_endstops_and_cold_extrusion_prevention():
    port, device = open_port("bed=200x200x100", timeout=100)
    port.write(b"G1 X250 Y-5 F6000\n")
    assert lines(port, 2) == ["Error:Move out of range: X250.00 Y-5.00", "ok"]
    assert device.position["X"] == 200.0 and device.position["Y"] == 0.0
    port.write(b"G1 X10 E5 F600\n")
    assert lines(port, 2) == ["echo: cold extrusion prevented", "ok"]
    port.write(b"M302 S0\nG1 X20 E10\n")
    assert lines(port, 2) == ["ok", "ok"]


@pytest.mark.parametrize("kind, expected", [
    ("corrupt", "Error:"),
    ("resend_no_ok", "Error:checksum mismatch, Last Line: 1"),
    ("garbage", None),
])
def test_faults_by_line_number(kind, expected):
    port, device = open_port(f"fault_at=2:{kind}&seed=1")
    port.write(framed(1, "G90"))
    assert lines(port, 1) == ["ok"]
    port.write(framed(2, "G91"))
    first = port.readline().decode("latin-1").rstrip("\n")
    if kind == "garbage":
        assert first.encode("latin-1")[0] >= 0x80 and lines(port, 1) == ["ok"]
    else:
        assert first.startswith(expected) and lines(port, 1) == ["Resend: 2"]
        if kind == "resend_no_ok":
            assert port.readline() == b""  # the ok after Resend is missing
    assert device.faults.counts[kind] == 1


def test_drop_line_drop_ok_silent_disconnect_and_reset_faults():
    port, device = open_port("fault_at=1:drop_line,2:drop_ok,3:silent,4:reset,5:disconnect&silent=8", timeout=1)
    port.write(framed(1, "G90"))
    assert port.readline() == b"" and device.last_n == 0  # lost on the wire
    port.write(framed(1, "G90") + framed(2, "G91"))
    assert lines(port, 1) == ["ok"] and port.readline() == b"" and device.last_n == 2
    port.write(framed(3, "G90"))
    t0 = port.clock()
    port.timeout = 10
    assert lines(port, 1) == ["ok"] and port.clock() - t0 == pytest.approx(8.0)
    port.write(framed(4, "G91"))
    assert lines(port, 1) == ["start"] and device.last_n == 0 and device.resets == 1
    lines(port, 2)  # the boot messages
    port.write(framed(1, "G90") + framed(2, "G90") + framed(3, "G90") + framed(4, "G90"))
    lines(port, 4)
    with pytest.raises(serial.SerialException):
        port.write(framed(5, "G90"))
        port.readline()
    assert [n for n, _ in device.journal] == [1, 2, 3, 1, 2, 3, 4]


def test_rate_faults_are_seeded_and_target_numbered_lines_only():
    a, b = MarlinDevice(MarlinConfig(fault_rate=0.5, seed=7)), MarlinDevice(MarlinConfig(fault_rate=0.5, seed=7))
    assert [a.faults.plan.fault_for(n) for n in range(50)] == [b.faults.plan.fault_for(n) for n in range(50)]
    port, device = open_port("faults=1&kinds=drop_line")
    port.write(b"G90\nG91\n")
    assert lines(port, 2) == ["ok", "ok"]


def test_bad_options_and_registry():
    with pytest.raises(ValueError, match="mock option bogus='1': unknown option"):
        serial.serial_for_url("mock://?bogus=1")
    with pytest.raises(ValueError, match="unknown fault kind 'melt'"):
        serial.serial_for_url("mock://?fault_at=3:melt")
    with pytest.raises(ValueError, match="mock option advanced_ok='maybe'"):
        serial.serial_for_url("mock://?advanced_ok=maybe")
    port = serial.serial_for_url("mock://?name=registry-test&start=0", timeout=1)
    port.write(b"G90\n")
    port.readline()
    port.close()
    assert device_for("mock://?name=registry-test") is device_for(port) is DEVICES["registry-test"]
    assert device_for("mock://?name=registry-test").journal == [(None, "G90")]
    again = serial.serial_for_url("mock://?name=registry-test", timeout=1)  # reconnect: same device
    assert again.device is port.device
    forget("registry-test")
    with pytest.raises(KeyError, match="no mock printer registered"):
        device_for("mock://?name=registry-test")


def test_stuck_fault_discards_every_line_but_keeps_saying_wait():
    port, device = open_port("name=stuck1&fault_at=2:stuck", timeout=1.5)
    port.write(framed(1, "G90"))
    assert port.readline() == b"ok\n"
    port.write(framed(2, "G91") + framed(3, "M105") + b"M105\n" + framed(9, "M105"))  # probe included
    t0 = device.now
    # No ok, no error, no resend: only "wait", once a simulated second (wait=0 would mean never).
    assert lines(port, 3) == ["wait", "wait", "wait"]
    assert 2.0 <= device.now - t0 <= 3.1
    assert device.journal == [(1, "G90")] and device.faults.counts["stuck"] == 1
    forget("stuck1")


def test_drop_bytes_loses_bytes_the_checks_catch_and_a_lost_newline_merges_two_lines():
    from freeshell_fab.hardware_mocks.faults import FaultPlan, _passes_undetected

    plan = FaultPlan(seed=5)
    for n in range(1, 3000):
        line = framed(n, f"G1 X{n % 200}.{n % 7}5 Y{(n * 7) % 200}.0 E{n * 0.02:.4f} F6000")
        lost = plan.drop_bytes(line)
        assert 1 <= len(line) - len(lost) <= 3 and lost.startswith(f"N{n} ".encode()[:len(f"N{n}")])
        assert not _passes_undetected(lost, line)
    port, device = open_port("fault_at=2:drop_bytes&seed=2")
    port.write(framed(1, "G90"))
    assert lines(port, 1) == ["ok"]
    port.write(framed(2, "G91") + framed(3, "G90"))  # the loss merges 2 with 3 here, or breaks 2 alone
    replies = lines(port, 2)
    assert replies[0].startswith("Error:") and replies[1] == "Resend: 2" and device.journal == [(1, "G90")]


def test_busy_fault_holds_the_command_with_busy_messages():
    port, device = open_port("fault_at=2:busy&hold=6&busy=2", timeout=10)
    port.write(framed(1, "G90") + framed(2, "G91"))
    t0 = device.now
    assert lines(port, 4) == ["ok", MSG_BUSY, MSG_BUSY, "ok"]
    assert device.now - t0 == pytest.approx(6.0) and device.journal == [(1, "G90"), (2, "G91")]


def test_drift_fault_moves_the_counter_past_the_lines_sent_until_m110():
    port, device = open_port("fault_at=3:drift&drift=2", timeout=1)
    port.write(framed(1, "G90") + framed(2, "G90"))
    lines(port, 2)
    port.write(framed(3, "G91"))
    assert lines(port, 3) == ["Error:Line Number is not Last Line Number+1, Last Line: 4", "Resend: 5", "ok"]
    port.write(framed(3, "G91"))  # still refused: the counter is off
    assert lines(port, 3)[1:] == ["Resend: 5", "ok"]
    port.write(framed(2, "M110 N2") + framed(3, "G91"))
    assert lines(port, 2) == ["ok", "ok"] and port.readline() == b""
    assert device.journal[-2:] == [(2, "M110 N2"), (3, "G91")]


def test_unknown_commands_are_answered_but_not_journaled():
    port, device = open_port()
    port.write(b"14\nG90\n")
    assert lines(port, 3) == ['echo:Unknown command: "14"', "ok", "ok"]
    assert device.journal == [(None, "G90")] and device.unknown == ["14"]


def test_chatter_floor_spaces_periodic_messages_on_a_fast_clock():
    port, device = open_port("wait=1", timeout=100)
    device.chatter_floor_s = 10.0
    t0 = device.now
    assert lines(port, 3) == ["wait", "wait", "wait"] and device.now - t0 == pytest.approx(21.0, abs=1.0)


def test_rate_faults_spare_the_lines_before_a_planted_fault():
    from freeshell_fab.hardware_mocks.faults import PLANTED_MARGIN, FaultPlan

    plan = FaultPlan(rate=1.0, seed=1, at={100: "reset"})
    hits = {n: plan.fault_for(n) for n in range(80, 101)}
    assert all(hits[n] is None for n in range(100 - PLANTED_MARGIN, 100)) and hits[100] == "reset"
    assert all(hits[n] is not None for n in range(80, 100 - PLANTED_MARGIN))
