#!/usr/bin/env python3
"""
Draw docs/figures/pulley_geometry.png: a cable over a swivel pulley.

The figure is computed by the model itself (``KinetostaticModel.pulley_geometry``)
for one cable: pulley plane view (radial direction h, swivel axis w), exit
point A_i, pulley centre M_i, leave point C_i, wrap angle beta, free part to
B_i. Run: ``.venv/bin/python docs/figures/pulley_geometry.py``.
"""
import math
from pathlib import Path

import matplotlib

matplotlib.use('Agg')
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from cdpr_fk.kinetostatics import KinetostaticModel  # noqa: E402
from cdpr_fk.robot import robot_from_dict  # noqa: E402

OUT = Path(__file__).resolve().parent / 'pulley_geometry.png'


def main():
    """Compute one pulley cable with the model and draw it in its pulley plane."""
    rho = 0.025
    data = {
        'robot': {'name': 'figure', 'base_frame': 'b', 'platform_frame': 'p'},
        'platform': {'mass': 1.0, 'characteristic_length': 0.3},
        'cable_properties': {'elastic_modulus': 1e9, 'diameter': 1e-3,
                             'tension_min': 0.0, 'tension_max': 100.0},
        'cables': [{'name': 'c', 'joint': 'j', 'exit_point': [0.0, 0.0, 0.0],
                    'anchor_point': [0.0, 0.0, 0.0],
                    'pulley': {'radius': rho, 'axis': [0.0, 0.0, 1.0]}}],
    }
    model = KinetostaticModel(robot_from_dict(data))
    anchor = np.array([0.14, 0.0, -0.09])       # B_i, in the x-z plane (gamma = 0)
    geo = model.pulley_geometry(np.r_[anchor, 0.0, 0.0, 0.0])
    c = geo['leave_points'][0]
    beta = geo['wrap_angles'][0]
    fig, ax = plt.subplots(figsize=(6.4, 4.6))
    theta = np.linspace(0, 2 * math.pi, 200)
    ax.plot(rho + rho * np.cos(theta), rho * np.sin(theta), color='0.6', lw=1)
    arc = np.linspace(0, beta, 100)
    ax.plot(rho * (1 - np.cos(arc)), rho * np.sin(arc), color='C0', lw=3,
            label=r'wrapped arc $\rho\,\beta$')
    ax.plot([0, 0], [-0.1, 0], color='C0', lw=3, ls=':', label='from the winch (along $w$)')
    ax.plot([c[0], anchor[0]], [c[2], anchor[2]], color='C1', lw=3,
            label=r'free part $l_f = |B_i - C_i|$')
    ax.plot([0, 0], [-0.1, 0.07], color='k', lw=0.8, ls='--')
    ax.annotate('swivel axis $w$', (0.002, 0.062), fontsize=9)
    ax.plot([rho, c[0]], [0, c[2]], color='0.4', lw=0.8)
    ax.plot([rho, 0], [0, 0], color='0.4', lw=0.8)
    sweep = np.linspace(math.pi, math.pi - beta, 50)
    ax.plot(rho + 0.45 * rho * np.cos(sweep), 0.45 * rho * np.sin(sweep), color='C2', lw=1.2)
    ax.annotate(r'$\beta$', (rho + 0.05 * rho, 0.55 * rho), color='C2', fontsize=12)
    for point, name, offset in ((np.zeros(3), '$A_i$ (exit_point)', (-0.045, -0.012)),
                                (np.array([rho, 0, 0]), '$M_i$', (0.003, -0.012)),
                                (c, '$C_i$', (0.004, 0.004)),
                                (anchor, '$B_i$', (0.004, 0.0))):
        ax.plot(point[0], point[2], 'ko', ms=4)
        ax.annotate(name, (point[0] + offset[0], point[2] + offset[1]), fontsize=10)
    ax.set_aspect('equal')
    ax.set_xlabel('radial direction $h$ in the pulley plane (m)')
    ax.set_ylabel('along the swivel axis $w$ (m)')
    ax.set_title(rf'Swivel pulley, $\rho$ = {rho * 1e3:.0f} mm: '
                 rf'$\beta$ = {math.degrees(beta):.0f} deg, '
                 rf'$L = \rho\beta + l_f$ = {geo["lengths"][0] * 1e3:.1f} mm', fontsize=10)
    ax.legend(loc='lower left', fontsize=8)
    ax.set_xlim(-0.06, 0.16)
    ax.set_ylim(-0.11, 0.075)
    fig.tight_layout()
    tmp = OUT.with_suffix('.tmp.png')
    fig.savefig(tmp, dpi=120)
    tmp.replace(OUT)
    print(f'wrote {OUT}')


if __name__ == '__main__':
    main()
