"""A checkpoint problem never destroys the lifelong map (issue 22, point 1): an unreadable file or a
directory in its place is exit 6 before anything is written, a save never holds less than what was
loaded, ``lifelong.prev.ckpt`` never becomes an empty map, ``--fresh-map`` moves the old files aside.
The command-line cases run the real ``edge run`` (tests/robot_run.py), as a non-root user too."""

from __future__ import annotations

import os
import pwd
import re
import shutil
import signal
import site
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pytest

from edge.config.loader import load_profile
from edge.geometry.transforms import Pose2D
from edge.mapping.mapper import Mapper
from edge.runtime.checkpoint import (
    CURRENT,
    PREVIOUS,
    Checkpointer,
    CheckpointRefused,
    decode,
    encode,
    explored_cells,
)
from edge.runtime.errors import EXIT_CHECKPOINT, CheckpointStorageError

ROOT = Path(__file__).resolve().parents[1]
ROBOT_RUN = ROOT / "tests" / "robot_run.py"


def map_sections(depth_m: float = 2.0, yaw: float = 0.3) -> dict:
    cfg = load_profile("go1")
    m = Mapper(cfg)
    depth = np.full((cfg.camera.height, cfg.camera.width), depth_m, np.float32)
    m.update(depth, Pose2D(0.0, 0.0, yaw), relevance=0.8)
    return {"map": m.export_state()}


def empty_sections() -> dict:
    return {"map": Mapper(load_profile("go1")).export_state()}


def listing(folder: Path) -> dict[str, tuple[int, float]]:
    return {p.name: (p.stat().st_size, p.stat().st_mtime) for p in folder.iterdir() if p.name != ".lock"}


def good_folder(folder: Path) -> int:
    """Two real checkpoints (seq 1 as the previous file, seq 2 as the current one)."""
    ck = Checkpointer(folder)
    ck.prepare()
    ck.save(map_sections(yaw=0.0))
    ck.save(map_sections(yaw=0.3))
    ck.release()
    return explored_cells(decode((folder / CURRENT).read_bytes(), folder / CURRENT).sections)


# --- the Checkpointer alone -----------------------------------------------------------------------


def test_explored_cells_counts_the_map_only():
    assert explored_cells(empty_sections()) == 0
    assert explored_cells({}) == 0
    n = explored_cells(map_sections())
    assert n > 100  # a 2 m wall ahead: the free fan and the wall face are explored


def test_a_directory_in_place_of_the_checkpoint_is_refused_before_anything_is_written(tmp_path):
    cells = good_folder(tmp_path)
    os.replace(tmp_path / CURRENT, tmp_path / "kept")
    (tmp_path / CURRENT).mkdir()
    before = listing(tmp_path)
    ck = Checkpointer(tmp_path)
    ck.prepare()
    with pytest.raises(CheckpointStorageError, match=r"lifelong\.ckpt' is a directory: nothing was written"):
        ck.load()
    assert listing(tmp_path) == before and CheckpointStorageError.exit_code == EXIT_CHECKPOINT == 6
    ck.release()
    (tmp_path / CURRENT).rmdir()
    os.replace(tmp_path / "kept", tmp_path / CURRENT)
    again = Checkpointer(tmp_path)
    again.prepare()
    got = again.load()
    assert got.seq == 2 and explored_cells(got.sections) == cells


def test_a_save_with_less_than_was_loaded_is_refused(tmp_path):
    cells = good_folder(tmp_path)
    ck = Checkpointer(tmp_path)
    ck.prepare()
    assert ck.load().seq == 2 and ck.loaded_cells == cells
    before = listing(tmp_path)
    with pytest.raises(CheckpointRefused, match=rf"has 0 explored cells, the one loaded at start {cells}"):
        ck.save(empty_sections())
    assert listing(tmp_path) == before and ck.seq == 2  # nothing written, no sequence number spent
    ck.save(map_sections(yaw=0.3))  # as much as loaded: saved, the loaded file becomes the previous
    assert decode((tmp_path / PREVIOUS).read_bytes(), tmp_path / PREVIOUS).seq == 2


