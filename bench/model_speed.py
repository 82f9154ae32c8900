"""Model speed: one query of the default policy per backend, against eager fp32 torch.

The default policy (``PolicyConfig()``: 96 px ResNet-18-style GroupNorm encoder, U-Net
(64, 128, 256), 16 DDIM steps; random weights, seed 0) answers one observation and a batch
of 4. Backends:

- ``eager``: ``DiffusionPolicy.predict`` in torch fp32, the reference;
- ``compile``: encoder and U-Net through ``torch.compile`` (inductor);
- ``onnx``: encoder and U-Net exported by ``torch.onnx.export`` (dynamic batch), run by
  ONNX Runtime's CPU execution provider;
- ``openvino``: ``DiffusionPolicy(backend='openvino')`` (robopocket_ros/policy/backends.py).

Every backend keeps the DDIM loop, its noise and the normaliser in torch, so the same seed
gives the same noise. Each backend runs in its own process (two runtimes' thread pools in
one process slow each other) at each ``--threads`` count, and measures eager in the same
process, run by run: ``--runs`` runs of ``--queries`` queries each of eager and the backend,
batch 1 then batch 4. Printed per run: p50 / p95 ms and the speed-up of p50 over eager's
of the same run; per backend: the build time (export / compile and the first query of each
batch size, which a checkpoint swap pays) and the largest difference from eager over 5
seeded queries of each batch size. ``compile`` and ``onnx`` need ``torch`` extras that are
not runtime dependencies (``pip install onnxruntime onnx onnxscript``).

    .venv/bin/python bench/model_speed.py [--runs 5] [--queries 30] [--threads 1 2]
        [--backends compile onnx openvino]

With ``--samples K ...`` it measures instead what K sampled plans per query cost: one
observation, ``DiffusionPolicy.sample`` with K seeds (encoder once, DDIM on K rows) on the
``auto`` backend (OpenVINO on the CPU), every K in each run so that they share the
machine's load; per K the p50 / p95 ms and p50 over K = 1's of the same run, and the
largest difference of the K plans from K single seeded ``predict`` calls. The summary
names the largest K within ``--budget`` (1.3) × K = 1's time, the inference node's default
``samples`` rule (docs/policy.md).

    .venv/bin/python bench/model_speed.py --samples 1 2 4 8 --threads 1 [--runs 5]
        [--queries 30] [--budget 1.3]

Prints every run, a summary table, then one JSON line.
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import torch

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from robopocket_ros.domain.observation import Observation  # noqa: E402
from robopocket_ros.policy import DiffusionModel, DiffusionPolicy, Normalizer, PolicyConfig  # noqa: E402
from robopocket_ros.policy.model import Denoiser, Encoder  # noqa: E402

BACKENDS = ('compile', 'onnx', 'openvino')
BATCHES = (1, 4)
CHECK_SEEDS = 5
Predict = Callable[[list[Observation], int], npt.NDArray[np.float32]]


def default_policy() -> DiffusionPolicy:
    """The default policy, random weights of seed 0, unit normaliser."""
    cfg = PolicyConfig()
    torch.manual_seed(0)
    model = DiffusionModel(cfg)
    size = cfg.low_dim_size
    norm = Normalizer.fit(-np.ones(cfg.action_dim), np.ones(cfg.action_dim), np.zeros(size),
                          np.ones(size))
    return DiffusionPolicy(model, norm, 'bench', 'cpu')


def observations(policy: DiffusionPolicy, n: int) -> list[Observation]:
    rng = np.random.default_rng(1)
    s = policy.config.observation.image_size or 0
    return [Observation(image=rng.integers(0, 256, (s, s, 3), dtype=np.uint8),
                        low_dim=rng.standard_normal(policy.config.low_dim_size)
                        .astype(np.float32)) for _ in range(n)]


def with_parts(policy: DiffusionPolicy, encoder: Encoder, denoiser: Denoiser) -> Predict:
    """``predict`` with other encoder / U-Net callables (the same batching and noise)."""
    model, norm = policy.model, policy.normalizer

    @torch.inference_mode()
    def predict(obs: list[Observation], seed: int) -> npt.NDArray[np.float32]:
        image = torch.from_numpy(np.stack([o.image for o in obs])).permute(0, 3, 1, 2)  # type: ignore[misc]
        low = norm.normalize_low_dim(torch.from_numpy(np.stack([o.low_dim for o in obs])))
        cond = model.condition(image, low, encoder)
        gen = torch.Generator().manual_seed(seed)
        return norm.unnormalize_action(model.sample(cond, gen, denoiser)).numpy()

    return predict


def build_compile(policy: DiffusionPolicy) -> Predict:
    model = policy.model
    return with_parts(policy, torch.compile(model.encoder), torch.compile(model.unet))


def build_onnx(policy: DiffusionPolicy, threads: int) -> Predict:
    import onnxruntime as ort

    model, cfg = policy.model, policy.config
    batch = torch.export.Dim('batch', min=1, max=64)
    s = cfg.observation.image_size or 0
    image = torch.randint(0, 256, (2, 3, s, s), dtype=torch.uint8)
    sample = torch.randn(2, cfg.pred_horizon, cfg.action_dim)
    steps = torch.full((2,), 45, dtype=torch.long)
    cond = torch.randn(2, int(model.encoder.out_dim) + cfg.low_dim_size)  # type: ignore[union-attr, arg-type]
    options = ort.SessionOptions()
    options.intra_op_num_threads = threads
    options.inter_op_num_threads = 1
    with tempfile.TemporaryDirectory() as tmp:
        enc_path, unet_path = f'{tmp}/encoder.onnx', f'{tmp}/unet.onnx'
        torch.onnx.export(model.encoder, (image,), enc_path, dynamo=True, verbose=False,
                          input_names=['image'], dynamic_shapes=({0: batch},))
        torch.onnx.export(model.unet, (sample, steps, cond), unet_path, dynamo=True, verbose=False,
                          input_names=['sample', 'timesteps', 'global_cond'],
                          dynamic_shapes=({0: batch}, {0: batch}, {0: batch}))
        enc = ort.InferenceSession(enc_path, options, providers=['CPUExecutionProvider'])
        unet = ort.InferenceSession(unet_path, options, providers=['CPUExecutionProvider'])

    def encode(img: torch.Tensor) -> torch.Tensor:
        return torch.from_numpy(enc.run(None, {'image': img.contiguous().numpy()})[0])

    def denoise(x: torch.Tensor, t: torch.Tensor, c: torch.Tensor) -> torch.Tensor:
        out = unet.run(None, {'sample': x.numpy(), 'timesteps': t.numpy(),
                              'global_cond': c.numpy()})
        return torch.from_numpy(out[0])

    return with_parts(policy, encode, denoise)


def build(backend: str, policy: DiffusionPolicy, threads: int) -> Predict:
    if backend == 'compile':
        return build_compile(policy)
    if backend == 'onnx':
        return build_onnx(policy, threads)
    fast = DiffusionPolicy(policy.model, policy.normalizer, 'bench', 'cpu', backend='openvino')
    return lambda obs, seed: fast.predict(obs, seed=seed)


def timed(predict: Predict, obs: list[Observation], queries: int) -> list[float]:
    times = []
    for i in range(queries):
        t0 = time.perf_counter()
        predict(obs, i)
        times.append((time.perf_counter() - t0) * 1e3)
    return times


def p(values: list[float], q: float) -> float:
    return round(float(np.percentile(values, q)), 2)


def worker(backend: str, threads: int, runs: int, queries: int) -> dict[str, Any]:
    """One backend at one thread count, eager measured alongside (this process)."""
    torch.set_num_threads(threads)
    policy = default_policy()
    eager: Predict = lambda obs, seed: policy.predict(obs, seed=seed)  # noqa: E731
    obs = observations(policy, max(BATCHES))
    t0 = time.perf_counter()
    fast = build(backend, policy, threads)
    built_s = time.perf_counter() - t0
    first_s = {}
    for b in BATCHES:
        t0 = time.perf_counter()
        fast(obs[:b], 0)
        first_s[b] = round(time.perf_counter() - t0, 2)
    diff = {b: max(float(np.abs(fast(obs[:b], s) - eager(obs[:b], s)).max())
                   for s in range(CHECK_SEEDS)) for b in BATCHES}
    for b in BATCHES:
        eager(obs[:b], 0)
    out: dict[str, Any] = {'backend': backend, 'threads': threads,
                           'build_s': round(built_s, 2), 'first_query_s': first_s,
                           'max_abs_diff': diff, 'runs': []}
    print(f'[{backend}, {threads} thread(s)] build {built_s:.2f} s, first query '
          + ', '.join(f'batch {b} {s:.2f} s' for b, s in first_s.items())
          + '; max |diff| vs eager ' + ', '.join(f'batch {b} {d:.2e}' for b, d in diff.items()),
          flush=True)
    for run in range(1, runs + 1):
        row: dict[str, Any] = {'run': run}
        for b in BATCHES:
            e, f = timed(eager, obs[:b], queries), timed(fast, obs[:b], queries)
            row[b] = {'eager_p50': p(e, 50), 'eager_p95': p(e, 95), 'p50': p(f, 50),
                      'p95': p(f, 95), 'speedup': round(p(e, 50) / p(f, 50), 2)}
        out['runs'].append(row)
        print(f'  run {run}: ' + ' | '.join(
            f'batch {b}: eager {r["eager_p50"]:.1f} / {r["eager_p95"]:.1f}, {backend} '
            f'{r["p50"]:.1f} / {r["p95"]:.1f} ms, ×{r["speedup"]:.2f}'
            for b, r in ((b, row[b]) for b in BATCHES)), flush=True)
    return out


def sampling(threads: int, ks: list[int], runs: int, queries: int, budget: float
             ) -> dict[str, Any]:
    """K plans per query on the auto backend at each K, one observation (this process)."""
    torch.set_num_threads(threads)
    ref = default_policy()
    policy = DiffusionPolicy(ref.model, ref.normalizer, 'bench', 'cpu', backend='auto')
    obs = observations(policy, 1)
    top = max(ks)
    plans = policy.sample(obs, [list(range(top))])[0]
    diff = max(float(np.abs(plans[k] - policy.predict(obs, seed=k)[0]).max())
               for k in range(top))
    for k in ks:
        policy.sample(obs, [list(range(k))])
    print(f'[samples, {policy.backend}, {threads} thread(s)] max |diff| of {top} plans vs '
          f'{top} seeded predict calls {diff:.2e}', flush=True)
    rows = []
    for run in range(1, runs + 1):
        row: dict[str, Any] = {'run': run}
        for k in ks:
            seeds = [list(range(k))]
            t = timed(lambda o, _, seeds=seeds: policy.sample(o, seeds), obs, queries)
            row[k] = {'p50': p(t, 50), 'p95': p(t, 95)}
        for k in ks:
            row[k]['ratio'] = round(row[k]['p50'] / row[min(ks)]['p50'], 2)
        rows.append(row)
        print(f'  run {run}: ' + ' | '.join(
            f'K {k}: {row[k]["p50"]:.1f} / {row[k]["p95"]:.1f} ms, ×{row[k]["ratio"]:.2f}'
            for k in ks), flush=True)
    table = [{'samples': k, **{what: round(statistics.median(r[k][what] for r in rows), 2)
                               for what in ('p50', 'p95', 'ratio')},
              'ratio_max': max(r[k]['ratio'] for r in rows)} for k in ks]
    fits = [r['samples'] for r in table if r['ratio'] <= budget]
    return {'backend': policy.backend, 'threads': threads, 'max_abs_diff': diff,
            'budget': budget, 'table': table, 'default': max(fits, default=min(ks))}


def summary(result: dict[str, Any]) -> dict[str, Any]:
    runs = result['runs']
    row: dict[str, Any] = {'backend': result['backend'], 'threads': result['threads'],
                           'build_s': result['build_s'],
                           'first_query_s': result['first_query_s']['1']}
    for b in BATCHES:
        key = str(b)
        for what in ('eager_p50', 'p50', 'p95', 'speedup'):
            row[f'b{b}_{what}'] = round(statistics.median(r[key][what] for r in runs), 2)
        row[f'b{b}_speedup_min'] = min(r[key]['speedup'] for r in runs)
        row[f'b{b}_max_abs_diff'] = float(f'{result["max_abs_diff"][key]:.3g}')
    return row


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--runs', type=int, default=5)
    parser.add_argument('--queries', type=int, default=30)
    parser.add_argument('--threads', type=int, nargs='+', default=[1, 2])
    parser.add_argument('--backends', nargs='+', choices=BACKENDS, default=list(BACKENDS))
    parser.add_argument('--samples', type=int, nargs='+', help='measure K sampled plans '
                        'per query at these K instead of the backends')
    parser.add_argument('--budget', type=float, default=1.3, help='with --samples: the '
                        'default K is the largest within this × the time of the smallest K')
    parser.add_argument('--worker', choices=BACKENDS, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.samples:
        results = [sampling(t, sorted(set(args.samples)), args.runs, args.queries, args.budget)
                   for t in args.threads]
        print('\nthreads | ' + ' | '.join(f'K {k}: p50 / p95 ms, ×K={min(args.samples)} '
                                          '(max)' for k in sorted(set(args.samples)))
              + ' | default K')
        for r in results:
            print(f'{r["threads"]:7d} | ' + ' | '.join(
                f'{row["p50"]:6.1f} / {row["p95"]:6.1f}, ×{row["ratio"]:.2f} '
                f'({row["ratio_max"]:.2f})' for row in r['table']) + f' | {r["default"]}')
        print(json.dumps({'bench': 'model_speed_samples', 'runs': args.runs,
                          'queries': args.queries, 'results': results}))
        return
    if args.worker:
        result = worker(args.worker, args.threads[0], args.runs, args.queries)
        print(json.dumps(result))
        return
    rows = []
    for threads in args.threads:
        for backend in args.backends:
            proc = subprocess.run(
                [sys.executable, __file__, '--worker', backend, '--threads', str(threads),
                 '--runs', str(args.runs), '--queries', str(args.queries)],
                stdout=subprocess.PIPE, text=True, check=False)
            lines = proc.stdout.strip().splitlines()
            if proc.returncode:
                print(f'[{backend}, {threads} thread(s)] failed (exit {proc.returncode}; '
                      'its error is above)', flush=True)
                continue
            print('\n'.join(lines[:-1]), flush=True)
            rows.append(summary(json.loads(lines[-1])))
    print(f'\n{"backend":9s} {"thr":>3s} {"build s":>7s} | '
          + ' | '.join(f'b{b}: eager p50, p50 / p95 ms, ×p50 (min), max|diff|' for b in BATCHES))
    for r in rows:
        print(f'{r["backend"]:9s} {r["threads"]:3d} {r["build_s"] + r["first_query_s"]:7.2f} | '
              + ' | '.join(f'b{b}: {r[f"b{b}_eager_p50"]:6.1f}, {r[f"b{b}_p50"]:6.1f} / '
                           f'{r[f"b{b}_p95"]:6.1f}, ×{r[f"b{b}_speedup"]:.2f} '
                           f'({r[f"b{b}_speedup_min"]:.2f}), {r[f"b{b}_max_abs_diff"]:.1e}'
                           for b in BATCHES))
    print(json.dumps({'bench': 'model_speed', 'runs': args.runs, 'queries': args.queries,
                      'results': rows}))


if __name__ == '__main__':
    main()
