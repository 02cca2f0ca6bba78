"""CiA 402 drives over CANopen: the master (``master.py``: NMT, SDO set-up, PDO mapping,
SYNC, supervision), several buses as one (``buses.py``), the roles (``roles.py``), the protocol
constants (``protocol.py``, ``od.py``) and the simulated drive (``sim_drive.py``)."""
