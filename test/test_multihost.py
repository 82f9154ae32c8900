"""Bridge, dataset writer, trainer and inference on four hosts (Linux network namespaces on
one bridge, test/netns.py), no shared data root: the trainer mirrors the writer's episodes
over https with the writer's token (serve.token_file, its certificate from robopocket
cert), weights travel on /model/checkpoint, a phone process on the bridge's host.

Then the failures: the trainer's link cut mid-session, the inference host gone, the
trainer restarted. Every namespace and process is deleted at the end, also on failure.
"""

from __future__ import annotations

import json
import subprocess
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest
from conftest import wait_until
from netns import PYTHON, Host, Network, sweep, unavailable
from netns_phone import PhoneProcess
from policy_helpers import tiny_pose_checkpoint

from robopocket_ros.dataset import DataRoot
from robopocket_ros.dataset.remote.manifest import ManifestCache
from robopocket_ros.web.certificate import write_certificate

_WHY_NOT = unavailable()
if _WHY_NOT is not None:
    pytest.skip(f'multi-host tests (Linux network namespaces) skipped: {_WHY_NOT}',
                allow_module_level=True)

TOKEN = 'multihost-token-51ad'
DEVICE = 'pocket_far'
BASE_VERSION = 'base-multihost-1'
EPISODE_PORT = 8766
CUT_S = 10.0


@dataclass
class Lab:
    network: Network
    bridge: Host
    writer: Host
    trainer: Host
    inference: Host
    writer_root: Path
    trainer_root: Path
    trainer_params: dict[str, str]
    phone: PhoneProcess
    trainer_proc: subprocess.Popen[bytes]

    def log(self, name: str) -> str:
        return (self.network.log_dir / f'{name}.log').read_text(errors='replace')

    def trainer_log(self) -> str:
        return self.log('trainer-trainer')

    def restart_trainer(self) -> None:
        assert self.trainer.stop(self.trainer_proc) == {self.trainer_proc.pid: 0}
        self.trainer_proc = self.trainer.node('trainer', self.trainer_params)


@pytest.fixture(scope='module')
def lab(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Lab]:
    sweep()
    tmp = tmp_path_factory.mktemp('multihost')
    network = Network(domain_id=77, log_dir=tmp / 'logs')   # any id: the namespaces keep
    try:                                                    # this run's DDS to itself
        bridge, writer, trainer, inference = (network.add(name) for name in (
            'bridge', 'writer', 'trainer', 'inference'))
        writer_root, trainer_root = tmp / 'writer-data', tmp / 'trainer-data'
        certificate = write_certificate(tmp / 'certs', [writer.ip])
        token_file = tmp / 'episodes.token'
        token_file.write_text('episodes-token-of-this-lab-0123\n', encoding='utf8')
        trainer_params = {
            'mirror_token_file': str(token_file), 'mirror_ca_file': str(certificate.cert),
            'data_root': str(trainer_root),
            'base_checkpoint': str(tiny_pose_checkpoint(BASE_VERSION).save(tmp / 'base.ckpt')),
            'online.sync_every': '5', 'online.batch_size': '8', 'online.rescan_s': '60.0',
            'mirror_retry_s': '1.0'}
        bridge.node('phone_bridge', {'bridge.host': '127.0.0.1', 'bridge.port': '8765',
                                     'bridge.token': TOKEN})
        writer.node('dataset_writer', {'data_root': str(writer_root),
                                       'serve.host': writer.ip,
                                       'serve.port': str(EPISODE_PORT),
                                       'serve.token_file': str(token_file),
                                       'serve.tls_cert': str(certificate.cert),
                                       'serve.tls_key': str(certificate.key)})
        inference.node('inference', {'device': 'cpu'})
        trainer_proc = trainer.node('trainer', trainer_params)
        phone = PhoneProcess(bridge, TOKEN, DEVICE)
        yield Lab(network, bridge, writer, trainer, inference, writer_root, trainer_root,
                  trainer_params, phone, trainer_proc)
        assert phone.close() == 0
        codes = {host.name: host.stop() for host in network.hosts}
        assert all(code == 0 for c in codes.values() for code in c.values()), codes
    finally:
        network.close()


def _index(root: Path) -> list[str]:
    return [m.episode_id for m in DataRoot(root).load_index()]


def _client_episodes(root: Path) -> dict[str, str]:
    return {m.client_episode: m.episode_id for m in DataRoot(root).load_index()}


def _assert_mirrored_whole(lab: Lab) -> None:
    """The trainer's root holds exactly the writer's episodes, byte for byte."""
    source, mirror = _index(lab.writer_root), _index(lab.trainer_root)
    assert sorted(mirror) == sorted(source) and len(set(mirror)) == len(mirror)
    assert sorted(p.name for p in (lab.trainer_root / 'episodes').iterdir()) == sorted(source)
    cache = ManifestCache()
    for episode in source:
        assert (cache.manifest(lab.trainer_root / 'episodes' / episode)
                == cache.manifest(lab.writer_root / 'episodes' / episode)), episode
    assert not any((lab.trainer_root / '.mirror').iterdir())


