"""One robot's end of the team: what it publishes, what it knows of its peers, what it refused.

No coordinator and no shared memory: each robot publishes its own map deltas, claim, goal events
and heartbeats, and keeps, per peer, the latest tiles received (a ``PeerMap``), the latest claim
and whether the peer is alive. Everything that arrives is untrusted and goes through ``decode``
and the checks here; a refused message is dropped, counted by reason (``drops``) and logged (the
first of each reason, then every 100th), and never touches the maps.

Map publication (``publish_map``, at ``map.update_hz``): the tiles changed since the last
publication, plus a rolling refresh: a share of all tiles each time, so that every tile goes out
at least once per ``team.refresh_period_s``. A late joiner, or a robot that lost deltas, holds a
complete, current copy after one refresh period, with no full broadcast every tick. A new or
returning peer restarts the round, so it converges within one period from then.

Per tile, a receiver keeps the sender's map version of the copy it holds and ignores an older
one: applying any set of messages, in any order, any number of times, gives the same map.
"""

from __future__ import annotations

import logging
import math
import time
import uuid
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from edge.config.schema import EdgeConfig
from edge.mapping.frame import MapGeometry
from edge.mapping.mapper import TiledLayers
from edge.mapping.peer import PeerMap
from edge.team.protocol import (
    ROBOT_ID,
    Claim,
    Envelope,
    GoalEvent,
    Heartbeat,
    MapDelta,
    Message,
    ProtocolError,
    decode,
    dequantise_tiles,
    encode,
    quantise_tiles,
)
from edge.team.transport import Transport

log = logging.getLogger("edge.team")

CHANNEL_OF = {MapDelta: "map", Claim: "claims", GoalEvent: "goals", Heartbeat: "heartbeat"}


def parse_peers(spec: str) -> tuple[str, ...]:
    ids = tuple(p.strip() for p in spec.split(",") if p.strip())
    for p in ids:
        if not ROBOT_ID.match(p):
            raise ValueError(f"team.peers: {p!r} is not a robot id ([A-Za-z0-9_], 1 to 32 characters)")
    return ids


@dataclass
class PeerState:
    robot: str
    session: str
    map: PeerMap
    last_heard: float
    alive: bool = True
    claim: Claim | None = None
    goal_index: int = 0
    step: int = 0
    map_version: int = 0
    tile_versions: dict[tuple[int, int], int] = field(default_factory=dict)
    last_seq: dict[str, int] = field(default_factory=dict)
    tokens: float = 0.0
    refilled: float = 0.0
    retired_sessions: set[str] = field(default_factory=set)


@dataclass
class Traffic:
    """Bytes and messages this robot sent, per kind (deltas and refreshes apart)."""

    bytes: Counter = field(default_factory=Counter)
    messages: Counter = field(default_factory=Counter)

    def add(self, kind: str, n: int) -> None:
        self.bytes[kind] += n
        self.messages[kind] += 1


