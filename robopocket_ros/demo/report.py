"""The demo's report: a printed table, ``report.json``, plots and one final JSON line."""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

ARMS = ('instant_pi', 'demos', 'finetune_only')
ARM_LABELS = {'base': 'base policy', 'instant_pi': 'instant PI (corrections)',
              'demos': 'control: extra demos', 'finetune_only': 'control: finetune only'}


def percentile(values: Sequence[float], q: float) -> float | None:
    """The ``q``-th percentile, None without values."""
    return float(np.percentile(np.asarray(values, dtype=np.float64), q)) if values else None


def latency(foresight_ms: Sequence[float], bare_ms: Sequence[float]) -> dict[str, Any]:
    """``report.json``'s ``latency_ms``: the server latency of the foresights the phones got
    under the demo's full load (p50, p95, count), the served model's bare prediction time
    (``bare_p50``, ``bare_p95``: batch 1, one torch thread, nothing else running) and
    ``p95_over_bare_p95``."""
    p95, bare_p95 = percentile(foresight_ms, 95), percentile(bare_ms, 95)
    return {'p50': percentile(foresight_ms, 50), 'p95': p95, 'count': len(foresight_ms),
            'bare_p50': percentile(bare_ms, 50), 'bare_p95': bare_p95,
            'p95_over_bare_p95': None if p95 is None or not bare_p95
            else round(p95 / bare_p95, 2)}


def _figure(width: float = 7.0, height: float = 4.0) -> Any:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width, height), dpi=100)
    FigureCanvasAgg(fig)
    return fig


def plot_scores(report: Mapping[str, Any], path: Path) -> Path:
    """Score against added expert steps: the base at 0, each arm at its expert effort."""
    fig = _figure()
    ax = fig.add_subplot(1, 1, 1)
    arms = report['arms']
    base = arms['base']['score']
    for name, marker in zip(ARMS, ('o', 's', '^'), strict=True):
        arm = arms[name]
        ax.plot([0, arm['expert_steps']], [base, arm['score']], marker=marker,
                label=f"{ARM_LABELS[name]}: {arm['score']:.3f}")
    ax.axhline(base, color='grey', lw=0.8, ls='--', label=f'base: {base:.3f}')
    ax.set_xlabel('added expert-controlled steps')
    ax.set_ylabel(f"mean score (points / {report['eval']['max_points']}, "
                  f"{report['eval']['episodes']} layouts)")
    ax.set_title(f"score after {report['plan']['finetune_steps']} finetuning steps "
                 f"(seed {report['plan']['seed']})")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(str(path))
    return path


