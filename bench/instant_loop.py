"""Instant policy iteration: a correction's ``stop`` → the first foresight from a model that
trained on it, through the whole system (every node its own process, as `robopocket up`).

The default policy (PolicyConfig(): 96 px image, TCP pose and gripper) starts from random
weights fitted to a few synthesised demos; a simulated phone records one correction; the
trainer (sync_every 100, batch 32, one torch thread) picks it up, and the phone streams until
a foresight arrives from a version published after the pickup step. It also reports the
pickup itself: the writer's announcement → the first batch holding the episode (the
trainer's ``pickup_s``). In the same run, the
finetuning step rate of our Trainer is compared with a bare torch loop (model loss + AdamW)
on the same batches.

    .venv/bin/python bench/instant_loop.py [--sync-every 100] [--demos 6] [--timeout 900]
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import random
import socket
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import torch

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from robopocket_ros.dataset import DataRoot  # noqa: E402
from robopocket_ros.dataset.reading.samples import SampleDataset  # noqa: E402
from robopocket_ros.policy import DiffusionModel, Normalizer, PolicyConfig  # noqa: E402
from robopocket_ros.policy.checkpoint import Checkpoint  # noqa: E402
from robopocket_ros.sim import Renderer, SimConfig, expert_demo  # noqa: E402
from robopocket_ros.sim.phone import SimPhone, SimPhoneConfig  # noqa: E402
from robopocket_ros.sim.recording import record_segments  # noqa: E402
from robopocket_ros.training.online import MixedBatches, OnlineConfig, finetuning_trainer  # noqa: E402
from robopocket_ros.util.launcher import Supervisor, default_spec  # noqa: E402

TOKEN = 'bench-instant-loop'
BASE = 'bench-base'


def free_port() -> int:
    with socket.socket() as sock:
        sock.bind(('127.0.0.1', 0))
        return int(sock.getsockname()[1])


def prepare(out: Path, demos: int) -> tuple[Path, Path]:
    """Synthesised demos with images in a data root, and a base checkpoint fitted to them."""
    data = out / 'data'
    root = DataRoot(data)
    root.acquire()
    sim = SimConfig()
    records = record_segments(root, [expert_demo(9000 + i, sim) for i in range(demos)],
                              device='bench_demo', user='bench', task='sort',
                              robot_base=sim.robot_base_pose(), start_ns=time.time_ns() - 10**12,
                              prefix='demo', renderer=Renderer(geometry=sim.geometry))
    root.release()
    config = PolicyConfig()
    stats = SampleDataset(records, config.observation).stats()
    torch.manual_seed(0)
    model = DiffusionModel(config)
    base = Checkpoint(config, Normalizer.from_stats(stats), dict(model.state_dict()), BASE)
    return data, base.save(out / 'base.ckpt')


def step_rates(data: Path, base_path: Path, steps: int) -> dict[str, float]:
    """Steps/s of our Trainer and of a bare loop (loss + AdamW) on the same batches."""
    base = Checkpoint.load(base_path)
    config = OnlineConfig()
    batches = MixedBatches(base, config.batch_size, config.online_fraction, 0)
    for record in DataRoot(data).episodes():
        batches.demos.add(record)
        batches.online.add(record)
    drawn = [batches.batch()[0] for _ in range(steps + 2)]
    trainer = finetuning_trainer(base, config, fresh=True)
    trainer.step(drawn[0])
    start = time.perf_counter()
    for batch in drawn[2:]:
        trainer.step(batch)
    ours = steps / (time.perf_counter() - start)
    model = DiffusionModel(base.config).train()
    optimizer = torch.optim.AdamW(model.parameters(), lr=config.lr, betas=(0.95, 0.999))
    prepared = [trainer.prepare(b) for b in drawn]

    def bare_step(parts: Any) -> None:
        image, low, action, mask = parts
        loss = model.loss(image, low, action, mask, None)
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()

    bare_step(prepared[0])
    start = time.perf_counter()
    for parts in prepared[2:]:
        bare_step(parts)
    bare = steps / (time.perf_counter() - start)
    return {'ours_steps_per_s': ours, 'bare_steps_per_s': bare}


def _step_of(version: str | None) -> int:
    return int(version.rsplit('-s', 1)[1]) if version and '-s' in version else -1


async def loop_latency(port: int, data: Path, timeout_s: float) -> dict[str, Any]:
    """Record one correction and time stop → foresight from a model trained on it."""
    url = f'ws://127.0.0.1:{port}/v1'
    phone = SimPhone(url, TOKEN, SimPhoneConfig(device='bench_phone', user='bench',
                                                max_steps=30, image_every=3, timeout_s=30))
    await phone.connect_within(120.0)
    try:
        while phone.client.model_version != BASE or phone.client.foresight.empty():
            await phone.hold(1)
        result = await phone.record_demo(1, kind='correction')
        if result.ack is None or result.ack.status != 'saved':
            raise RuntimeError(f'the correction was not saved: {result.ack}')
        [record] = [r for r in DataRoot(data).episodes(kind='correction')
                    if r.meta.client_episode == result.episode]
        end = time.monotonic() + timeout_s
        state_file = data / 'trainer' / 'online_state.json'
        while time.monotonic() < end:
            await phone.hold(1)
            while not phone.client.foresight.empty():
                foresight = phone.client.foresight.get_nowait()
                step = _step_of(foresight.model_version)
                state = json.loads(state_file.read_text()) if state_file.is_file() else {}
                picked = state.get('picked_up', {}).get(record.meta.episode_id)
                if picked is not None and step > picked:
                    return {'stop_to_foresight_s': (phone.client.now_ns()
                                                    - result.stop_sent_ns) / 1e9,
                            'picked_up_step': picked, 'version_step': step,
                            'pickup_s': state.get('pickup_s', {}).get(record.meta.episode_id)}
        raise TimeoutError(f'no foresight from a model trained on the correction within '
                           f'{timeout_s} s')
    finally:
        await phone.close()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--sync-every', type=int, default=100)
    parser.add_argument('--sync-after-new', type=int, default=10,
                        help="the trainer's online.sync_after_new (default: its default)")
    parser.add_argument('--demos', type=int, default=6)
    parser.add_argument('--bare-steps', type=int, default=10)
    parser.add_argument('--timeout', type=float, default=900.0)
    args = parser.parse_args()
    torch.set_num_threads(1)
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST')
    env.setdefault('ROS_DOMAIN_ID', str(random.randrange(1, 200)))
    with tempfile.TemporaryDirectory(prefix='robopocket-loop-') as tmp:
        out = Path(tmp)
        data, base = prepare(out, args.demos)
        rates = step_rates(data, base, args.bare_steps)
        port = free_port()
        supervisor = Supervisor([
            default_spec('phone_bridge', {'bridge.host': '127.0.0.1',
                                          'bridge.port': str(port), 'bridge.token': TOKEN}),
            default_spec('dataset_writer', {'data_root': str(data)}),
            default_spec('validator'),
            default_spec('inference', {'device': 'cpu'}),
            default_spec('trainer', {'data_root': str(data), 'base_checkpoint': str(base),
                                     'online.sync_every': str(args.sync_every),
                                     'online.sync_after_new': str(args.sync_after_new)}),
        ], env=env, log_dir=out / 'logs')
        supervisor.start()
        try:
            loop = asyncio.run(loop_latency(port, data, args.timeout))
            state = json.loads((data / 'trainer' / 'online_state.json').read_text())
        finally:
            supervisor.stop()
    print(f"{'figure':<40}{'value':>12}")
    print(f"{'stop -> foresight from trained model (s)':<40}{loop['stop_to_foresight_s']:>12.1f}")
    step_times = loop['stop_to_foresight_s'] * rates['ours_steps_per_s']
    print(f"{'  in training-step times (goal <= 30)':<40}{step_times:>12.1f}")
    pickup = loop['pickup_s']
    print(f"{'announcement -> first batch with it (s)':<40}"
          f"{'n/a' if pickup is None else f'{pickup:.2f}':>12}")
    print(f"{'sync_every (steps)':<40}{args.sync_every:>12d}")
    print(f"{'sync_after_new (steps)':<40}{args.sync_after_new:>12d}")
    print(f"{'finetuning steps/s, our Trainer':<40}{rates['ours_steps_per_s']:>12.2f}")
    print(f"{'finetuning steps/s, bare torch loop':<40}{rates['bare_steps_per_s']:>12.2f}")
    print(json.dumps({
        'bench': 'instant_loop', 'stop_to_foresight_s': round(loop['stop_to_foresight_s'], 2),
        'goal_s': 30.0, 'step_times': round(step_times, 1), 'goal_step_times': 30,
        'sync_every': args.sync_every, 'sync_after_new': args.sync_after_new,
        'picked_up_step': loop['picked_up_step'], 'pickup_s': loop['pickup_s'],
        'version_step': loop['version_step'], 'trainer_step_at_end': state['step'],
        'ours_steps_per_s': round(rates['ours_steps_per_s'], 3),
        'bare_steps_per_s': round(rates['bare_steps_per_s'], 3),
        'ratio': round(rates['ours_steps_per_s'] / rates['bare_steps_per_s'], 3),
    }))


if __name__ == '__main__':
    main()
