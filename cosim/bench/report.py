"""The table ``cosim bench`` prints: each engine's times, the targets and the notes."""

from __future__ import annotations

SYSTEMS = {"ours": "scenario, signals, Gauss-Seidel", "ours_lean": "same, 5 columns recorded",
           "ours_ssp": "SSP system, Jacobi", "libcosim": "SSP system (libcosim)",
           "fmpy_ssp": "SSP system (fmpy.ssp)", "ecos": "SSP system (ecos)"}


def _num(v, fmt):
    return format(v, fmt) if isinstance(v, int | float) else "-"


def format_table(s: dict) -> str:
    """``bench.json``'s contents ``s`` as text."""
    lines = [f"cosim bench: {s['scenario']}, {s['duration']:g} s simulated, step {s['step'] * 1e3:g} ms, "
             f"CPU {s['machine']['cpu']} (pinned to #{s['machine']['pinned_cpu']})", ""]
    for ctl, engines in s["engines_by_controller"].items():
        lines.append(f"{ctl + ' controller':<20} {'system':<32} {'total s':>8} {'setup s':>8} {'loop s':>8} "
                     f"{'rtf':>7} {'rtf tot':>7}")
        for name, e in engines.items():
            if "error" in e:
                lines.append(f"  {name:<18} error: {e['error']}")
                continue
            lines.append(f"  {name:<18} {SYSTEMS.get(name, ''):<32} {_num(e.get('total_s'), '8.2f')} "
                         f"{_num(e.get('setup_s'), '8.2f')} {_num(e.get('loop_s'), '8.2f')} "
                         f"{_num(e.get('rtf'), '7.1f')} {_num(e.get('rtf_total'), '7.1f')}")
        lines.append("")
    for key in sorted(k for k in s if k.startswith("ratio_vs_")):
        lines.append(f"{key:<32} {_num(s[key], '.2f')}")
    lines.append("")
    for name, t in s["targets"].items():
        mark = "met" if t["met"] else ("MISSED" if t["met"] is False else "n/a")
        lines.append(f"target {name:<24} {t['target']:>8}  measured {_num(t['value'], '.2f'):>8}  {mark}")
    for n in s.get("notes", []):
        lines.append(f"note: {n}")
    return "\n".join(lines)
