"""The benchmark's verdicts and its table: every goal MET / NOT MET / NOT MEASURED."""
from __future__ import annotations

import math

from robot_impedance.bench.common import GOALS, GROWTH_TOLERANCE_BYTES, LAW_NAMES, _fmt


def _judged(ok: bool, short: bool):
    """A goal stated over a duration: missed is missed, met over a shorter run is not judged."""
    return False if not ok else (None if short else True)


def evaluate_goals(res: dict) -> list[dict]:
    """One row per goal: the figure, the goal and MET / NOT MET (or NOT MEASURED)."""
    G = GOALS
    out = []

    def add(goal, figure, met, detail=''):
        out.append({'goal': goal, 'figure': figure, 'met': met, 'detail': detail,
                    'verdict': 'MET' if met is True else ('NOT MET' if met is False else 'NOT MEASURED')})
    rows = (res.get('compute') or {}).get('rows', {})
    for law in LAW_NAMES:
        if law in rows:
            p99 = rows[law]['p99_us']
            add(f'{law}: per-tick compute p99 <= {G["law_p99_us"]:g} us',
                f'{_fmt(p99)} us (p50 {_fmt(rows[law]["p50_us"])} us, CPU-time p99 {_fmt(rows[law]["cpu_p99_us"])} us)',
                p99 <= G['law_p99_us'])
        else:
            add(f'{law}: per-tick compute p99 <= {G["law_p99_us"]:g} us', 'n/a', None)
    s2 = res.get('supervisor_seed2') or {}
    if s2.get('available'):
        ct = s2['rows']['controller_tick']
        add(f'cartesian_nullspace_compliance (seed 2, {s2["robot"]}, with the delta): per-tick compute p99 <= '
            f'{G["law_p99_us"]:g} us', f'{_fmt(ct["p99_us"])} us (p50 {_fmt(ct["p50_us"])} us)',
            ct['p99_us'] <= G['law_p99_us'])
        st = s2['rows']['supervisor_step']
        add(f'supervisor step p99 <= {G["supervisor_p99_us"]:g} us (as the node: {s2["robot"]}, {s2["scenario"]})',
            f'{_fmt(st["p99_us"])} us (p50 {_fmt(st["p50_us"])} us, CPU-time p99 {_fmt(st.get("cpu_p99_us"))} us; '
            f'QP alone p50 {_fmt(s2["rows"]["supervisor_qp"]["p50_us"])} us, '
            f'p99 {_fmt(s2["rows"]["supervisor_qp"]["p99_us"])} us)', st['p99_us'] <= G['supervisor_p99_us'])
    elif 'supervisor_seed2' in res:
        add(f'supervisor step p99 <= {G["supervisor_p99_us"]:g} us (as the node, seed 2)', 'not available', None,
            s2.get('reason', ''))
    sup = res.get('supervisor') or {}
    if sup.get('available'):
        p99 = sup['rows']['supervisor_step']['p99_us']
        qp = sup['rows']['supervisor_qp']['p99_us']
        st = sup['rows']['supervisor_step']
        add(f'supervisor step p99 <= {G["supervisor_p99_us"]:g} us (lwr4, seed-1 states)',
            f'{_fmt(p99)} us (p50 {_fmt(st["p50_us"])} us, CPU-time p99 {_fmt(st.get("cpu_p99_us"))} us; '
            f'QP alone p50 {_fmt(sup["rows"]["supervisor_qp"]["p50_us"])} us, p99 {_fmt(qp)} us)',
            p99 <= G['supervisor_p99_us'])
    else:
        add(f'supervisor step p99 <= {G["supervisor_p99_us"]:g} us', 'not available', None, sup.get('reason', ''))
    for key, layout in (('lockstep', ''), ('lockstep_composed', ' (composed, beside the goal)')):
        ls = [r for r in res.get(key) or [] if r.get('at_robot_rate', True)]
        if ls:
            ok = [r['ok'] and math.isfinite(r.get('rtf', math.nan)) and r['rtf'] >= G['lockstep_rtf'] for r in ls]
            worst = min(ls, key=lambda r: r['rtf'] if math.isfinite(r.get('rtf', math.nan)) else -1)
            add(f'lockstep >= {G["lockstep_rtf"]:g}x real time at each robot\'s rate, recording on (every '
                f'scenario){layout}', f'worst {_fmt(worst.get("rtf"), 2)}x ({worst["scenario"]} at '
                f'{worst["rate_hz"]} Hz); {sum(ok)} of {len(ok)} scenarios at >= {G["lockstep_rtf"]:g}x', all(ok))
            if key == 'lockstep':
                two = [r for r in ls if r.get('hops') == 2]
                fin = [r for r in two if math.isfinite(r.get('x_floor', math.nan))]
                if two and len(fin) == len(two):
                    w = max(fin, key=lambda r: r['x_floor'])
                    add(f'lockstep tick <= {G["lockstep_floor_ratio_two_hop"]:g}x the measured floor (two-hop '
                        f'graphs)', f'worst {_fmt(w["x_floor"], 2)}x ({w["scenario"]}: {_fmt(w["tick_us"], 0)} us '
                        f'per tick, floor {_fmt(w["floor_tick_us"], 0)} us)',
                        all(r['ok'] and r['x_floor'] <= G['lockstep_floor_ratio_two_hop'] for r in two))
                else:
                    add(f'lockstep tick <= {G["lockstep_floor_ratio_two_hop"]:g}x the measured floor (two-hop '
                        f'graphs)', 'floor not measured' if two else 'no two-hop scenario run', None)
        elif key == 'lockstep':
            add(f'lockstep >= {G["lockstep_rtf"]:g}x real time at each robot\'s rate', 'not measured', None)
    for key, layout in (('realtime', ''), ('realtime_composed', ' (composed)')):
        rt = [r for r in res.get(key) or [] if r.get('at_robot_rate', True)]
        for r in rt:
            short = r['sim_seconds'] < G['realtime_goal_seconds']
            note = f' over {r["sim_seconds"]:g} s (the goal is over {G["realtime_goal_seconds"]:g} s)' if short else ''
            bound = G['realtime_latency_p99_period_fraction'] * 1e6 / r['rate_hz']
            lat_ok = r['ok'] and math.isfinite(r['latency_p99_us']) and r['latency_p99_us'] < bound
            late_ok = r['ok'] and math.isfinite(r['late_fraction']) and r['late_fraction'] < G['realtime_late_fraction']
            add(f'real time {r["scenario"]} at {r["rate_hz"]} Hz{layout}: latency p99 < {bound:g} us (half a period)',
                f'{_fmt(r["latency_p99_us"])} us{note}', _judged(lat_ok, short),
                'too short to judge' if short and lat_ok else '')
            add(f'real time {r["scenario"]} at {r["rate_hz"]} Hz{layout}: late periods < '
                f'{100 * G["realtime_late_fraction"]:g} %',
                f'{_fmt(100 * r["late_fraction"], 3)} % ({r["late"]}/{r["periods"]}){note}',
                _judged(late_ok, short), 'too short to judge' if short and late_ok else '')
        if not rt and key == 'realtime':
            add('real time at each robot\'s rate: latency and late periods', 'not measured', None)
    ip = res.get('inprocess') or {}
    if ip:
        for group, goal, pick in (('gravity, seed 1, co-manipulation', G['inprocess_rtf'],
                                   lambda v: not v.get('supervisor')),
                                  ('seed 2', G['inprocess_rtf_seed2'], lambda v: v.get('supervisor'))):
            rows = {k: v for k, v in ip.items() if pick(v) or (v.get('available') is False and
                                                               (('seed2' in k) == (group == 'seed 2')))}
            if not rows:
                continue
            fin = {k: v for k, v in rows.items() if math.isfinite(v.get('rtf', math.nan) or math.nan)}
            missing = sorted(set(rows) - set(fin))
            if not fin:
                add(f'in-process >= {goal:g}x real time ({group})', f'not run: {missing}', None)
                continue
            worst = min(fin, key=lambda k: fin[k]['rtf'])
            add(f'in-process >= {goal:g}x real time at the robot\'s rate ({group})',
                f'worst {_fmt(fin[worst]["rtf"], 2)}x ({worst} at {fin[worst]["rate_hz"]} Hz)'
                + (f'; not run: {missing}' if missing else ''),
                all(v['rtf'] >= goal for v in fin.values()) and not missing)
    else:
        add('in-process real time factor', 'not measured', None)
    add(f'comanip all <= {G["comanip_all_seconds"]:g} s', 'not run by the benchmark (its wall time is in '
        'out/comanip/<time>/results.json, meta.wall_s)', None)
    mem = res.get('memory') or {}
    if mem.get('nodes'):
        tot = mem['total_vmhwm_bytes']
        add(f'whole graph peak memory < {G["graph_memory_bytes"] / 2 ** 30:g} GiB',
            f'{tot / 2 ** 20:.0f} MiB (sum of VmHWM of {len(mem["nodes"])} nodes)', tot < G['graph_memory_bytes'])
        grew = [k for k, v in mem['nodes'].items() if v['grew']]
        big = max(mem['nodes'], key=lambda k: mem['nodes'][k]['rss_growth_bytes'])
        nb = mem['nodes'][big]
        add(f'no node growing (RSS after warm-up vs end of the real-time run, tolerance '
            f'{GROWTH_TOLERANCE_BYTES / 2 ** 20:g} MiB)',
            ', '.join(f'{k} +{mem["nodes"][k]["rss_growth_bytes"] / 2 ** 20:.2f} MiB (peak trend '
                      f'+{mem["nodes"][k]["rss_trend_bytes"] / 2 ** 20:.2f} MiB)' for k in grew) or
            f'largest: {big} +{nb["rss_growth_bytes"] / 2 ** 20:.2f} MiB end vs start, peak trend '
            f'+{nb["rss_trend_bytes"] / 2 ** 20:.2f} MiB, over {nb["window_s"]:g} s', not grew)
    else:
        add('whole graph < 1.5 GiB and no node growing', 'not measured', None)
    return out


