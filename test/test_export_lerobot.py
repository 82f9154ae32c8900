"""``robopocket export lerobot``: real episode bags out to a LeRobot v3.0 dataset folder,
read back with plain pyarrow and PyAV and compared with the recorded episodes."""

from __future__ import annotations

import asyncio
import dataclasses
import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import av
import numpy as np
import numpy.typing as npt
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from bridge_rig import phone, running_bridge
from conftest import free_port, wait_until
from dataset_helpers import (
    frame_messages,
    make_meta,
    pose_at,
    robot_base_message,
    validity_message,
    write_episode,
)
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from writer_rig import writer_node

from robopocket_ros.cli import main
from robopocket_ros.dataset import DataRoot, EpisodeRecord
from robopocket_ros.domain.observation import decode_jpeg, encode_jpeg
from robopocket_ros.export.errors import ExportError
from robopocket_ros.export.lerobot import LeRobotOptions, export_lerobot
from robopocket_ros.export.lerobot_verify import verify_lerobot
from robopocket_ros.export.source import STATE_NAMES, load_episode, require
from robopocket_ros.geometry import matrix_from_pose7
from robopocket_ros.wire import topics

DEV = 'pocket_left'
PERIOD_NS = 100_000_000        # one frame per export step at 10 fps
CAMERA = 'observation.images.camera'
DATA0 = 'data/chunk-000/file-000.parquet'
VIDEO0 = f'videos/{CAMERA}/chunk-000/file-000.mp4'
EPISODES = 'meta/episodes/chunk-000/file-000.parquet'


