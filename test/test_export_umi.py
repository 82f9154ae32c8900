"""``robopocket export umi``: real episode bags out to a UMI replay buffer (zarr in a zip),
read back with plain zarr as UMI's loader reads it."""

from __future__ import annotations

import asyncio
from pathlib import Path

import numpy as np
import pytest
import zarr
from bridge_rig import phone, running_bridge
from conftest import free_port, wait_until
from dataset_helpers import jpeg_of, line_episode, make_meta, robot_base_message, write_episode
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from writer_rig import writer_node

from robopocket_ros.cli import main
from robopocket_ros.dataset import DataRoot, EpisodeRecord
from robopocket_ros.domain.events import Outcome
from robopocket_ros.export.umi import LOW_DIM, META_ATTR, UmiOptions, verify_umi
from robopocket_ros.geometry import matrix_from_pose7
from robopocket_ros.wire import topics

DEV = 'pocket_left'
PERIOD_NS = 33_333_333       # line_episode's frame period: one export step per frame at 30 fps
FPS = ['--fps', '30']
BASE_X = 0.5


def _export(*argv: str) -> int:
    with pytest.raises(SystemExit) as exit_info:
        main(['export', 'umi', *argv, '--quiet'])
    return int(exit_info.value.code or 0)


def _root(tmp_path: Path, episodes: list[tuple[str, int, dict[str, object]]],
          base: bool = True) -> tuple[Path, list[EpisodeRecord]]:
    """A data root of line episodes ``(id, frames, meta fields)``, the robot base 0.5 m
    along x in world; returns it and its records, oldest first."""
    data = tmp_path / 'data'
    root = DataRoot(data)
    root.acquire()
    records = []
    try:
        for k, (name, frames, fields) in enumerate(episodes):
            start = 10**18 + k * 10**10
            messages = line_episode(DEV, start + 10**6, frames,
                                    images=bool(fields.pop('images', True)))
            if base:
                messages.insert(0, robot_base_message(
                    DEV, matrix_from_pose7([BASE_X, 0, 0, 0, 0, 0, 1]), start))
            records.append(write_episode(root, make_meta(name, start_ns=start, **fields),
                                         messages))
    finally:
        root.release()
    return data, records


def _read(path: Path) -> tuple[dict[str, np.ndarray], np.ndarray, dict[str, object], object]:
    """Every data array, episode_ends, the robopocket attribute and the camera array's
    compressor, loaded the way UMI's ReplayBuffer.copy_from_store does (a zip store copied
    into memory without recompression)."""
    with zarr.ZipStore(str(path), mode='r') as store:
        memory = zarr.MemoryStore()
        zarr.copy_store(store, memory)
    root = zarr.open_group(store=memory, mode='r')
    ends = root['meta']['episode_ends'][:]
    assert all(len(value.shape) > 0 for _, value in root['meta'].items())
    data = {key: value[:] for key, value in root['data'].items()}
    assert all(value.shape[0] == ends[-1] for value in data.values())   # ReplayBuffer's check
    return data, ends, dict(root['meta'].attrs[META_ATTR]), root['data']['camera0_rgb'].compressor