def format_report(res: dict) -> str:
    L = []
    m = res.get('meta', {})
    L.append(f'robot_impedance benchmark  {m.get("time", "")}  host {m.get("host", "")} '
             f'({m.get("cpus", "?")} CPUs; load {m.get("loadavg_start", "?")} -> {m.get("loadavg_end", "?")})')
    c = res.get('compute')
    if c:
        s = c['states']
        L.append('')
        L.append(f'1. Per-tick compute, {c["ticks"]} ticks on {s["states"]} states of {s["scenario"]} in process '
                 f'({s["robot"]}, {100 * s["contact_fraction"]:.0f} % in contact) [us]')
        L.append(f'   {"":28s} {"p50":>8s} {"p99":>8s} {"max":>8s} {"cpu p99":>8s}   {"floor p50":>9s} '
                 f'{"floor p99":>9s}  {"x floor":>7s}  goal p99')
        for name, r in c['rows'].items():
            goal = f'<= {GOALS["law_p99_us"]:g}' if name in LAW_NAMES else '-'
            verdict = ('' if name not in LAW_NAMES else
                       ('  MET' if r['p99_us'] <= GOALS['law_p99_us'] else '  NOT MET'))
            L.append(f'   {name:28s} {_fmt(r["p50_us"]):>8s} {_fmt(r["p99_us"]):>8s} {_fmt(r["max_us"]):>8s} '
                     f'{_fmt(r["cpu_p99_us"]):>8s}   {_fmt(r["floor"]["p50_us"]):>9s} '
                     f'{_fmt(r["floor"]["p99_us"]):>9s}  '
                     f'{_fmt(r["ratio_p50"], 1):>7s}  {goal}{verdict}')
        sup = res.get('supervisor') or {}
        if sup.get('available'):
            for name, r in sup['rows'].items():
                goal = f'<= {GOALS["supervisor_p99_us"]:g}' if name == 'supervisor_step' else '-'
                verdict = ('' if name != 'supervisor_step' else
                           ('  MET' if r['p99_us'] <= GOALS['supervisor_p99_us'] else '  NOT MET'))
                L.append(f'   {name:28s} {_fmt(r["p50_us"]):>8s} {_fmt(r["p99_us"]):>8s} {_fmt(r["max_us"]):>8s} '
                         f'{_fmt(r.get("cpu_p99_us")):>8s}   {"":>9s} {"":>9s}  {"":>7s}  {goal}{verdict}')
            L.append(f'   (supervisor: {sup["robot"]} {sup["task"]}, {sup["capsules"]} capsules, '
                     f'{sup["qp_rows"]} QP rows, '
                     f'head {sup["closest_distance_m"]} m from the arm; statuses {sup["statuses"]}; '
                     f'QP / ProxSuite solve {sup["ratio_qp_to_solve_p50"]}x)')
        else:
            L.append(f'   supervisor step: not available ({sup.get("reason", "")})')
        s2 = res.get('supervisor_seed2') or {}
        if s2.get('available'):
            L.append(f'   as the scbf_supervisor node does it: {s2["robot"]}, {s2["scenario"]} in process, '
                     f'{s2["ticks"]} '
                     f'ticks, {s2["capsules"]} capsules, {s2["qp_rows"]} QP rows; statuses {s2["statuses"]}; '
                     f'QP / ProxSuite solve {s2["ratio_qp_to_solve_p50"]}x')
            for name, r in s2['rows'].items():
                goal = f'<= {GOALS["supervisor_p99_us"]:g}' if name == 'supervisor_step' else '-'
                verdict = ('' if name != 'supervisor_step' else
                           ('  MET' if r['p99_us'] <= GOALS['supervisor_p99_us'] else '  NOT MET'))
                L.append(f'   {"seed2 " + name:28s} {_fmt(r["p50_us"]):>8s} {_fmt(r["p99_us"]):>8s} '
                         f'{_fmt(r["max_us"]):>8s} {_fmt(r.get("cpu_p99_us")):>8s}   {"":>9s} {"":>9s}  {"":>7s}  '
                         f'{goal}{verdict}')
        elif 'supervisor_seed2' in res:
            L.append(f'   seed-2 supervisor (as the node): not available ({s2.get("reason", "")})')
        qpb = res.get('qp')
        if qpb:
            for name, r in (('scbf_qp_proxsuite', qpb['solve']), ('proxsuite_own_solve', qpb['proxsuite_solve'])):
                L.append(f'   {name:28s} {_fmt(r["p50_us"]):>8s} {_fmt(r["p99_us"]):>8s} {_fmt(r["max_us"]):>8s}   '
                         f'{r["what"]} ({qpb["solved"]}/{qpb["n"]} solved)')
        L.append('   other per-tick costs:')
        for name, r in c.get('extras', {}).items():
            if r.get('available', True) is False:
                L.append(f'   {name:28s} not available ({r.get("reason")})')
            else:
                L.append(
                    f'   {name:28s} {_fmt(r["p50_us"]):>8s} {_fmt(r["p99_us"]):>8s} {_fmt(r["max_us"]):>8s}   '
                    f'{r["what"]}')
    fl = res.get('floor')
    if fl:
        L.append('')
        if fl.get('ok'):
            L.append(f'0. The floor: a bare two-process rclpy round trip (raw CDR {fl["state_bytes"]} B state, '
                     f'{fl["command_bytes"]} B command, {fl["qos"]}, wait sets), {fl["n"]} ticks: p50 '
                     f'{_fmt(fl["p50_us"])} us, p99 {_fmt(fl["p99_us"])} us, max {_fmt(fl["max_us"])} us '
                     f'(load {fl["loadavg_1min_before"]} -> {fl["loadavg_1min_after"]}); lockstep at the floor: '
                     f'{fl["floor_rtf"]["500"]}x at 500 Hz, {fl["floor_rtf"]["1000"]}x at 1 kHz (two hops)')
        else:
            L.append(f'0. The floor: not measured ({fl.get("error")})')
    for key, title in (('lockstep', '2. Lockstep, every node a process'),
                       ('lockstep_composed', '2b. Lockstep, composed: the nodes in one process, the recorder in its '
                        'own (not the goal\'s layout)'),
                       ('lockstep_predictive', '2c. Lockstep, every node a process, seed 2\'s supervisor predictive '
                        '(information: the goal rows are synchronous)')):
        ls = res.get(key)
        if not ls:
            continue
        L.append('')
        L.append(f'{title} (real-time factor = simulated s / wall s while stepping; * = the robot\'s rate, '
                 f'the others for information)')
        L.append(f'   {"scenario":20s} {"rate":>7s} {"RTF":>6s} {"tick":>7s} {"hops":>4s} {"x floor":>7s} '
                 f'{"lat p50":>8s} {"lat p99":>8s}  goal (robot rate)')
        for r in ls:
            goal = ''
            star = r.get('at_robot_rate', True)
            if star:
                ok = r['ok'] and math.isfinite(r.get('rtf', math.nan)) and r['rtf'] >= GOALS['lockstep_rtf']
                goal = f'>= {GOALS["lockstep_rtf"]:g}x  ' + ('MET' if ok else 'NOT MET')
            err = '' if r['ok'] else f'  FAILED: {r["error"] or r.get("exit_codes")}'
            L.append(f'   {r["scenario"]:20s} {r["rate_hz"]:>5d}Hz{"*" if star else " "} {_fmt(r.get("rtf"), 2):>6s} '
                     f'{_fmt(r.get("tick_us"), 0):>5s}us {r.get("hops", ""):>4} {_fmt(r.get("x_floor"), 2):>7s} '
                     f'{_fmt(r["latency_p50_us"], 0):>6s}us {_fmt(r["latency_p99_us"], 0):>6s}us  {goal}{err}')
    for key, how in (('realtime', 'every node a process'), ('realtime_composed', 'composed: the nodes in one process')):
        rt = res.get(key)
        if not rt:
            continue
        L.append('')
        L.append(f'{"3." if key == "realtime" else "3b."} Real time ({how}), each scenario at its robot\'s rate')
        L.append(f'   {"scenario":20s} {"rate":>6s} {"seconds":>7s} {"held":>5s} {"lat p50":>8s} {"lat p99":>8s} '
                 f'{"lat max":>8s} {"late":>14s} {"safe":>5s}   (held = simulated s per wall s: < 1 when the bridge '
                 f'fell behind)')
        for r in rt:
            L.append(f'   {r["scenario"]:20s} {r["rate_hz"]:>4d}Hz {r["sim_seconds"]:>7g} {_fmt(r.get("rtf"), 2):>5s} '
                     f'{_fmt(r["latency_p50_us"], 0):>6s}us '
                     f'{_fmt(r["latency_p99_us"], 0):>6s}us {_fmt(r["latency_max_us"], 0):>6s}us '
                     f'{_fmt(100 * r["late_fraction"], 3):>7s}% {str(r["late"]) + "/" + str(r["periods"]):>6s} '
                     f'{r["safe_periods"]:>5}' + ('' if r['ok'] else f'  FAILED: {r["error"] or r.get("exit_codes")}'))
    msg = res.get('messaging')
    if msg:
        L.append('')
        L.append('Messaging: publish() of one 7-joint JointState, cost to the publishing thread [us] (p50, p99)')
        for k, r in msg.items():
            L.append(f'   {k:28s} {_fmt(r["p50_us"]):>8s} {_fmt(r["p99_us"]):>8s}  ({r["subscribers"]} matched)')
    bud = res.get('lockstep_budget')
    if bud:
        L.append('')
        L.append('   lockstep tick at the robot\'s rate [us]: wall per tick = state->command latency (p50) + sim side')
        for k, r in bud.items():
            extra = ', '.join(f'{kk} {vv}' for kk, vv in r.items() if 'compute' in kk)
            L.append(f'   {k:14s} {_fmt(r["wall_per_tick_us"], 0):>6s} = {_fmt(r["latency_p50_us"], 0):>6s} + '
                     f'{_fmt(r["sim_side_us"], 0):>6s}   ({extra})')
    ip = res.get('inprocess')
    if ip:
        L.append('')
        L.append('4. In-process closed loop (no ROS), each scenario at its robot\'s rate')
        for name, r in ip.items():
            if r.get('available') is False:
                L.append(f'   {name:14s} not run ({r.get("reason")})')
                continue
            goal = GOALS['inprocess_rtf_seed2'] if r.get('supervisor') else GOALS['inprocess_rtf']
            ok = r['rtf'] >= goal
            L.append(f'   {name:20s} {r["rate_hz"]:>5d}Hz {r["steps_per_s"]:>9.0f} steps/s  {r["rtf"]:>6.2f}x real time'
                     f'   goal >= {goal:g}x  {"MET" if ok else "NOT MET"}')
    mem = res.get('memory')
    if mem and mem.get('nodes'):
        L.append('')
        L.append(f'5. Memory of the graph, {mem.get("run", "")}')
        L.append(f'   {"node":22s} {"VmHWM":>9s} {"RSS start":>10s} {"RSS end":>9s} {"growth":>9s} {"trend":>9s} '
                 f'{"Pss end":>9s}')
        for name, n in mem['nodes'].items():
            L.append(f'   {name:22s} {n["vmhwm_bytes"] / 2 ** 20:>7.1f}Mi {n["rss_start_bytes"] / 2 ** 20:>8.1f}Mi '
                     f'{n["rss_end_bytes"] / 2 ** 20:>7.1f}Mi {n["rss_growth_bytes"] / 2 ** 20:>+7.2f}Mi '
                     f'{n["rss_trend_bytes"] / 2 ** 20:>+7.2f}Mi '
                     f'{(n["pss_end_bytes"] or 0) / 2 ** 20:>7.1f}Mi' + ('  GROWING' if n['grew'] else ''))
        L.append(f'   total VmHWM {mem["total_vmhwm_bytes"] / 2 ** 20:.0f} MiB '
                 f'(Pss {mem["total_pss_end_bytes"] / 2 ** 20:.0f}'
                 f' MiB: shared libraries counted once)')
    L.append('')
    L.append('Goals')
    for g in res.get('goals', []):
        L.append(f'   {g["verdict"]:12s} {g["goal"]}: {g["figure"]}' + (f'  ({g["detail"]})' if g['detail'] else ''))
    return '\n'.join(L)