def picture(i: int, size: tuple[int, int] = (64, 96)) -> bytes:
    """A JPEG that differs clearly from its neighbours: a grey level and a moving bar."""
    h, w = size
    rgb = np.zeros((h, w, 3), dtype=np.uint8)
    rgb[:, :, 0] = (np.arange(w) * 255 // w)[None, :]
    rgb[:, :, 1] = (i * 53) % 256
    rgb[:, (i * 7) % (w - 12):(i * 7) % (w - 12) + 12, 2] = 255
    return encode_jpeg(rgb, quality=95)


def _root(tmp_path: Path, episodes: list[tuple[str, int, dict[str, Any]]]
          ) -> tuple[Path, list[EpisodeRecord]]:
    """A data root of episodes ``(id, frames, meta fields + 'size', 'extras', 'images',
    'invalid' frames)`` moving 1 cm per frame; the robot base 0.5 m along x."""
    data = tmp_path / 'data'
    root = DataRoot(data)
    root.acquire()
    records = []
    try:
        for k, (name, frames, fields) in enumerate(episodes):
            size = fields.pop('size', (64, 96))
            extras = fields.pop('extras', {})
            images = fields.pop('images', True)
            invalid = fields.pop('invalid', ())
            start = 10**18 + k * 10**11
            messages = [robot_base_message(DEV, matrix_from_pose7([0.5, 0, 0, 0, 0, 0, 1]),
                                           start)]
            for i in range(frames):
                messages += frame_messages(
                    DEV, start + 10**6 + i * PERIOD_NS, pose_at(0.01 * i, yaw=0.02 * i),
                    0.001 * i, picture(i, size) if images else None,
                    {n: [float(i) * (j + 1) for j in range(dim)] for n, dim in extras.items()})
            if invalid:
                messages.append(validity_message(DEV, [
                    (i, start + 10**6 + i * PERIOD_NS, i not in invalid) for i in range(frames)],
                    start + frames * PERIOD_NS))
            records.append(write_episode(root, make_meta(name, start_ns=start, **fields),
                                         messages))
    finally:
        root.release()
    return data, records


def _export(*argv: str) -> int:
    with pytest.raises(SystemExit) as exit_info:
        main(['export', 'lerobot', *argv, '--quiet'])
    return int(exit_info.value.code or 0)


def _vectors(table: pa.Table, key: str) -> npt.NDArray[Any]:
    column = table.column(key).combine_chunks()
    return np.asarray(column.flatten()).reshape(len(column), -1)


def _video_frames(path: Path) -> list[tuple[float, npt.NDArray[np.uint8]]]:
    with av.open(str(path)) as container:
        return [(float(f.time), f.to_ndarray(format='rgb24'))
                for f in container.decode(container.streams.video[0])]


def _sidecar(out: Path) -> list[dict[str, Any]]:
    return [json.loads(line) for line in
            (out / 'meta/robopocket_episodes.jsonl').read_text().splitlines()]


def _check_against_sources(out: Path, records: list[EpisodeRecord], extras: list[str],
                           video: bool = True) -> None:
    """Every frame of the export, read with pyarrow and PyAV, against load_episode."""
    info = json.loads((out / 'meta/info.json').read_text())
    fps = info['fps']
    data = pq.read_table(out / DATA0)
    episodes = pq.read_table(out / EPISODES).to_pylist()
    frames = _video_frames(out / VIDEO0) if video else []
    assert info['total_frames'] == data.num_rows == sum(e['length'] for e in episodes)
    if video:
        assert len(frames) == data.num_rows
    by_id = {r.meta.episode_id: r for r in records}
    for entry, row in zip(_sidecar(out), episodes, strict=True):
        source = load_episode(by_id[entry['episode_id']], fps, extras=extras)
        lo, hi = row['dataset_from_index'], row['dataset_to_index']
        rows = data.slice(lo, hi - lo)
        assert np.array_equal(_vectors(rows, 'observation.state'),
                              source.state.astype(np.float32))
        assert np.array_equal(_vectors(rows, 'action'), source.action.astype(np.float32))
        for name in extras:
            assert np.array_equal(_vectors(rows, f'observation.extras.{name}'),
                                  source.extras[name])
        assert rows.column('valid').to_pylist() == source.valid.tolist()
        assert rows.column('frame_index').to_pylist() == list(range(source.length))
        assert rows.column('index').to_pylist() == list(range(lo, hi))
        assert set(rows.column('episode_index').to_pylist()) == {row['episode_index']}
        assert np.array_equal(rows.column('timestamp').to_numpy(),
                              (np.arange(source.length) / fps).astype(np.float32))
        if video:
            start = row[f'videos/{CAMERA}/from_timestamp']
            assert row[f'videos/{CAMERA}/to_timestamp'] == pytest.approx(
                start + source.length / fps)
            for k in range(source.length):
                stamp, rgb = frames[lo + k]
                assert stamp == pytest.approx(start + k / fps, abs=1e-4)
                assert np.abs(rgb.astype(int) - source.image(k)).mean() < 4.0
        else:
            cells = rows.column(CAMERA).to_pylist()
            assert [c['bytes'] for c in cells] == list(source.jpegs or ())


def test_bridge_and_writer_takes_export_frame_for_frame(
        ros_context: Context, executor: SingleThreadedExecutor, tmp_path: Path) -> None:
    data = tmp_path / 'data'
    port = free_port()
    writer = writer_node(ros_context, data)
    executor.add_node(writer)
    streams = (topics.IMAGE, topics.TCP_POSE, topics.GRIPPER, topics.EPISODE, 'extras/force')
    try:
        with running_bridge(ros_context, executor, port):
            async def go() -> None:
                p = phone(port, device=DEV, user='ana')
                await p.connect()
                await p.send_frame((0, 0, 0, 0, 0, 0, 1), image=picture(0),
                                   extras={'force': [0.0, 0.0]})
                await asyncio.to_thread(wait_until, lambda: writer.ready_for(DEV, streams),
                                        20.0, 'writer subscribed to the phone topics')
                for kind, task, frames in (('demo', 'sort', 14), ('correction', '', 9)):
                    episode = await p.start_episode(kind=kind, task=task)
                    await asyncio.wait_for(p.episode_ack.get(), 10)
                    for i in range(frames):
                        await p.send_frame((0.01 * i, 0, 0, 0, 0, 0, 1),
                                           gripper_width=0.002 * i, image=picture(i),
                                           extras={'force': [float(i), -float(i)]})
                        await asyncio.sleep(0.04)
                    await p.stop_episode(episode, kind=kind)
                    await asyncio.wait_for(p.episode_ack.get(), 10)
                await p.close()

            asyncio.run(go())
    finally:
        writer.destroy_node()
    out = tmp_path / 'lerobot'
    assert _export(str(data), str(out), '--fps', '10', '--repo-id', 'lab/pocket') == 0
    records = DataRoot(data).episodes()
    assert len(records) == 2
    info = json.loads((out / 'meta/info.json').read_text())
    assert (info['codebase_version'], info['fps'], info['total_episodes'],
            info['total_tasks']) == ('v3.0', 10, 2, 2)
    assert info['data_path'] == 'data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet'
    feats = info['features']
    assert list(feats) == [CAMERA, 'observation.state', 'action', 'observation.extras.force',
                           'valid', 'timestamp', 'frame_index', 'episode_index', 'index',
                           'task_index']
    assert feats['observation.state']['names'] == list(STATE_NAMES)
    assert feats['observation.extras.force'] == {'dtype': 'float32', 'shape': [2],
                                                 'names': ['force.0', 'force.1']}
    assert feats[CAMERA]['shape'] == [64, 96, 3]
    assert (feats[CAMERA]['info']['video.codec'], feats[CAMERA]['info']['video.pix_fmt'],
            feats[CAMERA]['info']['video.fps']) in {('av1', 'yuv420p', 10),
                                                    ('h264', 'yuv420p', 10)}
    tasks = pq.read_table(out / 'meta/tasks.parquet')
    assert tasks.to_pydict() == {'task_index': [0, 1],
                                 '__index_level_0__': ['sort', 'robopocket']}
    assert json.loads(tasks.schema.metadata[b'pandas'])['index_columns'] == [
        '__index_level_0__']
    sidecar = _sidecar(out)
    assert [(s['kind'], s['user'], s['status']) for s in sidecar] == [
        ('demo', 'ana', 'complete'), ('correction', 'ana', 'complete')]
    stats = json.loads((out / 'meta/stats.json').read_text())
    assert np.array(stats[CAMERA]['mean']).shape == (3, 1, 1)
    assert stats['observation.state']['count'] == [info['total_frames']]
    assert set(stats['action']) == {'min', 'max', 'mean', 'std', 'count',
                                    'q01', 'q10', 'q50', 'q90', 'q99'}
    assert '# lab/pocket' in (out / 'README.md').read_text()
    _check_against_sources(out, records, ['force'])
    # at 10 fps from 25 Hz frames the export holds fewer steps than the bags frames
    assert info['total_frames'] < sum(r.meta.frames for r in records)


def test_filters_pick_the_episodes(tmp_path: Path) -> None:
    data, records = _root(tmp_path, [
        ('a_1', 6, {'kind': 'demo', 'task': 'sort', 'outcome': 'success', 'invalid': {2, 3}}),
        ('a_2', 5, {'kind': 'correction', 'task': 'sort', 'outcome': 'failure'}),
        ('a_3', 7, {'kind': 'demo', 'task': 'pour', 'outcome': 'success'}),
        ('a_4', 4, {'kind': 'demo', 'task': 'sort'})])
    cases = {('--kind', 'demo'): ['a_1', 'a_3', 'a_4'], ('--task', 'sort'): ['a_1', 'a_2', 'a_4'],
             ('--outcome', 'success'): ['a_1', 'a_3'],
             ('--kind', 'demo', '--task', 'sort', '--outcome', 'success'): ['a_1']}
    for k, (flags, expected) in enumerate(cases.items()):
        out = tmp_path / f'out{k}'
        assert _export(str(data), str(out), *flags) == 0
        assert [s['episode_id'] for s in _sidecar(out)] == expected
        assert [s['outcome'] for s in _sidecar(out)] == [
            r.meta.outcome for r in records if r.meta.episode_id in expected]
        _check_against_sources(out, records, [])
        if 'a_1' in expected:
            valid = pq.read_table(out / DATA0).column('valid').to_pylist()
            assert valid[:6] == [True, True, False, False, True, True]


def test_no_video_keeps_the_recorded_jpegs_and_resizes_to_the_first_episode(
        tmp_path: Path) -> None:
    data, records = _root(tmp_path, [('b_1', 5, {}), ('b_2', 4, {'size': (32, 48)})])
    out = tmp_path / 'out'
    assert _export(str(data), str(out), '--no-video') == 0
    info = json.loads((out / 'meta/info.json').read_text())
    assert info['video_path'] is None
    assert info['features'][CAMERA]['dtype'] == 'image'
    assert not (out / 'videos').exists()
    table = pq.read_table(out / DATA0)
    assert table.schema.field(CAMERA).type == pa.struct([('bytes', pa.binary()),
                                                         ('path', pa.string())])
    cells = table.column(CAMERA).to_pylist()
    first = load_episode(records[0], 10)
    assert [c['bytes'] for c in cells[:5]] == list(first.jpegs or ())   # as recorded
    resized = [decode_jpeg(c['bytes']) for c in cells[5:]]               # PNG, resized
    assert all(img.shape == (64, 96, 3) for img in resized)
    assert verify_lerobot(out, records) == 9


def test_video_episodes_of_another_size_are_resized(tmp_path: Path) -> None:
    data, records = _root(tmp_path, [('c_1', 5, {}), ('c_2', 6, {'size': (128, 192)})])
    out = tmp_path / 'out'
    assert _export(str(data), str(out)) == 0
    frames = _video_frames(out / VIDEO0)
    assert [f[1].shape for f in frames] == [(64, 96, 3)] * 11
    assert [round(f[0], 4) for f in frames] == [round(k / 10, 4) for k in range(11)]
    assert verify_lerobot(out, records) == 11


def test_files_roll_over_at_the_size_limits(tmp_path: Path) -> None:
    # long enough for the AV1 encoder to have given out packets by each episode's end
    _, records = _root(tmp_path, [(f'd_{k}', 40 + k, {}) for k in range(3)])
    out = tmp_path / 'out'
    summary = export_lerobot(records, out, LeRobotOptions(
        progress=False, data_file_mb=1e-6, video_file_mb=1e-6))
    assert (summary.episodes, summary.frames) == (3, 123)
    rows = pq.read_table(out / EPISODES).to_pylist()
    assert [(r['data/file_index'], r[f'videos/{CAMERA}/file_index'],
             r[f'videos/{CAMERA}/from_timestamp']) for r in rows] == [
        (0, 0, 0.0), (1, 1, 0.0), (2, 2, 0.0)]
    for k in range(3):
        assert pq.read_table(out / f'data/chunk-000/file-00{k}.parquet').num_rows == 40 + k
        assert len(_video_frames(out / f'videos/{CAMERA}/chunk-000/file-00{k}.mp4')) == 40 + k
    assert verify_lerobot(out, records) == 123


def test_verification_fails_loudly_on_a_changed_export(tmp_path: Path) -> None:
    data, records = _root(tmp_path, [('e_1', 6, {'extras': {'force': 2}}),
                                     ('e_2', 8, {'extras': {'force': 2}})])
    out = tmp_path / 'out'
    assert _export(str(data), str(out)) == 0
    assert verify_lerobot(out, records) == 14

    table = pq.read_table(out / DATA0)
    state = _vectors(table, 'observation.state').copy()
    state[9, 2] += 1e-6
    changed = table.set_column(table.schema.get_field_index('observation.state'),
                               'observation.state', pa.FixedSizeListArray.from_arrays(
                                   pa.array(state.reshape(-1)), 7))
    pq.write_table(changed, out / DATA0)
    with pytest.raises(ExportError, match=r'episode 1 \(e_2\): observation.state differs '
                                          r'from the source at step 3'):
        verify_lerobot(out, records)
    pq.write_table(table, out / DATA0)

    episodes = pq.read_table(out / EPISODES)
    shifted = episodes    # the second episode one frame later in the video
    for end, times in (('from', [0.0, 0.7]), ('to', [0.6, 1.5])):
        key = f'videos/{CAMERA}/{end}_timestamp'
        shifted = shifted.set_column(shifted.schema.get_field_index(key), key,
                                     pa.array(times))
    pq.write_table(shifted, out / EPISODES)
    with pytest.raises(ExportError, match=r'episode 1 \(e_2\): frame 0 is at 0.6000 s'):
        verify_lerobot(out, records)
    pq.write_table(episodes, out / EPISODES)

    video = out / VIDEO0
    frames = _video_frames(video)
    with av.open(str(video), 'w') as container:      # the same video, two frames swapped
        stream = container.add_stream('libx264', rate=10, options={'g': '2', 'crf': '10'})
        stream.width, stream.height, stream.pix_fmt = 96, 64, 'yuv420p'
        order = list(range(len(frames)))
        order[2], order[3] = 3, 2
        for k in order:
            container.mux(stream.encode(av.VideoFrame.from_ndarray(frames[k][1], 'rgb24')))
        container.mux(stream.encode())
    with pytest.raises(ExportError, match=r'episode 0 \(e_1\): camera frame 2 differs'):
        verify_lerobot(out, records)


def test_refuses_an_existing_output_unless_forced(tmp_path: Path,
                                                  capsys: pytest.CaptureFixture[str]) -> None:
    data, _ = _root(tmp_path, [('f_1', 4, {})])
    out = tmp_path / 'out'
    out.mkdir()
    (out / 'keep.txt').write_text('mine')
    assert _export(str(data), str(out)) == 2                # bad input
    assert 'exists' in capsys.readouterr().err
    assert (out / 'keep.txt').read_text() == 'mine'
    assert _export(str(data), str(out), '--force') == 0
    assert not (out / 'keep.txt').exists()
    assert (out / 'meta/info.json').is_file()
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith('.')] == []


