"""The main job: the headline experiment of each paper through ROS, one summary page.

    python -m robot_impedance.experiments.main_job [--out DIR] [--domain-id N] [--duration S] [--no-ros]

(``bash tools/run_main.sh`` with no arguments.) It runs each experiment of
:data:`EXPERIMENTS` through its module's entry point, ``run(out, ros=, domain_id=,
duration=)``, each in a process of its own on a free ROS domain it claims (printed),
at the same time (``--domain-id N``: one after the other on domain N): seed 1's
elastic ball with Cases I–III (robot_impedance.experiments.seed1) and
seed 2's SCBF supervisor (robot_impedance.experiments.seed2), every node a separate process in
lockstep, with a bag each. Each module's ``claims(results)`` gives the rows of its
paper's claims (the claim, the paper's number, ours, the verdict); the experiments'
own reports show the same rows. Written into ``out/main/<time>/``:

- ``summary.md``: every claim beside the paper's number and ours, with the
  verdict, a link to each experiment's full report, and the figures;
- the experiments' PNG figures, copied beside it (``<experiment>_<name>.png``);
- ``summary.json``: the claims rows, the wall time of each experiment, the domain;
- ``<experiment>/``: each experiment's own output (bags, report.md, results.json).

``--duration S`` shortens every run to S simulated seconds (a smoke run: claims
whose interval the run does not reach are "not measured"). Exit code 0 when every
experiment ran (a claim not reproduced is a finding, not a failure; a failed run
shows as "not reproduced" in its row).
"""
from __future__ import annotations

import argparse
import importlib
import json
import shutil
import sys
import time
from datetime import datetime
from pathlib import Path

from robot_impedance.nodes.procs import REPO_ROOT, run_domain

__all__ = ['EXPERIMENTS', 'run', 'summary_markdown', 'main']

# Experiment module (robot_impedance.experiments.<name>) -> its title on the summary page.
EXPERIMENTS = {
    'seed1': 'Seed 1 (Ficuciello, Villani, Siciliano), §2.4: null-space impedance and the two observers, '
             'elastic ball on the LWR4, Cases I–III',
    'seed2': 'Seed 2 (Salt Ducaju, Olofsson, Robertsson, Johansson): null-space compliance varied by the '
             'SCBF supervisor, operator\'s head beside the Panda while the tool moves',
}
# Options of an experiment's run() in the main job (its own command runs it whole):
# seed 1's variant scene (the lateral push) is a study of our own, not a paper claim;
# seed 2 runs the paper's experiment (the head approaching during the task motion),
# not the static-head case.
OPTIONS = {'seed1': {'variants': False}, 'seed2': {'experiments': ['paper']}}


def run(out: Path, *, ros: bool = True, domain_id: int | None = None, duration: float | None = None,
        experiments=tuple(EXPERIMENTS), say=None, parallel: bool | None = None) -> dict:
    """Run each experiment and write the summary page; returns summary.json's content.

    ``parallel`` (default: through ROS on a domain of its own claiming, more than one
    experiment): each experiment runs in a process of its own on a domain of its own,
    at the same time. Every run is in lockstep, so its numbers do not depend on the
    load; the experiments wait on messages most of the time and the two cores are
    used together. With ``domain_id`` given they run one after the other on it."""
    say = say or (lambda m: print(m, flush=True))
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    if parallel is None:
        parallel = ros and domain_id is None and len(experiments) > 1
    if ros:
        domain_id = run_domain(domain_id, say=say)
    t0 = time.monotonic()
    n = len(experiments)
    for i, name in enumerate(experiments, 1):
        say(f'[{i}/{n}] {name}: {EXPERIMENTS.get(name, name)}')
    if parallel:
        parts = _run_parallel(experiments, out, ros, domain_id, duration, t0, say)
    else:
        parts = [_run_one(name, out, ros, domain_id, duration, t0, say) for name in experiments]
    for i, p in enumerate(parts, 1):
        rows, error = p['claims'], p['error']
        say(f'[{i}/{n}] {p["experiment"]}: done in {p["wall_time_s"]:.0f} s; '
            + (f'FAILED: {error}' if error else
               f'{sum(r["verdict"] == "reproduced" for r in rows)} of {len(rows)} claims reproduced'))
    summary = {'domain_id': domain_id, 'domains': {p['experiment']: p['domain_id'] for p in parts},
               'ros': ros, 'parallel': parallel, 'duration_override_s': duration,
               'wall_time_s': round(time.monotonic() - t0, 1), 'experiments': parts}
    (out / 'summary.json').write_text(json.dumps(summary, indent=2))
    (out / 'summary.md').write_text(summary_markdown(summary))
    say(f'summary: {out / "summary.md"} ({summary["wall_time_s"]:.0f} s)')
    return summary


