"""The phases of ``robopocket demo`` (docs/demo.md), each a function the CLI calls in order."""

from __future__ import annotations

import asyncio
import contextlib
import logging
import time
from collections.abc import Awaitable, Callable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING, TypeVar

import numpy as np
import numpy.typing as npt

from robopocket_ros.dataset import DataRoot, EpisodeRecord
from robopocket_ros.demo.errors import DemoError
from robopocket_ros.demo.plan import DemoPlan
from robopocket_ros.demo.system import SystemSettings
from robopocket_ros.domain.observation import Observation
from robopocket_ros.policy import Checkpoint, DiffusionPolicy
from robopocket_ros.sim import (
    EpisodeScore,
    EvalResult,
    Renderer,
    Segment,
    SimConfig,
    evaluate,
    expert_demo,
)
from robopocket_ros.sim.pacing import TrainerPace
from robopocket_ros.sim.recording import record_segments
from robopocket_ros.training import TrainResult, train_data_root
from robopocket_ros.training.online import finetune

if TYPE_CHECKING:
    from robopocket_ros.sim.phone import PIResult

LOG = logging.getLogger(__name__)
T = TypeVar('T')
Hold = Callable[[int], Awaitable[None]]
"""Stream still frames for n control steps (a phone's or a rig's ``hold``)."""
TASK = 'block_sorting'
ACK_WAIT_FRAMES = 90
"""Frames (3 s at 30 Hz) a probe waits for its start's ack after its discard: on a loaded
machine the writer acks seconds late, and a probe that gave up sooner never saw one."""
SYNTH_DEVICE = 'sim_synth'


# -- 1. demos synthesised straight into a data root -------------------------------------------

@dataclass(frozen=True)
class Synthesised:
    """Demos written by :func:`synthesise_demos`."""

    records: tuple[EpisodeRecord, ...]
    expert_steps: int


def synthesise_demos(root: Path, seeds: Sequence[int], plan: DemoPlan, prefix: str
                     ) -> Synthesised:
    """Expert demos of ``seeds`` written into ``root`` in the dataset writer's bag format
    (images only for an image policy, the plan's simulated extras); the root must not be
    held by a dataset writer."""
    config = SimConfig()
    renderer = Renderer(geometry=config.geometry) if plan.obs == 'image' else None
    segments: list[Segment] = [expert_demo(s, config) for s in seeds]
    data = DataRoot(root)
    data.acquire()
    try:
        records = record_segments(data, segments, device=SYNTH_DEVICE, user='sim_expert',
                                  task=TASK, robot_base=config.robot_base_pose(),
                                  start_ns=time.time_ns(), prefix=prefix, renderer=renderer,
                                  extras=plan.sim_extras())
    finally:
        data.release()
    return Synthesised(tuple(records), sum(s.steps for s in segments))


def demos_for_steps(plan: DemoPlan, steps: int,
                    steps_of: Callable[[int], int] | None = None) -> list[int]:
    """The fewest control-demo seeds whose expert demos add up to at least ``steps``
    (``steps_of(seed)``: a demo's expert steps; default the block-sorting expert's)."""
    config = SimConfig()
    demo_steps = steps_of or (lambda seed: expert_demo(seed, config).steps)
    seeds: list[int] = []
    total = 0
    while total < steps:
        seed = plan.control_seed(len(seeds))
        total += demo_steps(seed)
        seeds.append(seed)
    return seeds


# -- 2. base policy, 3. evaluation ------------------------------------------------------------

def train_base(plan: DemoPlan, data_root: Path, out: Path, progress: bool = True
               ) -> TrainResult:
    """Offline IL on the demos under ``data_root`` with the prototype's recipe."""
    import torch

    torch.manual_seed(plan.seed)
    torch.set_num_threads(plan.base_threads)
    try:
        return train_data_root(data_root, out, plan.policy_config(), plan.train_config(),
                               progress=progress, kind='demo')
    finally:
        torch.set_num_threads(1)


