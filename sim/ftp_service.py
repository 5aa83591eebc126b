"""MAVLink FTP (FILE_TRANSFER_PROTOCOL) server: read-only, one session, parameters as a file.

Ground stations try FTP before the parameter protocol (MAVProxy ``param fetch`` asks for
``@PARAM/param.pck``); a vehicle that stays silent makes each of them wait out its FTP timeout
(~12 s) before falling back. This room answers every request at once, per the MAVLink FTP spec
(https://mavlink.io/en/services/ftp.html): the reply's ``seq`` is the request's + 1, it
carries the request's ``session`` and ``req_opcode``, and a NAK's payload is its one error byte
(``MAV_FTP_ERR``). What it serves:

* ``@PARAM/param.pck`` (and ``?withdefaults=1``): the parameter table in the packed form
  MAVProxy / pymavlink ``mavftp`` decode (magic 0x671b / 0x671c; records of type, name length
  and shared-prefix length, name suffix, value [, default]); a snapshot taken at open.
* ``ListDirectory`` of ``@PARAM``: that one file.
* ``OpenFileRO`` / ``ReadFile`` / ``BurstReadFile`` / ``TerminateSession`` / ``ResetSessions``
  on it. Anything else: NAK FileNotFound (no such path), FileProtected (a write: the file
  system is read-only), UnknownCommand (an opcode not served).

A request repeated with the same ``seq`` (its reply was lost) gets the same replies again and is
not executed twice (the spec's retransmission rule), so a re-sent OpenFileRO does not run out of
sessions.
"""

from __future__ import annotations

import struct
from collections.abc import Callable
from typing import Any

from sim.context import Context
from sim.params import INT32, ParamTable

HEADER = struct.Struct("<HBBBBBBI")
MAX_DATA = 239
PAYLOAD_LEN = HEADER.size + MAX_DATA

# MAV_FTP_OPCODE
OP_NONE = 0
OP_TERMINATE_SESSION = 1
OP_RESET_SESSIONS = 2
OP_LIST_DIRECTORY = 3
OP_OPEN_FILE_RO = 4
OP_READ_FILE = 5
OP_CREATE_FILE = 6
OP_WRITE_FILE = 7
OP_REMOVE_FILE = 8
OP_CREATE_DIRECTORY = 9
OP_REMOVE_DIRECTORY = 10
OP_OPEN_FILE_WO = 11
OP_TRUNCATE_FILE = 12
OP_RENAME = 13
OP_CALC_FILE_CRC32 = 14
OP_BURST_READ_FILE = 15
OP_ACK = 128
OP_NAK = 129
WRITE_OPS = frozenset(range(OP_CREATE_FILE, OP_RENAME + 1)) - {OP_READ_FILE}

# MAV_FTP_ERR
ERR_FAIL = 1
ERR_INVALID_DATA_SIZE = 3
ERR_INVALID_SESSION = 4
ERR_NO_SESSIONS_AVAILABLE = 5
ERR_EOF = 6
ERR_UNKNOWN_COMMAND = 7
ERR_FILE_PROTECTED = 9
ERR_FILE_NOT_FOUND = 10

PARAM_DIR = "@PARAM"
PARAM_FILE = "param.pck"
#: Packets one BurstReadFile request sends at most before the client asks for more.
BURST_PACKETS = 32


def pack_params(params: ParamTable, *, with_defaults: bool) -> bytes:
    """The parameter table as ``param.pck`` (the packed form MAVProxy's ``param fetch`` reads).

    Header ``<HHH``: magic (0x671b, 0x671c with defaults), count, total. Each record: a type
    byte (3 = int32, 4 = float; bit 4 set = a default follows), a byte of ((name length − 1)
    << 4 | length of the prefix shared with the previous name), the rest of the name, the value
    and, with defaults, the default.
    """
    out = bytearray(
        struct.pack("<HHH", 0x671C if with_defaults else 0x671B, len(params), len(params))
    )
    last = b""
    for spec in params:
        name = spec.name.encode("ascii")
        common = 0
        while common < min(len(name) - 1, len(last), 15) and name[common] == last[common]:
            common += 1
        is_int = spec.param_type == INT32
        ptype = 3 if is_int else 4
        fmt = "<i" if is_int else "<f"
        value = params.get(spec.name)
        out.append(ptype | (0x10 if with_defaults else 0))
        out.append(((len(name) - common - 1) << 4) | common)
        out += name[common:]
        out += struct.pack(fmt, int(value) if is_int else float(value))
        if with_defaults:
            out += struct.pack(fmt, int(spec.default) if is_int else float(spec.default))
        last = name
    return bytes(out)


