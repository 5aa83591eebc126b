"""MAVLink FTP, checked with pymavlink's own client (``pymavlink.mavftp``, MAVProxy's FTP module):
parameters download as ``@PARAM/param.pck`` at once, and what is not served is NAKed at once
with the fields a client matches on, so nobody waits out an FTP timeout."""

from __future__ import annotations

import struct
import time

import pytest
from pymavlink.mavftp import MAVFTP, FtpError
from vehicle_rig import M

from sim.ftp_service import FtpServer
from sim.params import INT32, ParamTable

pytestmark = pytest.mark.system


def _table_values(table: ParamTable) -> dict[str, float]:
    return {s.name: table.get(s.name) for s in table}


@pytest.mark.parametrize("with_defaults", [False, True])
def test_param_pck_decodes_with_pymavlink(with_defaults: bool) -> None:
    from sim.ftp_service import pack_params

    table = ParamTable()
    assert table.set("MPC_XY_CRUISE", 3.25) and table.set("COM_OBL_RC_ACT", 3)
    pdata = MAVFTP.ftp_param_decode(pack_params(table, with_defaults=with_defaults))
    assert pdata is not None
    got = {name.decode(): value for name, value, _t in pdata.params}
    want = _table_values(table)
    assert got.keys() == want.keys()
    for name, value in want.items():
        assert got[name] == pytest.approx(value, rel=1e-6), name
    types = {name.decode(): t for name, _v, t in pdata.params}
    assert all((types[s.name] == 3) == (s.param_type == INT32) for s in table)
    if with_defaults:
        defaults = {name.decode(): value for name, value, _t in pdata.defaults}
        assert defaults["MPC_XY_CRUISE"] == pytest.approx(table.spec("MPC_XY_CRUISE").default)
        assert defaults["COM_OBL_RC_ACT"] == table.spec("COM_OBL_RC_ACT").default


def _request(
    seq: int, session: int, opcode: int, data: bytes = b"", offset: int = 0, size: int = -1
) -> bytes:
    size = len(data) if size < 0 else size  # read requests: the number of bytes wanted
    head = struct.pack("<HBBBBBBI", seq, session, opcode, size, 0, 0, 0, offset)
    return (head + data).ljust(251, b"\0")


def _parse(reply: bytes) -> tuple:
    seq, session, opcode, size, req, burst, _pad, offset = struct.unpack_from("<HBBBBBBI", reply)
    return seq, session, opcode, size, req, burst, offset, reply[12 : 12 + size]


def test_naks_carry_seq_session_req_opcode_and_one_error_byte() -> None:
    server = FtpServer(lambda path: b"x" * 300 if path == "@PARAM/param.pck" else None)
    cases = [
        (4, b"/fs/microsd/params", FtpError.FileNotFound),  # OpenFileRO, no such file
        (3, b"/", FtpError.FileNotFound),  # ListDirectory of an unserved directory
        (5, b"", FtpError.InvalidSession),  # ReadFile without a session
        (7, b"", FtpError.FileProtected),  # WriteFile: read-only
        (99, b"", FtpError.UnknownCommand),
    ]
    for i, (opcode, data, err) in enumerate(cases):
        (reply,) = server.handle(_request(100 + i, 3, opcode, data))
        seq, session, op, size, req, _b, _o, payload = _parse(reply)
        want = (101 + i, 3, 129, 1, opcode, bytes([err]))
        assert (seq, session, op, size, req, payload) == want
    # A request repeated with its seq (lost reply) is answered again, not executed again.
    (first,) = server.handle(_request(200, 0, 4, b"@PARAM/param.pck"))
    (again,) = server.handle(_request(200, 0, 4, b"@PARAM/param.pck"))
    assert first == again and _parse(first)[2] == 128 and server.repeats == 1
    sid = _parse(first)[1]
    assert struct.unpack("<I", _parse(first)[7])[0] == 300
    # A second open while the session is held: NoSessionsAvailable (PX4 has one session).
    (busy,) = server.handle(_request(201, 0, 4, b"@PARAM/param.pck"))
    assert _parse(busy)[7] == bytes([FtpError.NoSessionsAvailable])
    burst = server.handle(_request(202, sid, 15, size=100))
    offsets = [(_parse(r)[6], _parse(r)[3], _parse(r)[5]) for r in burst]
    assert offsets == [(0, 100, 0), (100, 100, 0), (200, 100, 1)]
    # pymavlink resumes a stalled burst with the same seq and a new offset: a new request.
    resumed = server.handle(_request(202, sid, 15, offset=200, size=100))
    assert [(_parse(r)[6], _parse(r)[5]) for r in resumed] == [(200, 1)]
    (eof,) = server.handle(_request(203, sid, 5, b"", 300))
    assert _parse(eof)[2] == 129 and _parse(eof)[7] == bytes([FtpError.EndOfFile])
    (term,) = server.handle(_request(204, sid, 1))
    assert _parse(term)[2] == 128


def _ftp(rig) -> MAVFTP:
    rig.gcs.wait("HEARTBEAT", 5.0)
    return MAVFTP(rig.gcs.conn, 1, 1)


def test_mavproxy_ftp_param_download_is_immediate(rig_factory, tmp_path) -> None:
    rig = rig_factory(speed=1.0)
    gcs = rig.gcs
    gcs.mav.param_set_send(1, 1, b"MPC_XY_CRUISE", 3.5, M.MAV_PARAM_TYPE_REAL32)
    gcs.wait("PARAM_VALUE", 3.0, lambda m: m.param_id == "MPC_XY_CRUISE")
    ftp = _ftp(rig)
    values, defaults = tmp_path / "params.parm", tmp_path / "defaults.parm"
    t0 = time.monotonic()
    assert ftp.cmd_getparams([str(values), str(defaults)]).error_code == FtpError.Success
    ret = ftp.process_ftp_reply("getparams", timeout=10)
    elapsed = time.monotonic() - t0
    assert ret.error_code == FtpError.Success
    got = {}
    for line in values.read_text().splitlines():
        if line and not line.startswith("#"):
            name, value = line.replace(",", " ").split()[:2]
            got[name] = float(value)
    assert got.keys() == {s.name for s in rig.ap.params}
    assert got["MPC_XY_CRUISE"] == pytest.approx(3.5)
    assert elapsed < 5.0  # generous: an unanswered FTP request costs MAVProxy ~12 s
    # What is not served is refused: mavftp reports FileNotFound (after its own idle wait).
    ftp.cmd_get(["/fs/microsd/etc/extras.txt"], callback=lambda fh: None)
    assert ftp.process_ftp_reply("OpenFileRO", timeout=10).error_code == FtpError.FileNotFound
    # ... and the NAK itself comes at once, addressed to the requester.
    t0 = time.monotonic()
    gcs.mav.file_transfer_protocol_send(0, 1, 1, _request(9, 0, 4, b"/nothing/here"))
    nak = gcs.wait("FILE_TRANSFER_PROTOCOL", 3.0, lambda m: _parse(bytes(m.payload))[0] == 10)
    assert time.monotonic() - t0 < 2.0
    assert (nak.target_system, nak.target_component) == (gcs.sysid, gcs.compid)
    assert _parse(bytes(nak.payload))[7] == bytes([FtpError.FileNotFound])
    gcs.mav.command_long_send(1, 1, M.MAV_CMD_REQUEST_MESSAGE, 0, 148, 0, 0, 0, 0, 0, 0)
    ver = gcs.wait("AUTOPILOT_VERSION", 3.0)
    assert ver.capabilities & M.MAV_PROTOCOL_CAPABILITY_FTP
