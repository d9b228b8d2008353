"""``--shard i/n`` and ``sim_harness merge``: one run split across machines, merged back.

A shard holds every n-th episode of the selection, starting at episode i (round-robin: shards
of a split get episodes of every scene, so they take about equally long). Its ``run.json`` says
which shard it is, how many episodes the whole selection holds and a digest of their ids
(``shard``), and its own episodes with their subtask counts (``shard_episodes``).

``merge`` takes one result directory per shard and writes one directory whose ``subtasks.csv``,
decision logs (``decisions.jsonl``, ``detections.jsonl``, ``confirms.jsonl``, ``funnel.jsonl``) and
``metrics.json`` are those of a single run over the whole selection: the episodes put back in the
selection's order and every aggregate recomputed from the merged subtask rows with
``metrics.aggregate``. It refuses, with one line, shards of different runs (naming the option that
differs), a shard given twice or missing, and an episode missing, cut short or present twice.
"""

from __future__ import annotations

import csv
import hashlib
import json
import shutil
from collections import Counter
from pathlib import Path

from sim_harness.decision_log import LOG_FILES
from sim_harness.episodes import Episode
from sim_harness.metrics import SubtaskOutcome, outcome_from_row

SHARD_KEYS = ("shard", "shard_episodes")


class MergeError(ValueError):
    """Shards that do not make one run; the message is one line."""


def _selection_digest(episodes: list[Episode]) -> str:
    ids = json.dumps([[e.scene_id, e.episode_id] for e in episodes]).encode()
    return hashlib.sha256(ids).hexdigest()[:16]


def shard_info(episodes: list[Episode], index: int, count: int) -> dict:
    """What a shard's ``run.json`` adds to the run description: which shard of which selection."""
    mine = episodes[index::count]
    return {
        "shard": {
            "index": index,
            "count": count,
            "of_episodes": len(episodes),
            "selection": _selection_digest(episodes),
        },
        "shard_episodes": [[e.scene_id, e.episode_id, len(e.subtasks)] for e in mine],
    }


class _Shard:
    def __init__(self, path: Path):
        self.path = path
        run_json = path / "run.json"
        if not run_json.is_file():
            raise MergeError(f"{path}: no run.json (not a sim_harness result directory)")
        self.doc = json.loads(run_json.read_text())
        if "shard" not in self.doc:
            raise MergeError(f"{path}: not a shard (run without --shard)")
        self.index, self.count = self.doc["shard"]["index"], self.doc["shard"]["count"]
        self.episodes = [(s, e) for s, e, _ in self.doc["shard_episodes"]]
        self.sizes = {(s, e): n for s, e, n in self.doc["shard_episodes"]}
        metrics = path / "metrics.json"
        self.metrics = json.loads(metrics.read_text()) if metrics.is_file() else {}

    @property
    def name(self) -> str:
        return f"{self.index}/{self.count}"

    def compare_key(self) -> dict:
        """The run description without what differs between shards of one run."""
        doc = {k: v for k, v in self.doc.items() if k not in SHARD_KEYS}
        doc["shard"] = {k: v for k, v in self.doc["shard"].items() if k != "index"}
        return doc

    def outcomes(self) -> dict[tuple[str, str], list[SubtaskOutcome]]:
        """The shard's subtask rows by episode, checked whole: every episode, every subtask, once."""
        path = self.path / "subtasks.csv"
        if not path.is_file():
            raise MergeError(f"{self.path}: no subtasks.csv")
        with path.open(newline="") as f:
            rows = [outcome_from_row(r) for r in csv.DictReader(f)]
        by_ep: dict[tuple[str, str], list[SubtaskOutcome]] = {}
        for o in rows:
            key = (o.scene_id, o.episode_id)
            if key not in self.sizes:
                raise MergeError(
                    f"{path}: episode {o.episode_id} of {o.scene_id} does not belong to shard {self.name}"
                )
            by_ep.setdefault(key, []).append(o)
        for (scene, ep), n in self.sizes.items():
            got = sorted(o.index for o in by_ep.get((scene, ep), []))
            if not got:
                raise MergeError(
                    f"{path}: episode {ep} of {scene} missing (shard {self.name} did not finish: "
                    f"run it again with --resume {self.path})"
                )
            if len(got) != len(set(got)):
                raise MergeError(f"{path}: episode {ep} of {scene} appears twice")
            if len(got) != n:
                raise MergeError(
                    f"{path}: episode {ep} of {scene} has {len(got)} of its {n} subtasks "
                    f"(cut short: run it again with --resume {self.path})"
                )
            by_ep[(scene, ep)].sort(key=lambda o: o.index)
        return by_ep

    def log_lines(self, name: str) -> dict[tuple[str, str], list[str]]:
        out: dict[tuple[str, str], list[str]] = {}
        path = self.path / name
        if path.is_file():
            for line in path.read_text(encoding="utf-8").splitlines(keepends=True):
                try:
                    rec = json.loads(line)
                except json.JSONDecodeError:
                    continue  # a line cut off by a crash (the run's own log skips it too)
                out.setdefault((rec.get("scene"), rec.get("episode")), []).append(line)
        return out


def _short(value) -> str:
    text = json.dumps(value)
    return text if len(text) <= 60 else text[:57] + "..."


