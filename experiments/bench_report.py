"""The benchmark's table: ``bench.json``'s figures as the lines ``make bench`` prints."""

from __future__ import annotations


def _fmt(t):
    return f"{t['median'] * 1e3:9.3f} ms (min {t['min'] * 1e3:.3f}, max {t['max'] * 1e3:.3f})"


def _sgemm(res: dict) -> list[str]:
    lines = []
    for d, v in res["sgemm"].items():
        lines.append(f"sgemm 2048^3 {d:9s}: {v['gflops']:7.1f} GFLOP/s  {_fmt(v['seconds'])}")
    return lines


def _viability(res: dict) -> list[str]:
    lines = []
    v = res["viability"]
    lines.append(
        f"hovership transition map : {_fmt(v['transition_map_s'])}  "
        f"{v['speedup_transition_map'][0]:,.0f}-{v['speedup_transition_map'][1]:,.0f}"
        f"x vibly"
    )
    lines.append(
        f"hovership fixed point    : {_fmt(v['fixed_point_s'])}  "
        f"{v['speedup_fixed_point']:,.0f}x vibly"
    )
    lines.append(
        f"hovership Q_V total      : {v['speedup_total'][0]:,.0f}-"
        f"{v['speedup_total'][1]:,.0f}x vibly"
    )
    return lines


def _env(res: dict) -> list[str]:
    lines = []
    for name, per in res["env"].items():
        for n, v in per.items():
            lines.append(f"{name:9s} batch {int(n):>9,d}: {v['steps_per_s']:14,.0f} steps/s")
    return lines


def _pendulum(res: dict) -> list[str]:
    lines = []
    for backend, per in res["pendulum"].items():
        for n, v in per.items():
            state = f"max |x| {v['max_abs_x']:.3f}" if v["finite"] else "NON-FINITE states"
            lines.append(
                f"pendulum {backend:11s} batch {int(n):>5,d}: {v['steps_per_s']:11,.0f} "
                f"steps/s, {state}"
            )
    return lines


def _hopper(res: dict) -> list[str]:
    lines = []
    h = res["hopper"]
    lines.append(
        f"hopper, {h['hoppers']} stepped together; falls of {h['fidelity_hoppers']} "
        f"under random actions, beside MJX's (same starts and actions):"
    )
    for backend, v in h["by_backend"].items():
        lines.append(
            f"  {backend:11s}: {v['ms_per_batched_step']:7.3f} ms/step, median fall at "
            f"step {v['random_actions_median_fall_step']:5.1f}, |gap| to MJX's median "
            f"{v['fall_step_gap_vs_mjx_median']:5.1f} mean "
            f"{v['fall_step_gap_vs_mjx_mean']:5.1f} steps; no action: falls at step "
            f"{v['no_action_fall_step']}"
        )
    return lines


def _hopper_updates(res: dict) -> list[str]:
    lines = []
    h = res["hopper_updates"]
    lines.append(f"hopper LSS, {tuple(h['hidden'])} networks, env steps and updates:")
    for s, v in h.items():
        if s.isdigit():
            lines.append(
                f"  {int(s):4d} seeds: {v['seed_updates_per_s']:9,.0f} seed-updates/s "
                f"{v['ms_per_seed_update']:7.3f} ms/seed-update"
            )
    return lines


def _update(res: dict) -> list[str]:
    lines = []
    peak = res.get("sgemm", {}).get("float32", {}).get("gflops")
    for dtype, per in res["update"].items():
        lines.append(f"SAC update ({dtype}), {per['flops_per_update'] / 1e6:.0f} MFLOP each:")
        for s, v in per.items():
            if s == "flops_per_update":
                continue
            frac = f"  {v['gflops'] / peak:5.1%} of f32 peak" if peak else ""
            lines.append(
                f"  {int(s):4d} seeds: {v['updates_per_s']:9,.0f} updates/s "
                f"{v['gflops']:7.1f} GFLOP/s {v['ms_per_seed_update']:7.3f} "
                f"ms/seed-update{frac}"
            )
        if "10" in per and "50" in per:
            lines.append(
                f"  per-seed cost at 50 / at 10 seeds: "
                f"{per['50']['ms_per_seed_update'] / per['10']['ms_per_seed_update']:.2f}"
            )
    return lines


def _ensemble(res: dict) -> list[str]:
    lines = []
    ens = res["ensemble"]
    for form, per in ens["by_exploration"].items():
        first = next(iter(per))
        lines.append(f"LSS update, {ens['seeds']} seeds, exploration {form}, E critics:")
        for e, v in per.items():
            lines.append(
                f"  E = {int(e):2d}: {v['updates_per_s']:9,.0f} seed-updates/s, "
                f"{v['cost_vs_first']:5.2f}x the cost at E = {first}"
            )
    return lines


def _search(res: dict) -> list[str]:
    lines = []
    lines.append("safe-action search, a (256, 256) twin critic, per state:")
    for a, per in res["search"].items():
        for name, v in per.items():
            lines.append(
                f"  A = {int(a)}, {name:12s}: {v['candidates']:6,d} candidates, "
                f"{v['us_per_state']:9.1f} us/state"
            )
    return lines


def _gemm(res: dict) -> list[str]:
    lines = []
    peak = res.get("sgemm", {}).get("float32", {}).get("gflops")
    lines.append("a 256x256 layer's matmuls, 50 seeds x 2 twins of [100, 256]:")
    for dtype, per in res["gemm"].items():
        for name, v in per.items():
            frac = f"  {v['gflops'] / peak:5.1%} of f32 peak" if peak else ""
            lib = f" ({v['library']})" if "library" in v else ""
            lines.append(f"  {dtype:8s} {name:17s}: {v['gflops']:7.1f} GFLOP/s{frac}{lib}")
    return lines


def _compile(res: dict) -> list[str]:
    lines = []
    for k, v in res["compile"].items():
        lines.append(f"compile {k}: {v:.2f} s")
    return lines


def _memory(res: dict) -> list[str]:
    lines = []
    m = res["memory"]
    for s, peak in m["peak_rss_mib"].items():
        lines.append(
            f"LSS, {int(s):4d} seeds: peak RSS {peak:7.0f} MiB; train state "
            f"{m[s]['state_mib']:7.1f} MiB ({m[s]['state_mib_per_seed']:.2f} MiB per seed)"
        )
    lines.append(
        f"peak RSS per seed (least squares): {m['peak_rss_mib_per_seed']:.2f} MiB, "
        f"plus {m['peak_rss_mib_at_0_seeds']:.0f} MiB"
    )
    return lines


def _truth(res: dict) -> list[str]:
    return [
        f"cart-pole ground truth {int(n)}^4, {v['horizon_s']:g} s: solved in "
        f"{v['solve_s']:6.0f} s, kernel volume {v['volume']:.2f}, shrinking "
        f"{100 * v['shrink_last_second']:.2f} %/s"
        for n, v in res["truth"].items()
    ]


# Each section's lines, in the order the table prints them.
SECTIONS = {
    "sgemm": _sgemm,
    "viability": _viability,
    "env": _env,
    "pendulum": _pendulum,
    "hopper": _hopper,
    "hopper_updates": _hopper_updates,
    "update": _update,
    "ensemble": _ensemble,
    "search": _search,
    "gemm": _gemm,
    "compile": _compile,
    "memory": _memory,
    "truth": _truth,
}


def report(res: dict) -> str:
    lines = [f"backend {res['backend']} ({res['device_kind']}), devices: {res['devices']}"]
    for name, section in SECTIONS.items():
        if name in res:
            lines += section(res)
    return "\n".join(lines)
