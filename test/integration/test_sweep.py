"""robot_impedance.experiments.sweep: a sweep gives the serial run's results bit for bit, in
local processes, on a Dask cluster (a local one of 2 worker processes) and when
resumed from its results folder; and the co-manipulation study's runs through it."""
from __future__ import annotations

import json
import logging

import numpy as np
import pytest

from robot_impedance.experiments.sweep import run_sweep, task_key

WALK = 'sweep_tasks:seeded_walk'


def tasks(n=6, log=None):
    return [{'key': f'walk{i}', 'seed': 1000 + 17 * i, 'n': 2000 + 100 * i, **({'log': str(log)} if log else {})}
            for i in range(n)]


def assert_bitwise(a: list, b: list) -> None:
    """Same JSON values (floats by their repr: every bit) and the same arrays, byte for byte."""
    assert len(a) == len(b)
    for ra, rb in zip(a, b):
        ra, rb = dict(ra), dict(rb)
        xa, xb = ra.pop('arrays', {}), rb.pop('arrays', {})
        assert json.dumps(ra, sort_keys=True) == json.dumps(rb, sort_keys=True)
        assert sorted(xa) == sorted(xb)
        for k in xa:
            assert xa[k].dtype == xb[k].dtype and xa[k].shape == xb[k].shape
            assert xa[k].tobytes() == xb[k].tobytes()


@pytest.fixture(scope='module')
def serial():
    return run_sweep(WALK, tasks(), workers=1, progress=False)


def test_serial_results_are_the_function_in_task_order(serial):
    import sweep_tasks
    for t, r in zip(tasks(), serial):
        direct = sweep_tasks.seeded_walk(t)
        assert r['seed'] == t['seed'] and r['sum'] == direct['sum']
        assert r['last'] == direct['last'].tolist() and r['nested']['i'] == t['n'] and r['none'] is None
        assert np.array_equal(r['arrays']['x'], direct['arrays']['x'])


def test_parallel_processes_equal_serial_bitwise(serial, tmp_path, capsys):
    par = run_sweep(WALK, tasks(), workers=2, folder=tmp_path, label='walks')
    assert_bitwise(par, serial)
    err = capsys.readouterr().err
    assert 'walks: 6/6 done, 0 resumed' in err
    assert len(list(tmp_path.glob('walk*.json'))) == 6 and len(list(tmp_path.glob('walk*.npz'))) == 6


def test_dask_local_cluster_of_two_workers_equals_serial_bitwise(serial, tmp_path):
    distributed = pytest.importorskip('distributed')
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None,
                                  silence_logs=logging.ERROR) as cluster:
        # by its address, as `--scheduler tcp://...` gives it
        res = run_sweep(WALK, tasks(), scheduler=cluster.scheduler_address, folder=tmp_path, progress=False)
        with distributed.Client(cluster) as client:
            workers = client.scheduler_info()['workers']
            assert len(workers) == 2
            ran_on = client.run(lambda: __import__('os').getpid())
    assert_bitwise(res, serial)
    assert len(set(ran_on.values())) == 2   # two worker processes


def test_resume_runs_only_what_is_missing_and_gives_the_same_results(tmp_path, capsys):
    log, folder = tmp_path / 'log', tmp_path / 'runs'
    log.mkdir()
    first = run_sweep(WALK, tasks(log=log), workers=2, folder=folder)
    assert len(list(log.iterdir())) == 6
    # an interrupted sweep: two runs missing, one half-written file (not valid JSON)
    (folder / 'walk1.json').unlink()
    (folder / 'walk4.json').write_text('{"format": 1, "func')
    for f in log.iterdir():
        f.unlink()
    capsys.readouterr()
    second = run_sweep(WALK, tasks(log=log), workers=2, folder=folder, label='walks')
    assert sorted(f.name.split('-')[0] for f in log.iterdir()) == ['walk1', 'walk4']
    assert 'walks: 6/6 done, 4 resumed' in capsys.readouterr().err
    assert_bitwise(second, first)
    # nothing missing: nothing runs, the same results again
    third = run_sweep(WALK, tasks(log=log), workers=1, folder=folder, progress=False)
    assert len(list(log.iterdir())) == 2
    assert_bitwise(third, first)
    # a stored run of another task under the same key (another seed) is not taken
    changed = tasks(log=log)
    changed[2]['seed'] += 1
    fourth = run_sweep(WALK, changed, workers=1, folder=folder, progress=False)
    assert len(list(log.iterdir())) == 3 and fourth[2]['seed'] == changed[2]['seed']
    assert fourth[2]['sum'] != first[2]['sum']


def test_keys_and_refusals(tmp_path):
    t = {'seed': 1, 'n': 10}
    assert task_key(t) == task_key(dict(reversed(t.items())))   # a hash of the contents, not their order
    assert task_key({'key': 'a', **t}) == 'a'
    with pytest.raises(ValueError, match='share the key'):
        run_sweep(WALK, [{'key': 'a', 'seed': 1, 'n': 10}, {'key': 'a', 'seed': 2, 'n': 10}], workers=1)
    with pytest.raises(ValueError, match='file name'):
        task_key({'key': '../x'})
    with pytest.raises(ValueError, match='module:function'):
        run_sweep('sweep_tasks.seeded_walk', [t], workers=1)
    # equal tasks run once
    log = tmp_path / 'log'
    log.mkdir()
    res = run_sweep(WALK, [{'key': 'w', 'seed': 3, 'n': 5, 'log': str(log)}] * 3, workers=1, progress=False)
    assert len(res) == 3 and len(list(log.iterdir())) == 1


def test_comanip_stability_runs_in_parallel_equal_serial_bitwise(tmp_path):
    """Two runs of the stability grid (the real co-manipulation runs, short: the
    worst-case configuration of a small search) serial and in two processes."""
    from robot_impedance.experiments import comanip
    wc = comanip.worst_case_configuration(samples=200)
    ts = [{'key': f'shake_D{D:g}_alpha{a:g}', 'D': D, 'alpha': a, 'Lambda_bar_kg': wc['Lambda_bar_kg'],
           'q': wc['q'], 'axis': wc['axis']} for D, a in ((20.0, 0.5), (5.0, 0.003))]
    ser = run_sweep('robot_impedance.experiments.comanip:shake_task', ts, workers=1, progress=False)
    par = run_sweep('robot_impedance.experiments.comanip:shake_task', ts, workers=2, folder=tmp_path, progress=False)
    assert_bitwise(par, ser)
    assert ser[0]['verdict']['stable'] and not ser[1]['verdict']['stable']   # both sides of the boundary
