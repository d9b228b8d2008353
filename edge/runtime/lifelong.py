"""The lifelong map across restarts: what ``edge run`` restores at start and what it checkpoints.

``restore`` reads the checkpoint folder once, before anything is written (a failed start leaves it
as it was): the newest checkpoint every section of which imports into throwaway objects, else
the previous file, else an empty map. The map and memory sections wait for the agent (built with
the first frame's intrinsics); the goal queue goes to the goal manager at once."""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass

from edge.config.schema import EdgeConfig
from edge.decision.memory import ObjectMemory
from edge.mapping.frame import intrinsics_from_config
from edge.mapping.mapper import Mapper
from edge.runtime.checkpoint import Checkpoint, Checkpointer
from edge.runtime.goals import GoalManager

log = logging.getLogger("edge.runtime")

Sections = dict[str, tuple[dict, dict]]


@dataclass(frozen=True)
class Restored:
    pending: Sections  # map and memory, for the agent
    seq: int


def restore(ckr: Checkpointer, cfg: EdgeConfig, goals: GoalManager) -> Restored | None:
    """Lock the folder and load the lifelong state into ``goals`` (the queue) and the returned
    sections (the map); None for an empty start."""
    ckr.prepare()
    while (ck := ckr.load()) is not None:
        try:
            check_restorable(ck, cfg, goals.clock)
        except (KeyError, TypeError, ValueError) as exc:
            ckr.quarantine(ck.path, "incompatible", str(exc))
            ckr.loaded_cells = 0
            continue
        if "goals" in ck.sections:
            goals.import_state(*ck.sections["goals"])
        log.info(
            "restored checkpoint %s (seq %d, %.0f s old): map (%d explored cells), %s, %d goal(s)",
            ck.path.name,
            ck.seq,
            time.time() - ck.header["saved_at"],
            ckr.loaded_cells,
            "object memory" if "memory" in ck.sections else "no object memory",
            len(goals.queue) + (goals.current is not None),
        )
        return Restored({k: ck.sections[k] for k in ("map", "memory") if k in ck.sections}, ck.seq)
    log.info("no checkpoint in %s: starting with an empty map", ckr.dir)
    return None


def check_restorable(ck: Checkpoint, cfg: EdgeConfig, clock) -> None:
    """Import every section into throwaway objects: an incompatible file fails here, at start."""
    mapper = Mapper(cfg, intrinsics_from_config(cfg))
    memory = ObjectMemory(cfg.memory) if cfg.memory.enabled else None
    import_into(mapper, memory, ck.sections)
    if "goals" in ck.sections:
        GoalManager(cfg, lambda ev: None, clock).import_state(*ck.sections["goals"])


def import_into(mapper: Mapper, memory: ObjectMemory | None, sections) -> None:
    if "map" in sections:
        mapper.import_state(*sections["map"])
    if memory is not None and "memory" in sections:
        memory.import_state(*sections["memory"])


def export_sections(mapper: Mapper, memory: ObjectMemory | None) -> Sections:
    sections = {"map": mapper.export_state()}
    if memory is not None:
        sections["memory"] = memory.export_state()
    return sections
