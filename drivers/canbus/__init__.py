"""CAN transports Tendril adds to python-can's: a point-to-point bus over UDP on loopback, so
the simulated drives can run in a process of their own (the kernel here has no vcan)."""

from drivers.canbus.udp_bus import FRAME as FRAME
from drivers.canbus.udp_bus import UdpPairBus as UdpPairBus
from drivers.canbus.udp_bus import decode_frame as decode_frame
from drivers.canbus.udp_bus import encode_frame as encode_frame

__all__ = ["FRAME", "UdpPairBus", "decode_frame", "encode_frame"]