def plot_losses(base: Sequence[float], arms: Mapping[str, Sequence[float]], path: Path
                ) -> Path:
    """Training loss: the base run, then each arm's finetuning (steps after the base)."""
    fig = _figure(10.0, 4.0)
    for k, (title, curves) in enumerate((('base (offline IL)', {'base': base}),
                                         ('finetuning', arms))):
        ax = fig.add_subplot(1, 2, k + 1)
        for name, losses in curves.items():
            if not losses:
                continue
            window = max(1, min(100, len(losses) // 20))
            smooth = np.convolve(losses, np.ones(window) / window, mode='valid')
            ax.plot(np.arange(window, len(losses) + 1), smooth,
                    label=f'{ARM_LABELS.get(name, name)} (mean of {window})')
        ax.set_yscale('log')
        ax.set_xlabel('step' if k == 0 else 'finetuning step')
        ax.set_ylabel('masked MSE (normalised)')
        ax.set_title(title)
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(str(path))
    return path


def plot_latency(latencies_ms: Sequence[float], path: Path) -> Path:
    """Histogram of the foresight's server latency as the phones received it."""
    fig = _figure()
    ax = fig.add_subplot(1, 1, 1)
    if latencies_ms:
        ax.hist(latencies_ms, bins=40)
        for q in (50, 95):
            value = percentile(latencies_ms, q)
            assert value is not None
            ax.axvline(value, color='k', ls='--', lw=0.8)
            ax.text(value, ax.get_ylim()[1] * 0.9, f' p{q} {value:.0f} ms', fontsize=8)
    ax.set_xlabel('foresight server latency (ms)')
    ax.set_ylabel('foresights')
    ax.set_title(f'{len(latencies_ms)} foresights received by the simulated phones')
    fig.tight_layout()
    fig.savefig(str(path))
    return path


def table(report: Mapping[str, Any]) -> str:
    """The human-readable report."""
    arms = report['arms']
    lines = [f"robopocket demo, task {report['task']}, seed {report['plan']['seed']}, "
             f"obs {report['plan']['obs']}, {report['eval']['episodes']} held-out layouts "
             f"from seed {report['eval']['first_seed']}", '']
    lines.append(f"{'arm':<28}{'score':>8}{'change':>9}{'expert steps':>14}"
                 f"{'new episodes':>14}{'finetune':>10}")
    base = arms['base']['score']
    lines.append(f"{ARM_LABELS['base']:<28}{base:>8.3f}{'':>9}"
                 f"{arms['base']['expert_steps']:>14}{arms['base']['episodes']:>14}"
                 f"{'-':>10}")
    for name in ARMS:
        arm = arms[name]
        lines.append(f"{ARM_LABELS[name]:<28}{arm['score']:>8.3f}{arm['score'] - base:>+9.3f}"
                     f"{arm['expert_steps']:>14}{arm['episodes']:>14}"
                     f"{arm['finetune_steps']:>10}")
    data, pi, lat = report['data'], report['pi'], report['latency_ms']
    lines += [
        '',
        f"demos: {data['synthesised_demos']} synthesised into the data root, "
        f"{data['streamed_demos']} streamed through bridge -> writer by the phones",
        f"corrections: {pi['corrections_saved']} saved by the writer (acknowledged), "
        f"{data['correction_bags']} correction bags on disk, {pi['corrections_unsaved']} "
        'unacknowledged',
        f"PI: {pi['episodes']} assisted episodes on {pi['phones']} phones, "
        f"{pi['expert_steps']} expert steps (budget {report['plan']['budget']}"
        f"{'' if pi['budget_reached'] else ', NOT reached'}), "
        f"{pi['unmatched_foresights']} of {pi['foresights']} foresights unmatched"
        + (f"; PACED: the trainer made {pi['paced']['trained_steps']} steps in "
           f"{pi['paced']['collected_s']} s of collection ({pi['paced']['achieved'] or 0:.2f} "
           f"per s, asked {pi['paced']['rate']:g})" if pi.get('paced') else ''),
        f"trainer: finished at step {report['trainer']['step']}, trained on "
        f"{report['trainer']['corrections_trained']} of the saved corrections",
        f"model versions seen by the phones ({len(report['model_versions'])}): "
        + ', '.join(report['model_versions']),
        'foresight latency under load: ' + (
            f"p50 {lat['p50']:.1f} ms, p95 {lat['p95']:.1f} ms over {lat['count']} "
            f"(bare model p95 {lat['bare_p95']:.1f} ms: {lat['p95_over_bare_p95']:.2f}×)"
            if lat['count'] else 'none received'),
        'timings (s): ' + ', '.join(f'{k} {v:.1f}' for k, v in report['timings_s'].items()),
        f"written: {report['out']}/report.json, " + ', '.join(report['plots']),
    ]
    return '\n'.join(lines)


def _round(value: float | None) -> float | None:
    return None if value is None else round(value, 1)


def summary_line(report: Mapping[str, Any]) -> str:
    """The final JSON line of figures."""
    arms = report['arms']
    return json.dumps({
        'demo': 'robopocket', 'task': report['task'],
        'seed': report['plan']['seed'], 'obs': report['plan']['obs'],
        'eval_episodes': report['eval']['episodes'],
        'base_score': round(arms['base']['score'], 4),
        **{f'{name}_score': round(arms[name]['score'], 4) for name in ARMS},
        **{f'{name}_expert_steps': arms[name]['expert_steps'] for name in ARMS},
        'finetune_steps': report['plan']['finetune_steps'],
        'corrections_saved': report['pi']['corrections_saved'],
        'correction_bags': report['data']['correction_bags'],
        'model_versions_seen': len(report['model_versions']),
        'latency_p50_ms': _round(report['latency_ms']['p50']),
        'latency_p95_ms': _round(report['latency_ms']['p95']),
        'latency_p95_over_bare_p95': report['latency_ms']['p95_over_bare_p95'],
        'wall_s': round(report['timings_s']['total'], 1),
    })
