"""Kinect v2 protocol: command bytes, response parsers on real dumps, the transaction."""

from __future__ import annotations

import struct

import numpy as np
import pytest

from legmocap.capture.kinect2 import protocol as P
from legmocap.capture.kinect2.fake import FakeKinect
from legmocap.capture.kinect2.transport import UsbTimeoutError

# --------------------------------------------------------------------------- command bytes


def words(data: bytes) -> tuple[int, ...]:
    return struct.unpack(f"<{len(data) // 4}I", data)


def test_command_layout_matches_command_h():
    # magic, sequence, max_response_length, command, reserved0, params (command.h:61-152)
    assert P.read_firmware_versions(0).to_bytes() == bytes.fromhex(
        "0920020600000000000200000200000000000000"
    )
    assert len(P.init_streams(3).to_bytes()) == 20
    assert words(P.read_serial(5).to_bytes()) == (0x06022009, 5, 0x80, 0x22, 0, 1)
    assert words(P.read_p0_tables(6).to_bytes()) == (0x06022009, 6, 0x1C0000, 0x22, 0, 2)
    assert words(P.read_depth_params(7).to_bytes())[-1] == 3
    assert words(P.read_color_params(8).to_bytes())[-1] == 4
    assert words(P.read_status(9).to_bytes()) == (0x06022009, 9, 4, 0x16, 0, 0x090000)
    assert words(P.set_streaming(1, True).to_bytes()) == (0x06022009, 1, 0, 0x2B, 0, 1)
    assert words(P.set_streaming(1, False).to_bytes())[-1] == 0
    mode = P.set_mode(2, True, 0x00640064).to_bytes()
    assert len(mode) == 36
    assert words(mode) == (0x06022009, 2, 0, 0x4B, 0, 1, 0x00640064, 0, 0)
    assert words(P.set_mode(2, False).to_bytes())[5:] == (0, 0, 0, 0)
    assert words(P.stop_command(4).to_bytes()) == (0x06022009, 4, 0, 0x0A, 0)
    assert words(P.read_hardware_info(0).to_bytes())[2] == 0x5C


def test_command_round_trip_and_min_lengths():
    cmd = P.read_p0_tables(11)
    back = P.Command.from_bytes(cmd.to_bytes())
    assert (back.command_id, back.sequence, back.params) == (0x22, 11, (2,))
    assert cmd.min_length == 1_302_572
    assert P.read_depth_params(0).min_length == 92
    assert P.read_color_params(0).min_length == 12_981
    assert P.read_firmware_versions(0).min_length == 0x200
    with pytest.raises(P.ProtocolError):
        P.Command.from_bytes(bytes(20))


def test_usb3_control_requests():
    assert P.set_isoch_delay() == P.UsbControlRequest("SET_ISOCH_DELAY", 0, 0x31, 40, 0)
    assert P.set_sel().data == bytes([0x55, 0, 0x55, 0, 0, 0])
    assert (P.set_u1_enable().value, P.set_u2_enable().value) == (48, 49)
    assert P.set_function_suspend(True).index == 0x0300
    assert P.set_function_suspend(False).index == 0x0000
    assert P.set_function_suspend(True).request_type == 0x01


# --------------------------------------------------------------------------- responses

# READ_HARDWARE_INFO (0x14) answers quoted verbatim in libfreenect2 issues:
# https://github.com/OpenKinect/libfreenect2/issues/237 (Protonect log, 2015-05-20)
ISSUE_237_HW = """
00 00 12 00 00 00 00 00 01 00 00 00 43 c1 1f 41
00 00 00 00 00 00 00 00 00 00 00 00 00 00 00 00
0a 21 33 55 c2 00 17 20 00 08 00 00 10 00 00 00
00 01 00 00 00 10 00 00 00 00 80 00 01 00 00 00
31 33 00 00 00 02 0e 04 47 4b 50 32 31 30 2e 31
58 00 00 00 00 00 00 00 07 00 00 00
"""
# https://github.com/OpenKinect/libfreenect2/issues/243 (SimpleViewer log, 2015-07-08)
ISSUE_243_HW = """
03 00 12 00 00 00 00 00 01 00 00 00 43 c1 1f 41
00 00 00 00 00 00 00 00 00 00 00 00 00 00 00 00
0a 21 33 55 c2 00 17 20 00 08 00 00 10 00 00 00
00 01 00 00 00 10 00 00 00 00 80 00 01 00 00 00
31 33 00 00 00 05 0f 10 47 4d 46 36 33 31 2e 31
58 00 00 00 00 00 00 00 00 00 00 00
"""


def hexdump(text: str) -> bytes:
    return bytes.fromhex(text.replace("\n", " "))