def seeded_predictor(policy: DiffusionPolicy, plan: DemoPlan
                     ) -> Callable[[list[Observation]], npt.NDArray[np.float32]]:
    """``policy.predict`` with the n-th query seeded from the plan's seed and n (every arm
    of a run draws the same noise)."""
    queries = 0

    def predict(observations: list[Observation]) -> npt.NDArray[np.float32]:
        nonlocal queries
        queries += 1
        return policy.predict(observations, seed=plan.seed * 10_000 + queries)

    return predict


def evaluate_checkpoint(checkpoint: Checkpoint, plan: DemoPlan
                        ) -> EvalResult[EpisodeScore]:
    """Score ``checkpoint`` on the plan's held-out layouts (batched, seeded queries)."""
    policy = DiffusionPolicy.from_checkpoint(checkpoint, 'auto')
    return evaluate(seeded_predictor(policy, plan), policy.config.observation,
                    plan.eval_seeds(), SimConfig(), exec_horizon=policy.config.exec_horizon)


def bare_model_ms(checkpoint: Checkpoint, samples: int = 40) -> list[float]:
    """``checkpoint``'s prediction time alone (batch 1, the caller's torch threads, the
    inference node's device choice): the isolated model time next to what the phones saw."""
    from robopocket_ros.inference.timing import predict_times_ms, probe_observation

    policy = DiffusionPolicy.from_checkpoint(checkpoint, 'auto')
    return predict_times_ms(policy, [probe_observation(policy.config)], samples)


# -- 5. phones: streamed demos and the instant-PI round ---------------------------------------

@dataclass
class PhoneRound:
    """What the simulated phones did through the running system."""

    streamed: list[dict[str, object]] = field(default_factory=list)
    """One entry per demo recorded through the bridge (device, seed, episode, steps, ack)."""
    episodes: list[dict[str, object]] = field(default_factory=list)
    """One entry per PI episode (device, seed, score, expert/policy steps, corrections)."""
    latencies_ms: list[float] = field(default_factory=list)
    versions: list[str] = field(default_factory=list)
    """Model versions in the order the phones first saw them."""
    saved_corrections: int = 0
    unsaved_corrections: int = 0
    expert_steps: int = 0
    """Expert-controlled steps of the corrections the writer saved."""
    budget_reached: bool = False
    connect_s: float = 0.0
    streamed_s: float = 0.0
    pi_s: float = 0.0
    foresights: int = 0
    unmatched_foresights: int = 0
    pace: dict[str, object] | None = None
    """Paced mode: the rate asked for and what the trainer made per collected second."""


async def _connect(phone: object, deadline: float, check: Callable[[], None]) -> None:
    from robopocket_ros.phone.errors import PhoneClientError
    from robopocket_ros.sim.phone import SimPhone

    assert isinstance(phone, SimPhone)
    while True:
        check()
        try:
            await phone.connect()
            return
        except (OSError, PhoneClientError, TimeoutError) as exc:
            if time.monotonic() > deadline:
                raise DemoError(f'cannot connect to the phone bridge at {phone.client.url}: '
                                f'{exc}') from exc
        await asyncio.sleep(0.5)


async def _wait_for_writer(phone: object, deadline: float, check: Callable[[], None],
                           hold: Hold | None = None) -> None:
    """Stream still frames (``hold``: default the phone's) and probe with throw-away
    episodes until the dataset writer records one: from then on the writer has discovered
    this phone's topics (and, for a rig phone, heard the other arm's frames)."""
    from robopocket_ros.protocol import EpisodeAck
    from robopocket_ros.sim.phone import SimPhone

    assert isinstance(phone, SimPhone)
    still = hold or phone.hold
    acks: set[tuple[str, str]] = set()

    def note(message: object) -> None:
        if isinstance(message, EpisodeAck) and (message.action != 'start'
                                                or message.status != 'rejected'):
            acks.add((message.episode, message.action))

    phone.client.on('episode_ack', note)
    for attempt in range(10**6):
        check()
        probe = f'probe-{phone.config.device}-{attempt}'
        await phone.client.start_episode('demo', task=TASK, episode=probe)
        await still(5)
        await phone.client.discard_episode(probe)
        for _ in range(ACK_WAIT_FRAMES):       # a writer behind its queue acks late
            if (probe, 'start') in acks:
                break
            await still(1)
        if (probe, 'start') in acks:
            for _ in range(30):
                if (probe, 'discard') in acks:
                    break
                await still(1)
            return
        if time.monotonic() > deadline:
            raise DemoError(f'{phone.config.device}: the dataset writer never acknowledged an'
                            ' episode; see logs/dataset_writer.log and logs/phone_bridge.log')


