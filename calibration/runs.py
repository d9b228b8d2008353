"""Which reader a logged run needs: ``open_run`` picks among the run types (``readers.py``'s harness
output and parity recording, ``mcap_run.py``'s robot MCAP), above all of them; the readers never
import this module."""

from __future__ import annotations

from pathlib import Path

from calibration.mcap_run import McapRun
from calibration.readers import CalibrationError, HarnessRun, Recording, RunReader

READERS: list[type] = [HarnessRun, Recording, McapRun]


def open_run(path: str | Path) -> RunReader:
    p = Path(path)
    if not p.exists():
        raise CalibrationError(f"{p}: no such file or directory")
    for reader in READERS:
        if reader.accepts(p):
            return reader(p)
    if (p / "recording").is_dir() and Recording.accepts(p / "recording"):
        return Recording(p / "recording")
    raise CalibrationError(
        f"{p}: neither a harness output (decisions.jsonl: rerun with this version of sim_harness), "
        "a recording (meta.json + events.jsonl) nor an MCAP recording (edge run --record)"
    )
