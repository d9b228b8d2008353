"""The RealSense source on recordings made through the real SDK (software device + recorder)."""

from __future__ import annotations

import asyncio
import dataclasses

import numpy as np
import pytest

try:
    from edge.runtime.sources.realsense import import_pyrealsense2

    rs = import_pyrealsense2()  # after rclpy: see import_pyrealsense2
except ImportError:
    pytest.skip("the 'realsense' extra (pyrealsense2 + libusb-1.0-0)", allow_module_level=True)

from edge.config.loader import load
from edge.runtime.errors import EXIT_NO_CAMERA, SourceError
from edge.runtime.sources.realsense import RealSenseCamera, RealSenseSource, parse_filters
from tests.realsense_recording import StreamSpec, record

W, H = 64, 48
SPEC = StreamSpec(W, H, fx=50.0, fy=51.0, ppx=31.5, ppy=23.25)


def _cfg(filters: str = "", **rs_over):
    cfg = load("go1")
    return dataclasses.replace(
        cfg, realsense=dataclasses.replace(cfg.realsense, filters=filters, frame_timeout_s=0.2, **rs_over)
    )


def _frames(n: int):
    depth, rgb = [], []
    for i in range(n):
        d = np.full((H, W), 1500 + i, np.uint16)  # a plane 1.5 m away, 1 mm further each frame
        d[0, 0] = 0  # no return
        d[1, 1] = 200  # 0.2 m: inside go1's blind zone (camera.min_depth_m 0.3)
        d[2, 2] = 12000  # 12 m: beyond realsense.max_range_m
        c = np.zeros((H, W, 3), np.uint8)
        c[..., 0] = i
        c[..., 1] = np.arange(W, dtype=np.uint8)[None, :]
        c[..., 2] = np.arange(H, dtype=np.uint8)[:, None]
        depth.append(d)
        rgb.append(c)
    return depth, rgb


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    path = tmp_path_factory.mktemp("rs") / "plane.db3"
    depth, rgb = _frames(10)
    stamps = record(path, depth, rgb, SPEC, SPEC)
    return path, depth, rgb, stamps


def _play(path, cfg):
    cam = RealSenseCamera(cfg, playback=path)
    cam.open()
    out = []
    while (f := cam.read()) is not None:
        out.append(f)
    cam.close()
    return cam, out


def test_playback_returns_the_recorded_frames_exactly(recording):
    path, _, rgb, stamps = recording
    cam, frames = _play(path, _cfg())
    # librealsense playback may drop framesets while it starts (none to three of ten, measured: three
    # on CI's 2-core machine at stop 23), never later: what comes is the recording's tail, every frame
    # of it, in order, each once, to the last.
    painted = [int(f.rgb[0, 0, 0]) for f in frames]
    assert len(frames) >= 5 and painted == list(range(10 - len(frames), 10))
    assert [f.seq for f in frames] == list(range(len(frames)))
    intr = cam.intrinsics
    assert (intr.width, intr.height, intr.fx, intr.fy, intr.cx, intr.cy) == (W, H, 50.0, 51.0, 31.5, 23.25)
    for f in frames:
        i = int(f.rgb[0, 0, 0])  # the frame index painted into the red channel
        np.testing.assert_array_equal(f.rgb, rgb[i])  # colour is the reference grid: untouched
        assert f.depth.dtype == np.float32 and f.depth.shape == (H, W)
        # Alignment reprojects every depth pixel (the SDK leaves a few holes where rounding sends
        # two pixels to one); every value it keeps is a recorded one, scaled by the depth units.
        plane = np.float32(1500 + i) * np.float32(0.001)
        inner = f.depth[4:, 4:]
        assert np.count_nonzero(inner) >= 0.9 * inner.size
        assert set(np.unique(inner[inner > 0]).tolist()) == {float(plane)}
        assert f.stamp == pytest.approx(stamps[i] / 1000.0, abs=1e-6)
        assert f.intrinsics == intr
    assert np.all(np.diff([f.stamp for f in frames]) > 0)


def test_threshold_filter_removes_blind_zone_and_out_of_range_depth(recording):
    path, _, _, _ = recording
    _, raw = _play(path, _cfg(""))
    _, cut = _play(path, _cfg("threshold"))
    assert max(float(f.depth.max()) for f in raw) == pytest.approx(12.0)  # recorded at 12 m
    assert min(float(f.depth[f.depth > 0].min()) for f in raw) == pytest.approx(0.2)
    for f in cut:  # 0.2 m < camera.min_depth_m (0.3) and 12 m > realsense.max_range_m (10): gone
        d = f.depth
        assert np.all((d == 0) | ((d >= 0.3) & (d <= 10.0)))
        assert np.count_nonzero(d) >= 0.85 * d.size