async def _wait_for_model(phones: Sequence[object], deadline: float,
                          check: Callable[[], None], hold: Hold | None = None) -> None:
    """Stream still frames (``hold``, default each phone's own) until every phone has heard
    of a model."""
    from robopocket_ros.sim.phone import SimPhone

    while True:
        check()
        if all(isinstance(p, SimPhone) and p.client.model_version for p in phones):
            return
        if time.monotonic() > deadline:
            raise DemoError('the inference node announced no model: see logs/trainer.log '
                            'and logs/inference.log')
        if hold is not None:
            await hold(1)
        else:
            await asyncio.gather(*(p.hold(1) for p in phones if isinstance(p, SimPhone)))


async def _watch(check: Callable[[], None]) -> None:
    while True:
        check()
        await asyncio.sleep(1.0)


async def _run_all(coros: Sequence[object], check: Callable[[], None]) -> list[object]:
    """Run ``coros`` at once; stop them all if one fails or a node exits."""
    tasks = [asyncio.ensure_future(c) for c in coros]  # type: ignore[call-overload]
    watch = asyncio.ensure_future(_watch(check))
    try:
        while not all(t.done() for t in tasks):
            done, _ = await asyncio.wait([*tasks, watch], return_when=asyncio.FIRST_COMPLETED)
            for task in done:
                if task.exception() is not None:
                    raise task.exception()  # type: ignore[misc]
        return [t.result() for t in tasks]
    finally:
        for task in [*tasks, watch]:
            task.cancel()
        await asyncio.gather(*tasks, watch, return_exceptions=True)


async def phone_round(settings: SystemSettings, plan: DemoPlan, check: Callable[[], None],
                      startup_timeout_s: float = 180.0) -> PhoneRound:
    """Connect the phones, record the streamed demos, then run instant PI until the saved
    corrections reach the plan's budget of expert steps."""
    from robopocket_ros.sim.phone import DemoResult, SimPhone, SimPhoneConfig

    out = PhoneRound()
    image_every = 3 if plan.obs == 'image' else 0
    phones = [SimPhone(settings.url, settings.token, SimPhoneConfig(
        device=f'sim_pocket_{i + 1}', user=f'sim_user_{i + 1}', scene=f'table_{i + 1}',
        image_every=3, timeout_s=30.0, extras=plan.sim_extras())) for i in range(plan.phones)]
    t0 = time.monotonic()
    deadline = t0 + startup_timeout_s
    async with contextlib.AsyncExitStack() as stack:
        await _run_all([_connect(p, deadline, check) for p in phones], check)
        for phone in phones:
            stack.push_async_callback(phone.close)
        await _run_all([_wait_for_writer(p, deadline, check) for p in phones], check)
        out.connect_s = time.monotonic() - t0
        LOG.info('%d phones connected; the dataset writer hears them (%.1f s)', len(phones),
                 out.connect_s)

        t1 = time.monotonic()
        demo_phones = phones[:plan.streamed_demos]
        demos = await stream_demos(
            [p.record_demo(s) for p, s in zip(demo_phones, plan.streamed_seeds(), strict=True)],
            [p.hold for p in phones[plan.streamed_demos:]], check)
        for phone, demo in zip(demo_phones, demos, strict=True):
            assert isinstance(demo, DemoResult)
            out.streamed.append({'device': phone.config.device, 'seed': demo.seed,
                                 'episode': demo.episode, 'steps': demo.steps,
                                 'status': demo.ack.status, 'frames': demo.ack.frames,
                                 'points': demo.score.points})
        out.streamed_s = time.monotonic() - t1
        LOG.info('%d demos streamed through the bridge (%.1f s)', len(demos), out.streamed_s)

        for phone in phones:     # PI phones send images only for an image policy
            phone.config = replace(phone.config, image_every=image_every,
                               max_steps=plan.pi_max_steps)
        await _wait_for_model(phones, time.monotonic() + startup_timeout_s, check)

        pace = TrainerPace(plan.pace_rate, len(phones)) if plan.pace_rate else None
        watch = None if pace is None else asyncio.ensure_future(
            watch_trainer(settings.dashboard_url, settings.token, pace))
        for phone in phones:
            phone.trainer_pace = pace
        try:
            await pi_round(out, plan, [(p.config.device, p.run_pi_episode) for p in phones],
                           check)
        finally:
            if watch is not None:
                watch.cancel()
                await asyncio.gather(watch, return_exceptions=True)
        if pace is not None:
            out.pace = {'rate': pace.rate, 'trained_steps': pace.trained,
                        'collected_s': round(pace.collected_s, 1), 'achieved': pace.achieved,
                        'waited_steps': pace.waits, 'trainer_stalled': pace.stalled}
            LOG.info('paced: the trainer made %d steps in %.1f s of collection (%.2f per s, '
                     'asked %.2f); the phones held %d steps waiting', pace.trained,
                     pace.collected_s, pace.achieved or 0.0, pace.rate, pace.waits)
    return out


