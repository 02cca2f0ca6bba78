"""The object dictionary of a Tendril CiA 402 position drive (master and simulated node share it).

Only the objects Tendril reads or writes; a real drive has more (its EDS), and the master uses
nothing outside this list, so any CiA 402 drive with cyclic synchronous position (mode 8) or
interpolated position (mode 7) serves.
"""

from __future__ import annotations

from canopen import objectdictionary as odm
from canopen.objectdictionary import ObjectDictionary, ODRecord, ODVariable

__all__ = [
    "DEVICE_TYPE_402_SERVO",
    "SIM_PRODUCT_CODE",
    "SIM_VENDOR_ID",
    "make_object_dictionary",
]

DEVICE_TYPE_402_SERVO = 0x0002_0192  # profile 402, servo drive
#: the simulated drives' identity (0x1018): vendor "TND" (not a CiA-assigned id), product 402
SIM_VENDOR_ID = 0x0054_4E44
SIM_PRODUCT_CODE = 0x0000_0402
SIM_REVISION = 0x0001_0000

_VARS = (
    # index, sub, name, type, access, default
    (0x1000, 0, "Device type", odm.UNSIGNED32, "ro", DEVICE_TYPE_402_SERVO),
    (0x1001, 0, "Error register", odm.UNSIGNED8, "ro", 0),
    (0x1017, 0, "Producer heartbeat time", odm.UNSIGNED16, "rw", 0),
    (0x603F, 0, "Error code", odm.UNSIGNED16, "ro", 0),
    (0x6040, 0, "Controlword", odm.UNSIGNED16, "rw", 0),
    (0x6041, 0, "Statusword", odm.UNSIGNED16, "ro", 0),
    (0x6060, 0, "Modes of operation", odm.INTEGER8, "rw", 0),
    (0x6061, 0, "Modes of operation display", odm.INTEGER8, "ro", 0),
    (0x6064, 0, "Position actual value", odm.INTEGER32, "ro", 0),
    (0x6065, 0, "Following error window", odm.UNSIGNED32, "rw", 0xFFFFFFFF),
    (0x6066, 0, "Following error time out", odm.UNSIGNED16, "rw", 0),
    (0x6067, 0, "Position window", odm.UNSIGNED32, "rw", 0xFFFFFFFF),
    (0x6076, 0, "Motor rated torque", odm.UNSIGNED32, "rw", 1000),
    (0x6077, 0, "Torque actual value", odm.INTEGER16, "ro", 0),
    (0x607A, 0, "Target position", odm.INTEGER32, "rw", 0),
    (0x607C, 0, "Home offset", odm.INTEGER32, "rw", 0),
    (0x607F, 0, "Max profile velocity", odm.UNSIGNED32, "rw", 0xFFFFFFFF),
    (0x6098, 0, "Homing method", odm.INTEGER8, "rw", 37),
    (0x60F4, 0, "Following error actual value", odm.INTEGER32, "ro", 0),
    (0x6502, 0, "Supported drive modes", odm.UNSIGNED32, "ro", (1 << 5) | (1 << 6) | (1 << 7)),
)
_PDO_MAPPABLE = {0x6040, 0x6041, 0x6064, 0x6077, 0x607A, 0x60F4, 0x60C1}


def _var(index: int, sub: int, name: str, dtype: int, access: str, default: int) -> ODVariable:
    v = ODVariable(name, index, sub)
    v.data_type = dtype
    v.access_type = access
    v.default = default
    v.pdo_mappable = index in _PDO_MAPPABLE
    return v


def _record(index: int, name: str, members: list[tuple[int, str, int, str, int]]) -> ODRecord:
    rec = ODRecord(name, index)
    for sub, mname, dtype, access, default in members:
        var = _var(index, sub, mname, dtype, access, default)
        rec.add_member(var)
    return rec


def make_object_dictionary(node_id: int) -> ObjectDictionary:
    """A fresh dictionary for the drive at ``node_id`` (defaults: predefined connection set)."""
    od = ObjectDictionary()  # type: ignore[no-untyped-call]
    od.node_id = node_id
    for index, sub, name, dtype, access, default in _VARS:
        od.add_object(_var(index, sub, name, dtype, access, default))
    u8, u32 = odm.UNSIGNED8, odm.UNSIGNED32
    for base, cob, label in ((0x1400, 0x200, "RPDO"), (0x1800, 0x180, "TPDO")):
        od.add_object(
            _record(
                base,
                f"{label}1 communication parameter",
                [
                    (0, "Highest sub-index", u8, "ro", 2),
                    (1, "COB-ID", u32, "rw", cob + node_id),
                    (2, "Transmission type", u8, "rw", 1),
                ],
            )
        )
    for base, label in ((0x1600, "RPDO"), (0x1A00, "TPDO")):
        members = [(0, "Number of mapped objects", u8, "rw", 0)]
        members += [(i, f"Mapped object {i}", u32, "rw", 0) for i in range(1, 9)]
        od.add_object(_record(base, f"{label}1 mapping parameter", members))
    od.add_object(
        _record(
            0x1018,
            "Identity object",
            [
                (0, "Highest sub-index", u8, "ro", 4),
                (1, "Vendor-ID", u32, "ro", SIM_VENDOR_ID),
                (2, "Product code", u32, "ro", SIM_PRODUCT_CODE),
                (3, "Revision number", u32, "ro", SIM_REVISION),
                (4, "Serial number", u32, "ro", 1000 + node_id),
            ],
        )
    )
    od.add_object(
        _record(
            0x60C1,
            "Interpolation data record",
            [
                (0, "Highest sub-index", u8, "ro", 1),
                (1, "Position set-point", odm.INTEGER32, "rw", 0),
            ],
        )
    )
    od.add_object(
        _record(
            0x60C2,
            "Interpolation time period",
            [
                (0, "Highest sub-index", u8, "ro", 2),
                (1, "Time period units", u8, "rw", 1),
                (2, "Time period index", odm.INTEGER8, "rw", -3),
            ],
        )
    )
    return od