def _wait_mirrored(lab: Lab, timeout: float = 60.0) -> None:
    wait_until(lambda: sorted(_index(lab.trainer_root)) == sorted(_index(lab.writer_root)),
               timeout, "the writer's episodes in the trainer's data root")


def test_a_correction_crosses_to_the_trainer_and_its_model_to_the_phone(lab: Lab) -> None:
    first = lab.phone.foresight([None], 120)
    assert first['version'] == BASE_VERSION
    client_episode = lab.phone.record()['episode']
    assert client_episode in _client_episodes(lab.writer_root)
    _wait_mirrored(lab)
    _assert_mirrored_whole(lab)
    assert DataRoot(lab.trainer_root).root_id() != DataRoot(lab.writer_root).root_id()
    new = lab.phone.foresight([None, BASE_VERSION], 120)
    assert new['version'].startswith('online-'), new
    assert 'mirroring the episodes of https://' in lab.trainer_log()


def test_the_trainer_link_cut_for_10_s_loses_and_duplicates_nothing(lab: Lab) -> None:
    _wait_mirrored(lab)
    lab.trainer.link_down()
    try:
        cut_at = time.monotonic()
        during = [lab.phone.record()['episode'], lab.phone.record()['episode']]
        # at least 5 s of counting: on a loaded machine one second may bring no foresight
        streamed = lab.phone.ask(cmd='count', seconds=max(5.0, CUT_S - (time.monotonic()
                                                                         - cut_at)))
        saved = _client_episodes(lab.writer_root)
        assert set(during) <= set(saved)                       # the writer kept saving
        assert not {saved[e] for e in during} & set(_index(lab.trainer_root))
        assert streamed['frames'] > 0 and streamed['foresights'] > 0
    finally:
        lab.trainer.link_up()
    _wait_mirrored(lab)                                          # it catches up
    _assert_mirrored_whole(lab)


def test_with_the_inference_host_down_phones_get_no_foresight_and_recording_goes_on(
        lab: Lab) -> None:
    lab.phone.foresight([], 60)
    lab.inference.link_down()
    try:
        lab.phone.ask(cmd='count', seconds=2.0)                  # what was on its way
        quiet = lab.phone.ask(cmd='count', seconds=4.0)
        episode = lab.phone.record()['episode']
        assert quiet['frames'] > 0 and quiet['foresights'] == 0
        assert episode in _client_episodes(lab.writer_root)
    finally:
        lab.inference.link_up()
    back = lab.phone.foresight([], 90)
    assert back['version'] is not None
    _wait_mirrored(lab)


def test_a_restarted_trainer_resumes_and_fetches_only_what_it_lacks(lab: Lab) -> None:
    _wait_mirrored(lab)
    episodes = lab.trainer_root / 'episodes'
    before = {p: (p.stat().st_ino, p.stat().st_mtime_ns) for p in episodes.rglob('*')}
    mirrored = lab.trainer_log().count('mirrored episode ')
    assert mirrored == len(_index(lab.writer_root))
    lab.restart_trainer()
    wait_until(lambda: lab.trainer_log().count('mirroring the episodes of') == 2, 60,
               'the restarted trainer mirroring again')
    wait_until(lambda: 'resumed online finetuning' in lab.trainer_log(), 60,
               'the restarted trainer resuming')
    episode = lab.phone.record()['episode']
    _wait_mirrored(lab)
    _assert_mirrored_whole(lab)
    # the mirror logs an episode after committing it, and the log reaches its file later
    wait_until(lambda: lab.trainer_log().count('mirrored episode ') > mirrored, 30,
               'the mirror logging the new episode')
    log = lab.trainer_log()
    assert log.count('mirrored episode ') == mirrored + 1
    assert _client_episodes(lab.trainer_root)[episode] in log.rsplit('mirrored episode ',
                                                                     1)[1]
    assert {p: (p.stat().st_ino, p.stat().st_mtime_ns) for p in before} == before


@pytest.mark.parametrize('discovery', ['peers', 'subnet'])
def test_weights_of_tens_of_mb_cross_hosts_on_model_checkpoint(
        tmp_path: Path, discovery: str) -> None:
    """With static peers, and with multicast discovery (docs/deployment.md's two forms)."""
    with Network(domain_id=78, discovery=discovery, log_dir=tmp_path / 'logs') as network:
        trainer, inference = network.add('trainer'), network.add('inference')
        sender = trainer.python(['test/netns_weights.py', 'send', 'big-1'], 'send',
                                stdout=subprocess.PIPE)
        assert sender.stdout is not None
        sent = json.loads(sender.stdout.readline() or '{}')
        assert sent.get('version') == 'big-1', network.log_dir
        got = inference.run([str(PYTHON), 'test/netns_weights.py', 'receive', '180'],
                            timeout=240)
        received = json.loads(got.stdout or '{}')
        assert 'sha256' in received, got.stderr[-2000:]
        assert (received['bytes'], received['sha256']) == (sent['bytes'], sent['sha256'])
        assert sent['bytes'] > 20e6
        print(f"\n/model/checkpoint across hosts ({discovery}): {sent['bytes'] / 1e6:.1f} MB "
              f"to a late joiner in {received['received_at'] - received['subscribed_at']:.2f} s")