async def watch_trainer(url: str, token: str, pace: TrainerPace) -> None:
    """Feed ``pace`` the trainer's step and state from the fleet dashboard's snapshots
    (``/trainer/status`` as the bridge relays it), reconnecting until cancelled."""
    import json

    from websockets.asyncio.client import connect
    from websockets.exceptions import WebSocketException

    while True:
        try:
            async with connect(url) as ws:
                await ws.send(json.dumps({'token': token}))
                async for text in ws:
                    trainer = (json.loads(text).get('models') or {}).get('trainer') or {}
                    if isinstance(trainer.get('step'), int):
                        pace.trainer(trainer['step'], str(trainer.get('state')))
        except (OSError, WebSocketException, ValueError) as exc:
            LOG.warning('paced mode: the dashboard connection broke (%s); reconnecting', exc)
        await asyncio.sleep(1.0)


async def stream_demos(recordings: Sequence[Awaitable[T]], idle: Sequence[Hold],
                       check: Callable[[], None]) -> list[T]:
    """Run ``recordings`` at once while the streamers of ``idle`` hold still (until the
    first recording ends; at once when there is none); their results in order."""
    recording = asyncio.Event()
    if not recordings:
        recording.set()

    async def record(demo: Awaitable[T]) -> T:
        try:
            return await demo
        finally:
            recording.set()

    async def still(hold: Hold) -> None:
        while not recording.is_set():      # the others keep streaming still frames
            await hold(1)

    done = await _run_all([*(record(r) for r in recordings), *(still(h) for h in idle)], check)
    return done[:len(recordings)]  # type: ignore[return-value]


async def pi_round(out: PhoneRound, plan: DemoPlan,
                   workers: Sequence[tuple[str, Callable[[int], Awaitable[PIResult]]]],
                   check: Callable[[], None]) -> None:
    """Instant PI on every worker at once (its name, its ``run_pi_episode``: a phone or a
    rig), fresh layouts, until the saved corrections reach the plan's budget of expert
    steps (or ``pi_timeout_s``); adds every episode to ``out``."""
    t2 = time.monotonic()
    next_index = 0
    in_flight = 0

    def expected_steps() -> float:
        """Expert steps the running episodes will likely add (mean of finished ones)."""
        if not out.episodes:
            return 0.0
        mean = out.expert_steps / len(out.episodes)
        return in_flight * mean

    async def worker(name: str, run: Callable[[int], Awaitable[PIResult]]) -> None:
        nonlocal next_index, in_flight
        while out.expert_steps + expected_steps() < plan.budget:
            if time.monotonic() - t2 > plan.round_timeout_s():
                LOG.warning('%s: PI round timed out at %d of %d expert steps', name,
                            out.expert_steps, plan.budget)
                return
            seed = plan.pi_seed(next_index)
            next_index += 1
            in_flight += 1
            try:
                result = await run(seed)
            finally:
                in_flight -= 1
            _add(out, name, result)
            LOG.info('PI %s seed %d: %d points, %d corrections (%d expert steps); budget '
                     '%d/%d', name, seed, result.score.points, len(result.corrections),
                     result.expert_steps, out.expert_steps, plan.budget)

    await _run_all([worker(n, r) for n, r in workers], check)
    out.pi_s = time.monotonic() - t2
    out.budget_reached = out.expert_steps >= plan.budget


