"""Print the tables of docs/reproduction.md from a study directory.

    python studies/report.py results/slow-flow            # Markdown tables to stdout
    python studies/report.py results/slow-flow --json     # the same numbers as JSON

Every number of docs/reproduction.md comes from DIR/study.json and DIR/summary.json,
written by ``refdem study studies/slow-flow.toml -o DIR``; this script only selects and
formats them.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

RULES = ("literal", "stable", "core")


def fmt(value, spec=".3g"):
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return "-"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, (int, float)):
        return format(value, spec)
    return str(value)


def fmt_alpha(fit: dict, prefix: str = "") -> str:
    alpha = fit.get(prefix + "alpha")
    if alpha is None:
        return "-"
    if fit.get(prefix + "alpha_at_bound") and fit.get(prefix + "window") == "power_law":
        return f"none (alpha at the bound 6, s>={fit.get(prefix + 'xmin')})"
    ci = fit.get(prefix + "alpha_ci")
    window = fit.get(prefix + "window")
    text = f"{alpha:.2f}"
    if ci:
        text += f" [{ci[0]:.2f}, {ci[1]:.2f}]"
    if window == "truncated_power_law":
        text += f" tpl s_c {fit.get(prefix + 'cutoff_size'):.3g}"
    decades = fit.get(prefix + "decades")
    text += f" (s>={fit.get(prefix + 'xmin')}" + (f", {decades:.1f} dec)" if decades is not None else ")")
    return text


def cell_label(row: dict) -> str:
    return f"N {row['n']}, I {row['inertial_number']:g}, kn/P {row['stiffness']:g}, mu {row['friction']:g}"


def tables(rows: list, summary: dict) -> str:
    out = []
    out.append("### Cells: state and stick-slip\n")
    out.append("| cell | status | strain | phi_bulk | mu_eff | mean z (z - z_iso) | dE/dt slips (per strain) | "
               "stick fraction | stick E up / tau up (over 11 rows) | KE peak ratio | r(E, tau) | stress-drop slips | "
               "matched | regime |")
    out.append("|" + "---|" * 14)
    for row in rows:
        out.append("| " + " | ".join([
            cell_label(row), row.get("status", "-"), fmt(row.get("strain_done"), ".3f"), fmt(row.get("phi_bulk"), ".4f"),
            fmt(row.get("mu_eff"), ".3f"),
            f"{fmt(row.get('mean_z'), '.2f')} ({fmt(row.get('z_excess'), '+.2f')})",
            f"{fmt(row.get('slip_events'), 'd')} ({fmt(row.get('slips_per_strain'), '.0f')})",
            fmt(row.get("stick_fraction"), ".3f"),
            f"{fmt(row.get('stick_energy_rising'), '.2f')} / {fmt(row.get('stick_stress_rising'), '.2f')} "
            f"({fmt(row.get('stick_energy_rising_smooth'), '.2f')} / {fmt(row.get('stick_stress_rising_smooth'), '.2f')})",
            fmt(row.get("ke_peak_ratio"), ".2f"), fmt(row.get("stress_energy_r"), ".2f"),
            fmt(row.get("stress_slip_events"), "d"), fmt(row.get("energy_slips_matched"), ".2f"),
            fmt(row.get("regime")),
        ]) + " |")
    for kind, prefix in (("seed clusters", ""), ("broken-contact cascades", "cascade_")):
        out.append(f"\n### Exponent map: finite {kind} (alpha [95 % CI], window)\n")
        out.append("| cell | " + " | ".join(RULES) + " | P(span) stable | p (stable) | LR lognormal R, p (stable) |"
                   " LR tpl p (stable) | alpha_all (stable) |")
        out.append("|" + "---|" * (len(RULES) + 6))
        for row in rows:
            fits = row.get("rules", {})
            st = fits.get("stable", {})
            out.append("| " + " | ".join([cell_label(row)] + [fmt_alpha(fits.get(r, {}), prefix) for r in RULES] + [
                fmt(st.get(prefix + "spanning_probability"), ".3f"), fmt(st.get(prefix + "p_value"), ".2f"),
                f"{fmt(st.get(prefix + 'lr_lognormal_R'), '.2f')}, {fmt(st.get(prefix + 'lr_lognormal_p'), '.2g')}",
                fmt(st.get(prefix + "lr_tpl_p"), ".2g"), fmt(st.get(prefix + "alpha_all"), ".2f")]) + " |")
    out.append("\n### Rate independence (Sa a decade apart, all else equal)\n")
    out.append("| fast | slow | rule | alpha fast | alpha slow | difference +- stderr | consistent | KS D | "
               "p (frames permuted) | p (as if independent) |")
    out.append("|" + "---|" * 10)
    for p in summary.get("rate_independence", []):
        out.append("| " + " | ".join([
            p["fast"], p["slow"], p["rule"], fmt(p["alpha_fast"], ".2f"), fmt(p["alpha_slow"], ".2f"),
            f"{p['alpha_difference']:+.2f} +- {p['alpha_difference_stderr']:.2f}", fmt(p["consistent"]),
            fmt(p.get("ks_distance"), ".3f"), fmt(p.get("p_frames"), ".3f"), fmt(p.get("p_independent"), ".2g")]) + " |")
    out.append("\n### Spanning clusters vs slips (pooled over cells with slips)\n")
    out.append("| rule | events | cells | slips | events in slip | expected | enrichment | p |")
    out.append("|" + "---|" * 8)
    for rule, kinds in summary.get("spanning_vs_slips", {}).items():
        for kind, res in kinds.items():
            if res is None:
                out.append(f"| {rule} ({kind}) | 0 | - | - | - | - | - | - |")
                continue
            out.append(f"| {rule} ({kind}) | {res['events']} | {res['cells']} | {res['slips']} | {res['in_slip']} | "
                       f"{res['expected']:.1f} | {fmt(res['enrichment'], '.2f')} | {fmt(res['p_value'], '.3g')} |")
    return "\n".join(out)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("study", type=Path, help="a study directory (refdem study -o DIR)")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)
    try:
        rows = json.loads((args.study / "study.json").read_text())
        summary = json.loads((args.study / "summary.json").read_text())
    except (OSError, ValueError) as exc:
        print(f"report: error: {args.study}: no readable study.json / summary.json ({exc})", file=sys.stderr)
        return 2
    if args.json:
        print(json.dumps({"rows": rows, "summary": summary}, indent=1))
    else:
        print(tables(rows, summary))
    return 0


if __name__ == "__main__":
    sys.exit(main())
