"""Wire contracts shared by ``sitl``, ``flight_sw`` and ``gcs``.

- :mod:`protocols.mavlink`: the sailplane MAVLink dialect (``dialect/sailplane.xml``,
  including ``common.xml``) and its generated, cached pymavlink bindings.
- :mod:`protocols.framing`: the MAVLink frame layout, written once (packing with the
  sequence number advanced, frame length, splitting, signature detection, sequence gaps).
- :mod:`protocols.link`: :func:`open_link`, the one MAVLink connection helper
  (TCP, UDP, serial).
- :mod:`protocols.attitude`: quaternion <-> 3-2-1 Euler angles, for all three packages.
- :mod:`protocols.file_delivery`: CCSDS File Delivery Protocol class 2 (cfdp-py) over
  ``SAILPLANE_CFDP_PDU`` frames, on simulation time.
- :mod:`protocols.zenoh_net`: Zenoh session configuration (loopback peers), key
  expressions and payload formats, default endpoints.

``python -m protocols`` prints the dialect, its hash, the cached bindings and the ids;
``python -m protocols --install-dialect`` makes pymavlink's tools decode it
(``mavlogdump.py --dialect sailplane``).
The Zenoh module is imported lazily (``protocols.zenoh_net``) so that a flight-software
process does not load Zenoh.
"""

from protocols.link import Link, LinkStats, open_link, parse_address
from protocols.mavlink import DIALECT_XML, FrameParser, bindings_path, cache_dir, dialect, dialect_hash, new_mav

__all__ = [
    "DIALECT_XML",
    "FrameParser",
    "Link",
    "LinkStats",
    "bindings_path",
    "cache_dir",
    "dialect",
    "dialect_hash",
    "new_mav",
    "open_link",
    "parse_address",
]
