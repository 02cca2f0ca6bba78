"""The FBG interrogator role: Tendril's UDP datagram, the receiver, the simulated sender."""

from drivers.interrogator.datagram import Sample as Sample
from drivers.interrogator.datagram import TendrilParser as TendrilParser
from drivers.interrogator.datagram import WavelengthParser as WavelengthParser
from drivers.interrogator.datagram import encode as encode
from drivers.interrogator.sim import SimInterrogator as SimInterrogator
from drivers.interrogator.stats import SequenceStats as SequenceStats
from drivers.interrogator.udp import UdpInterrogator as UdpInterrogator

__all__ = [
    "Sample",
    "SequenceStats",
    "SimInterrogator",
    "TendrilParser",
    "UdpInterrogator",
    "WavelengthParser",
    "encode",
]
