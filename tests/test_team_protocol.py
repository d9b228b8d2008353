"""The team's wire protocol: exact round trips, hand-checked quantisation bounds, and every refusal."""

from __future__ import annotations

import json
import struct
import zlib

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from edge.team.protocol import (
    Claim,
    Envelope,
    GoalEvent,
    Heartbeat,
    MapDelta,
    ProtocolError,
    decode,
    dequantise_tiles,
    encode,
    logodds_step,
    quantise_tiles,
)

ENV = Envelope("robot1", "abc123", 7, 1234.5)
RANGE = (-3.0, 3.5)  # the go1/sim profiles' occupancy clips
T = 8


def _tiles(n=2, seed=0):
    rng = np.random.default_rng(seed)
    layers = {
        "logodds": rng.uniform(*RANGE, (n, T, T)).astype(np.float32),
        "explored": rng.random((n, T, T)) < 0.5,
        "visited": rng.random((n, T, T)) < 0.1,
        "mu": rng.uniform(0, 1, (n, T, T)).astype(np.float32),
        "var": rng.uniform(0.01, 0.5, (n, T, T)).astype(np.float32),
        "evidence": rng.uniform(0, 1, (n, T, T)).astype(np.float32),
    }
    keys = np.array([[0, 0], [-3, 5]][:n], dtype=np.int64)
    return keys, layers


def _delta(keys, layers, **kw) -> MapDelta:
    base = dict(
        env=ENV,
        version=42,
        refresh=False,
        part=0,
        parts=1,
        tile=T,
        resolution_m=0.05,
        logodds_range=RANGE,
        bvm_prior=(0.5, 0.5),
        arrays=quantise_tiles(keys, layers, RANGE),
    )
    base.update(kw)
    return MapDelta(**base)


@pytest.mark.parametrize(
    "msg",
    [
        Claim(ENV, 3, "ep7/3", (120, -45), 0.875),
        Claim(ENV, 0, "g", None, 0.0),
        GoalEvent(ENV, "stop", 2, "ep7/2", (1.25, -3.5)),
        GoalEvent(ENV, "switch", 4, "ep7/4"),
        Heartbeat(ENV, 5, 99, 12),
        Heartbeat(ENV, -1, 0, 0),
    ],
)
def test_small_messages_round_trip_exactly(msg):
    assert decode(encode(msg)) == msg


def test_a_delta_round_trips_its_wire_arrays_exactly():
    keys, layers = _tiles()
    d = _delta(keys, layers, goal_index=3)
    back = decode(encode(d))
    assert isinstance(back, MapDelta)
    assert (back.env, back.version, back.refresh, back.tile, back.logodds_range) == (ENV, 42, False, T, RANGE)
    assert back.goal_index == 3
    assert set(back.arrays) == set(d.arrays)
    for name, a in d.arrays.items():
        assert back.arrays[name].dtype == a.dtype and np.array_equal(back.arrays[name], a), name


def test_quantisation_error_bounds_hand_checked():
    # log-odds: step (3.5 - -3.0) / 254 = 0.025590551; 1.0 -> round((1.0 - 0.25) / step) = 29 ->
    # 29 * step + 0.25 = 0.992126, an error of 0.007874 (at most half a step, 0.012795).
    step = logodds_step(*RANGE)
    assert step == pytest.approx(0.025590551, abs=1e-9)
    keys = np.array([[0, 0]], dtype=np.int64)
    layers = {
        "logodds": np.full((1, T, T), 1.0, np.float32),
        "explored": np.ones((1, T, T), bool),
        "visited": np.zeros((1, T, T), bool),
        "mu": np.full((1, T, T), 0.8, np.float32),
        "var": np.full((1, T, T), 0.3, np.float32),
    }
    layers["logodds"][0, 0, 1] = 3.5  # the clip maps to +127 exactly
    layers["logodds"][0, 0, 2] = -3.0
    d = decode(encode(_delta(keys, layers)))
    assert d.arrays["logodds"][0, 0, 0] == 29
    _, back = dequantise_tiles(d)
    assert back["logodds"][0, 0, 0] == pytest.approx(0.992126, abs=1e-6)
    assert back["logodds"][0, 0, 1] == pytest.approx(3.5, abs=1e-6)
    assert back["logodds"][0, 0, 2] == pytest.approx(-3.0, abs=1e-6)
    # BVM: precision 1/0.3 = 3.3333 -> float16 3.33398; info 0.8/0.3 = 2.6667 -> float16 2.66602:
    # var 1/3.33398 = 0.299941, mu 2.66602/3.33398 = 0.799649.
    assert back["var"][0, 0, 0] == pytest.approx(0.299941, abs=2e-6)
    assert back["mu"][0, 0, 0] == pytest.approx(0.799649, abs=2e-6)
    assert "evidence" not in back


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 10_000))
def test_dequantised_tiles_stay_within_the_stated_bounds(seed):
    keys, layers = _tiles(seed=seed)
    k, back = dequantise_tiles(decode(encode(_delta(keys, layers))))
    assert np.array_equal(k, keys)
    assert np.abs(back["logodds"] - layers["logodds"]).max() <= logodds_step(*RANGE) / 2 + 1e-6
    assert np.array_equal(back["explored"], layers["explored"])
    assert np.array_equal(back["visited"], layers["visited"])
    # float16 keeps 11 significant bits: each of precision and info within 2^-11 relative, so
    # var within 2^-11 and mu = info / precision within 2^-10 (relative), plus rounding.
    assert (np.abs(back["var"] - layers["var"]) / layers["var"]).max() <= 2**-11 + 1e-6
    assert (np.abs(back["mu"] - layers["mu"]) / np.maximum(layers["mu"], 1e-3)).max() <= 2**-10 + 1e-5
    assert np.abs(back["evidence"] - layers["evidence"]).max() <= 2**-12 + 1e-7


