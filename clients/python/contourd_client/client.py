"""A blocking client of contourd's API (proto/contour/v1/api.proto).

Frames are protobuf messages prefixed by their length as a varint32, both ways: the client
sends ``contour.v1.Request`` and reads ``contour.v1.ServerMessage``.
"""

import collections
import math
import os
import select
import socket
import ssl
import time

from . import errors
from ._proto import api_pb2

DEFAULT_TIMEOUT_S = 10.0


# --------------------------------------------------------------------------------------------
# Addresses

def parse_address(text):
    """``"unix:PATH"`` -> ("unix", PATH); ``"tcp:HOST:PORT"`` -> ("tcp", (HOST, PORT)).

    Raises ValueError naming the text."""
    if text.startswith("unix:") and len(text) > 5:
        return "unix", text[5:]
    if text.startswith("tcp:"):
        rest = text[4:]
        if rest.startswith("["):
            host, sep, port = rest[1:].partition("]:")
        else:
            host, sep, port = rest.rpartition(":")
        if sep and host and port.isdigit() and 0 < int(port) < 65536:
            return "tcp", (host, int(port))
    raise ValueError(f"bad address '{text}' (expected unix:PATH or tcp:HOST:PORT)")


def default_address():
    """$CONTOURD_ADDR, else the first of the daemon's default socket paths that exists, else
    unix:/run/contourd/api.sock (as contourctl)."""
    env = os.environ.get("CONTOURD_ADDR")
    if env:
        return env
    candidates = []
    if os.environ.get("RUNTIME_DIRECTORY"):
        candidates.append(os.path.join(os.environ["RUNTIME_DIRECTORY"].split(":")[0], "api.sock"))
    candidates.append("/run/contourd/api.sock")
    if os.environ.get("XDG_RUNTIME_DIR"):
        candidates.append(os.path.join(os.environ["XDG_RUNTIME_DIR"], "contourd", "api.sock"))
    candidates.append(f"/tmp/contourd-{os.getuid()}/api.sock")
    import stat
    for c in candidates:
        try:
            if stat.S_ISSOCK(os.stat(c).st_mode):
                return "unix:" + c
        except OSError:
            pass
    return "unix:/run/contourd/api.sock"


# --------------------------------------------------------------------------------------------
# Framing

def read_token_file(path):
    """The token in a token file: its first line without surrounding whitespace."""
    try:
        with open(path, encoding="utf-8") as f:
            token = f.readline().strip()
    except OSError as e:
        raise errors.ConnectError(f"token file {path}: {e.strerror or e}") from None
    if not token:
        raise errors.ConnectError(f"token file {path}: the first line is empty")
    return token


def tls_context(ca_file=None, cert_file=None, key_file=None):
    """An ``ssl.SSLContext`` for a daemon with [tls]: TLS 1.2 at least, the daemon's certificate
    checked against ``ca_file`` (PEM; None: the system's CAs) and the host connected to, and
    with ``cert_file`` and ``key_file`` a client certificate presented (a daemon with
    tls.client_ca_file). Raises ConnectError naming a file that cannot be used."""
    try:
        ctx = ssl.create_default_context(cafile=ca_file)
    except (OSError, ssl.SSLError) as e:
        raise errors.ConnectError(f"CA file {ca_file}: {e}") from None
    ctx.minimum_version = ssl.TLSVersion.TLSv1_2
    if bool(cert_file) != bool(key_file):
        raise errors.ConnectError("a client certificate needs both cert_file and key_file")
    if cert_file:
        try:
            ctx.load_cert_chain(cert_file, key_file)
        except (OSError, ssl.SSLError) as e:
            raise errors.ConnectError(f"client certificate {cert_file} / key {key_file}: {e}") \
                from None
    return ctx


def encode_varint32(value):
    out = bytearray()
    while value >= 0x80:
        out.append((value & 0x7F) | 0x80)
        value >>= 7
    out.append(value)
    return bytes(out)