def _add(out: PhoneRound, device: str, result: object) -> None:
    from robopocket_ros.sim.phone import PIResult

    assert isinstance(result, PIResult)
    saved = [c for c in result.corrections if c.ack is not None and c.ack.status == 'saved']
    out.saved_corrections += len(saved)
    out.unsaved_corrections += len(result.corrections) - len(saved)
    out.expert_steps += sum(c.steps for c in saved)
    out.latencies_ms.extend(result.latencies_ms)
    out.foresights += result.foresights
    out.unmatched_foresights += result.unmatched_foresights
    for version in result.model_versions:
        if version not in out.versions:
            out.versions.append(version)
    out.episodes.append({
        'device': device, 'seed': result.seed, 'points': result.score.points,
        'corrections': len(result.corrections), 'saved': len(saved),
        'expert_steps': sum(c.steps for c in saved), 'policy_steps': result.policy_steps,
        'model_versions': list(result.model_versions),
    })


# -- 7. controls ------------------------------------------------------------------------------

def finetune_arm(base: Checkpoint, demos: Sequence[EpisodeRecord],
                 additions: Sequence[EpisodeRecord], plan: DemoPlan, name: str
                 ) -> tuple[Checkpoint, list[float]]:
    """Finetune ``base`` for the plan's F steps with the trainer's mixed batches."""
    import torch

    torch.manual_seed(plan.seed)
    torch.set_num_threads(plan.base_threads)
    try:
        step = int((base.training or {}).get('step', 0))
        version = f'{name}-s{step + plan.finetune_steps}'
        checkpoint, losses = finetune(base, demos, additions, plan.finetune_steps,
                                      plan.online_config(), version)
    finally:
        torch.set_num_threads(1)
    return checkpoint, losses[step:]


def _finetune_job(base_path: str, demos: list[EpisodeRecord], additions: list[EpisodeRecord],
                  plan: DemoPlan, name: str, out_path: str) -> list[float]:
    """One control arm in its own process (1 torch thread); saves its checkpoint."""
    checkpoint, losses = finetune_arm(Checkpoint.load(base_path), demos, additions,
                                      replace(plan, base_threads=1), name)
    checkpoint.save(out_path)
    return losses


def finetune_controls(base_path: Path, demos: Sequence[EpisodeRecord],
                      extra_demos: Sequence[EpisodeRecord], plan: DemoPlan, out: Path
                      ) -> dict[str, tuple[Checkpoint, list[float]]]:
    """Both control arms at once, one process and one torch thread each (on two cores that
    is faster than one after the other with two threads): ``demos`` (base demos + the extra
    demos) and ``finetune_only`` (base demos alone). Checkpoints go to ``out``."""
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    arms = {'demos': ('control-demos', list(extra_demos), out / 'control_demos.ckpt'),
            'finetune_only': ('finetune-only', [], out / 'finetune_only.ckpt')}
    with ProcessPoolExecutor(max_workers=2, mp_context=multiprocessing.get_context('spawn')
                             ) as pool:
        jobs = {arm: pool.submit(_finetune_job, str(base_path), list(demos), additions, plan,
                                 name, str(path))
                for arm, (name, additions, path) in arms.items()}
        losses = {arm: job.result() for arm, job in jobs.items()}
    return {arm: (Checkpoint.load(arms[arm][2]), losses[arm]) for arm in arms}

