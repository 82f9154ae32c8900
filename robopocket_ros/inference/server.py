"""The model side of the inference node: one worker thread, batched queries, model swaps.

Callers (the node's callbacks) only :meth:`InferenceServer.submit` queries and hand over
checkpoint bytes; the model runs in the worker thread. Queries waiting when the worker gets
to them (one per device: a newer query from a device replaces its older waiting one) go
through the network in one batched pass. New checkpoints are validated and built on a
loader thread and swapped in by the worker between batches, so a swap never drops a
query; a checkpoint that fails validation, the owner's check or a probe prediction (NaN
weights) is reported and the old model keeps serving.

With ``samples`` K > 1 every query draws K plans in that same pass (B devices × K rows),
each from its own seed (:func:`query_seeds`); the medoid is the foresight and the result
carries the spread of all K (:mod:`robopocket_ros.foresight.uncertainty`).

A rig query (``QueryRequest.rig``, :mod:`robopocket_ros.inference.rig`) takes the same path:
one observation of both arms, one row per sample, its actions split into each arm's and
decoded from that arm's own frame, so each arm's foresight is in its phone's world. A
bimanual model answers rig queries only, a single-arm model single devices only: a query
of the other kind fails with the reason.
"""

from __future__ import annotations

import logging
import queue
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt
import torch

from robopocket_ros.domain.actions import ACTION_DIM, decode_actions
from robopocket_ros.domain.errors import RobopocketError
from robopocket_ros.domain.observation import Observation, TimedFrame, build_observation
from robopocket_ros.domain.trajectory import Trajectory
from robopocket_ros.foresight.uncertainty import PlanSpread
from robopocket_ros.inference.errors import InferenceError
from robopocket_ros.inference.rig import RigInput, arm_spreads
from robopocket_ros.inference.timing import probe_observation
from robopocket_ros.policy.backends import resolve_backend
from robopocket_ros.policy.checkpoint import Checkpoint
from robopocket_ros.policy.config import PolicyConfig
from robopocket_ros.policy.errors import CheckpointError, PolicyError
from robopocket_ros.policy.host import HostedPolicy, PolicyHost
from robopocket_ros.policy.policy import DiffusionPolicy

LOG = logging.getLogger(__name__)
ServingPolicy = DiffusionPolicy | HostedPolicy
"""A policy in this process, or one in the model process (same queries, same answers)."""
FAILURE_LOG_PERIOD_S = 5.0
"""The same failure of one device's queries is logged at most this often."""


@dataclass(frozen=True)
class QueryRequest:
    """One query: a device's frame (and robot base) to predict from; a rig query's
    ``device``, ``frame`` and ``robot_base`` are its left arm's, ``rig`` holds both arms."""

    device: str
    query: int
    trigger: str
    frame: TimedFrame
    robot_base: npt.NDArray[np.float64] | None = None
    received_s: float = field(default_factory=time.monotonic)
    rig: RigInput | None = None

    def observation(self, config: PolicyConfig) -> Observation:
        """What the policy of ``config`` is given (raises ObservationError or InferenceError
        when this query does not fit it)."""
        spec = config.observation
        if self.rig is None:
            return build_observation(spec, self.frame, self.robot_base)
        if not spec.arms:
            raise InferenceError(f'a single-arm model serves single devices, not the rig '
                                 f'{self.rig.rig}')
        return build_observation(spec, *self.rig.observed(spec.arms))

    @property
    def arm_frames(self) -> list[tuple[str, TimedFrame]]:
        """Each arm's device and frame (its phone's world), in action order."""
        if self.rig is None:
            return [(self.device, self.frame)]
        return [(arm.device, arm.frame) for arm in self.rig.arms]


@dataclass(frozen=True)
class ArmForesight:
    """One device's part of a query's answer: its foresight, from its own query frame, in
    its phone's world (a rig query has one per arm)."""

    device: str
    frame: TimedFrame
    trajectory: Trajectory
    uncertainty: PlanSpread | None = None


@dataclass(frozen=True)
class QueryResult:
    """The answer to a query; ``trajectory`` is None and ``error`` says why if it failed."""

    request: QueryRequest
    model_version: str | None
    trajectory: Trajectory | None
    actions: npt.NDArray[np.float32] | None
    exec_horizon: int
    model_ms: float
    batch_size: int
    latency_ms: float
    error: str = ''
    observation: Observation | None = None
    """What the policy was given (None if the frame gave no observation)."""
    waiting: int = 0
    """Queries of other devices still waiting when this one's batch started."""
    uncertainty: PlanSpread | None = None
    """The K sampled plans and their spread (None when one plan was drawn); ``trajectory``
    and ``actions`` are its chosen plan's."""
    foresights: tuple[ArmForesight, ...] = ()
    """Every device's foresight (one; a rig query's: left, then right); ``trajectory`` and
    ``uncertainty`` are the first's, ``actions`` all arms' (empty when it failed)."""