def test_spatial_temporal_and_hole_filling_run_in_the_sdk(tmp_path):
    """A 10x10 patch with no return: hole filling (before alignment) fills it, the threshold alone
    leaves it empty. The temporal filter's smoothing costs at most millimetres of lag on the plane."""
    depth, rgb = _frames(10)
    for d in depth:
        d[20:30, 30:40] = 0
    path = tmp_path / "patch.db3"
    record(path, depth, rgb, SPEC, SPEC)
    _, plain = _play(path, _cfg("threshold"))
    _, filled = _play(path, _cfg("threshold,spatial,temporal,hole_filling"))
    assert len(plain) >= 6 and len(filled) >= 6
    # Alignment leaves rounding holes of its own; the patch's interior is well clear of them.
    for f in plain:
        assert np.count_nonzero(f.depth[21:29, 31:39]) == 0
    for f in filled:
        assert np.count_nonzero(f.depth[21:29, 31:39]) >= 0.9 * 64
    f = filled[-1]
    i = int(f.rgb[0, 0, 0])
    valid = f.depth[f.depth > 0]
    assert np.median(valid) == pytest.approx((1500 + i) * 0.001, abs=0.005)


def test_depth_is_aligned_to_the_colour_grid(tmp_path):
    """Depth at 64x48, colour at 32x24 (half the focal length): frames come out on the colour grid
    with the colour intrinsics, the plane's depth unchanged."""
    color = StreamSpec(32, 24, fx=25.0, fy=25.5, ppx=15.75, ppy=11.625)
    depth, rgb = _frames(6)
    rgb = [c[::2, ::2].copy() for c in rgb]
    path = tmp_path / "aligned.db3"
    record(path, depth, rgb, SPEC, color)
    cam, frames = _play(path, _cfg())
    assert (cam.intrinsics.width, cam.intrinsics.height, cam.intrinsics.fx) == (32, 24, 25.0)
    f = frames[0]
    assert f.depth.shape == (24, 32) and f.rgb.shape == (24, 32, 3)
    i = int(f.rgb[0, 0, 0])
    centre = f.depth[4:-4, 4:-4]
    assert np.median(centre) == pytest.approx((1500 + i) * 0.001, abs=1e-6)


def test_async_source_plays_a_recording_without_drops(recording):
    path, _, _, _ = recording

    async def run():
        src = RealSenseSource(_cfg(), recording=path, real_time=False)
        await src.start()
        got = [(f.seq, int(f.rgb[0, 0, 0])) async for f in src.frames()]
        await src.stop()
        return src, got

    src, got = asyncio.run(run())
    assert src.name == "playback:plane.db3"
    seqs, painted = [g[0] for g in got], [g[1] for g in got]
    # only the SDK's start-up drops (see above): the recording's tail, every frame, to the last
    assert seqs == list(range(len(seqs))) and len(seqs) >= 5 and painted == list(range(10 - len(seqs), 10))


def test_missing_and_corrupt_recordings_are_source_errors(tmp_path):
    with pytest.raises(SourceError, match=r"nothing\.db3 does not exist") as exc:
        RealSenseCamera(_cfg(), playback=tmp_path / "nothing.db3").open()
    assert exc.value.exit_code == EXIT_NO_CAMERA
    bad = tmp_path / "bad.db3"
    bad.write_bytes(b"not a recording")
    with pytest.raises(SourceError, match="did not start"):
        RealSenseCamera(_cfg(), playback=bad).open()


def test_live_without_a_camera_is_a_source_error():
    if len(rs.context().query_devices()):
        pytest.skip("a RealSense camera is connected")
    with pytest.raises(SourceError, match="no camera connected"):
        RealSenseCamera(_cfg()).open()


def test_filter_list_is_validated():
    assert parse_filters(" spatial, threshold ") == ("spatial", "threshold")
    assert parse_filters("") == ()
    with pytest.raises(SourceError, match="unknown filter 'decimation'"):
        parse_filters("threshold,decimation")
    with pytest.raises(SourceError, match="listed twice"):
        parse_filters("spatial,spatial")