def _check(shards: list[_Shard]) -> list[_Shard]:
    """The shards in index order, or a MergeError naming what does not fit."""
    first = shards[0]
    ref = first.compare_key()
    for s in shards[1:]:
        other = s.compare_key()
        differ = sorted(k for k in set(ref) | set(other) if ref.get(k) != other.get(k))
        if differ:
            key = differ[0]
            if key == "shard":
                key = "shard." + next(k for k in ref["shard"] if ref["shard"].get(k) != other["shard"].get(k))
            top = key.split(".")[0]
            raise MergeError(
                f"{s.path}: not a shard of the same run as {first.path}: differs in {key} "
                f"({_short(other.get(top))} against {_short(ref.get(top))})"
            )
    by_index: dict[int, _Shard] = {}
    for s in shards:
        if s.index in by_index:
            raise MergeError(f"shard {s.name} given twice: {by_index[s.index].path} and {s.path}")
        by_index[s.index] = s
    count = first.count
    missing = [i for i in range(count) if i not in by_index]
    if missing:
        names = ", ".join(f"{i}/{count}" for i in missing)
        raise MergeError(f"shard {names} missing: give one result directory per shard")
    total = first.doc["shard"]["of_episodes"]
    for i, s in sorted(by_index.items()):
        if len(s.episodes) != len(range(i, total, count)):
            raise MergeError(
                f"{s.path}: holds {len(s.episodes)} episodes, shard {s.name} of {total} has more"
            )
    return [by_index[i] for i in range(count)]


def _order(shards: list[_Shard]) -> list[tuple[str, str]]:
    """The selection's episode order: episode k is the (k // n)-th of shard k % n."""
    n, total = len(shards), shards[0].doc["shard"]["of_episodes"]
    order = [shards[k % n].episodes[k // n] for k in range(total)]
    seen: dict[tuple[str, str], _Shard] = {}
    for k, key in enumerate(order):
        if key in seen:
            raise MergeError(
                f"episode {key[1]} of {key[0]} is in both {seen[key].path} and {shards[k % n].path}"
            )
        seen[key] = shards[k % n]
    return order


class _VLMCounts:
    """The simulated VLM's statistics, summed over the shards (what one run's server counts)."""

    def __init__(self, counts: Counter):
        from sim_harness.sim_vlm import SimVLM

        self._vlm = SimVLM()
        self._vlm.model.stats = counts

    def stats(self) -> dict:
        return self._vlm.stats()


def merge(dirs: list[Path], out: Path) -> dict:
    """Merge shard result directories into ``out``; returns the merged metrics."""
    from edge.config.schema import EdgeConfig
    from sim_harness.decision_log import RunLog
    from sim_harness.serial import _metrics, _Results, _write_json

    if not dirs:
        raise MergeError("no shard directories given")
    resolved = {d.resolve() for d in dirs}
    if out.resolve() in resolved:
        raise MergeError(f"--out {out} is one of the shards; choose a new directory")
    if (out / "run.json").exists() or (out / "subtasks.csv").exists():
        raise MergeError(f"{out} already holds results; choose a new --out")
    shards = _check([_Shard(d) for d in dirs])
    order = _order(shards)
    owner = {key: s for s in shards for key in s.episodes}
    outcomes_by_shard = {s.index: s.outcomes() for s in shards}

    out.mkdir(parents=True, exist_ok=True)
    (out / "episodes").mkdir(exist_ok=True)
    run_doc = {k: v for k, v in shards[0].doc.items() if k not in SHARD_KEYS}
    _write_json(out / "run.json", run_doc)
    results = _Results(out / "subtasks.csv", [], resume=False)
    outcomes: list[SubtaskOutcome] = []
    try:
        for key in order:
            for o in outcomes_by_shard[owner[key].index][key]:
                results.append(o)
                outcomes.append(o)
    finally:
        results.close()
    for name in LOG_FILES:
        lines = {s.index: s.log_lines(name) for s in shards}
        if name == "sim_vlm_counts.jsonl" and not any((s.path / name).is_file() for s in shards):
            continue
        with (out / name).open("w", encoding="utf-8") as f:
            for key in order:
                f.writelines(lines[owner[key].index].get(key, []))

    errors_by_key = {(e["scene_id"], e["episode_id"]): e for s in shards for e in s.metrics.get("errors", [])}
    errors = [errors_by_key[k] for k in order if k in errors_by_key]
    vlm = None
    if (out / "sim_vlm_counts.jsonl").is_file():  # the simulated VLM's counts, per episode
        counts: Counter = Counter()
        for line in (out / "sim_vlm_counts.jsonl").read_text(encoding="utf-8").splitlines():
            counts.update(json.loads(line)["counts"])
        vlm = _VLMCounts(counts)
    # Counted as a resumed run counts the episodes it keeps: from the merged lines.
    runlog = RunLog(out, EdgeConfig(), vlm, keep=set(order))
    runlog.close()
    metrics = _metrics(outcomes, run_doc, errors, runlog)
    _write_json(out / "metrics.json", metrics)

    for s in shards:
        for png in sorted((s.path / "episodes").glob("*.png")):
            shutil.copyfile(png, out / "episodes" / png.name)
        log = s.path / "errors.log"
        if log.is_file():
            with (out / "errors.log").open("a") as f:
                f.write(log.read_text())
        rec = s.path / "recording"
        if rec.is_dir() and not (out / "recording").exists():
            shutil.copytree(rec, out / "recording")
    return metrics