def decode_varint32(buf):
    """(value, size) of the varint at the front of ``buf``, or None if incomplete."""
    value = 0
    for i, b in enumerate(buf):
        if i >= 5:
            raise errors.ProtocolError("bad frame length prefix from the daemon")
        value |= (b & 0x7F) << (7 * i)
        if not b & 0x80:
            return value, i + 1
    return None


def frame(message):
    body = message.SerializeToString()
    return encode_varint32(len(body)) + body


MAX_FRAME_BYTES = 64 << 20


def _raise_api_error(error):
    name = api_pb2.Error.Code.Name(error.code) if error.code in api_pb2.Error.Code.values() \
        else f"ERROR_{error.code}"
    cls = errors.BY_CODE_NAME.get(name, errors.ApiError)
    raise cls(error.code, name, error.message, error.field)


# --------------------------------------------------------------------------------------------
# The client

class Client:
    """One connection to contourd. Use as a context manager or call close().

    Every request method returns the typed part of the Response (e.g. ``status()`` returns a
    ``contour.v1.Status``) and raises a subclass of ``errors.ApiError`` when the daemon
    answers with an Error, ``errors.ProtocolError`` when the connection breaks or times out.
    """

    def __init__(self, address=None, timeout=DEFAULT_TIMEOUT_S, token_file=None, tls=None,
                 ca_file=None, cert_file=None, key_file=None):
        """``token_file`` (default ``$CONTOURD_TOKEN_FILE``): its token is sent first
        (Authenticate); needed on TCP, optional on a Unix socket. ``self.role`` is the role
        granted ("operator", "viewer"), None when no token was sent.

        TLS (a daemon with [tls]; TCP only, a Unix socket never uses it): ``tls=True``, or an
        ``ssl.SSLContext`` of your own; ``ca_file`` (default ``$CONTOURD_CA_FILE``, which alone
        means TLS on a TCP address) holds the CA certificates the daemon's certificate must
        chain to; ``cert_file`` and ``key_file`` present a client certificate (tls_context()).

        ``self.session_token`` is the lease holder's secret from the last Control reply that
        made this client the holder (acquire_control(), take_control()): after a lost
        connection, ``acquire_control(session_token=...)`` on a new one within [lease] grace_s
        takes the lease back while the motion goes on."""
        self.address = address or default_address()
        self.timeout = timeout
        kind, where = parse_address(self.address)
        asked = (tls is not None and tls is not False) or bool(ca_file) or bool(cert_file)
        if asked and kind != "tcp":
            raise ValueError(f"TLS is for tcp: addresses; {self.address} is a Unix socket, "
                             "which never uses it")
        if kind == "tcp" and not ca_file and tls is None:
            ca_file = os.environ.get("CONTOURD_CA_FILE") or None
        use_tls = kind == "tcp" and (asked or bool(ca_file)) and tls is not False
        context = None
        if use_tls:
            context = tls if isinstance(tls, ssl.SSLContext) else \
                tls_context(ca_file, cert_file, key_file)
        try:
            if kind == "unix":
                self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
                self._sock.settimeout(timeout)
                self._sock.connect(where)
            else:
                self._sock = socket.create_connection(where, timeout=timeout)
                self._sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
                if context is not None:
                    self._sock = context.wrap_socket(self._sock, server_hostname=where[0])
        except ssl.SSLError as e:
            raise errors.ConnectError(
                f"cannot connect to {self.address}: TLS handshake failed: {e} (is the CA file "
                f"the one that signed the daemon's certificate, and is {where[0]} in it?)") \
                from None
        except OSError as e:
            raise errors.ConnectError(f"cannot connect to {self.address}: {e.strerror or e}") from None
        self.tls = context is not None
        self._buf = bytearray()
        self._next_id = 1
        self._pushed = collections.deque()
        self._subscribed = False
        self.role = None
        self.session_token = ""
        token_file = token_file or os.environ.get("CONTOURD_TOKEN_FILE") or None
        if token_file:
            try:
                self.authenticate(read_token_file(token_file))
            except BaseException:
                self.close()
                raise

    # --- plumbing ---------------------------------------------------------------------------

    def close(self):
        if self._sock is not None:
            self._sock.close()
            self._sock = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def send_bytes(self, data):
        """Sends raw bytes (for tests of the daemon's frame handling)."""
        try:
            self._sock.sendall(data)
        except OSError as e:
            raise errors.ProtocolError(f"sending to {self.address} failed: {e}") from None

    def _read_message(self, deadline):
        """The next ServerMessage, or None when ``deadline`` (time.monotonic()) passes."""
        while True:
            prefix = decode_varint32(self._buf)
            if prefix is not None:
                length, size = prefix
                if length > MAX_FRAME_BYTES:
                    raise errors.ProtocolError(f"frame of {length} bytes from the daemon exceeds the limit")
                if len(self._buf) >= size + length:
                    msg = api_pb2.ServerMessage()
                    try:
                        msg.ParseFromString(bytes(self._buf[size:size + length]))
                    except Exception as e:  # google.protobuf.message.DecodeError
                        raise errors.ProtocolError(f"unparsable frame from the daemon: {e}") from None
                    del self._buf[:size + length]
                    return msg
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                return None
            try:
                # TLS may hold decrypted bytes that select() cannot see.
                pending = self.tls and self._sock.pending() > 0
                if not pending:
                    ready, _, _ = select.select([self._sock], [], [], remaining)
                    if not ready:
                        continue
                data = self._sock.recv(65536)
            except ssl.SSLError as e:
                raise errors.ProtocolError(f"reading from {self.address} failed: {e}") from None
            except OSError as e:
                raise errors.ProtocolError(f"reading from {self.address} failed: {e}") from None
            if not data:
                raise errors.ProtocolError(f"the daemon at {self.address} closed the connection")
            self._buf += data

    def call_raw(self, request, timeout=None):
        """Sends a ``contour.v1.Request`` (its request_id is set) and returns the Response,
        Error responses included."""
        request_id = self._next_id
        self._next_id += 1
        request.request_id = request_id
        self.send_bytes(frame(request))
        timeout = self.timeout if timeout is None else timeout
        deadline = time.monotonic() + timeout
        while True:
            msg = self._read_message(deadline)
            if msg is None:
                raise errors.ProtocolError(f"no response from {self.address} within {timeout} s")
            kind = msg.WhichOneof("kind")
            if kind == "response":
                if msg.response.request_id in (request_id, 0):
                    return msg.response
                continue
            self._pushed.append(msg)

    def call(self, request, timeout=None):
        """As call_raw(), raising the typed ApiError for an Error response."""
        response = self.call_raw(request, timeout)
        if response.WhichOneof("body") == "error":
            _raise_api_error(response.error)
        return response

    def request(self, body_name, timeout=None, **fields):
        """Sends a request with body ``body_name`` (e.g. "get_status") and ``fields`` set on
        it; returns the Response."""
        req = api_pb2.Request()
        body = getattr(req, body_name)
        body.SetInParent()
        for k, v in fields.items():
            if isinstance(v, dict):
                getattr(body, k).update(v)
            elif v is not None:
                setattr(body, k, v)
        return self.call(req, timeout)

    def next_push(self, timeout):
        """The next pushed ServerMessage (status_update, event or points), or None after
        ``timeout`` s."""
        if self._pushed:
            return self._pushed.popleft()
        deadline = time.monotonic() + timeout
        while True:
            msg = self._read_message(deadline)
            if msg is None:
                return None
            if msg.WhichOneof("kind") != "response":
                return msg

    # --- requests ---------------------------------------------------------------------------

    def authenticate(self, token):
        """Sends Authenticate; returns the role granted. Raises errors.Unauthenticated."""
        self.role = self.request("authenticate", token=token).authenticated.role
        return self.role

    def status(self):
        """contour.v1.Status"""
        return self.request("get_status").status

    def config(self):
        """contour.v1.Config"""
        return self.request("get_config").config

    def _control(self, control):
        self.session_token = control.session_token if control.holder else ""
        return control

    def acquire_control(self, session_token=None, client_name=None):
        """Takes the control lease (LeaseHeld if another client has it). ``session_token``:
        the ``session_token`` of an earlier Control reply (``self.session_token`` of the client
        whose connection was lost): within [lease] grace_s it takes that lease back while its
        motion goes on. ``client_name``: what every client's Status.lease_holder shows while
        this one holds the lease (printable, at most 64 bytes; default: the connection).
        Returns contour.v1.Control; sets ``self.session_token``."""
        return self._control(self.request("acquire_control",
                                          session_token=session_token or None,
                                          client_name=client_name or None).control)

    def take_control(self, reason=""):
        """An operator takes the lease from whoever holds it, connected or gone; the daemon logs
        it with ``reason``, and the motion in progress goes on under this client. Returns
        contour.v1.Control; sets ``self.session_token``."""
        return self._control(self.request("take_control", reason=reason).control)

    def release_control(self):
        return self._control(self.request("release_control").control)

    def start_trace(self, name="", mode=None, start_mm=None, heading_deg=None, direction=None,
                    params=None, search=False):
        """Starts a trace (needs the lease). ``mode``: "stepwise"/"continuous" or the enum;
        ``start_mm``: (x, y); ``direction``: "cw"/"ccw" or the enum; ``params``: dict of
        TrackerParams overrides in SI names. Returns contour.v1.TraceStarted."""
        if isinstance(mode, str):
            mode = {"stepwise": api_pb2.TRACE_MODE_STEPWISE,
                    "continuous": api_pb2.TRACE_MODE_CONTINUOUS}[mode]
        if isinstance(direction, str):
            direction = {"cw": api_pb2.DIRECTION_CW, "ccw": api_pb2.DIRECTION_CCW}[direction]
        req = api_pb2.Request()
        st = req.start_trace
        st.SetInParent()
        st.name = name or ""
        if mode is not None:
            st.mode = mode
        if start_mm is not None:
            st.start_x_mm, st.start_y_mm = float(start_mm[0]), float(start_mm[1])
        if heading_deg is not None:
            st.heading_deg = float(heading_deg)
        if direction is not None:
            st.direction = direction
        st.search = bool(search)
        for k, v in (params or {}).items():
            st.params[k] = float(v)
        return self.call(req).trace_started

    def abort(self):
        return self.request("abort").ack

    def estop(self):
        return self.request("estop").ack

    def reset_fault(self):
        return self.request("reset_fault").ack

    def home(self):
        return self.request("home").ack

    def list_contours(self, offset=0, limit=0):
        """contour.v1.ContourList (newest first)."""
        return self.request("list_contours", offset=offset, limit=limit).contours

    def contours(self):
        """Every stored contour's ContourInfo, newest first."""
        out = []
        while True:
            page = self.list_contours(offset=len(out), limit=1000)
            out.extend(page.contours)
            if not page.contours or len(out) >= page.total:
                return out

    def get_contour(self, contour_id, offset=0, limit=0):
        """contour.v1.ContourPage"""
        return self.request("get_contour", id=contour_id, offset=offset, limit=limit).contour

    def contour(self, contour_id):
        """(ContourInfo, [ContourPoint]) with every page of points."""
        points = []
        info = None
        while True:
            page = self.get_contour(contour_id, offset=len(points), limit=5000)  # the largest page GetContour allows
            if info is None:
                info = page.info
            points.extend(page.points)
            if not page.more or not page.points:
                return info, points

    def delete_contour(self, contour_id):
        return self.request("delete_contour", id=contour_id).ack

    _REPLAY_MODES = {"joints": "REPLAY_MODE_JOINTS", "path": "REPLAY_MODE_PATH",
                     "contact": "REPLAY_MODE_CONTACT"}

    def start_replay(self, contour_id, speed_scale=1.0, offset_mm=0.0, location=None, mode="path",
                     force_n=None):
        """Starts a replay (needs the lease): ``mode`` "joints", "path" or "contact", on the part
        at ``location`` (a location id; None: where it was traced), contact mode holding
        ``force_n`` (None: the tracing force). contour.v1.ReplayStarted (``recording_id``: the
        contour a contact replay records)."""
        if mode not in self._REPLAY_MODES:
            raise ValueError(f"replay mode must be joints, path or contact, got {mode!r}")
        fields = {"contour_id": contour_id, "speed_scale": float(speed_scale),
                  "normal_offset_mm": float(offset_mm),
                  "mode": api_pb2.ReplayMode.Value(self._REPLAY_MODES[mode])}
        if location is not None:
            fields["location_id"] = int(location)
        if force_n is not None:
            fields["process_force_n"] = float(force_n)
        return self.request("start_replay", **fields).replay_started

    def compare_contours(self, reference_id, other_id, location_id=0, tolerance_mm=0.0):
        """contour.v1.Comparison (with every deviation and the alignment); reads only."""
        return self.request("compare_contours", reference_id=reference_id, other_id=other_id,
                            location_id=location_id, tolerance_mm=float(tolerance_mm)).comparison

    def compare(self, reference_id, other_id, location=None, tolerance_mm=None):
        """The other contour's deviation from the reference along its normal, aligned by the
        location ``location`` of the reference or (None) by registration. Returns the dict of
        ``contourctl compare --json``: ``reference_id``, ``other_id``, ``rms_mm``,
        ``max_out_mm``, ``max_in_mm``, ``features`` (largest first; each ``kind`` "out" | "in",
        ``x_mm``, ``y_mm``, ``s_mm``, ``length_mm``, ``height_mm``)."""
        c = self.compare_contours(reference_id, other_id, location or 0, tolerance_mm or 0.0)
        return {
            "reference_id": c.reference_id,
            "other_id": c.other_id,
            "rms_mm": c.rms_mm,
            "max_out_mm": c.max_out_mm,
            "max_in_mm": c.max_in_mm,
            "features": [{
                "kind": "in" if f.kind == api_pb2.Feature.KIND_IN else "out",
                "x_mm": f.x_mm, "y_mm": f.y_mm, "s_mm": f.s_mm,
                "length_mm": f.length_mm, "height_mm": f.height_mm,
            } for f in c.features],
        }

    def start_locate(self, reference_id, touches_max=0, near=None, params=None):
        """Starts locating a placed part like contour ``reference_id`` (needs the lease).
        ``near`` is (x_mm, y_mm, theta_deg), the expected pose; ``params`` the locate options
        by name (GetConfig's locate_params). Returns the new location's id."""
        fields = {"reference_id": reference_id, "touches_max": int(touches_max)}
        if near is not None:
            fields.update(near_x_mm=float(near[0]), near_y_mm=float(near[1]),
                          near_theta_deg=float(near[2]))
        if params:
            fields["params"] = {k: float(v) for k, v in params.items()}
        return self.request("locate_part", **fields).locate_started.location_id

    def get_location(self, location_id):
        """contour.v1.Location, touches included."""
        return self.request("get_location", id=location_id).location

    def list_locations(self, reference_id=0, offset=0, limit=0):
        """contour.v1.LocationList (newest first, without touches); reference_id 0: all."""
        return self.request("list_locations", reference_id=reference_id, offset=offset,
                            limit=limit).locations

    def locate(self, reference_id, touches_max=0, near=None, params=None, wait=True,
               timeout_s=None, poll_s=0.1):
        """Locates a placed part like contour ``reference_id`` (taking and releasing the lease)
        and, with ``wait``, waits until it is done. Returns the contour.v1.Location (check
        ``ok``; ``message`` says why a part was refused); without ``wait`` the location as it
        stands just after the start."""
        self.acquire_control()
        try:
            location_id = self.start_locate(reference_id, touches_max, near, params)
        finally:
            self.release_control()
        t0 = time.monotonic()
        while True:
            location = self.get_location(location_id)
            if location.done or not wait:
                return location
            if timeout_s is not None and time.monotonic() - t0 > timeout_s:
                raise errors.ProtocolError(
                    f"location {location_id} still running after {timeout_s} s")
            time.sleep(poll_s)

    # --- calibration ------------------------------------------------------------------------

    _ONLY = {None: 0, "compliance": 1, "kinematics": 2}

    def start_calibrate(self, artefact_path, only=None, params=None):
        """Starts a calibration on the artefact described by the part file ``artefact_path``
        (read here and sent as text; needs the lease). ``only``: None (both), "compliance" or
        "kinematics"; ``params``: calibrate options by name (GetConfig's calibrate_params).
        Returns the new calibration's id."""
        if only not in self._ONLY:
            raise ValueError(f"only must be None, 'compliance' or 'kinematics', got {only!r}")
        with open(artefact_path, "r", encoding="utf-8") as f:
            text = f.read()
        fields = {"artefact_json": text, "artefact_name": os.path.basename(str(artefact_path)),
                  "only": self._ONLY[only]}
        if params:
            fields["params"] = {k: float(v) for k, v in params.items()}
        return self.request("calibrate", **fields).calibrate_started.calibration_id

    def calibrate(self, artefact_path, only=None, params=None, wait=True, timeout_s=None,
                  poll_s=0.2):
        """Calibrates the cell on an artefact (taking and releasing the lease) and, with
        ``wait``, waits until it is done. Returns the contour.v1.Calibration (check ``ok``;
        ``message`` says why one was refused); without ``wait`` the record just after the
        start."""
        self.acquire_control()
        try:
            calibration_id = self.start_calibrate(artefact_path, only, params)
        finally:
            self.release_control()
        t0 = time.monotonic()
        while True:
            calibration = self.calibration(calibration_id)
            if calibration.done or not wait:
                return calibration
            if timeout_s is not None and time.monotonic() - t0 > timeout_s:
                raise errors.ProtocolError(
                    f"calibration {calibration_id} still running after {timeout_s} s")
            time.sleep(poll_s)

    def calibration(self, calibration_id=0):
        """contour.v1.Calibration; 0: the active one (NotFound while the nominal model is in
        use)."""
        return self.request("get_calibration", id=calibration_id).calibration

    def calibrations(self):
        """Every stored calibration, newest first, as a contour.v1.CalibrationList (its
        ``active_id`` is 0 while the nominal model is in use)."""
        out = None
        while True:
            page = self.request("list_calibrations",
                                offset=0 if out is None else len(out.calibrations),
                                limit=1000).calibrations
            if out is None:
                out = page
            else:
                out.calibrations.extend(page.calibrations)
            if not page.calibrations or len(out.calibrations) >= page.total:
                return out

    def use_calibration(self, calibration_id):
        """Makes a stored, accepted calibration the model in use (taking and releasing the
        lease); refused (Busy) while the arm moves. Returns the contour.v1.Calibration."""
        self.acquire_control()
        try:
            return self.request("use_calibration", id=calibration_id).calibration
        finally:
            self.release_control()

    def clear_calibration(self):
        """Goes back to the nominal model (taking and releasing the lease); the history stays."""
        self.acquire_control()
        try:
            return self.request("clear_calibration").ack
        finally:
            self.release_control()

    # --- the simulated table's part (contourd --sim only; SimOnly on hardware; no lease) ----

    def sim_place_part(self, path):
        """Puts the part in file ``path`` on the simulated table in place of the one there (the
        file is read here and sent as text). contour.v1.SimPartPlaced; InvalidArgument with the
        part reader's message for a bad file."""
        with open(path, "r", encoding="utf-8") as f:
            text = f.read()
        return self.request("sim_place_part", part_json=text, source=str(path)).sim_part_placed

    def sim_move_part(self, dx_mm=0.0, dy_mm=0.0, dtheta_deg=0.0):
        """Turns the part dtheta_deg about its own origin, then shifts it (dx_mm, dy_mm)."""
        return self.request("sim_move_part", dx_mm=float(dx_mm), dy_mm=float(dy_mm),
                            dtheta_deg=float(dtheta_deg)).ack

    def sim_remove_part(self):
        """Takes the part off the simulated table."""
        return self.request("sim_remove_part").ack

    # --- subscriptions ----------------------------------------------------------------------

    def subscribe(self, rate_hz=10.0, events=False, timeout=None, points=False):
        """Subscribes and yields pushed ``contour.v1.Status`` messages (and ``contour.v1.Event``
        messages if ``events``, ``contour.v1.PointsUpdate`` messages if ``points``: the points
        of the contour being recorded, each once and in order from its first, ``offset`` the
        index of the first in the contour) as they arrive. Stop by breaking out of the loop (the
        generator then unsubscribes). ``timeout``: raise ProtocolError if nothing arrives for
        that long (default: 5 periods + 5 s)."""
        self.request("subscribe", rate_hz=float(rate_hz), events=bool(events),
                     points=bool(points))
        self._subscribed = True
        wait = timeout if timeout is not None else 5.0 / max(rate_hz, 0.1) + 5.0
        try:
            while True:
                msg = self.next_push(wait)
                if msg is None:
                    raise errors.ProtocolError(f"no status update from {self.address} for {wait:.1f} s")
                kind = msg.WhichOneof("kind")
                if kind == "status_update":
                    yield msg.status_update
                elif kind == "event" and events:
                    yield msg.event
                elif kind == "points" and points:
                    yield msg.points
        finally:
            if self._sock is not None:
                try:
                    self.unsubscribe()
                except errors.ContourdError:
                    pass

    def unsubscribe(self):
        self._subscribed = False
        ack = self.request("unsubscribe").ack
        # Drop pushes already queued.
        self._pushed.clear()
        return ack

    # --- helpers ----------------------------------------------------------------------------

    def trace(self, name="", wait=True, timeout_s=None, on_status=None, **kwargs):
        """Starts a trace (taking the lease, releasing it once started) and, with ``wait``,
        waits until the contour is no longer being recorded. ``on_status(status)`` is called
        for every status update and once with the final status. Returns the final ContourInfo (or TraceStarted without wait).
        Raises ProtocolError if ``timeout_s`` passes first."""
        if wait:
            self.request("subscribe", rate_hz=5.0, events=True)
        self.acquire_control()
        started = self.start_trace(name=name, **kwargs)
        self.release_control()
        if not wait:
            return started
        deadline = None if timeout_s is None else time.monotonic() + timeout_s
        try:
            while True:
                msg = self.next_push(0.5)
                if msg is not None and msg.WhichOneof("kind") == "status_update" and on_status:
                    on_status(msg.status_update)
                info = self.get_contour(started.contour_id, limit=1).info
                if not info.in_progress:
                    if on_status:
                        on_status(self.status())  # the final state, however short the trace
                    return info
                if deadline is not None and time.monotonic() > deadline:
                    raise errors.ProtocolError(f"trace {started.contour_id} still running after {timeout_s} s")
        finally:
            self.unsubscribe()

    def replay(self, contour_id, speed_scale=1.0, offset_mm=0.0, wait=True, timeout_s=None,
               on_status=None, location=None, mode="path", force_n=None):
        """Starts a replay (taking and releasing the lease; ``location``, ``mode``, ``force_n`` as
        start_replay()) and, with ``wait``, waits for it to end. Returns a dict: ``completed``,
        ``fault`` (None or (code, message)), ``progress``, ``duration_s`` (tracker clock; contact
        mode: the recording's whole duration, approach and retreat included), ``path_length_mm``,
        ``planned_duration_s``, ``contour_id`` (contact mode: the recorded contour, else None)."""
        if wait:
            self.request("subscribe", rate_hz=5.0, events=True)
        self.acquire_control()
        try:
            started = self.start_replay(contour_id, speed_scale, offset_mm, location=location,
                                        mode=mode, force_n=force_n)
        finally:
            self.release_control()
        recording = started.recording_id or None
        result = {"path_length_mm": started.path_length_mm, "planned_duration_s": started.duration_s,
                  "contour_id": recording}
        if not wait:
            return result
        t0 = time.monotonic()
        deadline = None if timeout_s is None else t0 + timeout_s
        saw_active = False
        fault = None
        t_start = t_end = None
        try:
            while True:
                msg = self.next_push(0.5)
                kind = msg.WhichOneof("kind") if msg is not None else None
                if kind == "event":
                    e = msg.event
                    if e.phase == api_pb2.PHASE_REPLAY:
                        saw_active = True
                        t_start = e.tracker_time_s if t_start is None else t_start
                    elif saw_active:
                        # The duration ends with the replay phase (the retreat is not counted).
                        if t_end is None:
                            t_end = e.tracker_time_s
                        if e.fault != api_pb2.FAULT_NONE and fault is None:
                            fault = (api_pb2.Fault.Name(e.fault)[6:], e.message)
                elif kind == "status_update":
                    s = msg.status_update
                    if on_status:
                        on_status(s)
                    if s.activity == api_pb2.ACTIVITY_REPLAYING:
                        saw_active = True
                        t_start = s.tracker_time_s if t_start is None else t_start
                s = self.status()
                if s.activity != api_pb2.ACTIVITY_REPLAYING and (saw_active or time.monotonic() - t0 > 3.0):
                    if fault is None and s.fault != api_pb2.FAULT_NONE:
                        fault = (api_pb2.Fault.Name(s.fault)[6:], s.fault_message)
                    if t_end is None:
                        t_end = s.tracker_time_s
                    result.update({
                        "completed": fault is None and s.replay_progress >= 0.999,
                        "fault": fault,
                        "progress": s.replay_progress,
                        "duration_s": max(0.0, t_end - t_start) if t_start is not None else 0.0,
                    })
                    if recording is not None:
                        # The store finishes the recording just after the tracker ends it.
                        info = self.get_contour(recording, limit=1).info
                        t_rec = time.monotonic()
                        while info.in_progress and time.monotonic() - t_rec < 5.0:
                            time.sleep(0.05)
                            info = self.get_contour(recording, limit=1).info
                        if info.duration_s > 0.0:
                            result["duration_s"] = info.duration_s
                        result["points"] = info.point_count
                        result["completed"] = result["completed"] and info.closed
                    return result
                if deadline is not None and time.monotonic() > deadline:
                    raise errors.ProtocolError(f"replay of {contour_id} still running after {timeout_s} s")
        finally:
            self.unsubscribe()

    def export_csv(self, contour_id, out):
        """Writes the contour as CSV (contourctl's format) to a path or a text stream; returns
        the number of points."""
        from . import export
        _, points = self.contour(contour_id)
        if isinstance(out, (str, os.PathLike)):
            with open(out, "w", newline="\n") as f:
                export.write_csv(f, points)
        else:
            export.write_csv(out, points)
        return len(points)

    def export_json(self, contour_id, out):
        """Writes the contour as JSON (contourctl's format); returns the number of points."""
        from . import export
        info, points = self.contour(contour_id)
        if isinstance(out, (str, os.PathLike)):
            with open(out, "w") as f:
                export.write_json(f, api_pb2, info, points)
        else:
            export.write_json(out, api_pb2, info, points)
        return len(points)


def force_magnitude_n(status):
    return math.hypot(status.force_x_n, status.force_y_n)
