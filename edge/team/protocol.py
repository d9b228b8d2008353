"""The team's wire protocol: plain dataclasses and their byte encoding (no pickle, nothing executable).

Every message is one ``std_msgs/UInt8MultiArray`` whose ``data`` is::

    b"AGT" + version byte (1) + uint32 big-endian header length + JSON header (UTF-8) + payload

The header names the kind (``delta``, ``claim``, ``goal``, ``heartbeat``), the sender's robot id
and session (a random id per process start, so a restarted robot is recognised), a per-sender
sequence number and stamp, and for a map delta the arrays of its zlib-compressed payload (name,
dtype, shape). A map delta carries whole tiles (a receiver replaces its copy of each tile):

* occupancy log-odds quantised to int8 over [clip_min, clip_max] (step (clip_max - clip_min)/254,
  error at most half a step), explored/visited as packed bits;
* the BVM in information form: precision 1/var and precision-weighted mean mu/var, as float16
  (relative error at most 2^-11 each), byte-shuffled before zlib so the exponent bytes compress;
* goal evidence as float16 (values in [0, 1]; absolute error at most 2^-12), for the sender's goal
  ``goal_index`` (the header says which).

Decoding trusts nothing: a wrong magic or version, an unknown kind, a malformed header, a dtype
outside the allowed set, sizes that do not add up, a payload that inflates past the limit, or NaN
all raise ``ProtocolError`` with a short ``reason`` (the receiver counts drops by reason).
"""

from __future__ import annotations

import json
import math
import re
import struct
import zlib
from dataclasses import dataclass, field

import numpy as np

MAGIC = b"AGT"
VERSION = 1
KINDS = ("delta", "claim", "goal", "heartbeat")
GOAL_EVENTS = ("found", "stop", "switch")
ROBOT_ID = re.compile(r"^[A-Za-z0-9_]{1,32}$")
_ALLOWED_DTYPES = {"int8", "uint8", "float16", "int64"}
_PREFIX = struct.Struct(">3sBI")


class ProtocolError(ValueError):
    """An incoming message was refused; ``reason`` is the drop counter's key."""

    def __init__(self, reason: str, detail: str):
        super().__init__(f"{reason}: {detail}")
        self.reason = reason
        self.detail = detail


@dataclass(frozen=True)
class Envelope:
    """What every message carries: who sent it, which run of that robot, and when."""

    robot: str
    session: str
    seq: int
    stamp: float


@dataclass(frozen=True)
class MapDelta:
    """Whole tiles of one robot's map (changed since its last publication, or all: a refresh).

    Arrays are the quantised wire form; ``quantise_tiles`` / ``dequantise_tiles`` convert from and to
    the map's layers. ``part``/``parts`` number the messages one publication is split into."""

    env: Envelope
    version: int  # the sender's map version at publication
    refresh: bool
    part: int
    parts: int
    tile: int
    resolution_m: float
    logodds_range: tuple[float, float]
    bvm_prior: tuple[float, float]  # (mu0, var0): the receiver must share it to fuse correctly
    arrays: dict[str, np.ndarray] = field(default_factory=dict)
    # The goal the sender's evidence belongs to (its goal index; -1: none yet). Evidence is per
    # goal: a receiver takes it only for the goal it works on itself.
    goal_index: int = -1

    @property
    def n_tiles(self) -> int:
        return int(self.arrays["keys"].shape[0])


@dataclass(frozen=True)
class Claim:
    """A robot's current frontier target for one goal (``cell`` None: it holds no target)."""

    env: Envelope
    goal_index: int
    goal_id: str
    cell: tuple[int, int] | None
    score: float


@dataclass(frozen=True)
class GoalEvent:
    """``found`` (goal evidence confirmed), ``stop`` (an accepted STOP: the goal ends for the whole
    team) or ``switch`` (the sender moved on to ``goal_index``)."""

    env: Envelope
    event: str
    goal_index: int
    goal_id: str
    xy: tuple[float, float] | None = None


@dataclass(frozen=True)
class Heartbeat:
    env: Envelope
    goal_index: int
    map_version: int
    step: int = 0  # decisions made so far (the simulator paces on it; a robot ignores it)


Message = MapDelta | Claim | GoalEvent | Heartbeat


# --- map quantisation ------------------------------------------------------------------------