def _raw(head: dict, payload: bytes = b"", version: int = 1, magic: bytes = b"AGT") -> bytes:
    hb = json.dumps(head).encode()
    return struct.pack(">3sBI", magic, version, len(hb)) + hb + payload


def _mangled_delta(change) -> bytes:
    keys, layers = _tiles(1)
    data = encode(_delta(keys, layers))
    hlen = struct.unpack_from(">3sBI", data)[2]
    head = json.loads(data[8 : 8 + hlen])
    payload = data[8 + hlen :]
    head, payload = change(head, payload)
    return _raw(head, payload)


HB = {"kind": "heartbeat", "robot": "robot1", "session": "s", "seq": 1, "stamp": 1.0, "goal_index": 0}
HB.update(map_version=0, step=0)


@pytest.mark.parametrize(
    ("data", "reason"),
    [
        (b"AG", "truncated"),
        (_raw(HB, magic=b"XYZ"), "bad_magic"),
        (_raw(HB, version=2), "unknown_version"),
        (struct.pack(">3sBI", b"AGT", 1, 500) + b"{}", "truncated"),
        (struct.pack(">3sBI", b"AGT", 1, 3) + b"{x]", "bad_header"),
        (_raw([1, 2]), "bad_header"),
        (_raw({**HB, "kind": "teleport"}), "unknown_kind"),
        (_raw({**HB, "robot": "robot 1; rm"}), "bad_header"),
        (_raw({**HB, "seq": "7"}), "bad_header"),
        (_raw({**HB, "seq": True}), "bad_header"),
        (_raw({**HB, "stamp": float("nan")}), "nan"),
        (_raw({**HB, "goal_index": -5}), "bad_header"),
        (_raw(HB, b"extra"), "bad_size"),
        (_raw({**HB, "kind": "goal", "event": "explode", "goal_id": "g"}), "bad_header"),
        (_raw({**HB, "kind": "claim", "goal_id": "g", "cell": [1.5, 2], "score": 1.0}), "bad_header"),
        (_raw({**HB, "kind": "claim", "goal_id": "g", "cell": [1, 2], "score": float("inf")}), "nan"),
        (b"AGT\x01" + b"\x00" * 2_000_000, "too_large"),
        (_mangled_delta(lambda h, p: (h, b"not zlib")), "bad_payload"),
        (_mangled_delta(lambda h, p: (h, zlib.compress(b"short"))), "bad_size"),
        (_mangled_delta(lambda h, p: (h, zlib.compress(zlib.decompress(p) + b"tail"))), "bad_size"),
        (_mangled_delta(lambda h, p: ({**h, "arrays": [["keys", "float64", [1, 2]]]}, p)), "bad_header"),
        (
            _mangled_delta(lambda h, p: ({**h, "arrays": [["keys", "int64", [1 << 19, 1 << 19]]]}, p)),
            "too_large",
        ),
        (_mangled_delta(lambda h, p: ({**h, "part": 3, "parts": 2}, p)), "bad_header"),
        (_mangled_delta(lambda h, p: ({**h, "refresh": "yes"}, p)), "bad_header"),
    ],
)
def test_malformed_messages_are_refused_with_their_reason(data, reason):
    with pytest.raises(ProtocolError) as e:
        decode(data)
    assert e.value.reason == reason


@pytest.mark.parametrize(
    ("change", "reason", "message"),
    [
        (lambda a: a.pop("info"), "bad_arrays", "lacks 'info'"),
        (lambda a: a.__setitem__("logodds", a["logodds"][:, :4]), "bad_arrays", "'logodds'"),
        (lambda a: a.__setitem__("extra", np.zeros(3, np.uint8)), "bad_arrays", "unknown arrays"),
        (lambda a: a["precision"].__setitem__((0, 0, 0), np.nan), "nan", "NaN"),
        (lambda a: a["precision"].__setitem__((0, 0, 0), -1.0), "bad_values", "not positive"),
        (lambda a: a["evidence"].__setitem__((0, 0, 0), np.inf), "nan", "evidence"),
    ],
)
def test_inconsistent_map_arrays_are_refused(change, reason, message):
    keys, layers = _tiles(1)
    d = _delta(keys, layers)
    change(d.arrays)
    back = decode(encode(d))
    with pytest.raises(ProtocolError, match=message) as e:
        dequantise_tiles(back)
    assert e.value.reason == reason
