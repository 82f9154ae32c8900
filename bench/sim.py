"""Simulation cost: one 30 Hz phone frame (render + JPEG + sim_state) against the 33.3 ms a
frame may take, and closed-loop evaluation / demo generation throughput.

    .venv/bin/python bench/sim.py [--frames N] [--episodes K]

Prints a table, then one JSON line. Single process, single thread (OpenCV threads = 1).
"""

from __future__ import annotations

import argparse
import json
import time

import cv2
import numpy as np

from robopocket_ros.domain.observation import encode_jpeg
from robopocket_ros.sim import (
    SIM_STATE_SPEC,
    ExpertPolicy,
    Renderer,
    encode_sim_state,
    evaluate,
    expert_demo,
)

FRAME_BUDGET_MS = 1000.0 / 30


def _percentiles(samples: list[float]) -> tuple[float, float]:
    arr = np.asarray(samples) * 1e3
    return float(np.percentile(arr, 50)), float(np.percentile(arr, 95))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument('--frames', type=int, default=600)
    parser.add_argument('--episodes', type=int, default=50)
    args = parser.parse_args()
    cv2.setNumThreads(1)

    states = list(expert_demo(0).states)
    renderer = Renderer()
    render_s, jpeg_s, state_s, frame_s = [], [], [], []
    for i in range(args.frames):
        scene = states[i % len(states)]
        t0 = time.perf_counter()
        image = renderer.render(scene)
        t1 = time.perf_counter()
        encode_jpeg(image)
        t2 = time.perf_counter()
        encode_sim_state(scene)
        t3 = time.perf_counter()
        render_s.append(t1 - t0)
        jpeg_s.append(t2 - t1)
        state_s.append(t3 - t2)
        frame_s.append(t3 - t0)

    t0 = time.perf_counter()
    result = evaluate(ExpertPolicy(SIM_STATE_SPEC), SIM_STATE_SPEC, range(args.episodes))
    eval_s = time.perf_counter() - t0
    steps = sum(s.steps for s in result.scores)

    t0 = time.perf_counter()
    demos = [expert_demo(1000 + i) for i in range(args.episodes)]
    demo_s = time.perf_counter() - t0

    rows = [('render 640×480 fisheye', *_percentiles(render_s)),
            ('JPEG encode (q 85)', *_percentiles(jpeg_s)),
            ('sim_state', *_percentiles(state_s)),
            ('whole frame', *_percentiles(frame_s)),
            ('baseline: 30 Hz frame budget', FRAME_BUDGET_MS, FRAME_BUDGET_MS)]
    print(f'{"per frame":<32}{"p50 ms":>10}{"p95 ms":>10}')
    for name, p50, p95 in rows:
        print(f'{name:<32}{p50:>10.3f}{p95:>10.3f}')
    frame_p50 = rows[3][1]
    print(f'\nphones one core can feed at 30 Hz with images: {FRAME_BUDGET_MS / frame_p50:.1f}')
    print(f'expert-as-policy evaluation: {args.episodes} episodes, {steps} steps, '
          f'{result.queries} batched queries in {eval_s:.2f} s (score {result.mean_score:.2f})')
    print(f'expert demos: {len(demos)} in {demo_s:.2f} s, '
          f'{np.mean([d.steps for d in demos]):.1f} steps each')
    print(json.dumps({
        'bench': 'sim', 'render_p50_ms': round(rows[0][1], 3), 'jpeg_p50_ms': round(rows[1][1], 3),
        'frame_p50_ms': round(frame_p50, 3), 'frame_p95_ms': round(rows[3][2], 3),
        'frame_budget_ms': round(FRAME_BUDGET_MS, 3),
        'phones_per_core': round(FRAME_BUDGET_MS / frame_p50, 1),
        'eval_episodes': args.episodes, 'eval_s': round(eval_s, 3),
        'eval_steps_per_s': round(steps / eval_s, 1), 'eval_score': result.mean_score,
        'demos_per_s': round(len(demos) / demo_s, 1),
        'demo_steps_mean': round(float(np.mean([d.steps for d in demos])), 1)}))


if __name__ == '__main__':
    main()