def test_episodes_in_the_base_frame_with_umi_layout_and_exact_values(tmp_path: Path) -> None:
    data, records = _root(tmp_path, [('a', 5, {}), ('none', 3, {'images': False}),
                                     ('b', 7, {})])
    out = tmp_path / 'buffer.zarr.zip'
    assert _export(str(data), str(out), *FPS, '--image-size', '32') == 0
    assert verify_umi(out, records, UmiOptions(fps=30, image_size=32)) == []
    arrays, ends, attrs, compressor = _read(out)
    assert ends.dtype == np.int64 and ends.tolist() == [5, 12]
    assert set(arrays) == {*LOW_DIM, 'camera0_rgb'}
    step = np.r_[np.arange(5), np.arange(7)]
    np.testing.assert_allclose(arrays['robot0_eef_pos'],
                               np.c_[0.01 * step - BASE_X, np.zeros(12), np.full(12, 0.3)],
                               atol=1e-7)
    assert arrays['robot0_eef_pos'].dtype == np.float32
    assert not arrays['robot0_eef_rot_axis_angle'].any()
    np.testing.assert_array_equal(arrays['robot0_gripper_width'][:, 0],
                                  (0.001 * step).astype(np.float32))
    starts, stops = arrays['robot0_demo_start_pose'], arrays['robot0_demo_end_pose']
    assert starts.dtype == np.float64 and starts.shape == (12, 6)
    np.testing.assert_allclose(starts[:, 0], [-BASE_X] * 5 + [-BASE_X] * 7, atol=1e-12)
    np.testing.assert_allclose(stops[:, 0], [0.04 - BASE_X] * 5 + [0.06 - BASE_X] * 7,
                               atol=1e-12)
    camera = arrays['camera0_rgb']
    assert camera.shape == (12, 32, 32, 3) and camera.dtype == np.uint8
    # line_episode's frame i is one grey level i (a flat JPEG decodes within a level or two)
    assert np.abs(camera.reshape(12, -1).astype(int) - step[:, None]).max() <= 2
    assert compressor.codec_id == 'blosc'
    assert arrays['robopocket_valid'].all()
    assert np.all(np.diff(arrays['robopocket_stamp_ns'][:5]) == PERIOD_NS)
    assert [(e['episode_id'], e['start'], e['end'], e['frame']) for e in attrs['episodes']] == [
        ('a', 0, 5, 'robot_base'), ('b', 5, 12, 'robot_base')]
    assert attrs['fps'] == 30 and attrs['image_size'] == 32
    assert attrs['episodes'][0]['robot_base_in_world'][0][3] == BASE_X


def test_verification_notices_a_changed_value_frame_or_length(tmp_path: Path) -> None:
    data, records = _root(tmp_path, [('a', 4, {})])
    out = tmp_path / 'buffer.zarr.zip'
    assert _export(str(data), str(out), *FPS, '--image-size', '16') == 0
    options = UmiOptions(fps=30, image_size=16)
    assert verify_umi(out, records, options) == []
    for key, index, problem in (
            ('camera0_rgb', (2, 0, 0, 0), 'camera0_rgb of episode a differs at step 2'),
            ('robot0_eef_pos', (1, 0), 'robot0_eef_pos of episode a differs')):
        folder, changed = zarr.DirectoryStore(str(tmp_path / key)), tmp_path / f'{key}.zip'
        with zarr.ZipStore(str(out), mode='r') as store:
            zarr.copy_store(store, folder)
        array = zarr.open_group(store=folder)['data'][key]
        array[index] += 1
        with zarr.ZipStore(str(changed), mode='w') as store:
            zarr.copy_store(folder, store)
        assert verify_umi(changed, records, options) == [problem]
    other, _ = _root(tmp_path / 'other', [('a', 5, {})])
    assert verify_umi(out, DataRoot(other).episodes(), options) == [
        'episode a should end at step 5']