@dataclass(frozen=True)
class ModelEvent:
    """A swap (``version`` now serving, ``previous``) or a rejection (``rejected`` reason)."""

    version: str | None
    previous: str | None
    rejected: str | None = None
    source: str = ''


def query_seeds(seed: int, device: str, query: int, samples: int) -> list[int]:
    """The K noise seeds of a device's query: the first ``samples`` 32-bit words of numpy's
    ``SeedSequence([seed, query, *device.encode()])``. Stable across processes and
    machines, and a prefix of the seeds of a larger K."""
    entropy = [seed, query, *device.encode()]
    return [int(s) for s in np.random.SeedSequence(entropy).generate_state(samples, np.uint32)]


def foresight_trajectory(frame: TimedFrame, actions: npt.ArrayLike, config: PolicyConfig
                         ) -> Trajectory:
    """World waypoints of a prediction: actions decoded from the query frame's TCP pose;
    waypoint i is stamped at the frame's stamp + (i + 1)·action_dt (the actions are the
    steps that follow the frame). A degenerate predicted rotation (parallel or zero 6-D
    columns, which an untrained model can output) keeps the frame's TCP orientation, and
    widths are clipped at 0 (a gripper cannot close past shut)."""
    act = np.array(actions, dtype=np.float64)
    a, b = act[:, 3:6], act[:, 6:9]
    na = np.linalg.norm(a, axis=-1)
    cross = np.linalg.norm(np.cross(a, b), axis=-1)
    bad = (na < 1e-6) | (cross < 1e-6 * np.maximum(na * np.linalg.norm(b, axis=-1), 1e-12))
    act[bad, 3:9] = (1.0, 0.0, 0.0, 0.0, 1.0, 0.0)
    poses, widths = decode_actions(frame.tcp_pose, act)
    widths = np.maximum(widths, 0.0)
    start = frame.stamp_ns + round(config.action_dt * 1e9)
    return Trajectory(poses=poses, widths=widths, dt=config.action_dt, start_stamp_ns=start)


