"""Co-manipulation figures: the stability map (Fig. 7) and the writing study (Figs. 8–10)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from robot_impedance.sim.operator import PlanarPath, load_path


# ---------------------------------------------------------------- figures
def _plt():
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    return plt


def _plot_stability(out: Path, Ds, alphas, grid, smallest, examples, Lb,
                    where: str = 'worst-case configuration') -> None:
    plt = _plt()
    fig, ax = plt.subplots(figsize=(7, 5))
    for D in Ds:
        for a in alphas:
            st = grid[(D, a)]['stable']
            ax.plot(a, D, 'o' if st else 'x', color='tab:green' if st else 'tab:red', ms=6)
    xs = [smallest[D] for D in Ds if smallest[D] is not None]
    ys = [D for D in Ds if smallest[D] is not None]
    ax.plot(xs, ys, 'k-', lw=1.2, label='smallest stable α (scanning down from 1)')
    ax.set_xscale('log')
    ax.set_xlabel(f'α (Λ = α Λ̄, Λ̄ = {Lb:.3f} kg)')
    ax.set_ylabel('D [Ns/m]')
    ax.set_title(f'Stability region, {where} (o stable, x unstable)', fontsize=10)
    ax.legend(loc='lower right', fontsize=8)
    fig.tight_layout()
    fig.savefig(out / 'fig7_stability_region.png', dpi=110)
    plt.close(fig)
    if not examples:
        return
    fig, axs = plt.subplots(len(examples), 1, figsize=(8, 3 * len(examples)), squeeze=False)
    for axx, (D, a, t, x, v) in zip(axs[:, 0], examples):
        axx.plot(t, 1e3 * (x - x[0]))
        key = 'stable' if v['stable'] else 'unstable'
        axx.set_title(f'D = {D:g} Ns/m, α = {a:g}: {key} ({v["reason"]}; rms speed last 1 s '
                      f'{v["rms_speed_last_1s_mm_s"]:.2f} mm/s, decay ratio {v["decay_ratio"]:.2f})', fontsize=9)
        axx.set_ylabel('tool displacement [mm]')
    axs[-1, 0].set_xlabel('t [s]')
    fig.tight_layout()
    fig.savefig(out / 'fig7_detector_examples.png', dpi=110)
    plt.close(fig)


def _plot_writing(out: Path, res, summary, traces, fig8, path_name: str, combos, dci_series) -> None:
    """Figs. 8–10 analogs; ``combos`` the study's combinations (names), ``dci_series``
    the function giving a trace's (t, DCI) under the study's reading."""
    plt = _plt()
    markers = {'D=60': 's', 'D=20': '^', 'variable': 'o'}
    colors = {'Man': 'tab:blue', 'DCI': 'tab:orange'}
    for fname, names in (('fig9_e_vs_H_man_vs_dci.png', [n for n in combos if 'D=60' not in n]),
                         ('fig10_e_vs_H_dci_impedances.png', [n for n in combos if n.startswith('DCI')])):
        fig, ax = plt.subplots(figsize=(7, 5))
        for name in names:
            crit, imp = name.split(', ')
            ms = [m for m in res[name].values() if m['completed']]
            ax.plot([m['H_s'] for m in ms], [1e3 * m['e_m'] for m in ms], markers[imp], color=colors[crit],
                    alpha=0.5, ms=5)
            sm = summary[name]
            if sm['H_mean_s'] is not None:
                ax.plot(sm['H_mean_s'], sm['e_mean_mm'], markers[imp], color=colors[crit], ms=12, label=name)
        ax.set_xlabel('execution time H [s]')
        ax.set_ylabel('length error e [mm]')
        ax.legend(fontsize=8)
        fig.tight_layout()
        fig.savefig(out / fname, dpi=110)
        plt.close(fig)
    fig, ax = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    for name in [n for n in combos if n.startswith('DCI')]:
        tr = traces[(name, 's1')]
        fn = np.linalg.norm(tr.extra['f'], axis=1)
        ax[0].plot(tr.t, fn, lw=0.8, label=name)
        ax[1].bar(name, summary[name]['force_mean_N'])
    ax[0].set_ylabel('‖F‖ [N] (subject s1)')
    ax[0].legend(fontsize=8)
    ax[1].set_ylabel('mean ‖F‖ [N] (5 subjects)')
    fig.tight_layout()
    fig.savefig(out / 'fig11_contact_force.png', dpi=110)
    plt.close(fig)
    if fig8:
        fig, axs = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
        for (label, crit), (tr, m, mass) in fig8.items():
            axx = axs[0 if label == 'low' else 1]
            t, v = dci_series(tr)
            axx.plot(t, v, '-' if crit == 'manipulability' else '--',
                     label=f'{crit} (Λ = {mass:.3f} kg; completed {m["completed"]})')
            axx.set_ylabel('DCI ψ [kg²]')
            axx.legend(fontsize=8)
        axs[1].set_xlabel('t [s]')
        fig.tight_layout()
        fig.savefig(out / 'fig8_dci_histories.png', dpi=110)
        plt.close(fig)
    fig, ax = plt.subplots(figsize=(6, 6))
    tr = traces[('DCI, variable', 's1')]
    path = PlanarPath(load_path(path_name), tr.x[0])
    ax.plot(path.points[:, 0], path.points[:, 1], 'k--', lw=1, label='path')
    for name in ('DCI, D=60', 'DCI, D=20', 'DCI, variable'):
        tr = traces[(name, 's1')]
        ax.plot(tr.x[:, 0], tr.x[:, 1], lw=0.8, label=name)
    ax.set_aspect('equal')
    ax.legend(fontsize=8)
    ax.set_title('drawn paths, subject s1')
    fig.tight_layout()
    fig.savefig(out / 'paths_s1.png', dpi=110)
    plt.close(fig)