class TeamLink:
    def __init__(
        self,
        cfg: EdgeConfig,
        transport: Transport,
        robot_id: str | None = None,
        session: str | None = None,
        wall: Callable[[], float] = time.monotonic,
        stamp: Callable[[], float] = time.time,
    ):
        tc = cfg.team
        self.cfg, self.tc = cfg, tc
        self.robot = robot_id or tc.robot_id
        if not ROBOT_ID.match(self.robot):
            raise ValueError(f"team.robot_id: {self.robot!r} is not a robot id ([A-Za-z0-9_], 1 to 32 chars)")
        self.allowed = parse_peers(tc.peers)
        if self.robot in self.allowed:
            raise ValueError(f"team.peers lists this robot's own id {self.robot!r}")
        self.session = session or uuid.uuid4().hex[:12]
        self.transport = transport
        self.wall, self.stamp = wall, stamp
        self.geometry = MapGeometry.from_config(cfg.map)
        self.peers: dict[str, PeerState] = {}
        self.drops: Counter = Counter()
        self.traffic = Traffic()
        self.received: Counter = Counter()
        self.events: list[GoalEvent] = []  # goal events from peers not yet taken (``take_events``)
        self._seen_events: set[tuple[str, str, str, int]] = set()
        self._seq = 0
        self._sent_version = -1
        self._next_map = -math.inf
        self._next_heartbeat = -math.inf
        self._cursor = 0  # rolling refresh position in the sorted tile keys
        self.goal_index = -1  # the goal this robot works on: peers' evidence counts only for it
        self.on_peer_change: Callable[[str, str], None] | None = None
        # Joins, losses, returns and restarts of peers, in order (``status``): robot, what, the
        # Unix time, this robot's goal index then, and for a loss how long the peer had been
        # silent and whether a claim expired with it.
        self.peer_events: list[dict] = []

    # --- sending -----------------------------------------------------------------------------

    def _env(self) -> Envelope:
        self._seq += 1
        return Envelope(self.robot, self.session, self._seq, float(self.stamp()))

    def _send(self, msg: Message, kind: str | None = None) -> int:
        data = encode(msg)
        self.transport.send(CHANNEL_OF[type(msg)], data)
        self.traffic.add(kind or CHANNEL_OF[type(msg)], len(data))
        return len(data)

    def publish_map(self, mapper: TiledLayers, now: float, force: bool = False) -> int:
        """Changed tiles and this publication's share of the rolling refresh, at ``map.update_hz``
        of ``now`` (the runtime's clock). Returns the bytes sent."""
        if not force and now < self._next_map:
            return 0
        period = 1.0 / self.cfg.map.update_hz
        self._next_map = now + period - 1e-9
        changed = mapper.changed_tiles(self._sent_version, evidence=True)
        version = mapper.version
        every = sorted(set().union(*(s.tiles for s in mapper.stores.values())))
        share = math.ceil(len(every) / max(1.0, self.tc.refresh_period_s * self.cfg.map.update_hz))
        if self._cursor >= len(every):
            self._cursor = 0
        rolling = every[self._cursor : self._cursor + share]
        self._cursor += share
        fresh = set(changed)
        rolling = [k for k in rolling if k not in fresh]
        sent = self.send_tiles(mapper, changed, version, refresh=False)
        sent += self.send_tiles(mapper, rolling, version, refresh=True)
        self._sent_version = version
        return sent

    def send_tiles(self, mapper: TiledLayers, keys: list, version: int, refresh: bool) -> int:
        """Send ``keys`` of ``mapper`` (split into messages of ``max_tiles_per_message``); bytes sent."""
        if not keys:
            return 0
        occ, bvm = self.cfg.occupancy, self.cfg.bvm
        k = self.tc.max_tiles_per_message
        chunks = [keys[i : i + k] for i in range(0, len(keys), k)]
        sent = 0
        for part, chunk in enumerate(chunks):
            karr, layers = mapper.export_tiles(chunk, evidence=True)
            msg = MapDelta(
                self._env(),
                version,
                refresh,
                part,
                len(chunks),
                self.geometry.tile,
                self.cfg.map.resolution_m,
                (occ.clip_min, occ.clip_max),
                (bvm.mu0, bvm.var0),
                quantise_tiles(karr, layers, (occ.clip_min, occ.clip_max)),
                self.goal_index,
            )
            sent += self._send(msg, "refresh" if refresh else "delta")
        return sent

    def start_goal(self, goal_index: int) -> None:
        """This robot moves on to ``goal_index``: goal evidence is per goal, so every peer's copy of
        its evidence (of an earlier goal) goes; occupancy and value maps stay. From now on a peer's
        evidence is taken only from deltas for this goal (a peer still on the previous one, or
        already on the next, sends occupancy and value map that count, evidence that does not)."""
        self.goal_index = goal_index
        for p in self.peers.values():
            p.map.stores["goals"].clear()

    def restart_refresh(self) -> None:
        """Start the rolling refresh round over (a peer joined or came back)."""
        self._cursor = 0

    def publish_claim(self, goal_index: int, goal_id: str, cell, score: float) -> None:
        cell = None if cell is None else (int(cell[0]), int(cell[1]))
        score = float(score) if math.isfinite(score) else 0.0
        self._send(Claim(self._env(), goal_index, goal_id, cell, score))

    def publish_goal_event(self, event: str, goal_index: int, goal_id: str, xy=None) -> None:
        xy = None if xy is None else (float(xy[0]), float(xy[1]))
        self._send(GoalEvent(self._env(), event, goal_index, goal_id, xy))

    def heartbeat(self, goal_index: int, map_version: int, step: int = 0, force: bool = False) -> bool:
        """At ``team.heartbeat_hz`` of the wall clock (or now, with ``force``)."""
        t = self.wall()
        if not force and t < self._next_heartbeat:
            return False
        self._next_heartbeat = t + 1.0 / self.tc.heartbeat_hz
        self._send(Heartbeat(self._env(), goal_index, map_version, step))
        return True

    # --- receiving ---------------------------------------------------------------------------

    def poll(self) -> None:
        """Take in what arrived, then drop peers silent for ``team.heartbeat_timeout_s``."""
        for channel, data in self.transport.poll():
            self.receive(channel, data)
        self.expire()

    def expire(self) -> None:
        t = self.wall()
        for p in self.peers.values():
            if p.alive and t - p.last_heard > self.tc.heartbeat_timeout_s:
                p.alive = False
                claimed = p.claim is not None and p.claim.cell is not None
                p.claim = None
                log.warning(
                    "team: peer %s silent for %.1f s: dropped (claim expired, tiles kept as last known)",
                    p.robot,
                    t - p.last_heard,
                )
                self._notify(p.robot, "lost", silent_s=round(t - p.last_heard, 3), claim_expired=claimed)

    def _notify(self, robot: str, what: str, **info) -> None:
        ev = {"robot": robot, "what": what, "time": round(time.time(), 3), "goal_index": self.goal_index}
        self.peer_events.append({**ev, **info})
        if self.on_peer_change is not None:
            self.on_peer_change(robot, what)

    def _drop(self, reason: str, detail: str, robot: str = "?") -> None:
        self.drops[reason] += 1
        n = self.drops[reason]
        if n == 1 or n % 100 == 0:
            log.warning("team: dropped a message from %s (%s, %d so far): %s", robot, reason, n, detail)

    def receive(self, channel: str, data: bytes) -> Message | None:
        """Check and apply one message; returns it, or None when it was dropped. Never raises on
        bad input."""
        try:
            msg = decode(data, self.tc.max_message_bytes)
        except ProtocolError as exc:
            self._drop(exc.reason, exc.detail)
            return None
        robot = msg.env.robot
        if robot == self.robot:
            if msg.env.session != self.session:
                self._drop("duplicate_id", f"another robot also calls itself {robot!r}", robot)
            return None  # our own message, echoed by the middleware
        if CHANNEL_OF[type(msg)] != channel:
            self._drop("wrong_channel", f"a {type(msg).__name__} on channel {channel!r}", robot)
            return None
        peer = self._admit(msg)
        if peer is None:
            return None
        try:
            ok = self._apply(peer, msg)
        except ProtocolError as exc:
            self._drop(exc.reason, exc.detail, robot)
            return None
        if ok:
            self.received[type(msg).__name__] += 1
        return msg if ok else None

    def _admit(self, msg: Message) -> PeerState | None:
        """The sender's state, once it passed identity, session and flood checks."""
        env, t = msg.env, self.wall()
        if self.allowed and env.robot not in self.allowed:
            self._drop("unknown_robot", f"{env.robot!r} is not in team.peers", env.robot)
            return None
        peer = self.peers.get(env.robot)
        if peer is None:
            if len(self.peers) >= self.tc.max_peers:
                self._drop("too_many_peers", f"already tracking {len(self.peers)} peers", env.robot)
                return None
            peer = PeerState(env.robot, env.session, PeerMap(self.cfg, env.robot), t)
            peer.tokens, peer.refilled = self.tc.max_messages_per_s, t
            self.peers[env.robot] = peer
            log.info("team: peer %s joined (session %s)", env.robot, env.session)
            self.restart_refresh()
            self._notify(env.robot, "joined")
        elif env.session != peer.session:
            if env.session in peer.retired_sessions:
                self._drop("stale_session", f"a message from {env.robot}'s previous run", env.robot)
                return None
            log.info("team: peer %s restarted (session %s -> %s)", env.robot, peer.session, env.session)
            peer.retired_sessions.add(peer.session)
            peer.session = env.session
            peer.tile_versions.clear()  # its map versions start over; its old tiles stay until replaced
            peer.last_seq.clear()
            peer.claim = None
            self.restart_refresh()
            self._notify(env.robot, "restarted")
        # Flood: a token bucket per peer, max_messages_per_s deep and refilled at that rate.
        rate = self.tc.max_messages_per_s
        peer.tokens = min(rate, peer.tokens + (t - peer.refilled) * rate)
        peer.refilled = t
        if peer.tokens < 1.0:
            self._drop("flood", f"more than {rate:g} messages/s", env.robot)
            return None
        peer.tokens -= 1.0
        peer.last_heard = t
        if not peer.alive:
            peer.alive = True
            log.info("team: peer %s is back", env.robot)
            self.restart_refresh()
            self._notify(env.robot, "returned")
        return peer

    def _fresh(self, peer: PeerState, kind: str, seq: int) -> bool:
        last = peer.last_seq.get(kind, -1)
        if seq <= last:
            self._drop("stale", f"{kind} seq {seq} after {last}", peer.robot)
            return False
        peer.last_seq[kind] = seq
        return True

    def _apply(self, peer: PeerState, msg: Message) -> bool:
        if isinstance(msg, Heartbeat):
            if not self._fresh(peer, "heartbeat", msg.env.seq):
                return False
            peer.goal_index, peer.map_version, peer.step = msg.goal_index, msg.map_version, msg.step
            return True
        if isinstance(msg, Claim):
            if not self._fresh(peer, "claim", msg.env.seq):
                return False
            if msg.cell is not None and not bool(self.geometry.inside(msg.cell[0], msg.cell[1])):
                raise ProtocolError("out_of_range", f"claimed cell {msg.cell} is beyond the map's hard limit")
            peer.claim = msg
            return True
        if isinstance(msg, GoalEvent):
            key = (peer.robot, peer.session, msg.event, msg.goal_index)
            if key in self._seen_events:
                return False  # a repeat (events are sent more than once on purpose)
            self._seen_events.add(key)
            self.events.append(msg)
            return True
        return self._apply_delta(peer, msg)

    def _apply_delta(self, peer: PeerState, d: MapDelta) -> bool:
        g, occ, bvm = self.geometry, self.cfg.occupancy, self.cfg.bvm
        if d.tile != g.tile or not math.isclose(d.resolution_m, self.cfg.map.resolution_m, rel_tol=1e-9):
            raise ProtocolError(
                "geometry_mismatch",
                f"tiles of {d.tile} cells at {d.resolution_m} m, this robot maps {g.tile} at "
                f"{self.cfg.map.resolution_m} m",
            )
        if not (
            np.allclose(d.bvm_prior, (bvm.mu0, bvm.var0))
            and np.allclose(d.logodds_range, (occ.clip_min, occ.clip_max))
        ):
            raise ProtocolError(
                "prior_mismatch",
                f"BVM prior {d.bvm_prior} / log-odds range {d.logodds_range} differ from this robot's",
            )
        if d.n_tiles > self.tc.max_tiles_per_message:
            raise ProtocolError("too_many_tiles", f"{d.n_tiles} tiles > team.max_tiles_per_message")
        keys, layers = dequantise_tiles(d)
        if d.goal_index != self.goal_index:
            layers.pop("evidence", None)  # evidence of another goal than this robot's
        klist = [tuple(k) for k in keys.tolist()]
        if len(set(klist)) != len(klist):
            raise ProtocolError("bad_arrays", "a tile key repeats")
        newer = [i for i, k in enumerate(klist) if peer.tile_versions.get(k, -1) <= d.version]
        if len(newer) < len(klist):
            self.drops["stale_tiles"] += len(klist) - len(newer)
        if not newer:
            return False
        idx = np.array(newer)
        try:
            peer.map.apply_tiles(keys[idx], {n: a[idx] for n, a in layers.items()})
        except ValueError as exc:
            reason = "out_of_range" if "hard limit" in str(exc) else "bad_tiles"
            raise ProtocolError(reason, str(exc)) from None
        for i in newer:
            peer.tile_versions[klist[i]] = d.version
        peer.map_version = max(peer.map_version, d.version)
        return True

    # --- what the decision layer reads -------------------------------------------------------

    def peer_maps(self) -> list[PeerMap]:
        """Every peer's map as last known (a dropped peer's tiles stay), ordered by robot id."""
        return [self.peers[r].map for r in sorted(self.peers)]

    def order(self) -> list[str]:
        """The team's allocation order: every known robot id, this one included, sorted."""
        return sorted({self.robot, *self.peers})

    def peer_targets(self, goal_index: int) -> list[tuple[int, int]]:
        """Cells claimed for ``goal_index`` by live peers ahead of this robot in the order (the
        paper's sequential greedy: robot i penalises its predecessors' targets)."""
        out = []
        for r in sorted(self.peers):
            p = self.peers[r]
            c = p.claim
            if (
                r < self.robot
                and p.alive
                and c is not None
                and c.cell is not None
                and c.goal_index == goal_index
            ):
                out.append(c.cell)
        return out

    def alive(self) -> list[str]:
        return sorted(r for r, p in self.peers.items() if p.alive)

    def take_events(self) -> list[GoalEvent]:
        out, self.events = self.events, []
        return out

    def status(self) -> dict:
        return {
            "robot": self.robot,
            "peers": {
                r: {
                    "alive": p.alive,
                    "goal_index": p.goal_index,
                    "tiles": len(p.tile_versions),
                    "step": p.step,
                    "claim": None if p.claim is None or p.claim.cell is None else list(p.claim.cell),
                }
                for r, p in sorted(self.peers.items())
            },
            "drops": dict(self.drops),
            "sent_bytes": dict(self.traffic.bytes),
            "peer_events": list(self.peer_events),
        }

    def close(self) -> None:
        self.transport.close()