def _run_one(name, out, ros, domain_id, duration, t0, say) -> dict:
    """One experiment through its module's ``run``; its claims rows, figures copied
    beside the summary page, wall time and error (one experiment's failure is shown,
    the others still run)."""
    if ros and domain_id is None:
        domain_id = run_domain(None, say=say)
    mod = importlib.import_module(f'robot_impedance.experiments.{name}')
    t = time.monotonic()
    try:
        results = mod.run(out / name, ros=ros, domain_id=domain_id, duration=duration, **OPTIONS.get(name, {}),
                          say=lambda m: say(f'  [{name} {time.monotonic() - t0:6.1f} s] {m}'))
        rows, error = mod.claims(results), None
        figs = [Path(p) for p in results.get('figures', [])]
    except Exception as exc:   # noqa: BLE001
        import traceback
        traceback.print_exc()
        rows, error, figs = [], f'{type(exc).__name__}: {exc}', []
    copied = []
    for f in figs:
        if f.is_file():
            dst = out / f'{name}_{f.name}'
            shutil.copyfile(f, dst)
            copied.append(dst.name)
    return {'experiment': name, 'title': EXPERIMENTS.get(name, name), 'claims': rows, 'error': error,
            'figures': copied, 'wall_time_s': round(time.monotonic() - t, 1), 'domain_id': domain_id,
            'report': f'{name}/report.md' if (out / name / 'report.md').is_file() else None}


def _child(name, out, ros, domain_id, duration, t0_wall, queue) -> None:
    """An experiment in a process of its own; lines and the result go back through ``queue``."""
    t0 = time.monotonic() - (time.time() - t0_wall)
    try:
        part = _run_one(name, out, ros, domain_id, duration, t0, lambda m: queue.put(('say', m)))
    except BaseException as exc:  # noqa: BLE001  (reported as the experiment's error)
        part = {'experiment': name, 'title': EXPERIMENTS.get(name, name), 'claims': [], 'figures': [],
                'error': f'{type(exc).__name__}: {exc}', 'wall_time_s': 0.0, 'domain_id': domain_id,
                'report': None}
    queue.put(('part', part))


def _run_parallel(experiments, out, ros, domain_id, duration, t0, say) -> list[dict]:
    """Each experiment in a spawned process: the first on the job's domain, each other
    on one it claims (the job's is held by this process, so it is skipped)."""
    import multiprocessing as mp
    ctx = mp.get_context('spawn')
    queue = ctx.Queue()
    t0_wall = time.time() - (time.monotonic() - t0)
    procs = []
    for i, name in enumerate(experiments):
        p = ctx.Process(target=_child, args=(name, out, ros, domain_id if i == 0 else None, duration, t0_wall,
                                             queue), name=f'main_job-{name}')
        p.start()
        procs.append(p)
    parts = {}
    while len(parts) < len(procs):
        try:
            kind, item = queue.get(timeout=1.0)
        except Exception:  # noqa: BLE001  queue.Empty: check that the children live
            dead = [p for p, name in zip(procs, experiments) if not p.is_alive() and name not in parts]
            for p in dead:
                name = experiments[procs.index(p)]
                if p.exitcode not in (0, None):
                    parts[name] = {'experiment': name, 'title': EXPERIMENTS.get(name, name), 'claims': [],
                                   'figures': [], 'error': f'its process exited with code {p.exitcode}',
                                   'wall_time_s': 0.0, 'domain_id': None, 'report': None}
            continue
        if kind == 'say':
            say(item)
        else:
            parts[item['experiment']] = item
    for p in procs:
        p.join(timeout=10)
    return [parts[name] for name in experiments]


def summary_markdown(summary: dict) -> str:
    """The summary page: per experiment its claims table, its figures, its report."""
    from robot_impedance.experiments.seed1 import claims_markdown
    how = ('through ROS (every node a separate process, lockstep, ROS domain '
           f'{summary["domain_id"]})' if summary['ros'] else 'in process only')
    lines = ['# The two papers, reproduced in simulation', '',
             f'Run {datetime.now().strftime("%Y-%m-%d %H:%M")}, {how}, {summary["wall_time_s"]:.0f} s of wall time'
             + (f'; every run shortened to {summary["duration_override_s"]:g} s of simulated time'
                if summary.get('duration_override_s') else '') + '.', '',
             'Each row: a claim of the paper, the paper\'s number, ours, and the verdict '
             '(reproduced / **not reproduced** / compared: a number set beside the paper\'s without a verdict, '
             'our scene not being the paper\'s / not measured: the run did not reach it).', '']
    for p in summary['experiments']:
        lines += [f'## {p["title"]}', '']
        if p['error']:
            lines += [f'**The experiment FAILED**: `{p["error"]}`', '']
        if p['claims']:
            lines += ['### Claims', ''] + claims_markdown(p['claims']) + ['']
        if p.get('report'):
            lines += [f'Full report: [{p["report"]}]({p["report"]}) ({p["wall_time_s"]:.0f} s).', '']
        for f in p['figures']:
            lines += [f'![{f}]({f})', '']
    return '\n'.join(lines) + '\n'


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog='main_job', description=__doc__.split('\n')[0])
    ap.add_argument('--out', type=Path, help='output folder (default out/main/<time>)')
    ap.add_argument('--domain-id', type=int, help='ROS_DOMAIN_ID to join (default: a free one, claimed for the job)')
    ap.add_argument('--duration', type=float, help='simulated seconds per run (default: each scenario\'s)')
    ap.add_argument('--no-ros', action='store_true', help='in-process runs only')
    ap.add_argument('--experiments', nargs='+', choices=sorted(EXPERIMENTS), default=list(EXPERIMENTS))
    a = ap.parse_args(argv)
    out = a.out or REPO_ROOT / 'out' / 'main' / datetime.now().strftime('%Y%m%d-%H%M%S')
    s = run(out, ros=not a.no_ros, domain_id=a.domain_id, duration=a.duration, experiments=a.experiments)
    return 0 if not any(p['error'] for p in s['experiments']) else 1


if __name__ == '__main__':
    sys.exit(main())