def test_hardware_info_dumps_from_issues():
    a, b = hexdump(ISSUE_237_HW), hexdump(ISSUE_243_HW)
    assert len(a) == len(b) == 0x5C  # the exact length the command asks for
    assert P.parse_hardware_info(a) == "GKP210.1X"
    assert P.parse_hardware_info(b) == "GMF631.1X"


def test_status_dumps_from_issues():
    # "4 bytes of raw data 0x0000: 01 26 00 00" (issue #237) and "03 26 00 00"
    # (code-iai/iai_kinect2 issue #104): bit 0 = ready
    assert P.parse_status(bytes.fromhex("01260000")) & 1 == 1
    assert P.parse_status(bytes.fromhex("03260000")) == 0x2603
    with pytest.raises(P.ProtocolError):
        P.parse_status(b"\x01")


def test_firmware_and_serial_layouts():
    # No raw firmware/serial dump is public; the strings printed by Protonect are
    # ("device serial: 031084540347", issue #237; "device firmware: 2.3.3913.0",
    # code-iai/iai_kinect2 issue #4), built here with response.h's layouts.
    from legmocap.capture.kinect2.fake import firmware_response, serial_response

    fw = P.parse_firmware_versions(firmware_response((2, 3, 3913, 0)))
    assert len(fw.versions) == 7
    assert fw.main == "2.3.3913.0"
    assert P.parse_firmware_versions(bytes(32)).main == ""
    assert P.parse_serial(serial_response("031084540347")) == "031084540347"
    assert P.parse_serial(b"5\x000\x001\x00\x00\x009\x00") == "501"


def test_depth_params_values_printed_in_issues():
    # "fx 365.861, fy 365.861, cx 254.502, cy 205.253 / k1 0.0964056, k2 -0.275756,
    # p1 0, p2 0, k3 0.0921489" (libfreenect2 issue #248), packed in response.h order
    # fx, fy, unknown0, cx, cy, k1, k2, p1, p2, k3, unknown1[13]
    raw = struct.pack(
        "<23f",
        365.861,
        365.861,
        0,
        254.502,
        205.253,
        0.0964056,
        -0.275756,
        0,
        0,
        0.0921489,
        *([0.0] * 13),
    )
    p = P.parse_depth_params(raw)
    assert p.fx == pytest.approx(365.861) and p.cy == pytest.approx(205.253)
    assert p.k2 == pytest.approx(-0.275756) and p.k3 == pytest.approx(0.0921489)
    assert P.parse_depth_params(P.encode_depth_params(p)) == p
    with pytest.raises(P.ProtocolError):
        P.parse_depth_params(raw[:40])
    with pytest.raises(P.ProtocolError):
        P.parse_depth_params(bytes(92))  # all zero: implausible


def test_p0_tables_layout(rng):
    tables = rng.integers(0, 65535, size=(3, 424, 512)).astype(np.uint16)
    data = P.encode_p0_tables(tables)
    assert len(data) == 1_302_572
    # tables at byte offsets 34, 434,214 and 868,394 (response.h)
    assert struct.unpack_from("<H", data, 34)[0] == tables[0, 0, 0]
    assert struct.unpack_from("<H", data, 434_214)[0] == tables[1, 0, 0]
    assert struct.unpack_from("<H", data, 868_394 + 2 * 511)[0] == tables[2, 0, 511]
    parsed = P.parse_p0_tables(data + bytes(100))  # trailing data is allowed
    np.testing.assert_array_equal(parsed.tables, tables)
    with pytest.raises(P.ProtocolError):
        P.parse_p0_tables(data[:-1])


def test_color_params_layout():
    from legmocap.capture.kinect2.fake import color_params_response

    c = P.parse_color_params(color_params_response(1081.372, 959.5, 539.5))
    assert c.table_id == 1
    assert (c.fx, c.cx, c.cy) == pytest.approx((1081.372, 959.5, 539.5))
    assert len(c.mx) == len(c.my) == 10
    with pytest.raises(P.ProtocolError):
        P.parse_color_params(bytes(100))


# --------------------------------------------------------------------------- transaction


def test_transaction_sequence_numbers_count_from_zero():
    dev = FakeKinect()
    ch = P.CommandChannel(dev)
    assert len(ch.execute(P.read_firmware_versions)) == 0x200
    assert ch.execute(P.init_streams) == b""
    assert P.parse_serial(ch.execute(P.read_serial)) == "031084540347"
    sent = [P.Command.from_bytes(P.read_status(0).to_bytes()).sequence]
    assert sent == [0]
    assert [e[0] for e in dev.log] == ["cmd", "cmd", "cmd"]
    assert ch.next_sequence() == 3


