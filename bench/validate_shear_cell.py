"""Check a sheared shear-cell trajectory against the shear-cell issue's claims; print (and write) JSON.

    python bench/validate_shear_cell.py SHEAR.h5 [--skip-strain 0.5] [--json OUT.json] [--wall-seconds S]
                                        [--packing PACKING.h5]

Reports, over the steady state (strain above --skip-strain):
* time-averaged bulk area fraction (target 0.80 +- 0.01 for the default parameters),
* time-averaged wall and virial shear stress and their relative difference (target < 5 %),
* mu = tau / P, coordination, rattler fraction, inertial number,
* Pearson r between shear stress and elastic energy (levels and increments),
* slip events (refdem.analysis.stickslip) and the kinetic-energy peak ratio inside slips,
* slip events also at 3 and 2 times the robust spread (``slip_events_by_threshold``),
* with --wall-seconds (the wall time of the shear stage), the time per unit strain and
  particle-steps per second,
* with --packing (the prepared packing the shear started from), its preparation steps and, in its
  last row, the bulk area fraction, the top-wall load over P and the virial normal stress.
"""

from __future__ import annotations

import argparse
import json
import sys

import numpy as np

from refdem.analysis import stickslip
from refdem.io.h5md import Trajectory


def steady(traj, name, keep):
    step, time, value = traj.observable(name)
    return value[keep]


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("trajectory")
    parser.add_argument("--skip-strain", type=float, default=0.5)
    parser.add_argument("--json")
    parser.add_argument("--wall-seconds", type=float)
    parser.add_argument("--packing")
    args = parser.parse_args(argv)
    with Trajectory(args.trajectory) as traj:
        step, time, strain = traj.observable("strain")
        keep = strain > args.skip_strain
        if np.count_nonzero(keep) < 10:
            sys.exit(f"validate: only {np.count_nonzero(keep)} rows beyond strain {args.skip_strain}")
        get = {name: steady(traj, name, keep) for name in (
            "area_fraction_bulk", "shear_stress_wall", "shear_stress_wall_top", "shear_stress_wall_bottom",
            "shear_stress_virial", "normal_stress", "normal_stress_top", "elastic_energy", "kinetic_energy_fluct",
            "coordination", "rattler_fraction", "no_contact_fraction", "inertial_number", "gap")}
        t = time[keep]
        n_free = int(np.count_nonzero(traj.particle_array("wall") == 0))
        dt = float(traj.file["parameters"].attrs["dt"])
    tau_wall, tau_virial = get["shear_stress_wall"].mean(), get["shear_stress_virial"].mean()
    catalogue = stickslip.slip_events(t, get["elastic_energy"], get["shear_stress_wall"], get["kinetic_energy_fluct"])
    corr = stickslip.stress_energy_correlation(t, get["elastic_energy"], get["shear_stress_wall"])
    ke_ratios = [e.ke_peak_ratio for e in catalogue.events]
    report = {
        "rows": int(np.count_nonzero(keep)),
        "strain_range": [float(strain[keep][0]), float(strain[keep][-1])],
        "area_fraction_bulk": float(get["area_fraction_bulk"].mean()),
        "area_fraction_bulk_std": float(get["area_fraction_bulk"].std()),
        "shear_stress_wall": float(tau_wall),
        "shear_stress_wall_top": float(get["shear_stress_wall_top"].mean()),
        "shear_stress_wall_bottom": float(get["shear_stress_wall_bottom"].mean()),
        "shear_stress_virial": float(tau_virial),
        "wall_virial_relative_difference": float(abs(tau_wall - tau_virial) / abs(tau_wall)),
        "normal_stress_top": float(get["normal_stress_top"].mean()),
        "normal_stress_virial": float(get["normal_stress"].mean()),
        "mu": float(tau_wall / get["normal_stress_top"].mean()),
        "coordination": float(get["coordination"].mean()),
        "rattler_fraction": float(get["rattler_fraction"].mean()),
        "no_contact_fraction": float(get["no_contact_fraction"].mean()),
        "inertial_number": float(get["inertial_number"].mean()),
        "gap": float(get["gap"].mean()),
        "stress_energy_r": float(corr.levels),
        "stress_energy_r_increments": float(corr.increments),
        "slip_events": len(catalogue.events),
        "stick_fraction": float(catalogue.stick_fraction),
        "slip_ke_peak_ratio_median": float(np.median(ke_ratios)) if ke_ratios else None,
        "slip_events_by_threshold": {},
        "particles": n_free,
    }
    for scale in (4.0, 3.0, 2.0):
        found = stickslip.slip_events(t, get["elastic_energy"], get["shear_stress_wall"], get["kinetic_energy_fluct"],
                                      threshold_scale=scale)
        ratios = [e.ke_peak_ratio for e in found.events]
        report["slip_events_by_threshold"][f"{scale:g}"] = {
            "events": len(found.events), "ke_peak_ratio_median": float(np.median(ratios)) if ratios else None}
    if args.packing:
        with Trajectory(args.packing) as packing:
            last = {name: float(packing.observable(name)[2][-1]) for name in (
                "area_fraction_bulk", "normal_stress_top", "normal_stress")}
            last["preparation_steps"] = int(packing.observable("normal_stress_top")[0][-1])
        report["packing"] = last
    if args.wall_seconds:
        # the shear stage: from the first row with strain > 0 to the end
        sheared = strain > 0
        start = float(time[np.argmax(sheared)]) if np.any(sheared) else float(time[0])
        report["wall_seconds_per_unit_strain"] = args.wall_seconds / float(strain[-1])
        report["particle_steps_per_second"] = n_free * (float(time[-1]) - start) / dt / args.wall_seconds
    text = json.dumps(report, indent=2)
    print(text)
    if args.json:
        with open(args.json, "w") as f:
            f.write(text + "\n")


if __name__ == "__main__":
    main()