def test_an_empty_current_map_is_replaced_and_never_becomes_the_previous_file(tmp_path):
    # A real map as the previous file, an empty one as the current (a first run's early saves).
    (tmp_path / PREVIOUS).write_bytes(encode(map_sections(), 1))
    (tmp_path / CURRENT).write_bytes(encode(empty_sections(), 2))
    ck = Checkpointer(tmp_path)
    ck.prepare()
    assert ck.load().seq == 2 and ck.loaded_cells == 0
    for _ in range(3):
        ck.save(empty_sections())  # seq 3..5: the empty current file is replaced, not rotated
    prev = decode((tmp_path / PREVIOUS).read_bytes(), tmp_path / PREVIOUS)
    assert prev.seq == 1 and explored_cells(prev.sections) > 0
    ck.save(map_sections())  # seq 6 replaces the empty seq 5 too
    assert decode((tmp_path / PREVIOUS).read_bytes(), tmp_path / PREVIOUS).seq == 1
    ck.save(map_sections())  # seq 7: the current file holds a map now, so it rotates as before
    cur = decode((tmp_path / CURRENT).read_bytes(), tmp_path / CURRENT)
    prev = decode((tmp_path / PREVIOUS).read_bytes(), tmp_path / PREVIOUS)
    assert (cur.seq, prev.seq) == (7, 6) and explored_cells(prev.sections) > 0
    assert cur.header["explored_cells"] == explored_cells(cur.sections)


def test_fresh_map_moves_both_files_aside(tmp_path):
    good_folder(tmp_path)
    ck = Checkpointer(tmp_path, fresh=True)
    ck.prepare()
    assert ck.load() is None and ck.loaded_cells == 0
    aside = sorted(p.name for p in tmp_path.glob("*.fresh-*"))
    assert len(aside) == 2 and aside[0].startswith(CURRENT + ".fresh-")
    assert aside[1].startswith(PREVIOUS + ".fresh-")
    assert not (tmp_path / CURRENT).exists() and not (tmp_path / PREVIOUS).exists()
    kept = decode((tmp_path / aside[0]).read_bytes(), tmp_path / aside[0])
    assert kept.seq == 2  # the old map is kept, whole, beside the new one


# --- the real command line --------------------------------------------------------------------


def _profile(folder: Path) -> Path:
    p = folder / "field.yaml"
    p.write_text(
        "extends: go1\nperception:\n  backend: none\nruntime:\n  startup_timeout_s: 5\n"
        "  checkpoint_interval_s: 0.3\n"
    )
    p.chmod(0o644)
    return p


def _world_folder():
    """A folder every user can enter (pytest's tmp_path is private to its owner)."""
    d = Path(tempfile.mkdtemp(prefix="anygoal-ck-"))
    d.chmod(0o755)
    return d


# Root without CAP_DAC_OVERRIDE / CAP_DAC_READ_SEARCH: file permissions then stop it as they stop any
# user (chmod 000 does not stop root). Used where no other user can run this checkout (a private
# checkout folder, as CI's clone may be).
NO_CAPS = "root without capabilities"
SETPRIV = ["setpriv", "--bounding-set", "-all", "--inh-caps", "-all", "--"]


def _as(user: str | None) -> dict:
    if user is None or user == NO_CAPS:
        return {}
    return {"user": user, "group": pwd.getpwnam(user).pw_gid}


def _start(folder: Path, ck: Path, *extra, mode="with_pose", user=None) -> subprocess.Popen:
    paths = os.pathsep.join([str(ROOT), *site.getsitepackages()])
    env = {**os.environ, "PYTHONDONTWRITEBYTECODE": "1", "PYTHONPATH": paths}
    args = ["--no-ros", "--profile", str(_profile(folder)), "--checkpoint-dir", str(ck), *extra]
    return subprocess.Popen(
        [*_interpreter(user), str(ROBOT_RUN), mode, *args],
        cwd=folder,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
        **_as(user),
    )


def _interpreter(user: str | None) -> list[str]:
    """How ``user`` runs this checkout: this interpreter, or (where it lies in a folder only root can
    enter, as pyenv's under /root) the system's Python of the same minor version, with this venv's
    packages on its path."""
    if user is None:
        return [sys.executable]
    if user == NO_CAPS:
        return [*SETPRIV, sys.executable]
    exe = _python_for(user)
    if exe is None:
        pytest.skip(f"user {user!r} can run no Python {sys.version_info[:2]} with this checkout's packages")
    return [exe]