class FtpServer:
    """The protocol core: one request payload in, its reply payloads out (pure, no sockets)."""

    def __init__(self, files: Callable[[str], bytes | None]) -> None:
        #: ``files(path)``: the content of a served file now, or None.
        self.files = files
        self._session: tuple[int, bytes] | None = None  # (id, snapshot)
        self._next_session = 0
        self._last: tuple[tuple[int, bytes], list[bytes]] | None = None
        self.requests = 0
        self.repeats = 0

    def handle(self, payload: bytes, sender: int = 0) -> list[bytes]:
        """Replies (each a full 251-byte FTP payload) to one request payload."""
        if len(payload) < HEADER.size:
            return []
        seq, session, opcode, size, _req, _burst, _pad, offset = HEADER.unpack_from(payload)
        data = bytes(payload[HEADER.size : HEADER.size + min(size, MAX_DATA)])
        # A retransmission is byte-identical; a client may re-use a seq with a new offset
        # (pymavlink's burst-read resume), which is a new request.
        key = (sender, bytes(payload[: HEADER.size + min(size, MAX_DATA)]))
        if self._last is not None and self._last[0] == key:
            self.repeats += 1
            return list(self._last[1])
        self.requests += 1
        replies = self._execute(seq, session, opcode, size, offset, data)
        self._last = (key, replies)
        return replies

    # ------------------------------------------------------------------ replies
    @staticmethod
    def _reply(
        seq: int,
        session: int,
        opcode: int,
        req_opcode: int,
        data: bytes = b"",
        offset: int = 0,
        burst_complete: int = 0,
    ) -> bytes:
        head = HEADER.pack(
            (seq + 1) & 0xFFFF, session, opcode, len(data), req_opcode, burst_complete, 0, offset
        )
        return (head + data).ljust(PAYLOAD_LEN, b"\0")

    def _nak(self, seq: int, session: int, req: int, err: int, offset: int = 0) -> list[bytes]:
        return [self._reply(seq, session, OP_NAK, req, bytes([err]), offset)]

    def _ack(self, seq: int, session: int, req: int, data: bytes = b"") -> list[bytes]:
        return [self._reply(seq, session, OP_ACK, req, data)]

    @staticmethod
    def _path(data: bytes) -> str:
        return data.split(b"\0", 1)[0].decode("ascii", "replace").strip()

    def _execute(
        self, seq: int, session: int, opcode: int, size: int, offset: int, data: bytes
    ) -> list[bytes]:
        if opcode == OP_NONE:
            return self._ack(seq, session, opcode)
        if opcode == OP_RESET_SESSIONS:
            self._session = None
            return self._ack(seq, session, opcode)
        if opcode == OP_TERMINATE_SESSION:
            if self._session is None or self._session[0] != session:
                return self._nak(seq, session, opcode, ERR_INVALID_SESSION)
            self._session = None
            return self._ack(seq, session, opcode)
        if opcode == OP_LIST_DIRECTORY:
            path = self._path(data).rstrip("/")
            if path != PARAM_DIR:
                return self._nak(seq, session, opcode, ERR_FILE_NOT_FOUND)
            if offset > 0:
                return self._nak(seq, session, opcode, ERR_EOF)
            listed = self.files(f"{PARAM_DIR}/{PARAM_FILE}") or b""
            entry = f"F{PARAM_FILE}\t{len(listed)}\0".encode("ascii")
            return self._ack(seq, session, opcode, entry)
        if opcode == OP_OPEN_FILE_RO:
            opened = self.files(self._path(data))
            if opened is None:
                return self._nak(seq, session, opcode, ERR_FILE_NOT_FOUND)
            if self._session is not None:
                return self._nak(seq, session, opcode, ERR_NO_SESSIONS_AVAILABLE)
            sid = self._next_session
            self._next_session = (self._next_session + 1) & 0xFF
            self._session = (sid, opened)
            return self._ack(seq, sid, opcode, struct.pack("<I", len(opened)))
        if opcode in (OP_READ_FILE, OP_BURST_READ_FILE):
            if self._session is None or self._session[0] != session:
                return self._nak(seq, session, opcode, ERR_INVALID_SESSION)
            content = self._session[1]
            if offset >= len(content):
                return self._nak(seq, session, opcode, ERR_EOF, offset)
            chunk = min(size, MAX_DATA) if size > 0 else MAX_DATA
            if opcode == OP_READ_FILE:
                part = content[offset : offset + chunk]
                return [self._reply(seq, session, OP_ACK, opcode, part, offset)]
            out = []
            pos = offset
            for i in range(BURST_PACKETS):
                part = content[pos : pos + chunk]
                last = pos + len(part) >= len(content) or i == BURST_PACKETS - 1
                out.append(
                    self._reply((seq + i) & 0xFFFF, session, OP_ACK, opcode, part, pos, int(last))
                )
                pos += len(part)
                if last:
                    break
            return out
        if opcode == OP_CALC_FILE_CRC32:
            if self.files(self._path(data)) is None:
                return self._nak(seq, session, opcode, ERR_FILE_NOT_FOUND)
            return self._nak(seq, session, opcode, ERR_UNKNOWN_COMMAND)
        if opcode in WRITE_OPS:
            return self._nak(seq, session, opcode, ERR_FILE_PROTECTED)
        return self._nak(seq, session, opcode, ERR_UNKNOWN_COMMAND)


class FtpService:
    """FILE_TRANSFER_PROTOCOL messages <-> :class:`FtpServer`, serving the parameter table."""

    def __init__(self, params: ParamTable) -> None:
        self.params = params
        self.server = FtpServer(self._file)

    def _file(self, path: str) -> bytes | None:
        name, _, query = path.lstrip("/").partition("?")
        if name != f"{PARAM_DIR}/{PARAM_FILE}":
            return None
        return pack_params(self.params, with_defaults="withdefaults=1" in query)

    def on_message(self, msg: Any, ctx: Context) -> None:
        """FILE_TRANSFER_PROTOCOL handler: each reply goes back to the sender."""
        sysid, compid = ctx.peer
        for payload in self.server.handle(bytes(msg.payload), sender=sysid << 8 | compid):
            ctx.reply(ctx.mav.file_transfer_protocol_encode(0, sysid, compid, payload))
