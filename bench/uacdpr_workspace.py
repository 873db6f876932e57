#!/usr/bin/env python3
"""
The static workspace of uacdpr_like_4c: stability, cable angles and tensions over the working box.

Over a grid of poses (P at z 1.05..1.30 m, x and y within +-0.35 m of the
centre, yaw 0), the gravity equilibrium from a level start
(:func:`cdpr_fk.simulation.gravity_equilibrium`): how many are upright
(tilt < 45 deg), their smallest energy-Hessian eigenvalue, the cables' angles
below the horizontal and the tensions; the same with the anchor points moved
down to the height of P (b_z = 0), which shows why the anchors sit above the
centre of mass. Writes ``bench/results/uacdpr_workspace.json``.

    .venv/bin/python bench/uacdpr_workspace.py
"""
from __future__ import annotations

import json
from pathlib import Path
import sys

import numpy as np
import yaml

REPO = Path(__file__).resolve().parents[1]


def survey(doc: dict, anchor_z: float | None = None) -> dict:
    """Grid figures of the robot file ``doc`` (a dict), anchors at ``anchor_z`` if given."""
    from cdpr_fk import simulation as sim
    from cdpr_fk.kinetostatics import KinetostaticModel
    from cdpr_fk.robot import robot_from_dict
    doc = yaml.safe_load(yaml.safe_dump(doc))
    if anchor_z is not None:
        for cable in doc['cables']:
            cable['anchor_point'][2] = anchor_z
    model = KinetostaticModel(robot_from_dict(doc, source='<survey>'))
    centre = model.exit_points[:, :2].mean(axis=0)
    eig, angles, tensions, tilted, infeasible = [], [], [], [], 0
    for z in np.linspace(1.05, 1.30, 6):
        for x in np.linspace(-0.35, 0.35, 5):
            for y in np.linspace(-0.35, 0.35, 5):
                try:
                    pose, t = sim.gravity_equilibrium(
                        model, [centre[0] + x, centre[1] + y, z, 0.0, 0.0, 0.0])
                except sim.InfeasiblePose:
                    infeasible += 1
                    continue
                la = model.undeformed_lengths(pose, t)
                tilt = np.degrees(np.arccos(np.cos(pose[3]) * np.cos(pose[4])))
                if tilt > 45.0:
                    tilted.append(float(tilt))
                    continue
                eig.append(model.stability_eigenvalue(pose, la))
                tensions.append(t)
                angles.append(np.degrees(np.arcsin(-model.cable_geometry(pose)[2][:, 2])))
    pose, t = sim.gravity_equilibrium(model, [centre[0], centre[1], 1.2, 0.0, 0.0, 0.0])
    tensions, angles = np.array(tensions), np.array(angles)
    return {'grid_poses': 150, 'upright': len(eig), 'tilted_over_45deg': len(tilted),
            'tilted_range_deg': [min(tilted), max(tilted)] if tilted else None,
            'no_taut_equilibrium': infeasible,
            'min_hessian_eigenvalue_upright': float(min(eig)),
            'unstable_upright': int(np.sum(np.array(eig) <= 0.0)),
            'hessian_eigenvalue_centre_z1.2': model.stability_eigenvalue(
                pose, model.undeformed_lengths(pose, t)),
            'cable_angle_below_horizontal_deg': [float(angles.min()), float(angles.max())],
            'tension_N': [float(tensions.min()), float(tensions.max())],
            'tension_over_quarter_weight': [float(tensions.min() / (model.weight / 4)),
                                            float(tensions.max() / (model.weight / 4))]}


def main() -> int:
    doc = yaml.safe_load((REPO / 'cdpr_fk/cdpr_fk/robots/uacdpr_like_4c.yaml').read_text())
    results = {'command': '.venv/bin/python bench/uacdpr_workspace.py',
               'robot_file': survey(doc), 'anchors_at_height_of_P': survey(doc, 0.0)}
    out = REPO / 'bench' / 'results' / 'uacdpr_workspace.json'
    out.write_text(json.dumps(results, indent=2) + '\n')
    print(json.dumps(results, indent=2))
    return 0


if __name__ == '__main__':
    sys.exit(main())