class InferenceServer:
    """Owns the policy; answers queries on one worker thread (see module docstring).

    ``check`` (called on the loader thread) may refuse a new model's config with a reason,
    e.g. an observation the devices cannot feed; the old model then keeps serving.
    ``on_busy`` (worker thread) gets the queries running or waiting at each batch's start
    and end (0: idle), so that training can yield while queries are served.
    ``backend`` (see :class:`DiffusionPolicy`): a new checkpoint serves on eager torch as
    soon as it passes its checks; a compiled backend is then built on the loader thread and
    takes over, same version, once ready (a build that fails leaves eager serving).
    ``samples`` plans are drawn per query, their noise seeded by :func:`query_seeds` from
    ``seed``, the device and the query id. With a ``host``, every model is built and run
    in that model process (:mod:`robopocket_ros.policy.host`), so the owner's threads
    never hold the model up; the owner closes the host after :meth:`stop`."""

    def __init__(self, on_result: Callable[[QueryResult], None],
                 on_model: Callable[[ModelEvent], None], device: str = 'auto',
                 max_batch: int = 8,
                 check: Callable[[PolicyConfig], str | None] | None = None,
                 on_busy: Callable[[int], None] | None = None,
                 backend: str = 'eager', samples: int = 1, seed: int = 0,
                 host: PolicyHost | None = None) -> None:
        if samples < 1:
            raise InferenceError(f'samples must be at least 1, got {samples}')
        if seed < 0:
            raise InferenceError(f'seed must be non-negative, got {seed}')
        self.samples = samples
        self.seed = seed
        self._on_result = on_result
        self._on_model = on_model
        self._check = check
        self._on_busy = on_busy
        self._device = device
        self._backend = backend
        self._host = host
        self.max_batch = max(1, max_batch)
        self._lock = threading.Condition()
        self._pending: dict[str, QueryRequest] = {}
        self._policy: ServingPolicy | None = None
        self._next_policy: ServingPolicy | None = None
        self._upgraded: ServingPolicy | None = None
        """The serving model built by the compiled backend, to take over from its eager self."""
        self._loads: queue.Queue[tuple[bytes, str] | None] = queue.Queue()
        self._stop = False
        self.batches = 0
        self._waiting = 0
        self._failures: dict[str, tuple[str, float]] = {}
        self._listeners: list[Callable[[QueryResult], None]] = []
        self._worker = threading.Thread(target=self._work, name='inference-worker', daemon=True)
        self._loader = threading.Thread(target=self._load_loop, name='inference-loader',
                                        daemon=True)

    # -- lifecycle ---------------------------------------------------------------------------
    def start(self) -> None:
        """Start the worker and loader threads."""
        self._worker.start()
        self._loader.start()

    def stop(self, timeout: float = 5.0) -> None:
        """Stop both threads (a running forward pass finishes first)."""
        with self._lock:
            self._stop = True
            self._lock.notify_all()
        self._loads.put(None)
        for thread in (self._worker, self._loader):
            if thread.is_alive():
                thread.join(timeout)

    # -- state -------------------------------------------------------------------------------
    @property
    def policy(self) -> ServingPolicy | None:
        """The policy now serving (None until a checkpoint loaded)."""
        return self._policy

    @property
    def version(self) -> str | None:
        """The version now serving."""
        return None if self._policy is None else self._policy.version

    @property
    def ready(self) -> bool:
        """Whether a model is loaded or about to be swapped in."""
        return self._policy is not None or self._next_policy is not None

    @property
    def config(self) -> PolicyConfig | None:
        """The config of the model serving next (None before the first)."""
        nxt = self._next_policy or self._policy
        return None if nxt is None else nxt.config

    def add_listener(self, callback: Callable[[QueryResult], None]) -> None:
        """Also hand every result (with its observation) to ``callback``, on the worker
        thread after the owner's own callback: for logs, monitors and the parity test."""
        self._listeners.append(callback)

    def _emit(self, result: QueryResult) -> None:
        self._on_result(result)
        for listener in self._listeners:
            listener(result)

    # -- input -------------------------------------------------------------------------------
    def submit(self, request: QueryRequest) -> None:
        """Queue a query; it replaces a waiting (not yet running) query of the same device."""
        with self._lock:
            self._pending[request.device] = request
            self._lock.notify_all()

    def load(self, data: bytes, source: str) -> None:
        """Validate and build a checkpoint in the background; swap it in when ready (of
        several waiting, only the newest is loaded)."""
        self._loads.put((data, source))

    # -- threads -----------------------------------------------------------------------------
    def _load_loop(self) -> None:
        while True:
            item = self._loads.get()
            while item is not None and not self._loads.empty():
                newer = self._loads.get()   # only the newest waiting checkpoint matters
                if newer is not None:
                    LOG.info('skipping checkpoint from %s: a newer one is waiting', item[1])
                item = newer
            if item is None:
                return
            data, source = item
            policy: ServingPolicy | None = None
            try:
                policy = self._build(data, 'eager')
                refusal = self._refusal(policy)
            except (CheckpointError, PolicyError) as exc:
                refusal = str(exc)
            except Exception as exc:  # a model that cannot be built must not stop loading
                LOG.exception('rejected checkpoint from %s', source)
                refusal = f'cannot load: {exc}'
            if refusal is not None or policy is None:
                LOG.error('rejected checkpoint from %s: %s; %s keeps serving', source, refusal,
                          self.version)
                self._on_model(ModelEvent(self.version, None, refusal, source))
                continue
            with self._lock:
                self._next_policy = policy
                self._lock.notify_all()
            self._upgrade(data, policy)

    def _build(self, data: bytes, backend: str) -> ServingPolicy:
        """Validate and build checkpoint ``data`` on ``backend``: in the model process
        when there is one, else here."""
        if self._host is not None:
            return self._host.load(data, self._device, backend)
        return DiffusionPolicy.from_checkpoint(Checkpoint.from_bytes(data), self._device,
                                               backend)

    def _upgrade(self, data: bytes, served: ServingPolicy) -> None:
        """Build the compiled backend of the checkpoint just swapped in (eager torch serves
        it meanwhile, so a new model never waits for a compiler) and serve it in place of
        the eager one, same version, once it is built and its probe is finite. A build that
        fails leaves eager serving; a newer checkpoint waiting skips the build."""
        if resolve_backend(self._backend, served.device) == 'eager' or not self._loads.empty():
            return
        try:
            fast = self._build(data, self._backend)
            finite = bool(np.isfinite(fast.predict([probe_observation(fast.config)],
                                                   seed=0)).all())
        except Exception as exc:  # any failure of the compiler: eager keeps serving
            LOG.warning('model %s stays on eager torch: its %s build failed: %s',
                        served.version, self._backend, exc)
            return
        if not finite:
            LOG.warning('model %s stays on eager torch: its %s build predicts non-finite '
                        'values', served.version, self._backend)
            return
        with self._lock:
            if self._next_policy is served:
                self._next_policy = fast
            elif self._policy is served and self._next_policy is None:
                self._upgraded = fast
            self._lock.notify_all()
        LOG.info('model %s now runs on %s', served.version, fast.backend)

    def _refusal(self, policy: ServingPolicy) -> str | None:
        """Why a valid checkpoint cannot serve (None: it can): the owner's check of its
        observation spec, then one probe prediction from a zero observation, which must be
        finite."""
        cfg = policy.config
        reason = None if self._check is None else self._check(cfg)
        if reason is not None:
            return reason
        if not np.isfinite(policy.predict([probe_observation(cfg)], seed=0)).all():
            return ('its prediction from a zero observation is not finite (NaN or inf): the '
                    'model or its normaliser is broken; serve an earlier checkpoint')
        return None

    def _take(self) -> tuple[list[QueryRequest], ServingPolicy, ModelEvent | None] | None:
        with self._lock:
            while not self._stop and not (
                    (self._pending and (self._policy or self._next_policy))
                    or self._next_policy or self._upgraded):
                self._lock.wait()
            if self._stop:
                return None
            event = None
            if self._next_policy is not None:
                previous = self.version
                self._policy, self._next_policy = self._next_policy, None
                self._upgraded = None
                event = ModelEvent(self._policy.version, previous)
            elif self._upgraded is not None:    # the same model, compiled: no new version
                self._policy, self._upgraded = self._upgraded, None
            assert self._policy is not None
            taken = sorted(self._pending.values(), key=lambda r: r.received_s)[:self.max_batch]
            for request in taken:
                del self._pending[request.device]
            self._waiting = len(self._pending)
            return taken, self._policy, event

    def _work(self) -> None:
        while True:
            item = self._take()
            if item is None:
                return
            requests, policy, event = item
            if event is not None:
                LOG.info('serving model %s (was %s)', event.version, event.previous)
                self._on_model(event)
            if requests:
                self._busy(len(requests) + self._waiting)
                try:
                    self._serve(requests, policy)
                finally:
                    with self._lock:
                        waiting = len(self._pending)
                    self._busy(waiting)

    def _busy(self, queries: int) -> None:
        if self._on_busy is not None:
            self._on_busy(queries)

    def _serve(self, requests: list[QueryRequest], policy: ServingPolicy) -> None:
        cfg = policy.config
        good: list[tuple[QueryRequest, Observation]] = []
        for request in requests:
            try:
                good.append((request, request.observation(cfg)))
            except (RobopocketError, ValueError) as exc:  # ours, or cv2/numpy on odd data
                self._fail(request, policy, f'bad observation: {exc}', None)
        if not good:
            return
        seeds = [query_seeds(self.seed, request.device, request.query, self.samples)
                 for request, _ in good]
        start = time.perf_counter()
        try:
            actions = policy.sample([obs for _, obs in good], seeds)
        except (PolicyError, RuntimeError, torch.cuda.OutOfMemoryError) as exc:
            for request, obs in good:
                self._fail(request, policy, f'inference failed: {exc}', obs)
            return
        model_ms = (time.perf_counter() - start) * 1e3
        self.batches += 1
        for (request, obs), plans in zip(good, actions, strict=True):
            arms = request.arm_frames
            try:
                trajs = [[foresight_trajectory(frame, act[:, i * ACTION_DIM:(i + 1) * ACTION_DIM],
                                               cfg) for act in plans]
                         for i, (_, frame) in enumerate(arms)]
                spreads = arm_spreads(trajs)
            except RobopocketError as exc:
                self._fail(request, policy, f'prediction cannot be decoded: {exc}', obs)
                continue
            chosen = 0 if spreads is None else spreads[0].chosen
            parts = tuple(ArmForesight(device, frame, arm[chosen],
                                       None if spreads is None else spreads[i])
                          for i, ((device, frame), arm) in enumerate(zip(arms, trajs,
                                                                         strict=True)))
            self._emit(QueryResult(
                request, policy.version, parts[0].trajectory, plans[chosen], cfg.exec_horizon,
                model_ms, len(good), (time.monotonic() - request.received_s) * 1e3,
                observation=obs, waiting=self._waiting, uncertainty=parts[0].uncertainty,
                foresights=parts))

    def _fail(self, request: QueryRequest, policy: ServingPolicy, error: str,
              observation: Observation | None) -> None:
        now = time.monotonic()
        last = self._failures.get(request.device)
        if last is None or last[0] != error or now - last[1] > FAILURE_LOG_PERIOD_S:
            LOG.warning('query %d of %s failed: %s', request.query, request.device, error)
            self._failures[request.device] = (error, now)
        self._emit(QueryResult(request, policy.version, None, None,
                               policy.config.exec_horizon, 0.0, 0,
                               (time.monotonic() - request.received_s) * 1e3, error,
                               observation))