def test_transaction_premature_completion_is_an_error():
    dev = FakeKinect(premature={P.CMD_READ_FIRMWARE_VERSIONS})
    with pytest.raises(P.ProtocolError, match="premature"):
        P.CommandChannel(dev).execute(P.read_firmware_versions)


def test_transaction_wrong_sequence_is_an_error():
    dev = FakeKinect(wrong_sequence={P.CMD_INIT_STREAMS: 77})
    with pytest.raises(P.ProtocolError, match="sequence 77"):
        P.CommandChannel(dev).execute(P.init_streams)


def test_transaction_drains_one_stale_completion():
    dev = FakeKinect(stale_completion={P.CMD_READ_DATA_PAGE})
    ch = P.CommandChannel(dev)
    ch.execute(P.init_streams)
    with pytest.raises(P.ProtocolError):
        # the stale completion sits where the data should be: not data, not accepted
        ch.execute(P.read_serial)
    dev2 = FakeKinect(stale_completion={P.CMD_SET_STREAMING})
    ch2 = P.CommandChannel(dev2)
    ch2.execute(P.init_streams)
    assert ch2.execute(P.set_streaming, True) == b""  # stale completion drained


def test_transaction_retries_once_after_a_stall():
    dev = FakeKinect(stall_once={P.CMD_READ_FIRMWARE_VERSIONS})
    data = P.CommandChannel(dev).execute(P.read_firmware_versions)
    assert len(data) == 0x200
    assert dev.halts_cleared == [0x02, 0x81]


def test_transaction_short_response_and_timeout():
    dev = FakeKinect()
    dev.responses[P.CMD_READ_FIRMWARE_VERSIONS] = bytes(100)
    with pytest.raises(P.ProtocolError, match="at least 512"):
        P.CommandChannel(dev).execute(P.read_firmware_versions)
    with pytest.raises(UsbTimeoutError):
        P.CommandChannel(FakeKinect(timeout={P.CMD_STOP})).execute(P.stop_command)


# --------------------------------------------------------------------------- pyusb transport


class FakePyusbDevice:
    """The pyusb Device calls UsbTransport makes, answered by a FakeKinect."""

    def __init__(self, kinect: FakeKinect, stall_reads: int = 0) -> None:
        self.kinect = kinect
        self.bus, self.address = 3, 7
        self.calls: list[tuple] = []
        self.stall_reads = stall_reads

    def reset(self):
        self.calls.append(("reset",))

    def is_kernel_driver_active(self, i):
        return False

    def get_active_configuration(self):
        import usb.core

        raise usb.core.USBError("not configured")

    def set_configuration(self, value):
        self.calls.append(("set_configuration", value))

    def ctrl_transfer(self, request_type, request, value, index, data, timeout):
        self.calls.append(("ctrl", request_type, request, value, index, data, timeout))

    def write(self, endpoint, data, timeout):
        return self.kinect.bulk_write(endpoint, bytes(data), timeout)

    def read(self, endpoint, size, timeout):
        import usb.core

        if self.stall_reads:
            self.stall_reads -= 1
            raise usb.core.USBError("Pipe error", errno=32)
        return self.kinect.bulk_read(endpoint, size, timeout)

    def clear_halt(self, endpoint):
        self.calls.append(("clear_halt", endpoint))
        self.kinect.clear_halt(endpoint)


def test_pyusb_transport_calls(monkeypatch):
    import usb.util

    from legmocap.capture.kinect2.transport import UsbTransport

    claimed = []
    monkeypatch.setattr(usb.util, "claim_interface", lambda dev, i: claimed.append(i))
    monkeypatch.setattr(usb.util, "release_interface", lambda dev, i: claimed.remove(i))
    monkeypatch.setattr(usb.util, "dispose_resources", lambda dev: None)
    dev = FakePyusbDevice(FakeKinect(), stall_reads=1)
    t = UsbTransport(dev, stream=False)
    assert dev.calls[:2] == [("reset",), ("set_configuration", 1)]
    assert claimed == [0]  # interface 1 belongs to the iso pump process
    t.control_out(P.set_function_suspend(True))
    assert dev.calls[-1] == ("ctrl", 0x01, 0x03, 0, 0x0300, None, 1000)
    t.control_out(P.set_sel())
    assert dev.calls[-1][5] == bytes([0x55, 0, 0x55, 0, 0, 0])
    ch = P.CommandChannel(t)
    assert P.parse_firmware_versions(ch.execute(P.read_firmware_versions)).main == "2.3.3913.0"
    assert ("clear_halt", 0x02) in dev.calls  # the stalled read was retried
    t.close()
    assert claimed == []