def test_realsense_and_a_ros_node_share_a_process_without_crashing_at_exit():
    """pyrealsense2 bundles its own Fast DDS: loaded before rclpy, a node makes the process die with
    SIGSEGV at exit (what a systemd unit would see as a failure). The source imports it after rclpy."""
    pytest.importorskip("rclpy")
    import subprocess
    import sys

    code = (
        "from edge.runtime.sources.realsense import import_pyrealsense2\n"
        "import_pyrealsense2()\n"
        "import rclpy\n"
        "c = rclpy.Context(); rclpy.init(context=c)\n"
        "rclpy.create_node('rs_and_ros', context=c).destroy_node(); rclpy.shutdown(context=c)\n"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stderr


def _damage(src, dst, frames=(10, 25, 40)):
    """Flip bytes inside the depth image blobs of the given frames (as a bad SD card would)."""
    import shutil
    import sqlite3

    shutil.copy(src, dst)
    db = sqlite3.connect(dst)
    rows = db.execute(
        "SELECT m.id, m.data FROM messages m JOIN topics t ON m.topic_id = t.id "
        "WHERE t.name LIKE '%/Depth_%/image/data%' ORDER BY m.timestamp"
    ).fetchall()
    rng = np.random.default_rng(0)
    for k in frames:
        mid, data = rows[k]
        b = bytearray(data)
        for j in rng.integers(0, len(b), 50):
            b[j] ^= 0xFF
        db.execute("UPDATE messages SET data = ? WHERE id = ?", (bytes(b), mid))
    db.commit()
    db.close()


@pytest.fixture(scope="module")
def long_recording(tmp_path_factory):
    path = tmp_path_factory.mktemp("rs_long") / "plane60.db3"
    depth, rgb = _frames(60)
    record(path, depth, rgb, SPEC, SPEC)
    return path


@pytest.fixture(scope="module")
def paced_recording(tmp_path_factory):
    """60 framesets recorded at the camera's own 15 fps: 4 s of file, as edge run plays it."""
    path = tmp_path_factory.mktemp("rs_paced") / "plane60_15fps.db3"
    depth, rgb = _frames(60)
    record(path, depth, rgb, SPEC, SPEC, pace_s=1 / 15)
    return path


def test_damaged_frames_are_skipped_counted_and_the_playback_goes_on_to_the_end(long_recording, tmp_path):
    bad = tmp_path / "bad.db3"
    _damage(long_recording, bad)
    cam, clean = _play(long_recording, _cfg())
    assert cam.bad_frames == 0 and int(clean[-1].rgb[20, 20, 0]) == 59  # (the SDK may drop a first one)
    cam, frames = _play(bad, _cfg())
    seen = [int(f.rgb[20, 20, 0]) for f in frames]  # colour channel 0 is the frame index
    assert cam.bad_frames == 3
    assert seen == sorted(set(seen)) and seen[-1] == 59  # in order, none twice, to the last frame
    assert {10, 25, 40}.isdisjoint(seen) and len(seen) >= 45  # before: the playback ended at frame 9
    assert [f.seq for f in frames] == list(range(len(frames)))


def test_edge_run_on_a_damaged_recording_ends_non_zero_naming_the_count(paced_recording, tmp_path, capsys):
    from edge.cli import main
    from edge.runtime.errors import EXIT_BAD_RECORDING

    bad = tmp_path / "bad.db3"
    _damage(paced_recording, bad, frames=(20,))
    prof = tmp_path / "p.yaml"
    prof.write_text(
        "extends: go1\nperception:\n  backend: none\n"
        "runtime:\n  startup_timeout_s: 60\n  checkpoints: false\n"
        f"camera:\n  width: {W}\n  height: {H}\nrealsense:\n  filters: ''\n  frame_timeout_s: 0.2\n"
    )
    argv = ["run", "--source", "playback", "--recording", str(bad), "--no-ros", "--profile", str(prof)]
    assert main(argv) == EXIT_BAD_RECORDING == 9
    line = capsys.readouterr().err.strip().splitlines()[-1]
    assert line.startswith(
        f"edge run: {bad}: 1 damaged frame(s) skipped, more than playback.max_bad_frames (0)"
    )
    prof.write_text(prof.read_text() + "playback:\n  max_bad_frames: 1\n")
    assert main(argv) == 0  # within the limit: a normal end