def test_skips_episodes_without_steps_and_checks_extras_and_rate(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    data, records = _root(tmp_path, [('g_0', 0, {}),
                                     ('g_1', 5, {'extras': {'force': 2}}),
                                     ('g_2', 4, {'images': False, 'extras': {'force': 2}}),
                                     ('g_3', 3, {'extras': {'force': 3}}),
                                     ('g_4', 3, {})])
    options = LeRobotOptions(progress=False)
    with pytest.raises(ExportError, match=r"episode g_3: extras 'force' has 3 values"):
        export_lerobot(records[:4], tmp_path / 'out', options)
    assert not (tmp_path / 'out').exists()
    summary = export_lerobot(records[:3], tmp_path / 'out', options)
    assert (summary.episodes, summary.frames) == (1, 5)
    assert summary.skipped == [('g_0', 'no frames'),
                               ('g_2', "no step with a camera image and extras ['force']")]
    info = json.loads((tmp_path / 'out/meta/info.json').read_text())
    assert 'observation.extras.force' in info['features']
    # g_4 records no force: only the streams every episode has are exported
    summary = export_lerobot([*records[:3], records[4]], tmp_path / 'out2', options)
    assert (summary.episodes, summary.frames) == (2, 8)
    info = json.loads((tmp_path / 'out2/meta/info.json').read_text())
    assert not [key for key in info['features'] if key.startswith('observation.extras')]
    assert _export(str(data), str(tmp_path / 'other'), '--fps', '7.5') == 2
    assert "'7.5' is not a whole number" in capsys.readouterr().err
    with pytest.raises(ExportError, match='whole, positive number of frames per second'):
        export_lerobot(records[:1], tmp_path / 'out3', dataclasses.replace(options, fps=7.5))


def test_a_missing_export_dependency_is_one_line_naming_the_extra(tmp_path: Path) -> None:
    with pytest.raises(ExportError, match=r"exporting needs nonexistent_mod: pip install "
                                          r"'robopocket_ros\[export\]'"):
        require('nonexistent_mod')
    data, _ = _root(tmp_path, [('h_1', 3, {})])
    blocker = ('import sys\n'
               'class Block:\n'
               '    def find_spec(self, name, path=None, target=None):\n'
               '        if name == "av" or name.startswith("av."):\n'
               '            raise ImportError(f"No module named {name!r}")\n'
               'sys.meta_path.insert(0, Block())\n'
               'from robopocket_ros.cli import main\n'
               f'main(["export", "lerobot", {str(data)!r}, {str(tmp_path / "out")!r}, '
               '"--quiet"])\n')
    done = subprocess.run([sys.executable, '-c', blocker], capture_output=True, text=True,
                          cwd=Path(__file__).resolve().parents[1], timeout=120, check=False)
    assert done.returncode == 1
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1
    assert lines[0].startswith("robopocket export: exporting needs av: pip install "
                               "'robopocket_ros[export]'")
    assert not (tmp_path / 'out').exists()