def _python_for(user: str) -> str | None:
    minor = f"python{sys.version_info[0]}.{sys.version_info[1]}"
    paths = os.pathsep.join([str(ROOT), *site.getsitepackages()])
    for exe in (sys.executable, shutil.which(minor), f"/usr/bin/{minor}"):
        if not exe:
            continue
        env = {**os.environ, "PYTHONPATH": paths, "PYTHONDONTWRITEBYTECODE": "1"}
        try:
            probe = subprocess.run(
                [exe, "-c", "import numpy, yaml, edge.cli"],
                cwd="/",
                capture_output=True,
                env=env,
                **_as(user),
            )
        except OSError:
            continue
        if probe.returncode == 0:
            return exe
    return None


def _non_root_user() -> str | None:
    """Ourselves when not root, else 'nobody' (chmod 000 does not stop root), else root without
    the capabilities that let it ignore file permissions."""
    if os.geteuid() != 0:
        return None
    try:
        pwd.getpwnam("nobody")
        if _python_for("nobody") is not None:
            return "nobody"
    except KeyError:
        pass
    if shutil.which("setpriv") is None:
        pytest.skip("running as root, 'nobody' cannot run this checkout, and there is no setpriv")
    return NO_CAPS


def _restore_and_stop(folder: Path, ck: Path, user=None) -> str:
    """A normal start: wait for the restore line, let it run a moment, SIGTERM, return stderr."""
    proc = _start(folder, ck, user=user)
    lines = []
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        line = proc.stderr.readline()
        if not line:
            break
        lines.append(line)
        if "running: first frame and pose" in line:
            time.sleep(0.5)
            proc.send_signal(signal.SIGTERM)
            break
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 0, "".join(lines) + err
    return "".join(lines) + err


def _check_refused(folder: Path, ck: Path, user, cells: int, why: str) -> None:
    before = listing(ck)
    proc = _start(folder, ck, user=user)
    _, err = proc.communicate(timeout=60)
    last = err.strip().splitlines()[-1]
    assert proc.returncode == EXIT_CHECKPOINT, err
    assert last.startswith("edge run: checkpoint ") and why in last and "nothing was written" in last
    assert listing(ck) == before  # no final checkpoint, no rotation: the good files are as they were


@pytest.mark.parametrize("case", ["unreadable_non_root", "directory_root_or_not"])
def test_edge_run_refuses_an_unreadable_checkpoint_and_a_later_start_restores_the_map(case):
    folder = _world_folder()
    ck = folder / "ck"
    ck.mkdir()
    cells = good_folder(ck)
    user = _non_root_user() if case == "unreadable_non_root" else None
    if user not in (None, NO_CAPS):
        uid, gid = pwd.getpwnam(user).pw_uid, pwd.getpwnam(user).pw_gid
        for p in [ck, *ck.iterdir()]:
            os.chown(p, uid, gid)
    if case == "unreadable_non_root":
        (ck / CURRENT).chmod(0o000)
        _check_refused(folder, ck, user, cells, "cannot be read (permission denied)")
        (ck / CURRENT).chmod(0o644)
    else:
        os.replace(ck / CURRENT, folder / "kept")
        (ck / CURRENT).mkdir()
        _check_refused(folder, ck, user, cells, "is a directory")
        (ck / CURRENT).rmdir()
        os.replace(folder / "kept", ck / CURRENT)
    err = _restore_and_stop(folder, ck, user)
    m = re.search(r"restored checkpoint lifelong\.ckpt \(seq (\d+), .*map \((\d+) explored cells\)", err)
    assert m is not None, err
    assert (int(m.group(1)), int(m.group(2))) == (2, cells)  # the original map, whole
    final = decode((ck / CURRENT).read_bytes(), ck / CURRENT)
    assert final.seq >= 3 and explored_cells(final.sections) >= cells
    prev = decode((ck / PREVIOUS).read_bytes(), ck / PREVIOUS)
    assert explored_cells(prev.sections) >= cells


def test_edge_run_fresh_map_sets_the_old_map_aside():
    folder = _world_folder()
    ck = folder / "ck"
    ck.mkdir()
    good_folder(ck)
    proc = _start(folder, ck, "--fresh-map", mode="silent")  # no frame: exits 3 after the timeout
    _, err = proc.communicate(timeout=60)
    assert "--fresh-map: lifelong.ckpt moved aside" in err
    aside = sorted(ck.glob(CURRENT + ".fresh-*"))
    assert len(aside) == 1 and decode(aside[0].read_bytes(), aside[0]).seq == 2