def logodds_step(lo: float, hi: float) -> float:
    return (hi - lo) / 254.0


def quantise_tiles(
    keys: np.ndarray, layers: dict[str, np.ndarray], logodds_range: tuple[float, float]
) -> dict[str, np.ndarray]:
    """The wire arrays of ``Mapper.export_tiles`` output (keys (n, 2); layers (n, t, t))."""
    lo, hi = logodds_range
    step = logodds_step(lo, hi)
    mid = (lo + hi) / 2.0
    lq = np.clip(np.rint((np.asarray(layers["logodds"], np.float64) - mid) / step), -127, 127)
    var = np.asarray(layers["var"], np.float64)
    prec = 1.0 / var
    out = {
        "keys": np.asarray(keys, np.int64).reshape(-1, 2),
        "logodds": lq.astype(np.int8),
        "explored": np.packbits(np.asarray(layers["explored"], bool), axis=-1),
        "visited": np.packbits(np.asarray(layers["visited"], bool), axis=-1),
        "precision": prec.astype(np.float16),
        "info": (np.asarray(layers["mu"], np.float64) * prec).astype(np.float16),
    }
    if "evidence" in layers:
        out["evidence"] = np.asarray(layers["evidence"], np.float32).astype(np.float16)
    return out


def dequantise_tiles(d: MapDelta) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """(keys, layers) in ``PeerMap.apply_tiles`` layout. Raises ProtocolError on inconsistent arrays."""
    a, t = d.arrays, d.tile
    n = d.n_tiles
    want = {
        "logodds": (np.int8, (n, t, t)),
        "explored": (np.uint8, (n, t, (t + 7) // 8)),
        "visited": (np.uint8, (n, t, (t + 7) // 8)),
        "precision": (np.float16, (n, t, t)),
        "info": (np.float16, (n, t, t)),
        "evidence": (np.float16, (n, t, t)),
    }
    for name, (dt, shape) in want.items():
        if name not in a:
            if name == "evidence":
                continue
            raise ProtocolError("bad_arrays", f"map delta lacks '{name}'")
        if a[name].dtype != np.dtype(dt) or a[name].shape != shape:
            raise ProtocolError(
                "bad_arrays", f"'{name}' is {a[name].dtype} {a[name].shape}, expected {np.dtype(dt)} {shape}"
            )
    extra = set(a) - set(want) - {"keys"}
    if extra:
        raise ProtocolError("bad_arrays", f"unknown arrays {sorted(extra)}")
    prec = a["precision"].astype(np.float64)
    info = a["info"].astype(np.float64)
    if not (np.isfinite(prec).all() and np.isfinite(info).all()):
        raise ProtocolError("nan", "precision or information holds NaN or infinity")
    if not (prec > 0).all():
        raise ProtocolError("bad_values", "a precision is not positive")
    lo, hi = d.logodds_range
    step = logodds_step(lo, hi)
    layers = {
        "logodds": (a["logodds"].astype(np.float64) * step + (lo + hi) / 2.0).astype(np.float32),
        "explored": np.unpackbits(a["explored"], axis=-1, count=t).astype(bool),
        "visited": np.unpackbits(a["visited"], axis=-1, count=t).astype(bool),
        "mu": (info / prec).astype(np.float32),
        "var": (1.0 / prec).astype(np.float32),
    }
    if "evidence" in a:
        ev = a["evidence"].astype(np.float32)
        if not np.isfinite(ev).all():
            raise ProtocolError("nan", "evidence holds NaN or infinity")
        layers["evidence"] = ev
    return a["keys"], layers


# --- encoding --------------------------------------------------------------------------------


def _shuffle(a: np.ndarray) -> bytes:
    """Byte planes of ``a`` (all first bytes, then all second bytes...): exponents compress."""
    b = np.ascontiguousarray(a).view(np.uint8).reshape(-1, a.dtype.itemsize)
    return b.T.tobytes()


def _unshuffle(raw: bytes, dtype: np.dtype, shape: tuple[int, ...]) -> np.ndarray:
    size = dtype.itemsize
    b = np.frombuffer(raw, np.uint8).reshape(size, -1).T
    return np.ascontiguousarray(b).view(dtype).reshape(shape)


def _env_header(env: Envelope, kind: str) -> dict:
    return {"kind": kind, "robot": env.robot, "session": env.session, "seq": env.seq, "stamp": env.stamp}


def encode(msg: Message, level: int = 6) -> bytes:
    payload = b""
    if isinstance(msg, MapDelta):
        head = _env_header(msg.env, "delta")
        head.update(
            version=msg.version,
            refresh=msg.refresh,
            part=msg.part,
            parts=msg.parts,
            tile=msg.tile,
            resolution_m=msg.resolution_m,
            logodds_range=list(msg.logodds_range),
            bvm_prior=list(msg.bvm_prior),
            goal_index=msg.goal_index,
            arrays=[[n, str(a.dtype), list(a.shape)] for n, a in msg.arrays.items()],
        )
        payload = zlib.compress(b"".join(_shuffle(a) for a in msg.arrays.values()), level)
    elif isinstance(msg, Claim):
        head = _env_header(msg.env, "claim")
        head.update(
            goal_index=msg.goal_index,
            goal_id=msg.goal_id,
            cell=None if msg.cell is None else list(msg.cell),
            score=msg.score,
        )
    elif isinstance(msg, GoalEvent):
        head = _env_header(msg.env, "goal")
        head.update(
            event=msg.event,
            goal_index=msg.goal_index,
            goal_id=msg.goal_id,
            xy=None if msg.xy is None else list(msg.xy),
        )
    elif isinstance(msg, Heartbeat):
        head = _env_header(msg.env, "heartbeat")
        head.update(goal_index=msg.goal_index, map_version=msg.map_version, step=msg.step)
    else:
        raise TypeError(f"not a team message: {type(msg).__name__}")
    hb = json.dumps(head, separators=(",", ":"), allow_nan=False).encode()
    return _PREFIX.pack(MAGIC, VERSION, len(hb)) + hb + payload


# --- decoding (untrusted) --------------------------------------------------------------------


def _get(head: dict, key: str, kinds: tuple[type, ...], kind_name: str):
    v = head.get(key)
    if isinstance(v, bool) and bool not in kinds:
        raise ProtocolError("bad_header", f"'{key}' must be {kind_name}, got {v!r}")
    if not isinstance(v, kinds):
        raise ProtocolError("bad_header", f"'{key}' must be {kind_name}, got {v!r}")
    if isinstance(v, float) and not math.isfinite(v):
        raise ProtocolError("nan", f"'{key}' is {v!r}")
    return v


def _num(head: dict, key: str) -> float:
    return float(_get(head, key, (int, float), "a number"))


def _int(head: dict, key: str, lo: int = 0) -> int:
    v = _get(head, key, (int,), "an integer")
    if v < lo:
        raise ProtocolError("bad_header", f"'{key}' = {v} is below {lo}")
    return v


def _str(head: dict, key: str, max_len: int = 128) -> str:
    v = _get(head, key, (str,), "a string")
    if len(v) > max_len:
        raise ProtocolError("bad_header", f"'{key}' is longer than {max_len} characters")
    return v


def _pair(head: dict, key: str, cast=float, nullable: bool = False):
    v = head.get(key)
    if v is None and nullable:
        return None
    if (
        not isinstance(v, list)
        or len(v) != 2
        or not all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in v)
    ):
        raise ProtocolError("bad_header", f"'{key}' must be a pair of numbers, got {v!r}")
    if not all(math.isfinite(x) for x in v):
        raise ProtocolError("nan", f"'{key}' is {v!r}")
    if cast is int and not all(float(x) == int(x) for x in v):
        raise ProtocolError("bad_header", f"'{key}' must be integers, got {v!r}")
    return (cast(v[0]), cast(v[1]))


def decode(data: bytes, max_bytes: int = 1_000_000) -> Message:
    """One message from its bytes; ``max_bytes`` bounds the message and its inflated payload."""
    if len(data) > max_bytes:
        raise ProtocolError("too_large", f"{len(data)} bytes > {max_bytes}")
    if len(data) < _PREFIX.size:
        raise ProtocolError("truncated", f"{len(data)} bytes is shorter than the prefix")
    magic, version, hlen = _PREFIX.unpack_from(data)
    if magic != MAGIC:
        raise ProtocolError("bad_magic", f"starts with {bytes(magic)!r}")
    if version != VERSION:
        raise ProtocolError("unknown_version", f"protocol version {version}, this robot speaks {VERSION}")
    if _PREFIX.size + hlen > len(data):
        raise ProtocolError("truncated", f"header of {hlen} bytes runs past the message")
    try:
        head = json.loads(bytes(data[_PREFIX.size : _PREFIX.size + hlen]))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ProtocolError("bad_header", f"header is not JSON ({exc})") from None
    if not isinstance(head, dict):
        raise ProtocolError("bad_header", "header is not an object")
    payload = bytes(data[_PREFIX.size + hlen :])
    kind = head.get("kind")
    if kind not in KINDS:
        raise ProtocolError("unknown_kind", f"kind {kind!r}")
    robot = _str(head, "robot", 32)
    if not ROBOT_ID.match(robot):
        raise ProtocolError("bad_header", f"robot id {robot!r} is not [A-Za-z0-9_]{{1,32}}")
    env = Envelope(robot, _str(head, "session", 64), _int(head, "seq"), _num(head, "stamp"))
    if kind != "delta" and payload:
        raise ProtocolError("bad_size", f"a {kind} carries no payload, got {len(payload)} bytes")
    if kind == "claim":
        return Claim(
            env,
            _int(head, "goal_index"),
            _str(head, "goal_id"),
            _pair(head, "cell", int, True),
            _num(head, "score"),
        )
    if kind == "goal":
        event = _str(head, "event")
        if event not in GOAL_EVENTS:
            raise ProtocolError("bad_header", f"goal event {event!r} is not one of {GOAL_EVENTS}")
        return GoalEvent(
            env, event, _int(head, "goal_index"), _str(head, "goal_id"), _pair(head, "xy", float, True)
        )
    if kind == "heartbeat":
        # goal_index -1: no goal yet
        return Heartbeat(env, _int(head, "goal_index", -1), _int(head, "map_version"), _int(head, "step"))
    return _decode_delta(head, env, payload, max_bytes)


def _decode_delta(head: dict, env: Envelope, payload: bytes, max_bytes: int) -> MapDelta:
    tile = _int(head, "tile", 1)
    part, parts = _int(head, "part"), _int(head, "parts", 1)
    if part >= parts:
        raise ProtocolError("bad_header", f"part {part} of {parts}")
    specs = head.get("arrays")
    if not isinstance(specs, list) or len(specs) > 16:
        raise ProtocolError("bad_header", "'arrays' must be a list of at most 16 [name, dtype, shape]")
    layout = []
    total = 0
    for s in specs:
        if (
            not isinstance(s, list)
            or len(s) != 3
            or not isinstance(s[0], str)
            or s[1] not in _ALLOWED_DTYPES
            or not isinstance(s[2], list)
            or not all(isinstance(x, int) and not isinstance(x, bool) and 0 <= x <= 1 << 20 for x in s[2])
        ):
            raise ProtocolError("bad_header", f"array spec {s!r}")
        dt = np.dtype(s[1])
        n = dt.itemsize * math.prod(s[2])
        total += n
        layout.append((s[0], dt, tuple(s[2]), n))
    if total > max_bytes:
        raise ProtocolError("too_large", f"arrays would inflate to {total} bytes > {max_bytes}")
    inflater = zlib.decompressobj()
    try:
        raw = inflater.decompress(payload, total + 1)
    except zlib.error as exc:
        raise ProtocolError("bad_payload", f"payload does not inflate ({exc})") from None
    if len(raw) != total or inflater.unconsumed_tail or not inflater.eof:
        raise ProtocolError("bad_size", f"payload inflates to {len(raw)}+ bytes, the header says {total}")
    arrays: dict[str, np.ndarray] = {}
    off = 0
    for name, dt, shape, n in layout:
        arrays[name] = _unshuffle(raw[off : off + n], dt, shape)
        off += n
    keys = arrays.get("keys")
    if keys is None or keys.dtype != np.int64 or keys.ndim != 2 or keys.shape[1] != 2:
        raise ProtocolError("bad_arrays", "'keys' must be an (n, 2) int64 array")
    return MapDelta(
        env,
        _int(head, "version"),
        bool(_get(head, "refresh", (bool,), "a boolean")),
        part,
        parts,
        tile,
        _num(head, "resolution_m"),
        _pair(head, "logodds_range"),
        _pair(head, "bvm_prior"),
        arrays,
        _int(head, "goal_index", -1),
    )
