"""Exceptions of the contourd client."""


class ContourdError(Exception):
    """Base of every error this package raises."""


class ConnectError(ContourdError):
    """The daemon could not be reached: "cannot connect to ADDR: reason"."""


class ProtocolError(ContourdError):
    """The connection broke, timed out, or carried something that is not the API."""


class ApiError(ContourdError):
    """The daemon answered a request with an Error.

    Attributes: ``code`` (the numeric ``contour.v1.Error.Code``), ``code_name`` (e.g.
    ``"NOT_FOUND"``), ``message`` (human readable) and ``field`` (the offending request field,
    e.g. ``"start_trace.params.step_m"``, possibly empty).
    """

    code_name = "CODE_UNSPECIFIED"

    def __init__(self, code, code_name, message, field=""):
        self.code = code
        self.code_name = code_name
        self.message = message
        self.field = field
        text = f"{code_name}: {message}"
        if field and field not in message:
            text += f" (field {field})"
        super().__init__(text)


class InvalidArgument(ApiError):
    """A field is out of range or inconsistent (``field`` names it)."""


class UnknownRequest(ApiError):
    """The request had no body, or one this daemon does not know."""


class MalformedFrame(ApiError):
    """The frame did not parse as a Request."""


class FrameTooLarge(ApiError):
    """The frame exceeded the daemon's size limit; the daemon closes the connection."""


class NotLeaseHolder(ApiError):
    """The request needs the control lease (see Client.acquire_control())."""


class LeaseHeld(ApiError):
    """Another client holds the control lease."""


class Busy(ApiError):
    """The tracker is not in a state that accepts this command."""


class NotFound(ApiError):
    """No such contour."""


class Unavailable(ApiError):
    """The daemon is stopping, or its backend is not up."""


class InternalError(ApiError):
    """A bug or a store failure in the daemon."""


class SimOnly(ApiError):
    """A simulator request (sim_place_part ...) to a daemon running the hardware backend."""


class Unauthenticated(ApiError):
    """A TCP connection sent a request before a good Authenticate, or a wrong token."""


class PermissionDenied(ApiError):
    """The connection's role (viewer, or none) does not allow this request."""


# contour.v1.Error.Code name -> exception class.
BY_CODE_NAME = {
    "INVALID_ARGUMENT": InvalidArgument,
    "UNKNOWN_REQUEST": UnknownRequest,
    "MALFORMED_FRAME": MalformedFrame,
    "FRAME_TOO_LARGE": FrameTooLarge,
    "NOT_LEASE_HOLDER": NotLeaseHolder,
    "LEASE_HELD": LeaseHeld,
    "BUSY": Busy,
    "NOT_FOUND": NotFound,
    "UNAVAILABLE": Unavailable,
    "INTERNAL": InternalError,
    "SIM_ONLY": SimOnly,
    "UNAUTHENTICATED": Unauthenticated,
    "PERMISSION_DENIED": PermissionDenied,
}
