"""Python client of contourd (the force-feedback contour tracing daemon).

    from contourd_client import Client
    with Client("unix:/run/contourd/api.sock") as c:
        print(c.status().phase_name)
        info = c.trace(name="part-1")          # waits until the trace ends
        c.export_csv(info.id, "part-1.csv")

Needs Debian's python3-protobuf (run with /usr/bin/python3) and the generated
contour.v1.api_pb2 from the project's build (``<build>/python`` on PYTHONPATH).
"""

from ._proto import api_pb2
from .client import Client, default_address, parse_address, force_magnitude_n, tls_context
from .errors import (ApiError, Busy, ConnectError, ContourdError, FrameTooLarge, InternalError,
                     InvalidArgument, LeaseHeld, MalformedFrame, NotFound, NotLeaseHolder,
                     PermissionDenied, ProtocolError, SimOnly, Unauthenticated, Unavailable,
                     UnknownRequest)
from . import export

__all__ = [
    "api_pb2", "Client", "default_address", "parse_address", "force_magnitude_n", "export",
    "tls_context",
    "ApiError", "Busy", "ConnectError", "ContourdError", "FrameTooLarge", "InternalError",
    "InvalidArgument", "LeaseHeld", "MalformedFrame", "NotFound", "NotLeaseHolder",
    "ProtocolError", "SimOnly", "Unavailable", "UnknownRequest", "Unauthenticated",
    "PermissionDenied",
]