def _budget(res: dict) -> dict:
    """Where a lockstep tick's wall time goes, from the measured figures: the wall
    time per tick, the state→command latency the bridge measured, and what is left
    on the simulator's side (its step, publishing three messages, bookkeeping)."""
    out = {}
    comp = (res.get('compute') or {}).get('rows', {})
    for r in res.get('lockstep') or []:
        if not r.get('at_robot_rate', True) or not math.isfinite(r.get('rtf', math.nan)) or not r['rtf'] > 0:
            continue
        from robot_impedance.experiments.scenario import load_scenario
        sc = load_scenario(r['scenario'])
        law = (sc['nodes'].get('impedance_controller') or {}).get('law', 'gravity_compensation')
        tick = 1e6 / (r['rtf'] * r['rate_hz'])
        lat = r['latency_p50_us']
        row = {'wall_per_tick_us': round(tick, 1), 'latency_p50_us': lat,
               'sim_side_us': round(tick - lat, 1) if math.isfinite(lat) else math.nan}
        if sc['nodes'].get('impedance_controller') and law in comp:
            row['controller_compute_p50_us (lwr4)'] = comp[law]['p50_us']
        if 'torque_observer' in sc['nodes'] and 'torque_observer_tick' in comp:
            row['observer_compute_p50_us (lwr4)'] = comp['torque_observer_tick']['p50_us']
        s2 = res.get('supervisor_seed2') or {}
        if 'scbf_supervisor' in sc['nodes'] and s2.get('available'):
            row['supervisor_compute_p50_us'] = s2['rows']['supervisor_tick']['p50_us']
            row['controller_compute_p50_us'] = s2['rows']['controller_tick']['p50_us']
        out[f'{r["scenario"]} {r["rate_hz"]} Hz'] = row
    return out