def test_existing_output_is_refused_and_force_replaces_it(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    data, records = _root(tmp_path, [('a', 3, {'outcome': 'success', 'tags': ('easy',)}),
                                     ('b', 4, {'outcome': 'failure'}),
                                     ('c', 5, {'outcome': 'success'})])
    out = tmp_path / 'buffer.zarr.zip'
    assert _export(str(data), str(out), *FPS, '--image-size', '8', '--outcome', 'success') == 0
    assert _read(out)[1].tolist() == [3, 8]
    before = out.read_bytes()
    capsys.readouterr()
    assert _export(str(data), str(out), *FPS, '--image-size', '8') == 2      # bad input
    assert 'exists' in capsys.readouterr().err and out.read_bytes() == before
    assert _export(str(data), str(out), *FPS, '--image-size', '8', '--tag', 'easy',
                   '--force') == 0
    assert _read(out)[1].tolist() == [3]
    assert verify_umi(out, records[:1], UmiOptions(fps=30, image_size=8)) == []
    assert sorted(p.name for p in tmp_path.iterdir()) == ['buffer.zarr.zip', 'data']


def test_without_images_nothing_is_written_and_world_frame_is_said(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    data, _ = _root(tmp_path, [('x', 3, {'images': False})], base=False)
    out = tmp_path / 'buffer.zarr.zip'
    assert _export(str(data), str(out), *FPS) == 1
    assert 'has a frame with a camera image' in capsys.readouterr().err
    assert not out.exists() and sorted(p.name for p in tmp_path.iterdir()) == ['data']
    data, _ = _root(tmp_path / 'world', [('w', 3, {})], base=False)
    assert _export(str(data), str(out), *FPS, '--image-size', '8') == 0
    assert _read(out)[2]['episodes'][0]['frame'] == 'world'
    np.testing.assert_allclose(_read(out)[0]['robot0_eef_pos'][:, 0], [0, 0.01, 0.02],
                               atol=1e-7)


def test_episodes_recorded_through_bridge_and_writer_export_exactly(
        ros_context: Context, executor: SingleThreadedExecutor, tmp_path: Path) -> None:
    data = tmp_path / 'data'
    port = free_port()
    writer = writer_node(ros_context, data)
    executor.add_node(writer)
    ready = (topics.IMAGE, topics.TCP_POSE, topics.GRIPPER, topics.EPISODE, topics.ROBOT_BASE)
    try:
        with running_bridge(ros_context, executor, port):
            async def go() -> None:
                p = phone(port, device=DEV)
                await p.connect()
                await p.send_robot_base((BASE_X, 0.0, -1.0, 0.0, 0.0, 0.0, 1.0))
                await p.send_frame((0, 0, 0, 0, 0, 0, 1), image=jpeg_of(0))
                await asyncio.to_thread(wait_until, lambda: writer.ready_for(DEV, ready),
                                        20.0, 'writer subscribed to the phone topics')
                takes: tuple[tuple[Outcome, int], ...] = (('success', 8), ('failure', 6))
                for outcome, frames in takes:
                    episode = await p.start_episode(task='sort', retry_until_recording=True)
                    for i in range(frames):
                        await p.send_frame((0.01 * i, 0, 0, 0, 0, 0, 1),
                                           gripper_width=0.002 * i, image=jpeg_of(20 * i))
                        await asyncio.sleep(0.03)
                    await p.stop_episode(episode, outcome=outcome)
                    await asyncio.wait_for(p.replay.get(), 10)
                await p.close()

            asyncio.run(go())
            wait_until(lambda: len(DataRoot(data).load_index()) == 2, 15, 'two episodes')
    finally:
        writer.destroy_node()
    out = tmp_path / 'takes.zarr.zip'
    assert _export(str(data), str(out), '--fps', '20') == 0
    records = DataRoot(data).episodes()
    assert verify_umi(out, records, UmiOptions(fps=20)) == []
    arrays, ends, attrs, _ = _read(out)
    assert len(ends) == 2 and arrays['camera0_rgb'].shape[1:] == (224, 224, 3)
    assert [e['frame'] for e in attrs['episodes']] == ['robot_base', 'robot_base']
    widths = arrays['robot0_gripper_width'][:ends[0], 0]
    assert widths[0] == 0 and np.all(np.diff(widths) >= 0)
    assert set(widths) <= {np.float32(0.002 * i) for i in range(8)}
    assert _export(str(data), str(tmp_path / 'good.zarr.zip'), '--outcome', 'success') == 0
    assert _read(tmp_path / 'good.zarr.zip')[2]['episodes'][0]['meta']['outcome'] == 'success'
