"""The UR emulator at protocol level, with a hand-written RTDE / dashboard client (no ur_rtde,
so the emulator can run in this process)."""

from __future__ import annotations

import itertools
import os
import socket
import struct
import time
from collections.abc import Iterator

import pytest

from sim.emulators import ur_rtde_protocol as rp
from sim.emulators.ur_controller import Profile
from sim.emulators.ur_emulator import UREmulator, check_loopback

_HOSTS = itertools.count(0)


@pytest.fixture
def emu() -> Iterator[UREmulator]:
    host = f"127.0.0.{(os.getpid() * 11 + next(_HOSTS)) % 20 + 230}"  # 127.0.0.230 .. 249
    with UREmulator(host, unlock_delay_s=0.2, max_frequency_hz=500.0) as e:
        yield e


def _request(sock: socket.socket, reader: rp.FrameReader, msg_type: int, payload: bytes = b""
             ) -> bytes:
    sock.sendall(rp.frame(msg_type, payload))
    while True:
        for t, body in reader.feed(sock.recv(65536)):
            if t == msg_type:
                return body


def _rtde(host: str) -> tuple[socket.socket, rp.FrameReader]:
    return socket.create_connection((host, 30004), timeout=2.0), rp.FrameReader()


def test_only_loopback_addresses() -> None:
    check_loopback("127.0.0.9")
    for bad in ("0.0.0.0", "192.168.1.5", "localhost"):
        with pytest.raises(ValueError, match="loopback"):
            check_loopback(bad)


def test_trapezoid_profile() -> None:
    p = Profile.trapezoid(0.0, 0.1, 0.1, 0.5)  # 0.2 s ramps, 0.8 s cruise
    assert p.end_t == pytest.approx(1.2)
    assert p.at(0.6) == pytest.approx((0.05, 0.1))
    assert p.at(5.0) == pytest.approx((0.1, 0.0))
    tri = Profile.trapezoid(0.0, 0.01, 1.0, 1.0)  # too short to reach 1 m/s
    assert tri.end_t == pytest.approx(2 * 0.1)


def test_rtde_handshake_recipes_and_stream_rate(emu: UREmulator) -> None:
    sock, reader = _rtde(emu.host)
    with sock:
        assert _request(sock, reader, rp.REQUEST_PROTOCOL_VERSION, b"\x00\x02") == b"\x01"
        major, minor, _, _ = struct.unpack(">4I", _request(sock, reader,
                                                           rp.GET_URCONTROL_VERSION))
        assert (major, minor) == (5, 11)
        bad = _request(sock, reader, rp.SETUP_OUTPUTS, struct.pack(">d", 50) + b"no_such")
        assert bad[0] == 0 and bad[1:] == b"NOT_FOUND"
        names = b"timestamp,actual_TCP_pose,runtime_state,output_int_register_0"
        reply = _request(sock, reader, rp.SETUP_OUTPUTS, struct.pack(">d", 50.0) + names)
        assert reply[1:] == b"DOUBLE,VECTOR6D,UINT32,INT32"
        recipe = rp.Recipe(reply[0], tuple(names.decode().split(",")),
                           tuple(reply[1:].decode().split(",")))
        assert _request(sock, reader, rp.START) == b"\x01"
        packages: list[dict[str, object]] = []
        t_end = time.monotonic() + 0.5
        while time.monotonic() < t_end:
            for t, body in reader.feed(sock.recv(65536)):
                if t == rp.DATA_PACKAGE:
                    packages.append(recipe.unpack(body[1:]))
        stamps = [float(p["timestamp"]) for p in packages]  # type: ignore[arg-type]
        assert 20 <= len(packages) <= 30, "about 50 Hz for 0.5 s"
        assert all(b > a for a, b in itertools.pairwise(stamps))
        assert packages[-1]["runtime_state"] == 1  # no program yet
        assert _request(sock, reader, rp.PAUSE) == b"\x01"


def test_input_registers_in_use_by_another_client(emu: UREmulator) -> None:
    a, ra = _rtde(emu.host)
    b, rb = _rtde(emu.host)
    with a, b:
        assert _request(a, ra, rp.SETUP_INPUTS, b"input_int_register_0")[1:] == b"INT32"
        assert _request(b, rb, rp.SETUP_INPUTS, b"input_int_register_0")[1:] == b"IN_USE"


def test_script_upload_runs_the_program_and_movel(emu: UREmulator) -> None:
    with socket.create_connection((emu.host, 30003), timeout=2.0) as script:
        script.sendall(b"def rtde_control():\n    global reg_offset_int = 0\n    if x:\n"
                       b"        y()\n    end\nend\n")
        t_end = time.monotonic() + 2.0
        while emu.controller.s.runtime_state != 2 and time.monotonic() < t_end:
            time.sleep(0.01)
    assert emu.controller.s.runtime_state == 2
    assert emu.controller.s.out_int[0] == 1  # ready for a command
    start = emu.tcp_pose
    target = start.to_ur()
    target[0] += 0.02
    sock, reader = _rtde(emu.host)
    with sock:
        names = ",".join(["input_int_register_0", *[f"input_double_register_{i}"
                                                    for i in range(8)], "input_int_register_1"])
        rid = _request(sock, reader, rp.SETUP_INPUTS, names.encode())[0]
        recipe = rp.Recipe(rid, tuple(names.split(",")), ("INT32", *["DOUBLE"] * 8, "INT32"))
        values = dict(zip(recipe.names, [3, *target, 0.1, 1.0, 1], strict=True))
        sock.sendall(rp.frame(rp.DATA_PACKAGE, recipe.pack(values)))
        time.sleep(0.05)
        assert emu.controller.s.out_int[0] == 2  # done: the async move started
        assert emu.controller.s.out_int[2] & 0x8000  # async operation running
        time.sleep(0.4)
    assert emu.tcp_pose.translation_m[0] == pytest.approx(start.translation_m[0] + 0.02,
                                                           abs=1e-6)
    assert not int(emu.controller.snapshot()["output_int_register_2"]) & 0x8000  # type: ignore[call-overload]


def test_dashboard_protective_stop_unlock(emu: UREmulator) -> None:
    with socket.create_connection((emu.host, 29999), timeout=2.0) as dash:
        f = dash.makefile("rw", newline="\n")
        assert f.readline().startswith("Connected: Universal Robots Dashboard Server")

        def ask(line: str) -> str:
            f.write(line + "\n")
            f.flush()
            return f.readline().strip()

        assert "5.11.1" in ask("PolyscopeVersion")
        assert ask("is in remote control") == "true"
        emu.inject_protective_stop()
        assert ask("safetystatus") == "Safetystatus: PROTECTIVE_STOP"
        assert ask("unlock protective stop").startswith("Cannot unlock protective stop")
        time.sleep(0.25)
        assert ask("unlock protective stop") == "Protective stop releasing"
        assert ask("safetystatus") == "Safetystatus: NORMAL"
        assert ask("frobnicate").startswith("could not understand")
