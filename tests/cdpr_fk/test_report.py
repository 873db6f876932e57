"""report: scoring of synthetic pairs with known errors (pure numpy, no ROS)."""
import json
import math

import numpy as np
import pytest

from cdpr_fk import report

NAMES = ('cable_1', 'cable_2', 'cable_3', 'cable_4')


def _truth(n=20, seed=0):
    rng = np.random.default_rng(seed)
    poses = np.column_stack([rng.uniform(-0.3, 0.3, n), rng.uniform(-0.3, 0.3, n),
                             rng.uniform(0.8, 1.4, n), rng.uniform(-0.1, 0.1, (n, 3))])
    tensions = rng.uniform(10, 60, (n, 4))
    return np.arange(n) * 0.01, poses, tensions


def test_known_position_orientation_and_tension_errors():
    t, truth, ten = _truth()
    est = truth.copy()
    est[:, 0] += 1e-3                      # 1 mm along x
    est[:, 4] += math.radians(0.5)         # 0.5 deg pitch
    est_t = ten + np.array([0.5, -0.5, 1.0, -2.0])
    s = report.Samples(t, est, truth, NAMES, est_t, ten)
    out = report.compute_summary(s)
    assert out['samples'] == 20 and out['unmatched_fk'] == 0
    p = out['position_error_mm']
    assert p['mean'] == pytest.approx(1.0) and p['rms'] == pytest.approx(1.0)
    assert p['max'] == pytest.approx(1.0)
    assert out['position_error_axes_mm']['x']['mean'] == pytest.approx(1.0)
    assert out['position_error_axes_mm']['y']['max'] == pytest.approx(0.0, abs=1e-9)
    o = out['orientation_error_deg']
    assert o['pitch']['mean'] == pytest.approx(0.5) and o['pitch']['max'] == pytest.approx(0.5)
    assert o['roll']['max'] == pytest.approx(0.0, abs=1e-9)
    assert out['tension_error_N']['mean'] == pytest.approx(1.0)   # (0.5+0.5+1+2)/4
    assert out['tension_error_N']['max'] == pytest.approx(2.0)
    per = out['tension_error_per_cable_N']
    assert per['cable_4']['mean'] == pytest.approx(2.0) and per['cable_1']['max'] == pytest.approx(0.5)
    assert out['cable_length_error_mm'] is None                   # no model lengths given
    json.dumps(out, allow_nan=False)


def test_mixed_position_error_rms_and_mean():
    t, truth, _ = _truth(4)
    est = truth.copy()
    est[:, :3] += np.array([[1, 0, 0], [0, 2, 0], [0, 0, 3], [0, 0, 4]]) * 1e-3
    out = report.compute_summary(report.Samples(t, est, truth))
    p = out['position_error_mm']
    assert p['mean'] == pytest.approx(2.5) and p['max'] == pytest.approx(4.0)
    assert p['rms'] == pytest.approx(math.sqrt((1 + 4 + 9 + 16) / 4))


def test_yaw_wraps_around_pi():
    t, truth, _ = _truth(2)
    truth[:, 5] = [math.radians(179.9), math.radians(-179.95)]
    est = truth.copy()
    est[:, 5] = [math.radians(-179.9), math.radians(179.95)]
    out = report.compute_summary(report.Samples(t, est, truth))
    assert out['orientation_error_deg']['yaw']['mean'] == pytest.approx(0.15)
    assert out['orientation_error_deg']['yaw']['max'] == pytest.approx(0.2)
    assert report.wrap_angle(math.pi) == pytest.approx(-math.pi)


def test_unmatched_counts_and_tension_null_without_load_cells():
    t, truth, _ = _truth(3)
    out = report.compute_summary(report.Samples(t, truth, truth, NAMES), unmatched_fk=2,
                                 unmatched_ground_truth=5, load_cells_seen=False)
    assert out['unmatched_fk'] == 2 and out['unmatched_ground_truth'] == 5
    assert out['tension_error_N'] is None and out['tension_error_per_cable_N'] is None
    assert 'no load-cell data' in report.format_table(out)
    empty = report.compute_summary(report.Samples([], np.zeros((0, 6)), np.zeros((0, 6))))
    assert empty['samples'] == 0 and empty['position_error_mm'] is None
    assert empty['orientation_error_deg'] is None and empty['position_error_axes_mm'] is None
    assert empty['tension_error_N'] is None and 'no matched samples' in report.format_table(empty)


def test_length_errors_and_report_files(tmp_path):
    t, truth, ten = _truth(10)
    lengths = np.full((10, 4), 2.0)
    s = report.Samples(t, truth, truth, NAMES, ten, ten, lengths + 2e-4, lengths)
    out = report.compute_summary(s)
    assert out['cable_length_error_mm']['mean'] == pytest.approx(0.2)
    assert out['cable_length_error_mm']['per_cable']['cable_3']['max'] == pytest.approx(0.2)
    paths = report.write_report(tmp_path / 'a' / 'b', s, out)
    loaded = json.loads(paths['summary_json'].read_text())
    assert loaded['samples'] == 10
    names = {p.name for p in paths['figures']}
    assert names == {'position_error.png', 'orientation_error.png', 'tension_error.png',
                     'cable_length_error.png'}
    rows = paths['samples_csv'].read_text().splitlines()
    assert len(rows) == 11 and rows[0].startswith('stamp_s,est_x')


def test_stamp_matcher_tolerance_fifo_and_leftovers():
    m = report.StampMatcher(tolerance_ns=100)
    assert m.add_a(1000, 'a0') is None
    assert m.add_b(1050, 'b0') == ('a0', 'b0')       # within tolerance
    assert m.add_a(2000, 'a1') is None
    assert m.add_b(2200, 'b1') is None               # 200 ns apart: no pair
    assert m.add_a(3000, 'x') is None and m.add_a(3000, 'y') is None   # repeated stamp
    assert m.add_b(3000, 'p') == ('x', 'p') and m.add_b(3000, 'q') == ('y', 'q')
    assert m.unmatched_a == 1 and m.unmatched_b == 1
    assert m.add_b(2010, 'b2') == ('a1', 'b2')       # closest pending stamp
    assert m.unmatched_a == 0 and m.unmatched_b == 1
