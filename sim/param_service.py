"""The parameter micro-service on the links: PARAM_REQUEST_LIST / _READ and PARAM_SET.

Values travel bytewise (``MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE``, as PX4): an INT32
parameter's bits ride in the float field. A set is echoed with the parameter's own type to the
sender and to every other link; an unknown name gets no answer (PX4). A change of a controller
gain marks the vehicle for a rebuild at its next disarmed rest (``FlightCore.gains_dirty``).
"""

from __future__ import annotations

from typing import Any

from links.codec import decode_param_value, encode_param_value, mavlink
from sim.context import Context
from sim.flight_core import FlightCore
from sim.params import INT32, ParamTable

#: Parameters the vehicle model is built with (``sim.runner.default_vehicle_factory``).
GAIN_PARAMS = frozenset({"SIM_POS_P", "SIM_VEL_P"})


def param_name(raw: Any) -> str:
    """A PARAM_* ``param_id`` as text (bytes or str, NUL-terminated or 16 characters)."""
    if isinstance(raw, bytes):
        raw = raw.decode("ascii", "replace")
    return str(raw).split("\x00", 1)[0]


def param_value(mav: Any, params: ParamTable, index: int) -> Any:
    """The PARAM_VALUE of parameter ``index``, bytewise-encoded."""
    spec = params.spec(index)
    value = encode_param_value(params.get(spec.name), spec.param_type)
    return mav.param_value_encode(
        spec.name.encode("ascii"), value, spec.param_type, len(params), index
    )


class ParamService:
    """PARAM_* handlers over the vehicle's parameter table."""

    def __init__(self, core: FlightCore) -> None:
        self.core = core
        self.params = core.params

    def on_request_list(self, msg: Any, ctx: Context) -> None:
        """PARAM_REQUEST_LIST: every parameter, to the sender."""
        for i in range(len(self.params)):
            ctx.reply(param_value(ctx.mav, self.params, i))

    def on_request_read(self, msg: Any, ctx: Context) -> None:
        """PARAM_REQUEST_READ by index (>= 0) or by name."""
        p = self.params
        if msg.param_index >= 0:
            if msg.param_index < len(p):
                ctx.reply(param_value(ctx.mav, p, int(msg.param_index)))
            return
        name = param_name(msg.param_id)
        if name in p:
            ctx.reply(param_value(ctx.mav, p, p.index_of(name)))

    def on_set(self, msg: Any, ctx: Context) -> None:
        """PARAM_SET: store (within the parameter's range) and echo to every link."""
        p = self.params
        name = param_name(msg.param_id)
        if name not in p:
            return
        spec = p.spec(name)
        wire_type = int(msg.param_type)
        if wire_type in (mavlink.MAV_PARAM_TYPE_REAL32, mavlink.MAV_PARAM_TYPE_INT32):
            value = decode_param_value(float(msg.param_value), wire_type)
        else:
            value = float(msg.param_value)
        if spec.param_type == INT32 and wire_type == mavlink.MAV_PARAM_TYPE_REAL32:
            value = float(msg.param_value)  # a client that sends ints as floats (not bytewise)
        if p.set(name, float(value)) and name in GAIN_PARAMS:
            self.core.gains_dirty = True
        idx = p.index_of(name)
        ctx.echo(lambda mav: param_value(mav, p, idx))
