"""The co-manipulation studies' written results (robot_impedance.experiments.comanip):
``report.md`` from the results (``markdown``) and the results made JSON-ready
(``jsonable``)."""
from __future__ import annotations

import json

import numpy as np

__all__ = ['markdown', 'jsonable']


def markdown(results: dict) -> str:
    """report.md of a study's results (comanip.main's ``results``)."""
    md = ['# Seed 1, §3: co-manipulation on the LWR4 (simulation)', '']
    fi = results.get('fitts')
    if fi:
        md += ['## The operator alone: Fitts\' law', '',
               f"Free {fi['s1']['tool_mass_kg']} kg tool, no robot, reach A = {1e3 * fi['s1']['amplitude_m']:.0f} mm, "
               f"{fi['s1']['trials']} seeded trials per movement time; W_e = 4.133 SD(endpoint along the reach), "
               'ID_e = log2(A / W_e + 1), MT = a + b ID_e.', '',
               '| subject | ' + ' | '.join(f"SD at MT {r['MT_s']:g} s [mm]" for r in fi['s1']['rows'])
               + ' | b [s/bit] | a [s] | r |', '|---|' + '---|' * (len(fi['s1']['rows']) + 3)]
        for name, r in fi.items():
            md.append(f'| {name} | ' + ' | '.join(f"{x['endpoint_sd_mm']:.2f}" for x in r['rows'])
                      + f" | {r['fitts_b_s_per_bit']:.3f} | {r['fitts_a_s']:.3f} | {r['r']:.3f} |")
        md.append('')
    rd = results.get('reading')
    if rd:
        opts = ', '.join(f'{k} = {v}' for k, v in rd.items() if k != 'name') or 'defaults'
        md += [f"Reading: {rd['name']} ({opts}).", '']
    st = results.get('stability')
    if st:
        wc = st['worst_case']
        where = ("Configuration at the paper's Λ̄ (nearest the writing one)" if st.get('at_paper_lambda')
                 else 'Worst-case configuration')
        lim = st.get('limits')
        md += ['## Stability region (Fig. 7)', '',
               'Scene limits on: ' + (', '.join(f'{k} = {v}' for k, v in lim.items()) if lim else 'none') + '.', '',
               f"{where} q = {np.round(wc['q'], 3).tolist()}: tool inertia eigenvalues "
               f"{np.round(wc['eigenvalues_kg'], 3).tolist()} kg (ratio {wc['ratio']:.1f}); Λ̄ = "
               f"{wc['Lambda_bar_kg']:.4f} kg (the seed's arm: 4.2456 kg). Writing configuration: eigenvalues "
               f"{np.round(wc['writing_eigenvalues_kg'], 3).tolist()} kg.", '',
               f"Unstable pairs: {st['unstable_pairs']} of {st['pairs']}.", '',
               '| D [Ns/m] | smallest stable α (from 1 down) | Λ [kg] |', '|---|---|---|']
        for D, a in st['smallest_stable_alpha'].items():
            md.append(f"| {D} | {a if a is not None else 'none (α = 1 unstable)'} | "
                      + ('' if a is None else f'{a * wc["Lambda_bar_kg"]:.3f}') + ' |')
        md.append('')
    wr = results.get('writing')
    if wr:
        def ci(c, f='.2f'):
            return '' if c is None or c[0] is None else f' [{c[0]:{f}}, {c[1]:{f}}]'
        md += ['## Writing task (Figs. 9-11)', '',
               f"Operators: config/operators/{wr.get('subjects_file', 'subjects')}.yaml; means over the subjects "
               "with 95 % confidence intervals (Student's t).", '',
               '| combination | completed | e [mm] | H [s] | mean ‖F‖ [N] | deviation RMS [mm] |',
               '|---|---|---|---|---|---|']
        for name, s in wr['summary'].items():
            md.append(f"| {name} | {s['completed']} | {s['e_mean_mm']:.2f}{ci(s.get('e_ci95_mm'))} | "
                      + ('—' if s['H_mean_s'] is None else f'{s["H_mean_s"]:.2f}{ci(s.get("H_ci95_s"))}')
                      + f" | {s['force_mean_N']:.2f}{ci(s.get('force_ci95_N'))} | {s['deviation_rms_mm']:.2f} |")
        md += ['', '### Checks (the seed\'s claims, as measured)', '', '```', json.dumps(wr['checks'], indent=1),
               '```', '']
        if wr['fig8']:
            md += ['### Fig. 8 (subject s1, D = 20 Ns/m)', '',
                   f"Smallest virtual mass [kg] with which the writing task completes without torque "
                   f"saturation (masses {wr['fig8_masses_kg']} tried from high to low): "
                   f"{wr['fig8_smallest_virtual_mass_kg']}.", '']
            for k, v in wr['fig8'].items():
                md.append(f"- {k}: Λ = {v['virtual_mass_kg']:.3f} kg, completed {v['completed']}, H {v['H_s']}, "
                          f"mean DCI {v['dci_mean']:.3f} kg²")
            md.append('')
        if wr['ros']:
            md += ['### Through ROS (lockstep, subject s1) against in process', '',
                   '| combination | states compared | max joint difference [rad] | |Δe| [m] | |ΔH| [s] | |ΔF| [N] |',
                   '|---|---|---|---|---|---|']
            for name, r in wr['ros'].items():
                d = r['abs_difference_vs_inprocess']
                md.append(f"| {name} | {r['states_compared']} | {r['max_joint_difference_rad']:.3g} | "
                          f"{d['e_m']:.3g} | {d['H_s']:.3g} | {d['force_mean_N']:.3g} |")
    return '\n'.join(md) + '\n'


def jsonable(o):
    """o with numpy scalars as Python numbers, tuples as lists and keys as strings."""
    if isinstance(o, dict):
        return {str(k): jsonable(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [jsonable(v) for v in o]
    if isinstance(o, (np.floating, np.integer)):
        return o.item()
    if isinstance(o, np.bool_):
        return bool(o)
    return o
